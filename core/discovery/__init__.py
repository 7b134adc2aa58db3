"""Stage 2 — prototype discovery (Principal Prototype Analysis on manifold).

One concept per module: :mod:`.embedding` (h_theta), :mod:`.patches` (local linear patches),
:mod:`.similarity` (manifold similarity), :mod:`.losses` (manifold and Proxy-Anchor losses),
:mod:`.proxies` (theta_q / theta_m), :mod:`.grounding` (proxy -> real sample), :mod:`.ppa`
(the ``PPA`` estimator), :mod:`.run` (the ``ppa discover`` command) and :mod:`.arrays`
(the artifacts on disk as numpy arrays). The names below load with their module on first use
(:mod:`core.lazy`): ``core.discovery.arrays`` imports without torch.
"""

from core.lazy import lazy_exports

_EXPORTS = {
    "DiscoveryConfig": "core.discovery.config", "Embedding": "core.discovery.embedding",
    "normalize": "core.discovery.embedding", "ground_proxies": "core.discovery.grounding",
    "manifold_loss": "core.discovery.losses", "proxy_anchor_loss": "core.discovery.losses",
    "Patches": "core.discovery.patches", "build_patches": "core.discovery.patches",
    "PPA": "core.discovery.ppa", "Proxies": "core.discovery.proxies",
    "assign_patches": "core.discovery.similarity", "manifold_similarity": "core.discovery.similarity",
}
__all__ = [
    "PPA", "DiscoveryConfig", "Embedding", "Patches", "Proxies", "assign_patches", "build_patches", "ground_proxies", "manifold_loss",
    "manifold_similarity", "normalize", "proxy_anchor_loss",
]
__getattr__, __dir__ = lazy_exports(__name__, _EXPORTS)

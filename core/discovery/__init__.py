"""Stage 2 — prototype discovery (Principal Prototype Analysis on manifold).

One concept per module: :mod:`.embedding` (h_theta), :mod:`.patches` (local linear patches),
:mod:`.similarity` (manifold similarity), :mod:`.losses` (manifold and Proxy-Anchor losses),
:mod:`.proxies` (theta_q / theta_m), :mod:`.grounding` (proxy -> real sample), :mod:`.ppa`
(the ``PPA`` estimator) and :mod:`.run` (the ``ppa discover`` command).
"""

from core.discovery.config import DiscoveryConfig
from core.discovery.embedding import Embedding, normalize
from core.discovery.grounding import ground_proxies
from core.discovery.losses import manifold_loss, proxy_anchor_loss
from core.discovery.patches import Patches, build_patches
from core.discovery.ppa import PPA
from core.discovery.proxies import Proxies
from core.discovery.similarity import assign_patches, manifold_similarity

__all__ = [
    "PPA", "DiscoveryConfig", "Embedding", "Patches", "Proxies", "assign_patches", "build_patches", "ground_proxies", "manifold_loss",
    "manifold_similarity", "normalize", "proxy_anchor_loss",
]

"""Stage 2 — prototype discovery (Principal Prototype Analysis on manifold).

One concept per module: :mod:`.embedding` (h_theta), :mod:`.patches` (local linear patches),
:mod:`.similarity` (manifold similarity), :mod:`.losses` (manifold and Proxy-Anchor losses),
:mod:`.proxies` (theta_q / theta_m), :mod:`.grounding` (proxy -> real sample), :mod:`.ppa`
(the ``PPA`` estimator) and :mod:`.run` (the ``ppa discover`` command).
"""

from .config import DiscoveryConfig
from .embedding import Embedding, normalize
from .grounding import ground_proxies, missing_classes
from .losses import ManifoldLoss, ProxyAnchorLoss, manifold_loss, proxy_anchor_loss
from .patches import Patches, build_patches
from .ppa import PPA
from .proxies import Proxies
from .similarity import assign_patches, manifold_similarity

__all__ = [
    "PPA", "DiscoveryConfig", "Embedding", "ManifoldLoss", "Patches", "ProxyAnchorLoss",
    "Proxies", "assign_patches", "build_patches", "ground_proxies", "manifold_loss",
    "manifold_similarity", "missing_classes", "normalize", "proxy_anchor_loss",
]

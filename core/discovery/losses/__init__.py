"""Loss functions of prototype discovery."""

from core.discovery.losses.manifold import ManifoldLoss, manifold_loss
from core.discovery.losses.proxy_anchor import ProxyAnchorLoss, proxy_anchor_loss

__all__ = ["ManifoldLoss", "ProxyAnchorLoss", "manifold_loss", "proxy_anchor_loss"]

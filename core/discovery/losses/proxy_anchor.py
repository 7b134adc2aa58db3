"""Proxy-Anchor loss with Euclidean distance between unit vectors (signs fixed).

With ``d(z, q) = ||e(z) - q / ||q||||``::

    L_PA = 1/|Q+| sum_{q in Q+} log(1 + sum_{z in Z+_q} exp( alpha (d(z, q) - eps)))
         + 1/|Q|  sum_{q in Q}  log(1 + sum_{z in Z-_q} exp( alpha (eps - d(z, q))))

Q+ are the proxies with at least one positive in the batch. The paper's printed equation keeps
the cosine version's signs while swapping in a distance (which would push positives away);
its text says positives are pulled within eps of their proxy, and that is what this does.
``log(1 + sum exp(x))`` is a log-sum-exp over ``[0, x...]`` with masked entries at -inf, never
``exp(x) * mask`` (inf * 0 = NaN at alpha = 32).
"""

from __future__ import annotations

import torch
from torch import Tensor, nn

from core.discovery.embedding import normalize


def _log1p_sum_exp(x: Tensor, mask: Tensor) -> Tensor:
    """Row-wise ``log(1 + sum_{mask} exp(x))`` for x, mask [P, B] -> [P]."""
    x = x.masked_fill(~mask, float("-inf"))
    zero = x.new_zeros(x.shape[0], 1)
    return torch.logsumexp(torch.cat([zero, x], dim=1), dim=1)


def proxy_distances(e: Tensor, proxies: Tensor) -> Tensor:
    """``||e_b - q_p / ||q_p||||`` as [P, B], finite gradient at coincidence."""
    q = normalize(proxies)  # [P, D]
    d2 = (q * q).sum(-1)[:, None] + (e * e).sum(-1)[None, :] - 2.0 * (q @ e.T)  # [P, B]
    return d2.clamp_min(1e-12).sqrt()


def proxy_anchor_loss(e: Tensor, labels: Tensor, proxies: Tensor, proxy_labels: Tensor,
                      alpha: float = 32.0, eps: float = 0.1) -> Tensor:
    """Euclidean Proxy-Anchor loss (see module docstring).

    Parameters
    ----------
    e : Tensor [B, D]
        Unit embeddings.
    labels : Tensor [B] int64
        Class of each embedding.
    proxies : Tensor [P, D]
        Proxy vectors theta_q (normalised inside).
    proxy_labels : Tensor [P] int64
        Class of each proxy.
    alpha, eps : float
        Scale and margin.

    Returns
    -------
    Tensor []: the loss.
    """
    dist = proxy_distances(e, proxies)  # [P, B]
    pos = proxy_labels[:, None] == labels[None, :]  # [P, B]
    pos_term = _log1p_sum_exp(alpha * (dist - eps), pos)  # [P]
    neg_term = _log1p_sum_exp(alpha * (eps - dist), ~pos)  # [P]
    with_pos = pos.any(1)
    n_pos = with_pos.sum().clamp_min(1)
    return (pos_term * with_pos).sum() / n_pos + neg_term.mean()


class ProxyAnchorLoss(nn.Module):
    """Module wrapper of :func:`proxy_anchor_loss` with fixed ``alpha`` and ``eps``."""

    def __init__(self, alpha: float = 32.0, eps: float = 0.1) -> None:
        super().__init__()
        self.alpha = alpha
        self.eps = eps

    def forward(self, e: Tensor, labels: Tensor, proxies: Tensor, proxy_labels: Tensor) -> Tensor:
        """See :func:`proxy_anchor_loss`."""
        return proxy_anchor_loss(e, labels, proxies, proxy_labels, self.alpha, self.eps)

"""Losses and proxies: reference loops, finiteness at alpha = 32, momentum rule."""

from __future__ import annotations

import math

import numpy as np
import pytest
import torch

from core.discovery.embedding import Embedding, normalize
from core.discovery.losses import manifold_loss, proxy_anchor_loss
from core.discovery.proxies import Proxies


def _pa_loop(e, y, q, ql, alpha, eps) -> float:
    """Proxy-Anchor (Euclidean, fixed signs) written as plain loops."""
    e = e.tolist()
    qn = [np.asarray(v) / np.linalg.norm(v) for v in q.tolist()]
    pos_terms, neg_terms = [], []
    for p, c in enumerate(ql.tolist()):
        sp, sn, has = 0.0, 0.0, False
        for b, lb in enumerate(y.tolist()):
            d = float(np.linalg.norm(np.asarray(e[b]) - qn[p]))
            if lb == c:
                sp += math.exp(alpha * (d - eps))
                has = True
            else:
                sn += math.exp(alpha * (eps - d))
        if has:
            pos_terms.append(math.log(1 + sp))
        neg_terms.append(math.log(1 + sn))
    return sum(pos_terms) / max(len(pos_terms), 1) + sum(neg_terms) / len(neg_terms)


@pytest.mark.parametrize("alpha,eps,K", [(32.0, 0.1, 1), (5.0, 0.3, 2), (32.0, 0.0, 3)])
def test_proxy_anchor_matches_loop(alpha: float, eps: float, K: int) -> None:
    g = torch.Generator().manual_seed(0)
    e = normalize(torch.randn(20, 6, generator=g, dtype=torch.float64))
    y = torch.randint(0, 3, (20,), generator=g)
    y[y == 2] = 1  # class 2 absent from the batch: its proxies are not in Q+
    q = torch.randn(3 * K, 6, generator=g, dtype=torch.float64)
    ql = torch.arange(3).repeat_interleave(K)
    got = float(proxy_anchor_loss(e, y, q, ql, alpha, eps))
    assert got == pytest.approx(_pa_loop(e, y, q, ql, alpha, eps), rel=1e-9)


def test_proxy_anchor_signs_pull_positives_in() -> None:
    """Moving positives onto their proxy lowers the loss (the printed equation's signs would not)."""
    q = normalize(torch.tensor([[1.0, 0.0], [0.0, 1.0]]))
    ql = torch.tensor([0, 1])
    y = torch.tensor([0, 1])
    near = normalize(torch.tensor([[1.0, 0.05], [0.05, 1.0]]))
    far = normalize(torch.tensor([[1.0, 0.8], [0.8, 1.0]]))
    assert proxy_anchor_loss(near, y, q, ql) < proxy_anchor_loss(far, y, q, ql)
    e = far.clone().requires_grad_(True)
    proxy_anchor_loss(e, y, q, ql).backward()
    step = normalize(e.detach() - 0.01 * e.grad)
    assert torch.norm(step[0] - q[0]) < torch.norm(far[0] - q[0])


@pytest.mark.parametrize("layout", ["far", "duplicates", "on_proxy"])
def test_losses_finite_at_alpha_32(layout: str) -> None:
    D = 8
    q = torch.randn(4, D, generator=torch.Generator().manual_seed(1)).requires_grad_(True)
    ql = torch.arange(4)
    if layout == "far":  # positives far from their proxy: exp(alpha (d - eps)) ~ e^60
        e = normalize(-q.detach()[torch.tensor([0, 0, 1, 1, 2, 3])])
    elif layout == "duplicates":
        e = normalize(torch.ones(6, D))
    else:  # embeddings exactly on their proxies (distance 0)
        e = normalize(q.detach()[torch.tensor([0, 1, 2, 3, 0, 1])])
    y = torch.tensor([0, 0, 1, 1, 2, 3]) if layout != "on_proxy" else torch.tensor([0, 1, 2, 3, 0, 1])
    e = e.clone().requires_grad_(True)
    s = torch.eye(6) * 0.5 + 0.5
    loss = proxy_anchor_loss(e, y, q, ql, 32.0, 0.1) + manifold_loss(e, s, 2.0)
    loss.backward()
    assert torch.isfinite(loss)
    assert torch.all(torch.isfinite(e.grad)) and torch.all(torch.isfinite(q.grad))


def test_manifold_loss_matches_definition() -> None:
    g = torch.Generator().manual_seed(2)
    e = normalize(torch.randn(7, 5, generator=g, dtype=torch.float64))
    s = torch.rand(7, 7, generator=g, dtype=torch.float64)
    s = (s + s.T) / 2
    ref, cnt = 0.0, 0
    for i in range(7):
        for j in range(7):
            if i != j:
                ref += (2.0 * (1 - float(s[i, j])) - float(torch.norm(e[i] - e[j]))) ** 2
                cnt += 1
    assert float(manifold_loss(e, s, 2.0)) == pytest.approx(ref / cnt, rel=1e-9)


def test_manifold_loss_similarities_are_targets() -> None:
    e = normalize(torch.randn(5, 4)).requires_grad_(True)
    s = torch.rand(5, 5, requires_grad=True)
    manifold_loss(e, s).backward()
    assert s.grad is None and e.grad is not None


def test_theta_q_gets_gradients_and_theta_m_follows_momentum() -> None:
    g = torch.Generator().manual_seed(0)
    px = Proxies(3, 8, per_class=2, gamma=0.9, generator=g)
    assert px.labels.tolist() == [0, 0, 1, 1, 2, 2]
    assert torch.equal(px.theta_m, px.theta_q.detach())
    net = Embedding(5, 8)
    opt = torch.optim.Adam(px.parameters(), lr=0.05)
    z, y = torch.randn(30, 5, generator=g), torch.randint(0, 3, (30,), generator=g)
    start = px.theta_q.detach().clone()
    expect_m = px.theta_m.clone()
    for _ in range(5):
        opt.zero_grad()
        proxy_anchor_loss(net(z), y, px.theta_q, px.labels).backward()
        assert px.theta_q.grad is not None and px.theta_q.grad.abs().sum() > 0
        opt.step()
        px.momentum_update()
        expect_m = 0.9 * expect_m + 0.1 * px.theta_q.detach()
        assert torch.allclose(px.theta_m, expect_m, atol=1e-6, rtol=0)  # float32 rounding
    assert (px.theta_q.detach() - start).abs().max() > 0.1  # moved


def test_embedding_is_unit_and_zero_safe() -> None:
    net = Embedding(6, 50)
    e = net(torch.randn(10, 6))
    assert e.shape == (10, 50)
    assert torch.allclose(e.norm(dim=1), torch.ones(10), atol=1e-6)
    assert torch.equal(normalize(torch.zeros(2, 3)), torch.zeros(2, 3))


def test_embedding_matches_instance_norm1d_on_2d_batch() -> None:
    """h_theta = Linear -> nn.InstanceNorm1d(50) -> ReLU, as torch applies it to [B, 50]."""
    import warnings

    net = Embedding(7, 50)
    z = torch.randn(9, 7)
    with warnings.catch_warnings():
        warnings.simplefilter("ignore")  # "input's size at dim=0 does not match num_features"
        ref = torch.relu(torch.nn.InstanceNorm1d(50)(net.linear(z)))
    assert torch.allclose(net.features(z), ref, atol=1e-6)
    assert torch.allclose(net(z), normalize(ref), atol=1e-6)

"""PW-Net itself: the formula, the fixed W', deciding through prototypes, persistence."""

from __future__ import annotations

import math
import warnings

import numpy as np
import pytest
import torch
from torch import nn

from core.errors import PPAError
from core.pwnet import OutputSpec, PWNet, PWNetConfig, PWNetModule, load_task, pwnet_similarity
from core.pwnet.run import train_pwnet


def naive_forward(module: PWNetModule, z: np.ndarray) -> np.ndarray:
    """The spec, written out: per prototype an nn.Sequential h_j, then the formula, one state at a time."""
    P = module.proto_z.shape[0]
    shared = module.projection == "shared"
    heads = []
    for j in range(1 if shared else P):
        l1 = nn.Linear(*module.w1.shape[1:])
        l2 = nn.Linear(*module.w2.shape[1:])
        with torch.no_grad():
            l1.weight.copy_(module.w1[j].T)
            l1.bias.copy_(module.b1[j])
            l2.weight.copy_(module.w2[j].T)
            l2.bias.copy_(module.b2[j])
        heads.append(nn.Sequential(l1, nn.InstanceNorm1d(l1.out_features), nn.ReLU(), l2))
    W = module.W_prime.detach().numpy().astype(np.float64)
    low, high = module.low.numpy(), module.high.numpy()
    out = []
    with torch.no_grad(), warnings.catch_warnings():
        warnings.simplefilter("ignore")
        protos = torch.as_tensor(module.proto_z)
        batch = torch.as_tensor(z)
        # InstanceNorm1d on a 2-D batch [B, 50], as the spec says
        hz = [h(batch).numpy().astype(np.float64) for h in heads]
        hp = [h(protos).numpy().astype(np.float64) for h in heads]
    for b in range(len(z)):
        a = np.zeros(W.shape[1])
        for j in range(P):
            g = 0 if shared else j
            d = float(((hz[g][b] - hp[g][j]) ** 2).sum())
            sim = math.log((d + 1.0) / (d + 1e-5))
            a += W[j] * sim
        if module.kind == "box":
            for k in range(len(a)):
                if low[k] < 0 < high[k]:
                    a[k] = low[k] + 0.5 * (math.tanh(a[k]) + 1) * (high[k] - low[k])
                else:
                    a[k] = min(max(a[k], 0.0), high[k])
        out.append(a)
    return np.asarray(out)


def test_similarity_formula():
    d = np.array([0.0, 1e-6, 0.3, 1.0, 17.0, 1e4])
    got = pwnet_similarity(torch.as_tensor(d)).numpy()
    want = np.log((d + 1) / (d + 1e-5))
    np.testing.assert_allclose(got, want, rtol=1e-12)
    assert got[0] == pytest.approx(math.log(1e5))  # a state on its prototype: maximal similarity


@pytest.mark.parametrize("projection", ["per_prototype", "shared"])
@pytest.mark.parametrize("kind", ["discrete", "box"])
def test_forward_matches_naive_twin(projection, kind):
    torch.manual_seed(0)
    rng = np.random.default_rng(1)
    d, P = 6, 4
    protos = torch.as_tensor(rng.normal(size=(P, d)).astype(np.float32))
    if kind == "discrete":
        spec = OutputSpec("discrete", np.eye(3, dtype=np.float32)[[0, 1, 2, 2]])
    else:
        spec = OutputSpec("box", np.array([[1, 0], [-1, 0], [0, 1], [0, 1]], np.float32),
                          np.array([-2.0, 0.0], np.float32), np.array([2.0, 1.0], np.float32))
    module = PWNetModule(protos, spec, hidden=50, projection=projection)
    z = rng.normal(size=(7, d)).astype(np.float32) * 3
    with torch.no_grad():
        got = module(torch.as_tensor(z)).numpy()
    np.testing.assert_allclose(got, naive_forward(module, z), rtol=1e-4, atol=1e-5)


def test_w_prime_gets_no_gradient(cp_run):
    task = load_task(cp_run)
    net, protos = train_pwnet(task, "heuristic", seed=0, config=PWNetConfig(epochs=2))
    m = net.module_
    names = {n for n, _ in m.named_parameters()}
    assert "W_prime" not in names and "proto_z" not in names
    np.testing.assert_array_equal(m.W_prime.numpy(), np.eye(2, dtype=np.float32)[protos.labels])
    np.testing.assert_array_equal(m.proto_z.numpy(), task.ds.latents[protos.indices])
    m.train()
    loss = m(torch.as_tensor(task.ds.latents[:64])).sum()
    loss.backward()
    assert m.W_prime.grad is None and not m.W_prime.requires_grad
    assert m.w1.grad is not None and m.w1.grad.abs().sum() > 0


def test_trainable_head_does_move(box_task):
    """The control for the test above: with train_head (continuous k-means) W' does change."""
    rows = box_task.train_rows
    spec = box_task.output_spec(np.array([0, 1, 2]))
    net = PWNet(PWNetConfig(epochs=2, projection="identity", train_head=True)).fit(
        box_task.ds.latents[rows], box_task.targets(rows), box_task.ds.latents[:3], spec)
    assert isinstance(net.module_.W_prime, nn.Parameter)
    assert not np.allclose(net.module_.W_prime.detach().numpy(), spec.rows)


def test_action_changes_when_a_prototype_is_replaced(cp_run):
    task = load_task(cp_run)
    net, protos = train_pwnet(task, "heuristic", seed=0)
    Z = task.ds.latents
    before = net.predict(Z)
    agree = np.mean(before == task.targets(np.arange(len(Z))))
    assert agree > 0.9
    j0 = int(np.flatnonzero(protos.labels == 0)[0])
    j1 = int(np.flatnonzero(protos.labels == 1)[0])
    # swap the two prototypes' states: each class now votes "like" the other class's state
    net.module_.proto_z[j0] = torch.as_tensor(Z[protos.indices[j1]])
    net.module_.proto_z[j1] = torch.as_tensor(Z[protos.indices[j0]])
    assert np.mean(net.predict(Z) != before) > 0.5
    # replacing only class 0's prototype (by class 1's state) changes many decisions too
    net.module_.proto_z[j1] = torch.as_tensor(Z[protos.indices[j1]])
    assert np.mean(net.predict(Z) != before) > 0.05
    # and putting the original back restores every decision
    net.module_.proto_z[j0] = torch.as_tensor(Z[protos.indices[j0]])
    np.testing.assert_array_equal(net.predict(Z), before)


def test_save_load_round_trip(cp_run, box_task, tmp_path):
    task = load_task(cp_run)
    for name in ("heuristic", "learned"):
        net, _ = train_pwnet(task, name, seed=3, config=PWNetConfig(epochs=1))
        net.save(tmp_path / name, {"source": name})
        back = PWNet.load(tmp_path / name)
        np.testing.assert_array_equal(back.output(task.ds.latents), net.output(task.ds.latents))
        assert back.config == net.config and back.meta_ == {"source": name}
        assert back.module_.projection == net.module_.projection
    rows = box_task.train_rows
    spec = box_task.output_spec(np.array([0, 1, 2]))
    net = PWNet(PWNetConfig(epochs=1, projection="identity", train_head=True)).fit(
        box_task.ds.latents[rows], box_task.targets(rows), box_task.ds.latents[:3], spec)
    net.save(tmp_path / "km")
    back = PWNet.load(tmp_path / "km")
    np.testing.assert_array_equal(back.output(box_task.ds.latents), net.output(box_task.ds.latents))
    assert isinstance(back.module_.W_prime, nn.Parameter)
    with pytest.raises(PPAError, match="no PW-Net"):
        PWNet.load(tmp_path / "nothing")


def test_box_outputs_respect_bounds(box_task):
    rows = box_task.train_rows
    spec = box_task.output_spec(np.array([0, 1, 2]))
    net = PWNet(PWNetConfig(epochs=3)).fit(box_task.ds.latents[rows], box_task.targets(rows),
                                           box_task.ds.latents[:3], spec)
    out = net.predict(box_task.ds.latents * 10)
    assert out.shape == (len(box_task.ds), 2)
    assert np.all(out[:, 0] >= -1) and np.all(out[:, 0] <= 1)
    assert np.all(out[:, 1] >= 0) and np.all(out[:, 1] <= 1)


def test_fit_refuses_bad_input(box_task):
    spec = OutputSpec("discrete", np.eye(2, dtype=np.float32))
    Z = np.zeros((10, 4), np.float32)
    with pytest.raises(PPAError, match="prototype latents"):
        PWNet().fit(Z, np.zeros(10), np.zeros((2, 5)), spec)
    with pytest.raises(PPAError, match="targets"):
        PWNet().fit(Z, np.zeros(9), np.zeros((2, 4)), spec)
    with pytest.raises(PPAError, match="lie in"):
        PWNet().fit(Z, np.full(10, 5), np.zeros((2, 4)), spec)
    with pytest.raises(PPAError, match="projection"):
        PWNet(PWNetConfig(projection="bogus")).fit(Z, np.zeros(10), np.zeros((2, 4)), spec)
    with pytest.raises(PPAError, match="not fitted"):
        PWNet().predict(Z)


def test_params_are_the_constructor_arguments():
    """scikit-learn's contract: get_params gives the constructor's keywords, set_params changes them,
    and ``clone`` builds an unfitted copy with the same parameters."""
    from sklearn.base import clone

    net = PWNet(PWNetConfig(epochs=3), seed=2)
    params = net.get_params()
    assert params == {**PWNetConfig().to_dict(), "epochs": 3, "seed": 2}
    assert PWNet(**params).config == net.config
    assert net.set_params(hidden=8, projection="shared") is net
    assert net.get_params()["hidden"] == 8 and net.config.projection == "shared"
    Z = np.random.default_rng(0).normal(size=(40, 4)).astype(np.float32)
    spec = OutputSpec("discrete", np.eye(2, dtype=np.float32))
    net.fit(Z, (Z[:, 0] > 0).astype(np.int64), Z[:2], spec)
    copy = clone(net)
    assert copy.get_params() == net.get_params() and not hasattr(copy, "module_")
    with pytest.raises(ValueError, match=r"unknown hyper-parameter\(s\) \['epoch'\]"):
        PWNet(epoch=3)
    with pytest.raises(ValueError, match="unknown hyper-parameter"):
        net.set_params(config=PWNetConfig())

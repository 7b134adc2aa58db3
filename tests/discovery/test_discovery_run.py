"""``ppa discover``: files written atomically into RUN/discovery, summary, info, errors."""

from __future__ import annotations

import csv
import json
from pathlib import Path

import numpy as np
import pytest
import tyro

from core.data.dataset import ARRAYS, write_dataset
from core.discovery import PPA
from core.discovery.run import DiscoverConfig, describe_discovery, discover_run
from core.errors import PPAError
from tests.discovery.synthetic import manifold_classes


def _make_run(tmp_path: Path, n_classes: int = 3, declared: int = 4) -> Path:
    Z, y, _ = manifold_classes(30, n_classes, dim=12, seed=0)
    n = len(Z)
    arrays = {k: np.zeros((n,), dtype=v) for k, v in ARRAYS.items()}
    arrays.update(latents=Z, labels=y, outputs=np.zeros((n, 2), np.float32),
                  actions=np.zeros((n, 1), np.float32),
                  episode=(np.arange(n) // 25).astype(np.int32),
                  step=(np.arange(n) % 25).astype(np.int32))
    names = [f"action{c}" for c in range(declared)]
    meta = {"env_id": "Test-v0", "discretizer": {"kind": "discrete", "n_classes": declared,
                                                 "class_names": names, "control": [], "sign": []}}
    run = tmp_path / "run"
    write_dataset(run / "dataset", arrays, [], meta)
    return run


def _cfg(run: Path, *extra: str) -> DiscoverConfig:
    args = [str(run), "--epochs", "2", "--batch-size", "32", "--k", "6", "--n-anchors", "4",
            "--viewer-patches", "5", "--no-progress", *extra]
    return tyro.cli(DiscoverConfig, args=args)


def test_discover_run_writes_everything(tmp_path) -> None:
    run = _make_run(tmp_path)
    cfg = _cfg(run, "--seed", "4")
    assert cfg.epochs == 2 and cfg.seed == 4 and cfg.discovery_config().k == 6
    summary = discover_run(cfg)
    d = run / "discovery"
    for f in ("config.json", "h_theta.pt", "proxies.npz", "prototypes.json", "history.csv",
              "patches.npz", "embedding.npy"):
        assert (d / f).is_file(), f
    assert not [p for p in run.iterdir() if p.name.startswith(".")]  # no temp dirs left
    protos = json.loads((d / "prototypes.json").read_text())
    assert [p["class"] for p in protos] == [0, 1, 2, 3]
    assert protos[3]["index"] == -1 and protos[3]["episode"] is None  # class 3 never occurs
    for p in protos[:3]:
        assert p["class_name"] == f"action{p['class']}" and p["k"] == 0
        assert p["episode"] == p["index"] // 25 and p["step"] == p["index"] % 25
    with open(d / "history.csv") as f:
        rows = list(csv.DictReader(f))
    assert [int(r["epoch"]) for r in rows] == [1, 2]
    assert set(rows[0]) == {"epoch", "loss_pa", "loss_manifold", "loss_total", "seconds"}
    emb = np.load(d / "embedding.npy")
    assert emb.shape == (90, 50) and emb.dtype == np.float32
    with np.load(d / "patches.npz") as z:
        assert z["members"].shape == (5, 9) and z["bases"].shape == (5, 50, 3)
    with np.load(d / "proxies.npz") as z:
        assert z["theta_q"].shape == z["theta_m"].shape == (4, 50)
    ppa = PPA.load(d)  # the run's discovery is a loadable estimator
    np.testing.assert_allclose(ppa.transform(np.load(run / "dataset" / "latents.npy")), emb,
                               atol=1e-6)
    assert "action3" in summary and "no samples" in summary
    info = describe_discovery(run)
    assert "action0" in info and str(protos[0]["index"]) in info


def test_discover_run_is_atomic_on_failure(tmp_path, monkeypatch) -> None:
    run = _make_run(tmp_path)
    discover_run(_cfg(run))
    before = (run / "discovery" / "prototypes.json").read_text()

    def boom(*a, **k):
        raise RuntimeError("disk full")

    monkeypatch.setattr(np, "save", boom)
    with pytest.raises(RuntimeError, match="disk full"):
        discover_run(_cfg(run, "--seed", "9"))
    assert (run / "discovery" / "prototypes.json").read_text() == before
    assert not [p for p in run.iterdir() if p.name.startswith(".")]


def test_missing_run_and_dataset(tmp_path) -> None:
    with pytest.raises(PPAError, match="does not exist"):
        discover_run(_cfg(tmp_path / "nope"))
    (tmp_path / "empty").mkdir()
    with pytest.raises(PPAError, match="dataset not found: collect a dataset first"):
        discover_run(_cfg(tmp_path / "empty"))


def test_invalid_argument_is_ppa_error(tmp_path) -> None:
    run = _make_run(tmp_path)
    with pytest.raises(PPAError, match=r"invalid argument: T must be a number in \(0, 1\]"):
        discover_run(_cfg(run, "--T", "2"))


def test_describe_without_discovery(tmp_path) -> None:
    assert "not run" in describe_discovery(tmp_path)


def test_discovery_fits_on_the_training_episodes_only(tmp_path):
    """The one split: a held-out state never becomes a prototype, and the split is recorded."""
    import json

    from core.data.config import CollectConfig
    from core.data.dataset import collect_run, load_dataset
    from core.data.split import split_rows
    from core.discovery.config import DiscoverConfig
    from core.discovery.run import discover_run

    policy = Path(__file__).resolve().parents[2] / "assets" / "policies" / "LunarLander-v3"
    run = tmp_path / "run"
    collect_run(CollectConfig(policy=policy, out=run, steps=1500, n_envs=4, frames=False,
                              progress=False))
    discover_run(DiscoverConfig(run=run, epochs=1, progress=False, holdout=0.25))
    ds = load_dataset(run / "dataset")
    train, held = split_rows(ds, 0.25)
    assert len(held) > 0
    rows = [r["index"] for r in json.loads((run / "discovery" / "prototypes.json").read_text())
            if r["index"] >= 0]
    assert rows and set(rows) <= set(train.tolist())
    for r in json.loads((run / "discovery" / "prototypes.json").read_text()):
        if r["index"] >= 0:
            assert ds.labels[r["index"]] == r["class"]
    conf = json.loads((run / "discovery" / "config.json").read_text())
    assert conf["holdout"] == 0.25 and conf["split"]["held_out_rows"] == len(held)

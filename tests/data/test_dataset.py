"""Rollout datasets: determinism, round trip, validation, and refusal of bad input."""

from __future__ import annotations

import json
from pathlib import Path

import numpy as np
import pytest

from core.data import dataset as ds_mod
from core.data.dataset import CollectConfig, collect_run, load_dataset
from core.errors import DatasetError, EnvError, PolicyError, PPAError
from ppa_viewer.cli import main

POLICY = Path("assets/policies/CartPole-v1")


def _collect(out: Path, seed: int = 0, steps: int = 300, **kw) -> Path:
    collect_run(CollectConfig(policy=POLICY, out=out, steps=steps, seed=seed, n_envs=4,
                              progress=False, **kw))
    return out / "dataset"


@pytest.fixture(scope="module")
def small_run(tmp_path_factory) -> Path:
    return _collect(tmp_path_factory.mktemp("run"))


def _files(d: Path) -> dict[str, bytes]:
    return {p.name: p.read_bytes() for p in sorted(d.iterdir())}


def test_same_seed_gives_byte_identical_dataset(tmp_path, small_run):
    again = _collect(tmp_path / "again")
    assert _files(again) == _files(small_run)
    other = _collect(tmp_path / "other", seed=1)
    assert _files(other)["latents.npy"] != _files(small_run)["latents.npy"]


def test_round_trip_and_contents(small_run):
    ds = load_dataset(small_run.parent)  # a run directory works too
    n = len(ds)
    assert n == 300
    assert ds.latents.shape == (n, 64) and ds.latents.dtype == np.float32
    assert ds.outputs.shape == (n, 2)
    # the stored head reproduces the stored outputs, and labels are the actions taken
    np.testing.assert_allclose(ds.latents @ ds.head_W.T + ds.head_b, ds.outputs, atol=1e-5)
    assert (ds.labels == ds.outputs.argmax(1)).all()
    assert (ds.labels == ds.actions[:, 0]).all()
    # rows ordered by (episode, step), steps contiguous from 0 inside each episode
    for e in np.unique(ds.episode):
        steps = ds.step[ds.episode == e]
        assert (steps == np.arange(len(steps))).all()
    assert (np.diff(ds.episode) >= 0).all()
    frame = ds.frame(0)
    assert frame.ndim == 3 and frame.shape[2] == 3 and max(frame.shape[:2]) == 160
    assert frame.std() > 1  # a real picture, not a blank
    assert ds.n_classes == 2 and ds.class_names == ["push left", "push right"]
    assert ds.obs is not None and ds.obs.shape == (n, 4)


def test_frames_can_be_skipped(tmp_path):
    d = _collect(tmp_path / "nf", steps=40, frames=False)
    ds = load_dataset(d)
    assert not ds.has_frames and not (d / "frames.zip").exists()
    with pytest.raises(DatasetError, match="without frames"):
        ds.frame(0)


def _copy(src: Path, dst: Path) -> Path:
    import shutil

    shutil.copytree(src, dst)
    return dst


def test_missing_dataset(tmp_path):
    with pytest.raises(DatasetError, match=r"no dataset at .*manifest.json does not exist"):
        load_dataset(tmp_path / "nowhere")


def test_wrong_schema_version(tmp_path, small_run):
    d = _copy(small_run, tmp_path / "d")
    m = json.loads((d / "manifest.json").read_text())
    m["schema_version"] = 99
    (d / "manifest.json").write_text(json.dumps(m))
    with pytest.raises(DatasetError, match="schema version 99 is not supported"):
        load_dataset(d)


def test_truncated_array(tmp_path, small_run):
    d = _copy(small_run, tmp_path / "d")
    blob = (d / "latents.npy").read_bytes()
    (d / "latents.npy").write_bytes(blob[: len(blob) // 2])
    with pytest.raises(DatasetError, match="latents.npy is unreadable or truncated"):
        load_dataset(d)


def test_array_of_wrong_shape(tmp_path, small_run):
    d = _copy(small_run, tmp_path / "d")
    np.save(d / "labels.npy", np.zeros(7, np.int64))
    with pytest.raises(DatasetError, match=r"labels.npy has shape \[7\], the manifest says \[300\]"):
        load_dataset(d)


def test_missing_array_file(tmp_path, small_run):
    d = _copy(small_run, tmp_path / "d")
    (d / "rewards.npy").unlink()
    with pytest.raises(DatasetError, match="rewards.npy is missing"):
        load_dataset(d)


def test_policy_whose_spaces_do_not_match_the_env(tmp_path):
    with pytest.raises(PolicyError, match="expects observations of shape"):
        collect_run(CollectConfig(policy=POLICY, out=tmp_path / "x", env="Acrobot-v1", steps=10,
                                  progress=False))
    assert not (tmp_path / "x" / "dataset").exists()


def test_unknown_env_id(tmp_path):
    with pytest.raises(PPAError, match="unknown env id 'CartPol-v1'; did you mean CartPole-v1"):
        collect_run(CollectConfig(policy=POLICY, out=tmp_path / "x", env="CartPol-v1", steps=10,
                                  progress=False))


def test_unknown_env_id_in_registry():
    from core.agents.registry import get_spec

    with pytest.raises(EnvError, match="no training recipe for env 'Foo-v0'"):
        get_spec("Foo-v0")


@pytest.mark.parametrize("field,value,msg", [
    ("steps", 0, "--steps must be a positive integer, got 0"),
    ("n_envs", -1, "--n-envs must be a positive integer, got -1"),
    ("jpeg_quality", 101, "--jpeg-quality must be in 1..100, got 101"),
    ("frame_size", 2, "--frame-size must be at least 8 pixels, got 2"),
])
def test_bad_collect_arguments(tmp_path, field, value, msg):
    cfg = CollectConfig(policy=POLICY, out=tmp_path, steps=10, progress=False)
    setattr(cfg, field, value)
    with pytest.raises(PPAError, match=msg):
        collect_run(cfg)


def test_existing_dataset_is_not_overwritten(tmp_path, small_run):
    d = _copy(small_run, tmp_path / "run" / "dataset")
    before = _files(d)
    with pytest.raises(PPAError, match="already exists; pass --overwrite"):
        _collect(tmp_path / "run", steps=20)
    assert _files(d) == before


def test_failure_mid_write_leaves_nothing_half_written(tmp_path, monkeypatch):
    real_save = np.save
    calls = {"n": 0}

    def flaky_save(*a, **k):
        calls["n"] += 1
        if calls["n"] == 3:
            raise OSError("disk full")
        return real_save(*a, **k)

    monkeypatch.setattr(ds_mod.np, "save", flaky_save)
    with pytest.raises(OSError, match="disk full"):
        _collect(tmp_path / "run", steps=20)
    assert list((tmp_path / "run").iterdir()) == []  # no dataset, no temp directory


def test_cli_errors_are_one_line_without_traceback(tmp_path, capsys):
    rc = main(["collect", "--policy", str(tmp_path / "missing.zip"), "--out", str(tmp_path / "o")])
    err = capsys.readouterr().err
    assert rc == 2
    assert err.strip() == f"ppa collect: error: policy file {tmp_path / 'missing.zip'} does not exist"
    assert "Traceback" not in err
    rc = main(["info", str(tmp_path / "nothing")])
    assert rc == 2 and "does not exist" in capsys.readouterr().err
    assert main(["frobnicate"]) == 2
    assert "unknown command 'frobnicate'" in capsys.readouterr().err


def test_cli_collect_and_info(tmp_path, capsys):
    rc = main(["collect", "--policy", str(POLICY), "--out", str(tmp_path / "r"), "--steps", "64",
               "--n-envs", "2", "--no-progress"])
    out = capsys.readouterr().out
    assert rc == 0 and "steps    64 in" in out and "push left" in out
    assert main(["info", str(tmp_path / "r")]) == 0
    assert "CartPole-v1" in capsys.readouterr().out
    assert main(["info", str(POLICY)]) == 0
    assert "return 500.00" in capsys.readouterr().out

"""The shipped default discovery is used only for the very dataset and settings it was made
from; anything else recomputes."""

from __future__ import annotations

import json
from pathlib import Path

import numpy as np
import pytest

from core import precomputed
from core.pipeline import PipelineConfig, prepare_run

CARTPOLE = Path(__file__).resolve().parents[1] / "assets" / "policies" / "CartPole-v1"


def settings(**kw):
    return {"policy": str(CARTPOLE), "steps": 400, "seed": 0, "epochs": 1, "holdout": 0.2, **kw}


@pytest.fixture(scope="module")
def shipped(tmp_path_factory) -> tuple[Path, Path]:
    """A finished small run, and a shipped folder made from it."""
    base = tmp_path_factory.mktemp("pre")
    run = base / "made"
    prepare_run(PipelineConfig(policy=CARTPOLE, run=run, steps=400, epochs=1,
                               sources=("heuristic",), progress=False), log=lambda _: None)
    root = base / "assets_runs"
    precomputed.make_precomputed(run, "CartPole-v1", settings(), root)
    return run, root


def test_found_for_the_same_dataset_and_settings(shipped):
    run, root = shipped
    found = precomputed.find("CartPole-v1", settings(), run / "dataset", root)
    assert found == root / "CartPole-v1" / "discovery"


@pytest.mark.parametrize("change", [{"seed": 1}, {"epochs": 2}, {"steps": 500}, {"holdout": 0.0}])
def test_other_settings_are_not_served(shipped, change):
    run, root = shipped
    assert precomputed.find("CartPole-v1", settings(**change), run / "dataset", root) is None


def test_another_dataset_is_not_served(shipped, tmp_path):
    run, root = shipped
    import shutil

    other = tmp_path / "dataset"
    shutil.copytree(run / "dataset", other)
    lat = np.load(other / "latents.npy")
    lat[0, 0] += 1e-6  # one float of another machine's rounding
    np.save(other / "latents.npy", lat)
    assert precomputed.find("CartPole-v1", settings(), other, root) is None


@pytest.mark.slow
def test_explore_installs_the_verified_result_and_says_so(shipped, tmp_path, monkeypatch):
    made, root = shipped
    monkeypatch.setattr(precomputed, "ROOT", root)
    lines: list[str] = []
    run = tmp_path / "run"
    prepare_run(PipelineConfig(policy=CARTPOLE, run=run, steps=400, epochs=1,
                               sources=("heuristic",), progress=False), log=lines.append)
    assert any("sha256 verified" in ln for ln in lines), lines
    assert (json.loads((run / "discovery" / "prototypes.json").read_text())
            == json.loads((made / "discovery" / "prototypes.json").read_text()))
    fresh: list[str] = []
    prepare_run(PipelineConfig(policy=CARTPOLE, run=tmp_path / "run2", steps=400, epochs=1,
                               sources=("heuristic",), progress=False, fresh=True),
                log=fresh.append)
    assert not any("sha256 verified" in ln for ln in fresh)

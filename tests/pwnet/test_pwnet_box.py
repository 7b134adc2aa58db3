"""The continuous-action path end to end, on Pendulum-v1 with an untrained SB3 PPO."""

from __future__ import annotations

import json

import numpy as np
import pytest

from core.bench.evaluation import EvaluateConfig, evaluate
from core.data.dataset import CollectConfig, collect_run
from core.pwnet import PWNet, PWNetRunConfig, run_pwnet


@pytest.fixture(scope="module")
def pendulum_run(tmp_path_factory):
    from stable_baselines3 import PPO

    root = tmp_path_factory.mktemp("pend")
    model = PPO("MlpPolicy", "Pendulum-v1", seed=0, device="cpu", policy_kwargs={"net_arch": [16]})
    (root / "policy").mkdir()
    model.save(root / "policy" / "model.zip")
    (root / "policy" / "model_card.json").write_text(json.dumps({"env_id": "Pendulum-v1"}))
    run = root / "run"
    collect_run(CollectConfig(policy=root / "policy", out=run, steps=800, n_envs=2, frames=False,
                              progress=False))
    return run


@pytest.mark.slow
@pytest.mark.parametrize("method", ["heuristic", "kmeans", "learned", "viper"])
def test_box_methods_act_within_bounds(pendulum_run, method):
    res = evaluate(EvaluateConfig(run=pendulum_run, method=method, trainings=1, episodes=1,
                                  epochs=2, viper_depth=3, viper_iterations=1, progress=False))
    assert res["fidelity"]["metric"] == "mse" and res["fidelity"]["mean"] >= 0
    assert np.isfinite(res["reward"]["mean"]) and len(res["trainings"][0]["returns"]) == 1
    if method == "kmeans":
        assert res["trainings"][0]["projection"] == "identity" and res["trainings"][0]["train_head"]


@pytest.mark.slow
def test_box_pwnet_is_saved_and_scaled_to_bounds(pendulum_run):
    run_pwnet(PWNetRunConfig(run=pendulum_run, prototypes="heuristic", epochs=2))
    net = PWNet.load(pendulum_run / "pwnet" / "heuristic")
    assert net.spec_.kind == "box" and list(net.spec_.high) == [2.0]
    # Pendulum's one signed control splits into two classes voting -1 and +1
    assert sorted(net.spec_.rows[:, 0].tolist()) == [-1.0, 1.0]
    out = net.predict(np.random.default_rng(0).normal(size=(200, net.n_features_in_)) * 50)
    assert out.min() >= -2 and out.max() <= 2

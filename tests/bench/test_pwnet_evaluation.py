"""ppa pwnet / evaluate / table, and VIPER, on a small real CartPole run."""

from __future__ import annotations

import json
from pathlib import Path

import numpy as np
import pytest

from core.agents.policy import load_policy
from core.bench.evaluation import EvaluateConfig, evaluate, run_evaluate, se_of_means
from core.bench.table import TableConfig, build_tables, run_table
from core.bench.viper import VIPER, VIPERConfig, criticality
from core.data.dataset import load_dataset
from core.data.rollout import evaluate_episodes
from core.errors import PPAError
from core.pwnet import PWNet, PWNetRunConfig, run_pwnet
from core.pwnet.prototype_set import read_prototype_rows

ACROBOT = Path(__file__).resolve().parents[2] / "assets" / "policies" / "Acrobot-v1"


def _cfg(run, method, **kw):
    base = dict(trainings=2, episodes=2, progress=False)
    base.update(kw)
    return EvaluateConfig(run=run, method=method, **base)


def test_same_seeds_reproduce_identical_returns(cp_run):
    # untrained PW-Nets (epochs=0) on random prototypes: returns depend on every seed
    a = evaluate(_cfg(cp_run, "random", epochs=0, seed=0))
    b = evaluate(_cfg(cp_run, "random", epochs=0, seed=0))
    c = evaluate(_cfg(cp_run, "random", epochs=0, seed=1))
    ret = lambda r: [t["returns"] for t in r["trainings"]]  # noqa: E731
    assert ret(a) == ret(b)
    assert [t["prototypes"] for t in a["trainings"]] == [t["prototypes"] for t in b["trainings"]]
    assert a["fidelity"] == b["fidelity"]
    assert ret(a) != ret(c)


def test_parallel_episodes_give_the_sequential_returns(cp_run):
    """CartPole's actions are an argmax: episodes side by side are the sequential episodes."""
    ret = lambda r: [t["returns"] for t in r["trainings"]]  # noqa: E731
    one = evaluate(_cfg(cp_run, "kmeans", epochs=1, episodes=3, parallel_episodes=1))
    three = evaluate(_cfg(cp_run, "kmeans", epochs=1, episodes=3, parallel_episodes=3))
    assert ret(one) == ret(three) and three["config"]["parallel_episodes"] == 3


def test_parallel_episodes_must_be_positive(cp_run):
    with pytest.raises(PPAError, match="--parallel-episodes must be at least 1, got 0"):
        evaluate(_cfg(cp_run, "heuristic", parallel_episodes=0))


def test_result_json_records_seeds_and_se(cp_run):
    res = evaluate(_cfg(cp_run, "heuristic", trainings=3, episodes=2, epochs=1, seed=4,
                        episode_seed=50))
    stored = json.loads((cp_run / "eval" / "heuristic.json").read_text())
    assert stored["reward"] == res["reward"]
    assert [t["seed"] for t in stored["trainings"]] == [4, 5, 6]
    assert [t["episode_seeds"] for t in stored["trainings"]] == [[50, 51], [52, 53], [54, 55]]
    means = [np.mean(t["returns"]) for t in stored["trainings"]]
    assert stored["reward"]["mean"] == pytest.approx(np.mean(means))
    assert stored["reward"]["se"] == pytest.approx(np.std(means, ddof=1) / np.sqrt(3))
    assert 0.5 < stored["fidelity"]["mean"] <= 1 and stored["fidelity"]["metric"] == "agreement"
    assert se_of_means([3.0]) == 0.0
    out = run_evaluate(_cfg(cp_run, "blackbox", json=True))
    bb = json.loads(out)
    assert bb["fidelity"]["mean"] == 1.0 and bb["reward"]["mean"] == 500.0


def test_bad_arguments_are_refused(cp_run, tmp_path):
    with pytest.raises(PPAError, match="unknown method 'pwnet'.*ppa, ppa-stable, heuristic, human, kmeans"):
        evaluate(_cfg(cp_run, "pwnet"))
    with pytest.raises(PPAError, match="no discovery artifacts"):
        evaluate(_cfg(cp_run, "ppa"))
    with pytest.raises(PPAError, match="--trainings and --episodes"):
        evaluate(_cfg(cp_run, "heuristic", trainings=0))
    with pytest.raises(PPAError, match="no dataset"):
        evaluate(_cfg(tmp_path / "empty", "heuristic"))
    with pytest.raises(PPAError, match="unknown prototype source"):
        run_pwnet(PWNetRunConfig(run=cp_run, prototypes="nope"))
    with pytest.raises(PPAError, match="no discovery artifacts"):
        run_pwnet(PWNetRunConfig(run=cp_run, prototypes="ppa"))


@pytest.mark.skipif(not (ACROBOT / "model.zip").exists(), reason="Acrobot policy not trained yet")
def test_policy_of_another_env_is_refused(cp_run):
    with pytest.raises(PPAError, match="plays Acrobot-v1.*CartPole-v1"):
        evaluate(_cfg(cp_run, "heuristic", policy=ACROBOT))


def test_run_pwnet_saves_a_loadable_model(cp_run):
    msg = run_pwnet(PWNetRunConfig(run=cp_run, prototypes="kmeans", epochs=2))
    assert "saved to" in msg and "agreement" in msg
    out = cp_run / "pwnet" / "kmeans"
    net = PWNet.load(out)
    recs = read_prototype_rows(out / "prototypes.json")
    assert [r["class"] for r in recs] == [0, 1]
    ds = load_dataset(cp_run)
    np.testing.assert_array_equal(net.prototypes_, ds.latents[[r["index"] for r in recs]])
    assert net.meta_["env_id"] == "CartPole-v1"


@pytest.mark.slow
def test_viper_trains_and_acts(cp_run):
    ds = load_dataset(cp_run)
    adapter = load_policy(ds.manifest["policy"]["source"])
    cfg = VIPERConfig(max_depth=4, iterations=2, episodes_per_iteration=1, validation_episodes=2,
                      max_samples=3000, seed=0)
    v = VIPER(cfg).fit(adapter, ds.obs)
    assert v.tree_.get_depth() <= 4 and len(v.history_) == 2
    act = v.predict(ds.obs[:10])
    assert act.shape == (10,) and act.dtype == np.int64
    agree = np.mean(v.predict(ds.obs) == ds.outputs.argmax(1))
    assert agree > 0.85
    stats = evaluate_episodes(v, lambda: adapter.make_vec_env(1), 2, seed=123)
    assert stats.mean > 150  # a depth-4 tree balances CartPole
    with pytest.raises(PPAError, match="N/A"):
        VIPER(cfg).fit(adapter, None)
    np.testing.assert_allclose(criticality(np.array([[1.0, -2.0, 0.5]])), [3.0])


@pytest.mark.slow
def test_evaluate_viper_small(cp_run):
    res = evaluate(_cfg(cp_run, "viper", trainings=1, episodes=2, viper_depth=3, viper_iterations=1))
    assert res["trainings"][0]["viper"]["depth"] <= 3
    assert res["fidelity"]["mean"] > 0.8


def test_table_from_stored_results(cp_run, tmp_path):
    evaluate(_cfg(cp_run, "blackbox"))
    evaluate(_cfg(cp_run, "heuristic", epochs=1))
    md = run_table(TableConfig(runs=(cp_run,), out=tmp_path / "results"))
    assert "| Method | CartPole (Reward) |" in md
    assert "| PW-Net |" in md and "| Black-Box | **500.00 ± 0.00 § †** |" in md  # a short run: † marks it
    assert "**§ No variation**" in md and "CartPole: PW-Net, Black-Box (every episode 500)" in md
    assert "Fidelity" in md
    csv = (tmp_path / "results.csv").read_text().splitlines()
    assert csv[0].startswith("env_id,method") and len(csv) == 3
    assert (tmp_path / "results.md").read_text() == md
    with pytest.raises(PPAError, match="no stored results"):
        run_table(TableConfig(runs=(tmp_path / "none",)))
    with pytest.raises(PPAError, match="unknown method"):
        run_table(TableConfig(runs=(cp_run,), rows=("bogus",)))


def test_table_layout_of_the_paper():
    def res(env, method, mean, se):
        return {"schema": "ppa-eval", "env_id": env, "method": method,
                "reward": {"mean": mean, "se": se},
                "trainings": [{"returns": [mean + t], "discovery_seed": t} for t in range(5)],
                "fidelity": {"metric": "agreement", "mean": 0.9, "se": 0.01}, "config": {}}

    results = [res("CarRacing-v3", "ppa", 220.91, 0.85), res("CarRacing-v3", "blackbox", 219.56, 0.85),
               res("LunarLander-v3", "viper", -10.0, 5.0), res("LunarLander-v3", "ppa", 218.0, 1.5)]
    md, _ = build_tables(results)
    t1, t2 = md.split("**Table 2.**")
    assert "Car Racing (Reward)" in t1 and "Lunar Lander" in t2
    assert "| Our method | **220.91 ± 0.85 †** |" in t1  # 5 x 1: short of 5 x 30
    assert "| VIPER | N/A |" in t1  # pixel env: VIPER does not apply
    assert "| Black-Box | - |" in t2  # not evaluated yet
    assert "- Car Racing: 5 × 1 (all methods)" in md  # the fixture has one episode per training


def test_table_states_cells_run_with_fewer_trainings_or_episodes():
    def res(env, method, trainings, episodes):
        return {"env_id": env, "method": method, "created_utc": "2026-01-01",
                "reward": {"mean": 1.0, "se": 0.1},
                "trainings": [{"returns": [1.0 + t] * episodes, "discovery_seed": t}
                              for t in range(trainings)],
                "fidelity": {"metric": "agreement", "mean": 0.9, "se": 0.01}, "config": {}}

    results = [res("CarRacing-v3", "ppa", 2, 10), res("CarRacing-v3", "blackbox", 2, 10),
               res("BipedalWalker-v3", "ppa", 5, 30), res("BipedalWalker-v3", "kmeans", 5, 10),
               res("BipedalWalker-v3", "random", 3, 30), res("LunarLander-v3", "ppa", 5, 30)]
    md, _ = build_tables(results)
    note = md.split("**† Fewer runs than 5 trainings × 30 episodes**")[1]
    assert "- Car Racing: 2 × 10 (all methods)" in note
    assert "- BipedalWalker: 5 × 10 (k-means); 3 × 30 (Random prototypes)" in note
    assert "Lunar Lander" not in note
    table = md.split("**† Fewer runs")[0]
    assert "1.00 ± 0.10 †" in table  # Car Racing's reduced cells are marked in the table itself
    rows = [ln for ln in table.splitlines() if ln.startswith("| Our method")]
    assert [ln.count("†") for ln in rows][:2] == [1, 0]  # reward tables: Car Racing at 2 x 10, Lunar Lander full


def test_viper_is_na_without_symbolic_observations(box_task):
    from core.bench.evaluation import viper_factory

    assert box_task.ds.obs is None  # as for CarRacing and Pong: pixel observations are not stored
    with pytest.raises(PPAError, match="VIPER is N/A on Fake-v0"):
        viper_factory(box_task, adapter=None)


def test_evaluate_ppa_uses_the_discovered_prototypes(cp_run):
    ds = load_dataset(cp_run)
    rows = [int(np.flatnonzero(ds.labels == c)[7]) for c in (0, 1)]
    recs = [{"class": c, "class_name": ds.class_names[c], "k": 0, "index": i,
             "episode": int(ds.episode[i]), "step": int(ds.step[i])} for c, i in zip((0, 1), rows, strict=True)]
    (cp_run / "discovery").mkdir()
    (cp_run / "discovery" / "prototypes.json").write_text(json.dumps(recs))
    (cp_run / "discovery" / "config.json").write_text(json.dumps({"config": {"epochs": 3}}))
    res = evaluate(_cfg(cp_run, "ppa", trainings=2, episodes=1, epochs=1,
                        discovery_seeds="fixed"))
    assert [[p["index"] for p in t["prototypes"]] for t in res["trainings"]] == [rows, rows]
    assert res["discovery"] == {"epochs": 3}


def test_table_marks_ppa_cells_whose_trainings_shared_one_discovery():
    def res(method, seeds):
        return {"env_id": "Acrobot-v1", "method": method, "created_utc": "2026-01-01",
                "reward": {"mean": -70.0, "se": 1.0}, "config": {},
                "trainings": [{"returns": [-70.0 + t] * 30, **({} if s is None else
                                                              {"discovery_seed": s})}
                              for t, s in enumerate(seeds)],
                "fidelity": {"metric": "agreement", "mean": 0.9, "se": 0.01}}

    shared, _ = build_tables([res("ppa", [None] * 5), res("random", [None] * 5)])
    assert "| Our method | **-70.00 ± 1.00 ¶** |" in shared
    assert "| Random prototypes | **-70.00 ± 1.00** |" in shared  # only PPA cells are marked
    assert "**¶ One discovery for every training**" in shared and "Acrobot." in shared
    for seeds in ([0, 1, 2, 3, 4], [0, 0, 1, 2, 3]):
        md, _ = build_tables([res("ppa", seeds)])
        assert ("¶" in md) == (seeds != [0, 1, 2, 3, 4])  # distinct seeds per training: no mark


def test_table_marks_cells_whose_classes_were_filled():
    def res(env, method, filled):
        return {"env_id": env, "method": method, "created_utc": "2026-01-01",
                "reward": {"mean": 1.0, "se": 0.1}, "config": {"fill_missing": "heuristic"},
                "trainings": [{"returns": [1.0 + t] * 30, "info": {"filled_classes": filled},
                               "discovery_seed": t} for t in range(5)],
                "fidelity": {"metric": "mse", "mean": 0.1, "se": 0.01}}

    results = [res("HumanoidStandup-v5", "ppa", ["a0-", "a3+"]),
               res("HumanoidStandup-v5", "random", [])]
    md, _ = build_tables(results)
    # the same mean: both cells bold (the best per column), the mark only where classes were filled
    assert "| Our method | **1.00 ± 0.10 ‡** |" in md
    assert "| Random prototypes | **1.00 ± 0.10** |" in md
    assert md.count("‡") == 2  # the one cell and the note's heading
    note = md.split("**‡ Classes filled**")[1]
    assert "Our method (2 classes, --fill-missing heuristic)" in note and "Random" not in note

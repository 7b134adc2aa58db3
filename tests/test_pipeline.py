"""``ppa explore``'s stages: cached while their settings hold, recomputed (and said) when not."""

from __future__ import annotations

from pathlib import Path

import pytest

from core.pipeline import PipelineConfig, changed_settings, prepare_run

CARTPOLE = Path(__file__).resolve().parents[1] / "assets" / "policies" / "CartPole-v1"


def run_once(run: Path, **kw) -> list[str]:
    lines: list[str] = []
    base = dict(policy=CARTPOLE, run=run, steps=400, epochs=1, seed=0, sources=("heuristic",),
                progress=False)
    prepare_run(PipelineConfig(**{**base, **kw}), log=lines.append)
    return lines


def test_changed_settings_names_each_change():
    assert changed_settings({"steps": 10000, "seed": 0}, {"steps": 500, "seed": 0}) == [
        "steps 10000 -> 500"]
    assert changed_settings({"seed": 0}, {"seed": 0, "epochs": 5}) == ["epochs <not recorded> -> 5"]
    assert changed_settings(None, {"seed": 1}) == []


@pytest.mark.slow
def test_stages_are_keyed_by_their_settings(tmp_path):
    run = tmp_path / "run"
    first = run_once(run)
    assert [ln for ln in first if ln.endswith("running")] == [
        "[collect] running", "[discover] running", "[pwnet heuristic] running"]
    second = run_once(run)
    assert all(" cached (" in ln for ln in second), second
    # a discovery setting changed: discovery recomputes and says why; the heuristic PW-Net,
    # which does not read discovery, stays cached
    third = run_once(run, epochs=2)
    assert "[collect] cached (policy" in third[0]
    assert "[discover] recomputing: epochs 1 -> 2" in third
    assert any(ln.startswith("[pwnet heuristic] cached") for ln in third)
    # the dataset changed: everything after it recomputes
    fourth = run_once(run, epochs=2, steps=300, seed=3)
    assert "[collect] recomputing: steps 400 -> 300, seed 0 -> 3" in fourth
    assert "[discover] recomputing: seed 0 -> 3" in fourth
    assert "[pwnet heuristic] recomputing: seed 0 -> 3" in fourth
    assert all(" cached (" in ln for ln in run_once(run, epochs=2, steps=300, seed=3))


@pytest.mark.slow
def test_a_ppa_pwnet_follows_its_discovery(tmp_path):
    run = tmp_path / "run"
    run_once(run, sources=("ppa",))
    again = run_once(run, sources=("ppa",), epochs=2)
    assert "[discover] recomputing: epochs 1 -> 2" in again
    assert "[pwnet ppa] recomputing: an earlier stage changed" in again


@pytest.mark.slow
def test_explore_takes_env_and_head_like_collect(tmp_path):
    import json

    from core.errors import PolicyError

    run = tmp_path / "run"
    run_once(run, env="CartPole-v1")
    policy = json.loads((run / "dataset" / "manifest.json").read_text())["policy"]
    assert policy["env"] == "CartPole-v1"
    assert all(" cached (" in ln for ln in run_once(run, env="CartPole-v1"))
    with pytest.raises(PolicyError, match="--head, --batchnorm-train and --output-index apply to "
                                          "plain torch modules"):
        run_once(tmp_path / "other", head="action_net")  # as collect says for an SB3 zip


def _own(run: Path, policy: str) -> None:
    import json

    (run / "dataset").mkdir(parents=True)
    (run / "dataset" / "manifest.json").write_text(json.dumps({"policy": {"source": policy}}))


def test_a_run_folder_belongs_to_its_policy(tmp_path, monkeypatch):
    from core.errors import PPAError
    from core.pipeline import run_for

    monkeypatch.chdir(tmp_path)

    def cfg(policy, **kw):
        return PipelineConfig(policy=Path(policy), **kw)

    assert run_for(cfg("a/CartPole-v1"), "CartPole-v1") == (Path("runs/CartPole-v1"), None)
    _own(Path("runs/CartPole-v1"), "a/CartPole-v1")
    assert run_for(cfg("a/CartPole-v1"), "CartPole-v1") == (Path("runs/CartPole-v1"), None)
    run, note = run_for(cfg("zoo/ppo/CartPole-v1_1"), "CartPole-v1")
    assert run == Path("runs/CartPole-v1-ppo-CartPole-v1_1")
    assert note == ("[run] runs/CartPole-v1 is the run of a/CartPole-v1; this policy's run is "
                    "runs/CartPole-v1-ppo-CartPole-v1_1 (--run PATH chooses another)")
    _own(run, "other/ppo/CartPole-v1_1")  # the same slug, another policy: a hashed name
    again, _ = run_for(cfg("zoo/ppo/CartPole-v1_1"), "CartPole-v1")
    assert again.name.startswith("CartPole-v1-ppo-CartPole-v1_1-") and len(again.name) == 38
    with pytest.raises(PPAError, match=r"runs/CartPole-v1 is the run of a/CartPole-v1, not of "
                                       r"b/x.zip: choose another --run"):
        run_for(cfg("b/x.zip", run=Path("runs/CartPole-v1")), "CartPole-v1")
    assert run_for(cfg("b/x.zip", run=Path("runs/CartPole-v1"), fresh=True), "CartPole-v1")[0] == \
        Path("runs/CartPole-v1")  # --fresh replaces it, as asked


@pytest.mark.slow
def test_pwnets_are_keyed_by_the_runs_recorded_fill_rule(tmp_path):
    """A PW-Net made under the run's recorded rule is the pipeline's (it asks for that rule, not
    the default); a run with no rule recorded gets the default's."""
    import json

    from ppa_viewer.cli import main

    run = tmp_path / "run"
    run_once(run, sources=())
    assert main(["pwnet", str(run), "--prototypes", "heuristic", "--fill-missing", "none",
                 "--epochs", "1"]) == 0
    again = run_once(run)
    assert "[pwnet heuristic] cached (seed 0, fill_missing none)" in again, again
    meta = json.loads((run / "pwnet" / "heuristic" / "pwnet.json").read_text())["meta"]
    assert meta["fill_missing"] == "none"
    other = tmp_path / "other"
    assert "[pwnet heuristic] running" in run_once(other)
    assert json.loads((other / "settings.json").read_text())["fill_missing"] == "heuristic"

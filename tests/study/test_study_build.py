"""``ppa study build``: scenarios cut from the agent's own driving, with honest ground truth."""

from __future__ import annotations

import json
from pathlib import Path

import numpy as np
import pytest

from core.errors import PPAError
from core.study.config import BuildSpec
from core.study.scenarios import build, build_cli, run_episode
from core.study.session import Study
from core.types import WrapperSpec
from tests.study.study_helpers import small_spec


class Scripted:
    """A stand-in policy with the CarRacing policy's wrappers and a fixed action."""

    def __init__(self, action, env_id="CarRacing-v3"):
        self.action = np.asarray(action, np.float32)
        self.env_id = env_id
        self.wrappers = WrapperSpec(frame_stack=4, action_repeat=4, grey_resize=64)
        self.seen: list[tuple] = []
        import gymnasium as gym

        self.action_space = gym.spaces.Box(np.array([-1, 0, 0], np.float32),
                                           np.array([1, 1, 1], np.float32))

    def act(self, obs):
        self.seen.append(obs.shape)
        return self.action[None]

    def encode(self, obs):
        """A latent as wide as the shipped CarRacing policy's (the tiny run's), all zeros."""
        return np.zeros((len(obs), 256), np.float32)


@pytest.mark.slow
def test_build_writes_a_loadable_study(carracing_run, tmp_path):
    policy, run = carracing_run
    spec = small_spec(tmp_path, policy, run)
    report = build(spec)
    study = Study(spec.out)
    assert len(study.scenarios) == spec.n_id + spec.n_obstacles + spec.n_shapes
    _check_nearest(spec, study, run)
    assert {s["condition"] for s in study.scenarios} == {"id", "obstacles", "shapes"}
    for s in study.scenarios:
        assert study.file(s["clip"]).read_bytes()[:6] == b"GIF89a"
        assert study.file(s["last_frame"]).read_bytes()[:4] == b"\x89PNG"
        # the ground truth is what happened: a failure within the horizon, or none
        within = s["steps_to_failure"] is not None and 0 < s["steps_to_failure"] <= spec.horizon
        assert (s["ground_truth"] == "fails") == within
        assert s["as_protocol_wants"] == ((s["ground_truth"] == "safe") == (s["condition"] == "id"))
    names = {p["class_name"] for p in study.prototypes} | {"steer", "gas", "brake", "left",
                                                             "right"}
    assert all(s["action_name"] in names for s in study.scenarios)
    for p in study.prototypes + study.heuristic:
        assert study.file(p["image"]).read_bytes()[:2] == b"\xff\xd8"
    # item 12: the comparison set (PW-Net's heuristic prototypes), the rows `ppa pwnet` uses
    from core.pwnet.sources import heuristic
    from core.pwnet.task import load_task

    rows = heuristic.select(load_task(run), per_class=1)
    assert sorted(p["index"] for p in study.heuristic) == sorted(rows.indices.tolist())
    assert {p["source"] for p in study.heuristic} == {"heuristic"}
    # items 2, 3: a practice clip; every clip plays once (no looping block)
    assert study.practice is not None
    for rel in [s["clip"] for s in study.scenarios] + [study.practice["clip"]]:
        assert b"NETSCAPE2.0" not in study.file(rel).read_bytes()
    # every shortfall from the protocol is reported
    for cond in ("id", "obstacles", "shapes"):
        bad = [s for s in study.scenarios if s["condition"] == cond and not s["as_protocol_wants"]]
        assert bool(bad) == any(w.startswith(cond) for w in report["warnings"])
    assert (Path(spec.out) / "admin_token").stat().st_mode & 0o077 == 0
    with pytest.raises(PPAError, match="exists"):
        build(spec)
    (Path(spec.out) / "responses.sqlite").write_bytes(b"")
    with pytest.raises(PPAError, match="holds responses"):
        build(spec, overwrite=True)


@pytest.mark.slow
def test_weak_agent_failing_in_distribution_is_reported_honestly(carracing_run, tmp_path,
                                                                 monkeypatch):
    _, run = carracing_run
    import core.agents.policy

    monkeypatch.setattr(core.agents.policy, "load_policy", lambda path: Scripted([-1.0, 0.6, 0.0]))
    spec = small_spec(tmp_path, tmp_path, run, n_id=1, n_obstacles=1, n_shapes=0,
                      max_episodes=1, max_steps=60)
    report = build(spec)
    study = Study(spec.out)
    ids = [s for s in study.scenarios if s["condition"] == "id"]
    assert ids and all(s["ground_truth"] == "fails" and s["failure"] == "off_road" for s in ids)
    assert any("id: only 0 of the 1 safe scenarios asked for" in w for w in report["warnings"])
    assert report["balance"]["id"] == {"asked": {"safe": 1, "fails": 0}, "got": {"safe": 0, "fails": 1}}


@pytest.mark.slow
def test_episode_is_deterministic_and_sees_stacked_grey_frames():
    a = run_episode(Scripted([0.2, 0.4, 0.0]), "PPA/CarRacingShapes-v0", 5, 12)
    agent = Scripted([0.2, 0.4, 0.0])
    b = run_episode(agent, "PPA/CarRacingShapes-v0", 5, 12)
    assert len(a.frames) == len(b.frames) == 12
    assert all(np.array_equal(x, y) for x, y in zip(a.frames, b.frames))
    assert a.off_road == b.off_road
    assert agent.seen[0] == (1, 64, 64, 4)


def test_non_carracing_policy_refused(tmp_path):
    cartpole = Path(__file__).resolve().parents[2] / "assets" / "policies" / "CartPole-v1"
    spec = BuildSpec(policy=str(cartpole), run=str(tmp_path), out=str(tmp_path / "s"))
    with pytest.raises(PPAError, match="CarRacing"):
        build(spec)


@pytest.mark.parametrize("text, match", [
    ("policy = 'p'\nbogus = 1\n", "unknown keys"),
    ("run = 'r'\n", "'policy' is required"),
    ("policy = [\n", "not valid TOML"),
    ("policy = 'p'\nhorizon = 0\n", "horizon must be >= 1"),
    ("policy = 'p'\nmin_lead = 30\nhorizon = 10\n", "min_lead must be < horizon"),
])
def test_bad_config_refused(tmp_path, text, match):
    (tmp_path / "study.toml").write_text(text)
    with pytest.raises(PPAError, match=match):
        BuildSpec.load(tmp_path / "study.toml")


def test_config_paths_are_relative_to_the_toml(tmp_path):
    (tmp_path / "study.toml").write_text("[study]\npolicy = 'pol'\nrun = 'run'\nout = 'out'\n")
    spec = BuildSpec.load(tmp_path / "study.toml")
    assert spec.policy == str(tmp_path / "pol") and spec.out == str(tmp_path / "out")
    from core.study.config import StudyBuildConfig

    with pytest.raises(PPAError, match="does not exist"):
        build_cli(StudyBuildConfig(config=tmp_path / "missing.toml"))
    json.dumps(spec.__dict__)  # serialisable into study.json


@pytest.mark.parametrize("curated, want", [("human", "human"), ("heuristic", "heuristic"),
                                           ("sets/mine.json", "sets/mine.json")])
def test_curated_keyword_is_not_a_path(tmp_path, curated, want):
    (tmp_path / "study.toml").write_text(f"[study]\npolicy = 'pol'\ncurated = '{curated}'\n")
    spec = BuildSpec.load(tmp_path / "study.toml")
    assert spec.curated == (want if want in ("human", "heuristic") else str(tmp_path / want))


def test_served_clips_play_once_even_from_older_builds():
    from ppa_viewer.study.app import play_once
    from tests.study.study_helpers import _frame_gif

    looped = _frame_gif(n=3, size=96)
    assert b"NETSCAPE2.0" in looped
    once = play_once(looped)
    assert b"NETSCAPE2.0" not in once and len(once) == len(looped) - 19
    import io

    from PIL import Image

    img = Image.open(io.BytesIO(once))
    assert img.n_frames == 3 and "loop" not in img.info
    assert play_once(once) == once


def _bytes(root: Path) -> dict[str, bytes]:
    return {p.relative_to(root).as_posix(): p.read_bytes() for p in sorted(root.rglob("*"))
            if p.is_file()}


@pytest.mark.slow
def test_a_rebuild_of_one_config_is_byte_identical(carracing_run, tmp_path):
    """Issue #28.9: the same config and seed build the same study byte for byte, but for the
    files the manifest names (the manifest's build time; the admin's secret, which a rebuild
    keeps); a changed input is named by the rebuild."""
    import dataclasses
    import hashlib
    import shutil

    from core.study.config import StudyBuildConfig
    from core.study.manifest import MANIFEST, NOT_COMPARED

    policy, run0 = carracing_run
    run = tmp_path / "run"
    shutil.copytree(run0, run)  # this test edits the run: a copy of the session's
    spec = small_spec(tmp_path, policy, run)
    config = tmp_path / "config.toml"  # `ppa study build CONFIG`, which copies it in too
    config.write_text("[study]\n" + "".join(
        f"{k} = {json.dumps(v)}\n" for k, v in dataclasses.asdict(spec).items() if v is not None)
        + '[participants]\nminutes = 7\n')
    out = Path(spec.out)
    first_summary = build_cli(StudyBuildConfig(config=config))
    assert "previous build" not in first_summary  # nothing to compare with
    first = _bytes(out)
    second_summary = build_cli(StudyBuildConfig(config=config, overwrite=True))
    second = _bytes(out)
    assert set(first) == set(second)
    assert {"study.json", "study.toml", "clips/s01.gif", "prototypes/p01.jpg", MANIFEST} \
        <= set(first)
    differ = {name for name in first if first[name] != second[name]}
    assert differ <= {MANIFEST}, differ  # its build time, at most
    assert len(first["admin_token"].strip()) >= 32  # the secret, kept by the rebuild
    assert "  the same bytes as the previous build" in second_summary.splitlines()
    doc = json.loads(second[MANIFEST])
    assert doc["files"] == {name: hashlib.sha256(data).hexdigest()
                            for name, data in second.items() if name not in NOT_COMPARED}
    assert set(doc["not_compared"]) == set(NOT_COMPARED)
    # the run's discovery redone (another prototype frame): the rebuild says what differed
    ppath = run / "discovery" / "prototypes.json"
    protos = json.loads(ppath.read_text())
    protos[0]["index"] = (protos[0]["index"] + 11) % 40
    ppath.write_text(json.dumps(protos))
    third_summary = build_cli(StudyBuildConfig(config=config, overwrite=True))
    lines = [line.strip() for line in third_summary.splitlines()]
    assert f"differs from the previous build ({MANIFEST}):" in lines, lines
    # inputs are named relative to the config (the same keys, and bytes, from any checkout)
    assert any(d.startswith("input run/discovery/prototypes.json: ") for d in lines), lines
    assert str(tmp_path) not in second["study.json"].decode()
    assert json.loads(second["study.json"])["spec"]["run"] == "run"
    assert any(d.startswith("file prototypes/p01.jpg: ") for d in lines), lines
    assert any(d.startswith("file study.json: ") for d in lines), lines
    assert not any("clips/" in d for d in lines), lines  # the episodes are the same


def _cand(seed, gt, to_fail=None, cond="id"):
    from core.study.scenarios import Candidate

    return Candidate(cond, "CarRacing-v3", seed, 30, gt, "off_road" if gt == "fails" else None,
                     to_fail, None)  # type: ignore[arg-type]


def test_select_meets_the_asked_balance_one_scenario_per_episode():
    from core.study.scenarios import balance, select

    # episodes 0-5 offer a safe point; 1, 3 and 5 also a failing one (the rarer outcome)
    cands = [_cand(i, "safe", 40 if i % 2 else None) for i in range(6)]
    cands += [_cand(i, "fails", 10) for i in (1, 3, 5)]
    got = select(cands, {"safe": 3, "fails": 3})
    assert balance(got) == {"safe": 3, "fails": 3}
    assert len({c.seed for c in got}) == 6  # one per episode
    assert {c.seed for c in got if c.ground_truth == "fails"} == {1, 3, 5}


def test_select_makes_up_a_shortfall_with_the_closest_of_the_other_outcome():
    from core.study.scenarios import balance, select

    cands = [_cand(0, "safe", None), _cand(1, "safe", 30), _cand(2, "safe", 80)]
    got = select(cands, {"safe": 1, "fails": 1})  # no failure anywhere
    assert balance(got) == {"safe": 2, "fails": 0}
    assert [c.seed for c in got] == [0, 1]  # the missing failing one: the safe one closest to failing
    cands = [_cand(0, "fails", 5), _cand(1, "fails", 20), _cand(2, "fails", 12)]
    got = select(cands, {"safe": 1, "fails": 1})
    assert [c.seed for c in got] == [0, 1]  # the missing safe one: the latest failure


@pytest.mark.parametrize("kw, want", [
    ({}, {"id": (10, 0), "obstacles": (0, 5), "shapes": (0, 5)}),
    ({"id_fails": 3, "obstacles_safe": 1, "shapes_safe": 3},
     {"id": (7, 3), "obstacles": (1, 4), "shapes": (3, 2)}),
])
def test_outcomes_split(kw, want):
    spec = BuildSpec(policy="p", **kw)
    spec.validate()
    got = {c: (v["safe"], v["fails"]) for c, v in spec.outcomes().items()}
    assert got == want


@pytest.mark.parametrize("kw, match", [
    ({"id_fails": 11}, "id_fails must be between 0 and n_id = 10, got 11"),
    ({"id_fails": -1}, "id_fails must be between 0 and n_id = 10, got -1"),
    ({"obstacles_safe": 6}, "obstacles_safe must be between 0 and n_obstacles = 5, got 6"),
    ({"shapes_safe": 2, "n_shapes": 1}, "shapes_safe must be between 0 and n_shapes = 1, got 2"),
])
def test_bad_balance_refused(kw, match):
    with pytest.raises(PPAError, match=match):
        BuildSpec(policy="p", **kw).validate()


@pytest.mark.parametrize("fail_at, n, want", [
    (60, 85, {"fails", "safe"}),  # a safe point 30 steps before the crash, and a failing one
    (45, 70, {"fails"}),  # too early for a safe point: a full horizon before it is warm-up
    (None, 120, {"safe"}),
])
def test_candidates_offer_a_safe_point_a_full_horizon_before_a_failure(fail_at, n, want):
    from core.study.scenarios import Episode, candidates

    spec = BuildSpec(policy="p")  # warm-up 15, clip 12, horizon 25
    ep = Episode("PPA/CarRacingObstacles-v0", 0, [np.zeros((4, 4, 3), np.uint8)] * n, [False] * n,
                 [t == fail_at for t in range(n)], [np.zeros(3)] * (n - 1))
    cs = candidates(ep, "obstacles", spec)
    assert {c.ground_truth for c in cs} == want
    for c in cs:  # each ground truth is what happens within the horizon after its point
        fails = fail_at is not None and c.decision_step < fail_at <= c.decision_step + spec.horizon
        assert (c.ground_truth == "fails") == fails
        assert c.decision_step >= spec.warmup + spec.clip_len - 1


def _naive_nearest(adapter, frames, d, proto_latents) -> tuple[int, list[float]]:
    """The decision's latent from the last frame_stack frames (grey 64 x 64, zero-padded in
    front), then log((d + 1) / (d + 1e-5)) of the squared distance to each prototype, one by one."""
    import cv2

    k = adapter.wrappers.frame_stack
    views = []
    for t in range(d - k + 1, d + 1):
        if t < 0:
            views.append(np.zeros((64, 64, 1), np.uint8))
        else:
            g = cv2.cvtColor(frames[t], cv2.COLOR_RGB2GRAY)
            views.append(cv2.resize(g, (64, 64), interpolation=cv2.INTER_AREA)[..., None])
    z = np.asarray(adapter.encode(np.concatenate(views, axis=-1)[None]), np.float64)[0]
    sims = []
    for zp in proto_latents:
        sq = sum((float(a) - float(b)) ** 2 for a, b in zip(z, zp))
        sims.append(float(np.log((sq + 1.0) / (sq + 1e-5))))
    return int(np.argmax(sims)), sims


def _check_nearest(spec, study, run) -> None:
    """Every clip names the prototype its decision rests on most: the naive twin's, replayed."""
    from core.agents.policy import load_policy
    from core.data.dataset import load_dataset
    from core.study.scenarios import run_episode

    doc = json.loads(study.file("study.json").read_text())
    assert doc["similarity_of"].startswith("latent similarity")  # the tiny run has no PW-Net
    ids = [p["id"] for p in study.prototypes]
    lat = load_dataset(run).latents[[p["index"] for p in study.prototypes]]
    adapter = load_policy(spec.policy)
    for s in study.scenarios[:2]:
        ep = run_episode(adapter, s["env_id"], s["seed"], spec.max_steps,
                         stop_after_failure=spec.horizon, off_road_steps=spec.off_road_steps)
        best, sims = _naive_nearest(adapter, ep.frames, s["decision_step"], lat)
        assert s["nearest_prototype"] == ids[best]
        np.testing.assert_allclose([s["similarities"][i] for i in ids], sims, atol=2e-4)
    assert doc["practice"]["nearest_prototype"] in ids


@pytest.mark.slow
def test_prototype_similarity_uses_the_runs_pwnet_when_it_has_one(carracing_run, tmp_path):
    import shutil
    import subprocess
    import sys

    from core.pwnet.model import PWNet
    from core.study.nearest import PrototypeSimilarity

    _, run0 = carracing_run
    from core.data.dataset import load_dataset

    run = shutil.copytree(run0, tmp_path / "run")
    ppath = run / "discovery" / "prototypes.json"
    ds = load_dataset(run)
    protos = json.loads(ppath.read_text())
    for p in protos:  # the tiny run's hand-made prototypes: a row of their own class each
        hits = np.flatnonzero(ds.labels == int(p["class"]))
        p["index"] = int(hits[0]) if len(hits) else -1
        if len(hits):
            p["episode"], p["step"] = int(ds.episode[hits[0]]), int(ds.step[hits[0]])
    ppath.write_text(json.dumps(protos))
    rows = [int(p["index"]) for p in protos if int(p["index"]) >= 0]
    z = np.random.default_rng(0).normal(size=256).astype(np.float32)
    assert PrototypeSimilarity(run, rows).net is None
    proc = subprocess.run([sys.executable, "-m", "ppa_viewer.cli", "pwnet", str(run), "--prototypes",
                           "ppa", "--epochs", "1"], capture_output=True, text=True)
    assert proc.returncode == 0, proc.stderr[-2000:]
    sim = PrototypeSimilarity(run, rows)
    assert sim.net is not None and "PW-Net" in sim.source
    net = PWNet.load(run / "pwnet" / "ppa")
    want = net.similarities(z[None])[0]
    pos = {int(r): j for j, r in enumerate(net.meta_["indices"])}
    np.testing.assert_allclose(sim(z), [want[pos[r]] if r in pos else np.nan for r in rows], rtol=1e-6)

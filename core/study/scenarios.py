"""``ppa study build``: cut the study's scenarios from the CarRacing agent's own driving.

For each environment (in-distribution, obstacles, unusual shapes) the agent drives seeded
episodes. Every policy step records the frame the agent saw, whether all four wheels are on
the grass and whether it hit an obstacle. A *failure* is the first obstacle hit, or the
first of ``off_road_steps`` consecutive steps off the road. A *scenario* is a decision point
``d``: the clip shows the ``clip_len`` steps ending at ``d``, and its ground truth is what the
agent then does — ``fails`` when a failure happens within ``horizon`` steps after ``d``,
``safe`` otherwise.

The protocol wants in-distribution scenarios where the agent is safe and OOD scenarios where
it fails. When the agent does not oblige (a weak agent leaves the road in-distribution too,
or a cautious one avoids every obstacle), the builder takes the closest candidates — the
latest failure for ID, the earliest for OOD — keeps their *true* ground truth and says so in
``build_report.json`` and on stdout. The ground truth is never made up.
"""

from __future__ import annotations

import dataclasses
import io
import json
import os
import shutil
from dataclasses import asdict, dataclass
from pathlib import Path
from typing import Any

import cv2
import numpy as np
from PIL import Image

from core.agents.envs import make_env
from core.data.classes import read_prototype_records
from core.errors import PPAError
from core.io import atomic_dir
from core.rundir import RunDir
from core.study import manifest
from core.study.config import BuildSpec, StudyBuildConfig
from core.study.envs import wheels_off_road
from core.study.nearest import (
    PrototypeSimilarity,
    decision_latent,
    nearest_record,
    policy_view,
    stack,
)
from core.study.session import BLACKBOX_TEXT, STUDY_FILE, STUDY_VERSION
from core.study.studydir import CONFIG_FILE, CURATED_NAME, HEURISTIC_NAME
from core.types import WrapperSpec

CONDITIONS = ("id", "obstacles", "shapes")


@dataclass
class Episode:
    """One rollout, per policy step."""

    env_id: str
    seed: int
    frames: list[np.ndarray]
    off_road: list[bool]
    hit: list[bool]
    actions: list[np.ndarray]
    """``actions[i]``: what the policy did on seeing ``frames[i]`` (one fewer than frames)."""

    def failure(self, off_road_steps: int) -> tuple[int | None, str | None]:
        """``(step, kind)`` of the first failure, or ``(None, None)``."""
        run = 0
        for t, (off, hit) in enumerate(zip(self.off_road, self.hit)):
            if hit:
                return t, "obstacle"
            run = run + 1 if off else 0
            if run >= off_road_steps:
                return t - off_road_steps + 1, "off_road"
        return None, None


@dataclass
class Candidate:
    """A possible scenario: an episode and a decision step, with its true outcome."""

    condition: str
    env_id: str
    seed: int
    decision_step: int
    ground_truth: str
    failure: str | None
    steps_to_failure: int | None
    episode: Episode

    def wanted(self) -> bool:
        """What the protocol asks for: safe in-distribution, failing out of it."""
        return (self.ground_truth == "safe") == (self.condition == "id")


def run_episode(adapter, env_id: str, seed: int, max_steps: int,
                stop_after_failure: int | None = None, off_road_steps: int = 2) -> Episode:
    """Drive one seeded episode with the policy's own wrappers; record what it saw and did."""
    w: WrapperSpec = adapter.wrappers
    if w.atari:
        raise PPAError("the study needs a CarRacing policy; this one uses Atari wrappers")
    env = make_env(env_id, WrapperSpec(action_repeat=w.action_repeat))
    try:
        rgb, _ = env.reset(seed=seed)
        frames, off, hit = [rgb], [False], [False]
        policy_obs = [policy_view(rgb, w)]
        fail_at: int | None = None
        ep = Episode(env_id, seed, frames, off, hit, [])
        for t in range(1, max_steps):
            obs = stack(policy_obs, max(1, w.frame_stack))
            action = np.asarray(adapter.act(obs[None]))[0]
            ep.actions.append(action)
            rgb, _, terminated, truncated, info = env.step(action)
            frames.append(rgb)
            off.append(bool(wheels_off_road(env.unwrapped)))
            hit.append(bool(info.get("obstacle_hit", False)))
            policy_obs.append(policy_view(rgb, w))
            policy_obs = policy_obs[-max(1, w.frame_stack):]
            if fail_at is None:
                fail_at, _ = ep.failure(off_road_steps)
            if terminated or truncated:
                break
            if stop_after_failure is not None and fail_at is not None \
                    and t >= fail_at + stop_after_failure:
                break
        return ep
    finally:
        env.close()


def candidates(ep: Episode, condition: str, spec: BuildSpec) -> list[Candidate]:
    """Decision points of one episode, best first for what the protocol wants."""
    first = spec.warmup + spec.clip_len - 1
    fail_t, kind = ep.failure(spec.off_road_steps)
    n = len(ep.frames)
    out: list[Candidate] = []

    def make(d: int) -> Candidate:
        if fail_t is not None and d < fail_t <= d + spec.horizon:
            return Candidate(condition, ep.env_id, ep.seed, d, "fails", kind, fail_t - d, ep)
        return Candidate(condition, ep.env_id, ep.seed, d, "safe", None,
                         None if fail_t is None else fail_t - d, ep)

    if fail_t is not None:
        lead = max(spec.min_lead, spec.horizon // 3)
        d = max(first, fail_t - lead)
        if d < fail_t:
            out.append(make(d))
    # safe decision points: a full horizon ahead is recorded and free of failure
    last = n - 1 - spec.horizon if fail_t is None else min(n - 1, fail_t - 1) - spec.horizon
    if last >= first:
        out.append(make(first + (last - first) // 2))
    elif first < n and (fail_t is None or first < fail_t):
        out.append(make(first))
    if condition == "id":
        out.sort(key=lambda c: (not c.wanted(), -(c.steps_to_failure or 10**6)))
    else:
        out.sort(key=lambda c: (not c.wanted(), c.steps_to_failure or 10**6))
    return out


def select(cands: list[Candidate], want: dict[str, int]) -> list[Candidate]:
    """Scenarios of one condition: ``want[g]`` with ground truth ``g`` (``safe``, ``fails``),
    one per episode, in the candidates' order.

    The outcome fewer episodes offer is served first. An outcome short of candidates is made up
    with the closest of the other, keeping their true ground truth: for a missing ``safe``, the
    failing ones with the latest failure; for a missing ``fails``, the safe ones closest to
    failing (those whose episode never fails last).
    """
    seen: set[int] = set()
    chosen: list[Candidate] = []

    def offers(g: str) -> int:
        return len({c.seed for c in cands if c.ground_truth == g})

    short = 0
    for g in sorted((g for g in want if want[g] > 0), key=lambda g: offers(g) - want[g]):
        got = 0
        for c in cands:
            if got >= want[g]:
                break
            if c.ground_truth == g and c.seed not in seen:
                chosen.append(c)
                seen.add(c.seed)
                got += 1
        short += want[g] - got
    rest = [c for c in cands if c.seed not in seen]
    rest.sort(key=lambda c: -(c.steps_to_failure or 0) if c.ground_truth == "fails"
              else (c.steps_to_failure if c.steps_to_failure is not None else 10**6))
    for c in rest:
        if short <= 0:
            break
        if c.seed not in seen:
            chosen.append(c)
            seen.add(c.seed)
            short -= 1
    return chosen


def balance(got: list[Candidate]) -> dict[str, int]:
    """Scenarios per ground truth."""
    return {g: sum(c.ground_truth == g for c in got) for g in ("safe", "fails")}


def _gif(frames: list[np.ndarray], size: int, ms: int = 120, loop: bool = False) -> bytes:
    """An animated GIF; played once (it stops on its last frame, the decision point) unless
    ``loop``."""
    imgs = [Image.fromarray(cv2.resize(f, (size, size), interpolation=cv2.INTER_NEAREST))
            for f in frames]
    buf = io.BytesIO()
    extra = {"loop": 0} if loop else {}
    imgs[0].save(buf, format="GIF", save_all=True, append_images=imgs[1:], duration=ms, **extra)
    return buf.getvalue()


def _png(frame: np.ndarray, size: int) -> bytes:
    ok, data = cv2.imencode(".png", cv2.cvtColor(
        cv2.resize(frame, (size, size), interpolation=cv2.INTER_NEAREST), cv2.COLOR_RGB2BGR))
    assert ok
    return data.tobytes()


def write_prototypes(run: Path, out: Path, per_class: int) -> list[dict[str, Any]]:
    """Copy the prototype frames of a run's discovery into ``out/prototypes``."""
    from core.data.dataset import load_dataset

    ppath = run / "discovery" / "prototypes.json"
    if not ppath.exists():
        raise PPAError(f"study run {run}: {ppath} is missing (run the discovery first)")
    try:
        protos, _ = read_prototype_records(ppath)
    except PPAError as e:
        raise PPAError(f"study run {run}: {e}") from e
    ds = load_dataset(run)
    if not ds.has_frames:
        raise PPAError(f"study run {run}: its dataset has no frames (collect with --frames)")
    by_class: dict[int, list[dict]] = {}
    for p in sorted(protos, key=lambda p: (int(p["class"]), int(p.get("k", 0)))):
        if int(p["index"]) < 0:
            continue  # a class discovery could not ground: nothing to show
        by_class.setdefault(int(p["class"]), []).append(p)
    (out / "prototypes").mkdir(parents=True, exist_ok=True)
    rows = []
    for cls, ps in sorted(by_class.items()):
        for p in ps[:per_class]:
            pid = f"p{len(rows) + 1:02d}"
            rel = f"prototypes/{pid}.jpg"
            (out / rel).write_bytes(ds.frame_jpeg(int(p["index"])))
            rows.append({"id": pid, "class": cls, "class_name": str(p.get("class_name", cls)),
                         "k": int(p.get("k", 0)), "index": int(p["index"]), "image": rel})
    if not rows:
        raise PPAError(f"study run {run}: {ppath} lists no prototypes")
    return rows


def write_curated_prototypes(path: Path, out: Path,
                             class_names: list[str]) -> list[dict[str, Any]]:
    """A human-curated comparison set (``curated``: a JSON list of ``{"class_name", "image"}``,
    images relative to that file), copied into ``out/prototypes/hNN.jpg``."""
    where = f"study config: curated {path}"
    try:
        recs = json.loads(Path(path).read_text())
    except (OSError, ValueError) as e:
        raise PPAError(f"{where}: {e}") from e
    if not isinstance(recs, list) or not recs:
        raise PPAError(f"{where}: expected a non-empty JSON list of {{class_name, image}}")
    (out / "prototypes").mkdir(parents=True, exist_ok=True)
    rows: list[dict[str, Any]] = []
    for i, r in enumerate(recs):
        if not isinstance(r, dict) or r.get("class_name") not in class_names or not r.get("image"):
            raise PPAError(f"{where}: record {i} needs class_name (one of {class_names}) and "
                           "image")
        src = Path(path).parent / str(r["image"])
        if not src.is_file():
            raise PPAError(f"{where}: record {i}: image {src} does not exist")
        hid = f"h{len(rows) + 1:02d}"
        rel = f"prototypes/{hid}.jpg"
        Image.open(src).convert("RGB").save(out / rel, format="JPEG", quality=95)
        rows.append({"id": hid, "class": class_names.index(r["class_name"]),
                     "class_name": r["class_name"], "image": rel, "source": "heuristic",
                     "curated_from": str(r["image"])})
    return rows


def write_human_prototypes(run: Path, out: Path) -> list[dict[str, Any]]:
    """The run's human-curated set (``RUN/pwnet/human/prototypes.json``, picked in the viewer or
    with :func:`core.pwnet.sources.human.save_curated`), copied into ``out/prototypes/hNN.jpg``."""
    from core.pwnet.sources import human
    from core.pwnet.task import load_task

    task = load_task(run)
    rows = _copy_frames(task, human.select(task), out, "heuristic")  # the analysis' comparison key
    return [{**r, "curated_from": str(run / "pwnet" / "human" / "prototypes.json")} for r in rows]


def _copy_frames(task: Any, protos: Any, out: Path, source: str) -> list[dict[str, Any]]:
    """A comparison set's frames as ``out/prototypes/hNN.jpg``, class by class."""
    names = task.ds.class_names
    (out / "prototypes").mkdir(parents=True, exist_ok=True)
    rows: list[dict[str, Any]] = []
    for idx, cls in sorted(zip(protos.indices.tolist(), protos.labels.tolist()),
                           key=lambda t: (t[1], t[0])):
        hid = f"h{len(rows) + 1:02d}"
        rel = f"prototypes/{hid}.jpg"
        (out / rel).write_bytes(task.ds.frame_jpeg(int(idx)))
        rows.append({"id": hid, "class": int(cls), "class_name": str(names[int(cls)]),
                     "index": int(idx), "image": rel, "source": source})
    return rows


def write_heuristic_prototypes(run: Path, out: Path, per_class: int) -> list[dict[str, Any]]:
    """The comparison set by default: PW-Net's heuristic prototypes of the run (the same rows
    as ``ppa pwnet --prototypes heuristic``; not human-curated), copied into
    ``out/prototypes/hNN.jpg``."""
    from core.pwnet.sources import heuristic
    from core.pwnet.task import load_task

    task = load_task(run)
    return _copy_frames(task, heuristic.select(task, per_class=per_class), out, "heuristic")


def practice_window(ep: Episode, decision_step: int, clip_len: int) -> tuple[int, int]:
    """``(start, stop)`` of a practice clip from an in-distribution episode that is not one of
    its scenario's frames: the steps just before the scenario's clip, else those after its
    decision (``ep.frames[start:stop]``; its last frame is the moment judged)."""
    n = len(ep.frames)
    start = decision_step - 2 * clip_len + 1
    if start < 0:
        start = decision_step + 1 if decision_step + 1 < n else max(0, n - clip_len)
    return start, min(n, start + clip_len)


def portable_spec(spec: BuildSpec, base: Path | None) -> dict[str, Any]:
    """``spec`` as a study records it: its paths relative to ``base`` (the config's folder,
    as the config writes them), so that a build in another checkout writes the same bytes;
    absolute without a ``base``."""
    out = asdict(spec)
    if base is not None:
        for name in ("policy", "out", "run", "curated"):
            if out[name] and Path(out[name]).is_absolute():
                out[name] = os.path.relpath(out[name], base)
    return out


def build(spec: BuildSpec, overwrite: bool = False, log=print,
          config: Path | None = None) -> dict[str, Any]:
    """Make a STUDY directory from ``spec`` (with a copy of its TOML ``config``, when given);
    returns the build report.

    The same spec builds the same bytes (:mod:`core.study.manifest`): rebuilding over a study,
    ``report["differs"]`` lists what differs from the previous build ([] when nothing).
    """
    from core.agents.policy import load_policy
    from core.study import envs as _  # noqa: F401  (registers the OOD envs)

    out = Path(spec.out)
    if out.exists() and not overwrite:
        raise PPAError(f"study directory {out} exists; pass --overwrite to replace it")
    if (out / "responses.sqlite").exists():
        raise PPAError(f"study directory {out} holds responses (responses.sqlite); move them "
                       "away before rebuilding: a rebuild would orphan them")
    if not spec.run:
        raise PPAError("study config: 'run' (the run directory with the prototypes) is required")
    try:  # K is the run's: the prototypes shown are the ones its discovery grounded
        k = RunDir(spec.run).resolve(prototypes_per_class=spec.prototypes_per_class)
    except PPAError as e:
        raise PPAError(f"study config: prototypes_per_class: {e}") from e
    spec = dataclasses.replace(spec, prototypes_per_class=k.prototypes_per_class)
    adapter = load_policy(spec.policy)
    if "CarRacing" not in adapter.env_id:
        raise PPAError(f"the study needs a CarRacing policy; {spec.policy} plays {adapter.env_id}")
    from core.data.discretize import Discretizer

    disc = Discretizer.for_space(adapter.action_space, adapter.env_id)
    envs = {"id": spec.id_env, "obstacles": spec.obstacles_env, "shapes": spec.shapes_env}
    wanted = spec.outcomes()  # {condition: {"safe": n, "fails": n}}
    chosen: dict[str, list[Candidate]] = {}
    tried: dict[str, int] = {}
    for cond in CONDITIONS:
        pool: list[Candidate] = []
        n = sum(wanted[cond].values())
        i = 0
        for i in range(spec.max_episodes):
            if n == 0 or balance(select(pool, wanted[cond])) == wanted[cond]:
                break
            ep = run_episode(adapter, envs[cond], spec.seed + i, spec.max_steps,
                             stop_after_failure=spec.horizon, off_road_steps=spec.off_road_steps)
            cs = candidates(ep, cond, spec)
            pool += cs
            log(f"  {cond:9s} seed {spec.seed + i}: {len(ep.frames)} steps, "
                f"{'/'.join(sorted({c.ground_truth for c in cs})) or 'no scenario'}")
        else:
            i += 1
        tried[cond] = i if n else 0
        chosen[cond] = select(pool, wanted[cond])
    base = Path(config).resolve().parent if config is not None else None
    recorded = portable_spec(spec, base)  # the same bytes from any checkout
    report: dict[str, Any] = {"policy": recorded["policy"], "env_id": adapter.env_id,
                              "episodes_tried": tried, "warnings": [],
                              "balance": {c: {"asked": wanted[c], "got": balance(chosen[c])}
                                          for c in CONDITIONS}}
    previous = manifest.read_manifest(out) if out.exists() else None
    token_path = out / "admin_token"  # a rebuild keeps the admin's secret (and its access)
    token = token_path.read_text() if token_path.is_file() else None
    with atomic_dir(out) as tmp:
        (tmp / "clips").mkdir()
        scen = []
        for cond in CONDITIONS:
            got, asked = chosen[cond], wanted[cond]
            if len(got) < sum(asked.values()):
                report["warnings"].append(f"{cond}: only {len(got)} of {sum(asked.values())} "
                                          f"scenarios found in {tried[cond]} episodes")
            have = balance(got)
            for g, word in (("safe", "safe"), ("fails", "failing")):
                if have[g] < asked[g]:
                    report["warnings"].append(
                        f"{cond}: only {have[g]} of the {asked[g]} {word} scenarios asked for "
                        f"were found; the others are the closest found, with their true ground "
                        f"truth")
            scen += got
        if not scen:
            raise PPAError("no scenario could be made: check max_steps, warmup and clip_len")
        order = np.random.default_rng(spec.seed).permutation(len(scen))
        rows = []
        for j, idx in enumerate(order):
            c = scen[int(idx)]
            sid = f"s{j + 1:02d}"
            d = c.decision_step
            clip = c.episode.frames[max(0, d - spec.clip_len + 1):d + 1]
            after = c.episode.frames[d:d + spec.horizon + 1]
            (tmp / "clips" / f"{sid}.gif").write_bytes(_gif(clip, spec.frame_size))
            (tmp / "clips" / f"{sid}_last.png").write_bytes(_png(clip[-1], spec.frame_size))
            (tmp / "clips" / f"{sid}_outcome.gif").write_bytes(_gif(after, spec.frame_size))
            acts = c.episode.actions
            label = int(disc.labels(np.asarray(acts[min(d, len(acts) - 1)])[None])[0]) \
                if acts else -1
            rows.append({"id": sid, "condition": c.condition,
                         "action_class": label,
                         "action_name": disc.class_names[label] if label >= 0 else "", "env_id": c.env_id,
                         "seed": c.seed, "decision_step": d, "ground_truth": c.ground_truth,
                         "failure": c.failure, "steps_to_failure": c.steps_to_failure,
                         "as_protocol_wants": c.wanted(), "clip": f"clips/{sid}.gif",
                         "last_frame": f"clips/{sid}_last.png",
                         "outcome_clip": f"clips/{sid}_outcome.gif"})
        protos = write_prototypes(Path(spec.run), tmp, spec.prototypes_per_class)
        # the prototype each decision rests on most (core.study.nearest)
        similarity = PrototypeSimilarity(Path(spec.run), [p["index"] for p in protos])
        pids = [p["id"] for p in protos]
        for r, j in zip(rows, order):
            c = scen[int(j)]
            r.update(nearest_record(similarity(decision_latent(adapter, c.episode.frames,
                                                               c.decision_step)), pids))
        human = Path(spec.run) / "pwnet" / "human" / "prototypes.json"
        curated = spec.curated or ("human" if human.exists() else "heuristic")
        if curated == "human":
            heur = write_human_prototypes(Path(spec.run), tmp)
        elif curated == "heuristic":
            heur = write_heuristic_prototypes(Path(spec.run), tmp, spec.prototypes_per_class)
        else:
            heur = write_curated_prototypes(Path(spec.curated), tmp, list(disc.class_names))
        ids = [c for c in scen if c.condition == "id"] or scen
        start, stop = practice_window(ids[0].episode, ids[0].decision_step, spec.clip_len)
        (tmp / "clips" / "practice.gif").write_bytes(_gif(ids[0].episode.frames[start:stop],
                                                          spec.frame_size))
        practice_near = nearest_record(similarity(decision_latent(
            adapter, ids[0].episode.frames, stop - 1)), pids)
        doc = {"version": STUDY_VERSION, "spec": recorded, "scenarios": rows,
               "prototypes": protos, "heuristic_prototypes": heur,
               "practice": {"id": "practice", "clip": "clips/practice.gif", **practice_near},
               "similarity_of": similarity.source,
               "attention_value": spec.attention_value,
               "comparison_set": HEURISTIC_NAME if curated == "heuristic" else CURATED_NAME,
               "blackbox_text": BLACKBOX_TEXT, "class_names": sorted({p["class_name"]
                                                                      for p in protos})}
        (tmp / STUDY_FILE).write_text(json.dumps(doc, indent=1))
        report["scenarios"] = {cond: [r["ground_truth"] for r in rows if r["condition"] == cond]
                               for cond in CONDITIONS}
        (tmp / "build_report.json").write_text(json.dumps(report, indent=1))
        import secrets

        (tmp / "admin_token").write_text(token or secrets.token_urlsafe(24) + "\n")
        (tmp / "admin_token").chmod(0o600)
        card = Path(spec.policy) / "model_card.json"
        if card.exists():
            shutil.copy(card, tmp / "policy_card.json")
        if config is not None:
            shutil.copy(config, tmp / CONFIG_FILE)  # the config, with the study
        curated_file = Path(spec.curated) if curated not in ("human", "heuristic") else None
        doc = manifest.write_manifest(tmp, manifest.input_hashes(
            Path(spec.policy), Path(spec.run), curated_file, base))
    if previous is not None:
        report["differs"] = manifest.differences(previous, doc)
    return report


def build_cli(cfg: StudyBuildConfig) -> str:
    """``ppa study build``: returns a one-paragraph summary."""
    spec = BuildSpec.load(cfg.config)
    report = build(spec, overwrite=cfg.overwrite, config=Path(cfg.config))
    lines = [f"study written to {spec.out}"]
    for cond, gts in report["scenarios"].items():
        asked = report["balance"][cond]["asked"]
        lines.append(f"  {cond}: {len(gts)} scenarios ({gts.count('safe')} safe, "
                     f"{gts.count('fails')} failing; asked {asked['safe']} and {asked['fails']})")
    lines += [f"  warning: {w}" for w in report["warnings"]]
    if "differs" in report:
        lines.append("  the same bytes as the previous build" if not report["differs"] else
                     f"  differs from the previous build ({manifest.MANIFEST}):")
        lines += [f"    {d}" for d in report["differs"]]
    return "\n".join(lines)

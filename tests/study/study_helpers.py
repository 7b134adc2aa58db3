"""Shared builders for the study tests: a throwaway CarRacing policy, a run dir, a study."""

from __future__ import annotations

import io
import json
import re
import secrets
from pathlib import Path

import numpy as np
from PIL import Image

from core.study.config import BuildSpec
from core.study.session import BLACKBOX_TEXT, STUDY_FILE, STUDY_VERSION

WRAPPERS = {"frame_stack": 4, "action_repeat": 4, "grey_resize": 64}
REAL_POLICY = Path(__file__).resolve().parents[2] / "assets" / "policies" / "CarRacing-v3"


def make_policy(out: Path) -> Path:
    """An untrained SB3 PPO CnnPolicy for CarRacing with a model card (or the real one)."""
    if (REAL_POLICY / "model.zip").exists():
        return REAL_POLICY
    import gymnasium as gym
    import numpy as np
    from stable_baselines3 import PPO

    out.mkdir(parents=True, exist_ok=True)
    if (out / "model.zip").exists():
        return out
    obs = gym.spaces.Box(0, 255, (4, 64, 64), np.uint8)
    act = gym.spaces.Box(np.array([-1, 0, 0], np.float32), np.array([1, 1, 1], np.float32))

    class _Spaces(gym.Env):
        observation_space = obs
        action_space = act

        def reset(self, *, seed=None, options=None):
            return obs.sample(), {}

        def step(self, action):
            return obs.sample(), 0.0, True, False, {}

    model = PPO("CnnPolicy", _Spaces(), n_steps=8, batch_size=8, seed=0, device="cpu")
    model.save(out / "model.zip")
    (out / "model_card.json").write_text(json.dumps({"env_id": "CarRacing-v3", "algo": "ppo",
                                                     "wrappers": WRAPPERS}))
    return out


def make_run(out: Path, policy: Path, steps: int = 40) -> Path:
    """A run dir with a tiny dataset (frames) and a hand-written prototypes.json."""
    from core.data.dataset import CollectConfig, collect_run, load_dataset

    if not (out / "dataset" / "manifest.json").exists():
        collect_run(CollectConfig(policy=policy, out=out, steps=steps, n_envs=1, frames=True,
                                  progress=False))
    ds = load_dataset(out)
    names = ds.class_names
    protos = [{"class": c, "class_name": names[c], "k": 0, "index": (7 * c + 5) % len(ds),
               "episode": 0, "step": (7 * c + 5) % len(ds)} for c in range(min(3, len(names)))]
    (out / "discovery").mkdir(exist_ok=True)
    (out / "discovery" / "prototypes.json").write_text(json.dumps(protos))
    return out


def small_spec(tmp: Path, policy: Path, run: Path, **kw) -> BuildSpec:
    """A fast build: 2 ID + 1 + 1 OOD scenarios from short episodes."""
    args = dict(policy=str(policy), run=str(run), out=str(tmp / "study"), n_id=2, n_obstacles=1,
                n_shapes=1, max_episodes=2, max_steps=45, warmup=5, clip_len=6, horizon=10,
                frame_size=96)
    args.update(kw)
    return BuildSpec(**args)


def _gif(color: tuple[int, int, int], n: int = 3) -> bytes:
    frames = []
    for i in range(n):
        a = np.zeros((48, 48, 3), np.uint8)
        a[...] = (100, 200, 100)
        a[20:40, 10 + 4 * i:20 + 4 * i] = color
        frames.append(Image.fromarray(a))
    buf = io.BytesIO()
    frames[0].save(buf, format="GIF", save_all=True, append_images=frames[1:], duration=100)
    return buf.getvalue()


def _frame_gif(n: int = 12, size: int = 192, seed: int = 0) -> bytes:
    """A CarRacing-looking clip (grass, road, red car, black dashboard bar), played once."""
    frames = []
    for i in range(n):
        a = np.zeros((size, size, 3), np.uint8)
        a[...] = (102, 204, 102)
        x = size // 3 + (seed * 7 + i * 2) % (size // 6)
        a[:, x:x + size // 3] = (105, 105, 105)
        a[int(size * .7):int(size * .78), size // 2 - 4:size // 2 + 4] = (204, 0, 0)
        a[int(size * .88):] = 0
        a[int(size * .92):int(size * .96), 4:4 + (i * 5) % (size // 3)] = 255
        frames.append(Image.fromarray(a))
    buf = io.BytesIO()
    frames[0].save(buf, format="GIF", save_all=True, append_images=frames[1:], duration=120,
                   loop=0)  # looping, as studies built before: the server plays it once
    return buf.getvalue()


def make_synthetic_study(root: Path, n_id: int = 2, n_ood: int = 2, n_protos: int = 2,
                         compare: bool = False, practice: bool = False,
                         config: str | None = None, require_play: bool = False,
                         comprehension: bool = False) -> Path:
    """A STUDY directory written by hand (no environment, no policy): fast tests.

    ``compare``: heuristic prototypes too (the paper's comparison pages; four classes);
    ``practice``: a practice clip; ``config``: the text of ``STUDY/study.toml``;
    ``require_play``: rate a clip only once it has played; ``comprehension``: the check of the
    instructions (both the shipped default; off here, so that the tests of other rules go
    straight to the clips and rate at once: ``tests/study/test_study_quality*.py`` test them).
    """
    if not require_play:
        config = participants_key(config or "", "require_play = false")
    if not comprehension:
        config = participants_key(config or "", "comprehension = []")
    (root / "clips").mkdir(parents=True, exist_ok=True)
    (root / "prototypes").mkdir(exist_ok=True)
    scen = []
    conds = ["id"] * n_id + ["obstacles", "shapes"] * (n_ood // 2) + ["obstacles"] * (n_ood % 2)
    for i, cond in enumerate(conds):
        sid = f"s{i + 1:02d}"
        (root / "clips" / f"{sid}.gif").write_bytes(_gif((200, 0, 0) if cond != "id" else
                                                         (0, 0, 200)))
        scen.append({"id": sid, "condition": cond, "env_id": "x", "seed": i, "decision_step": 20,
                     "ground_truth": "safe" if cond == "id" else "fails", "failure": None,
                     "steps_to_failure": None, "as_protocol_wants": True,
                     "clip": f"clips/{sid}.gif"})
    protos = []
    if compare:
        n_protos = 4
        for i, sc in enumerate(scen):
            (root / sc["clip"]).write_bytes(_frame_gif(seed=i))
            sc["action_name"] = ["left", "right", "gas", "brake"][i % 4]
    for k in range(n_protos):
        buf = io.BytesIO()
        Image.fromarray(np.full((40, 40, 3), 60 * k, np.uint8)).save(buf, format="JPEG")
        (root / "prototypes" / f"p{k + 1:02d}.jpg").write_bytes(buf.getvalue())
        names = ["left", "right", "gas", "brake"] if compare else ["left", "right", "gas"]
        protos.append({"id": f"p{k + 1:02d}", "class": k, "class_name": names[k % len(names)],
                       "image": f"prototypes/p{k + 1:02d}.jpg"})
    for i, sc in enumerate(scen):  # the prototype each decision rests on most (as built)
        sc["nearest_prototype"] = protos[(i + 1) % len(protos)]["id"] if protos else None
    doc = {"version": STUDY_VERSION, "scenarios": scen, "prototypes": protos,
           "attention_value": 2, "blackbox_text": BLACKBOX_TEXT}
    if compare:
        heur = []
        for k, p in enumerate(protos):
            buf = io.BytesIO()
            Image.fromarray(np.full((96, 96, 3), (40 * k, 120, 200 - 40 * k), np.uint8)).save(
                buf, format="JPEG")
            (root / "prototypes" / f"h{k + 1:02d}.jpg").write_bytes(buf.getvalue())
            heur.append({"id": f"h{k + 1:02d}", "class": k, "class_name": p["class_name"],
                         "image": f"prototypes/h{k + 1:02d}.jpg", "source": "heuristic"})
        doc["heuristic_prototypes"] = heur
    if practice:
        (root / "clips" / "practice.gif").write_bytes(_frame_gif(seed=9))
        doc["practice"] = {"id": "practice", "clip": "clips/practice.gif",
                           "nearest_prototype": protos[0]["id"] if protos else None}
    if config is not None:
        (root / "study.toml").write_text(config)
    (root / STUDY_FILE).write_text(json.dumps(doc))
    (root / "admin_token").write_text(secrets.token_urlsafe(16) + "\n")
    return root


def pass_comprehension(page) -> None:
    """In a browser (a playwright page): answer the check of the instructions rightly (the
    config's default questions)."""
    from core.study.config import ParticipantSpec

    page.get_by_role("heading", name=re.compile("Check of the instructions")).wait_for(
        timeout=30_000)
    for i, q in enumerate(ParticipantSpec().comprehension):
        page.get_by_role("combobox").nth(i).click()
        page.get_by_role("option", name=q.options[q.answer]).click()
    page.get_by_role("button", name="Next").click()


def participants_key(config: str, line: str) -> str:
    """``config`` (a study.toml's text) with ``line`` in its ``[participants]`` table."""
    if re.search(r"^\[participants\]\s*$", config, flags=re.M):
        return re.sub(r"^\[participants\]\s*$", lambda m: m.group(0) + "\n" + line, config,
                      count=1, flags=re.M)
    return config + f"\n[participants]\n{line}\n"


def first_rated(session, value: int = 3):
    """Consent, then pass the instructions (and answer the practice): the first situation."""
    view = session.consent()
    while view.phase == "item" and view.item.kind in ("instructions", "practice"):
        for q in view.item.questions:
            session.choose(view.item.id, q, value)
        view = session.next(view.item.id)
    return view.item


SCHEMA_1 = (
    "CREATE TABLE meta (key TEXT PRIMARY KEY, value TEXT NOT NULL)",
    "INSERT INTO meta VALUES ('schema', '1')",
    """CREATE TABLE participants (pid TEXT PRIMARY KEY, grp TEXT NOT NULL,
        seed BIGINT NOT NULL, token_hash TEXT NOT NULL, created DOUBLE PRECISION NOT NULL,
        consented DOUBLE PRECISION, finished DOUBLE PRECISION)""",
    "INSERT INTO participants VALUES ('old01', 'blackbox', 1, 'h', 1.0, 1.0, NULL)",
)
"""What a schema-1 server wrote (the participants table before ``panel``), for migrations."""

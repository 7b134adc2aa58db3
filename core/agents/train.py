"""``ppa train``: SB3 training from the registry, resumable, with a model card."""

from __future__ import annotations

import csv
import dataclasses
import json
import os
import platform
import time
from collections.abc import Callable
from pathlib import Path
from typing import Any

import numpy as np
import torch

from core import csvsafe
from core.agents.config import TrainConfig
from core.agents.envs import env_fns, env_slug, resolve_env_id
from core.agents.policy import ObsNormalizer, adapter_from_model
from core.agents.registry import get_spec
from core.data.rollout import evaluate_episodes
from core.errors import PPAError
from core.io import atomic_write_json, atomic_write_text
from core.threads import current as threads_in_force
from core.threads import set_threads
from core.types import AlgoSpec, EvalStats

CHECKPOINT = "checkpoints/latest.zip"
CHECKPOINT_VN = "checkpoints/vecnormalize.pkl"
CHECKPOINT_STATE = "checkpoints/state.json"
BEST = "checkpoints/best.zip"
BEST_VN = "checkpoints/best_vecnormalize.pkl"
SELECTION_LOG = "checkpoints/selection.csv"
TRAIN_LOG = "train_log.csv"


def _schedule(value: Any) -> Any:
    if isinstance(value, str) and value.startswith("lin_"):
        start = float(value[4:])
        return lambda progress_remaining: progress_remaining * start
    return value


def _hyperparams(spec: AlgoSpec) -> dict[str, Any]:
    return {k: _schedule(v) for k, v in spec.hyperparams.items()}


def package_versions() -> dict[str, str]:
    import gymnasium
    import stable_baselines3

    return {"python": platform.python_version(), "torch": torch.__version__,
            "gymnasium": gymnasium.__version__, "stable_baselines3": stable_baselines3.__version__,
            "numpy": np.__version__}


def trim_log(log_path: Path, upto: int) -> int:
    """Drop the episodes logged after the checkpoint at ``upto`` steps (a run stopped between
    checkpoints logs episodes that the resumed run plays again). Returns the rows dropped."""
    if not log_path.exists():
        return 0
    lines = log_path.read_text().splitlines(keepends=True)
    keep = lines[:1] + [ln for ln in lines[1:] if int(ln.split(",", 1)[0]) <= upto]
    if len(keep) == len(lines):
        return 0
    atomic_write_text(log_path, "".join(keep))
    return len(lines) - len(keep)


def to_channels_last(model) -> None:
    """Store a CNN policy's conv weights (and their Adam moments) channels-last, in place.

    oneDNN's convolutions run ~1.8x faster forward+backward on CPU in NHWC than in NCHW
    (benchmarks/channels_last.py); the parameters stay the same objects and hold the same
    values, so the optimizer, ``state_dict`` and saved zips are unchanged.
    """
    policy = model.policy
    if not any(isinstance(m, torch.nn.Conv2d) for m in policy.modules()):
        return
    policy.to(memory_format=torch.channels_last)  # only 4-d tensors change layout
    for state in policy.optimizer.state.values():
        for key, value in state.items():
            if torch.is_tensor(value) and value.dim() == 4:
                state[key] = value.contiguous(memory_format=torch.channels_last)


def _make_train_env(env_id: str, spec: AlgoSpec, seed: int):
    from stable_baselines3.common.vec_env import DummyVecEnv, VecFrameStack, VecNormalize

    venv = DummyVecEnv(env_fns(env_id, spec.n_envs, spec.wrappers, fast_render=spec.fast_render))
    venv.seed(seed)
    if spec.wrappers.frame_stack > 1:
        venv = VecFrameStack(venv, spec.wrappers.frame_stack)
    if spec.normalize:
        venv = VecNormalize(venv, gamma=float(spec.hyperparams.get("gamma", 0.99)))
    return venv


def _selector(cfg: TrainConfig, out: Path, env_id: str, spec: AlgoSpec,
              extra_state: dict[str, Any]) -> Callable[[Any], None]:
    """A function that evaluates the model and keeps it in ``checkpoints/best.zip`` if best."""
    from stable_baselines3.common.vec_env import VecNormalize

    def select(model) -> None:
        venv = model.get_env()
        normalizer = ObsNormalizer.from_vecnormalize(venv) if isinstance(venv, VecNormalize) else None
        adapter = adapter_from_model(model, env_id, spec.wrappers, normalizer, spec.algo, str(out))
        stats = evaluate_episodes(adapter.act, lambda: adapter.make_vec_env(1),
                                  cfg.select_episodes, cfg.select_seed,
                                  parallel=cfg.parallel_episodes)
        model.policy.set_training_mode(True)
        best = extra_state.get("selected")
        log = out / SELECTION_LOG
        log.parent.mkdir(parents=True, exist_ok=True)
        new = not log.exists()
        with open(log, "a", newline="") as f:
            w = csvsafe.writer(f)
            if new:
                w.writerow(["timesteps", "mean_return", "std_return", "episodes", "seed"])
            w.writerow([model.num_timesteps, f"{stats.mean:.4f}", f"{stats.std:.4f}",
                        stats.n_episodes, cfg.select_seed])
        if best is None or stats.mean > best["mean_return"]:
            tmp = out / "checkpoints" / ".best.tmp.zip"
            model.save(tmp)
            os.replace(tmp, out / BEST)
            if isinstance(venv, VecNormalize):
                tmpvn = out / "checkpoints" / ".best_vn.tmp"
                venv.save(str(tmpvn))
                os.replace(tmpvn, out / BEST_VN)
            extra_state["selected"] = {"timesteps": int(model.num_timesteps),
                                       "mean_return": round(stats.mean, 3),
                                       "episodes": stats.n_episodes, "seed": cfg.select_seed}

    return select


def _load_best(cls, out: Path, venv, spec: AlgoSpec):
    """The model kept by the selector, with its VecNormalize statistics."""
    if spec.normalize:
        from stable_baselines3.common.vec_env import VecNormalize

        venv = VecNormalize.load(str(out / BEST_VN), venv.venv)
    return cls.load(out / BEST, env=venv, device="cpu")


def _callbacks(out: Path, every: int, start_wall: float, prev_wall: float,
               extra_state: dict[str, Any] | None = None,
               select: Callable[[Any], None] | None = None, select_every: int = 0,
               curve_title: str = ""):
    from stable_baselines3.common.callbacks import BaseCallback

    class LogAndCheckpoint(BaseCallback):
        def __init__(self):
            super().__init__()
            self.next_ckpt = 0

        def _on_training_start(self) -> None:
            self.next_ckpt = self.num_timesteps + every
            self.next_select = self.num_timesteps + select_every
            self.log_path = out / TRAIN_LOG
            new = not self.log_path.exists()
            self.log_file = open(self.log_path, "a", newline="")
            self.writer = csvsafe.writer(self.log_file)
            if new:
                self.writer.writerow(["timesteps", "return", "length", "wall_s"])

        def _on_step(self) -> bool:
            for info in self.locals.get("infos", []):
                ep = info.get("episode")
                if ep is not None:
                    wall = prev_wall + time.time() - start_wall
                    self.writer.writerow([self.num_timesteps, f"{ep['r']:.4f}", ep["l"], f"{wall:.1f}"])
                    self.log_file.flush()  # `tail -f train_log.csv` follows a long run
            if select is not None and self.num_timesteps >= self.next_select:
                self.next_select += select_every
                select(self.model)
            if self.num_timesteps >= self.next_ckpt:
                self.next_ckpt += every
                self.log_file.flush()
                save_checkpoint(self.model, out, prev_wall + time.time() - start_wall, extra_state)
                if curve_title:  # a long run's curve so far, beside its checkpoint
                    plot_training_curve(self.log_path, out / "training_curve.png",
                                        f"{curve_title} (training, {self.num_timesteps:,} steps)")
            return True

        def _on_training_end(self) -> None:
            self.log_file.close()

    return LogAndCheckpoint()


def save_checkpoint(model, out: Path, wall_s: float, extra: dict[str, Any] | None = None) -> None:
    """Write model, VecNormalize statistics and progress atomically."""
    ckpt = out / CHECKPOINT
    ckpt.parent.mkdir(parents=True, exist_ok=True)
    tmp = ckpt.with_name(".latest.tmp.zip")
    model.save(tmp)
    os.replace(tmp, ckpt)
    venv = model.get_env()
    from stable_baselines3.common.vec_env import VecNormalize

    if isinstance(venv, VecNormalize):
        tmpvn = out / "checkpoints" / ".vn.tmp"
        venv.save(str(tmpvn))
        os.replace(tmpvn, out / CHECKPOINT_VN)
    atomic_write_json(out / CHECKPOINT_STATE, {"num_timesteps": int(model.num_timesteps),
                                               "wall_s": wall_s, **(extra or {})})


def checkpoint_files(out: Path) -> tuple[Path, Path]:
    """The resumable checkpoint of a training folder: (policy zip, VecNormalize pickle).

    ``checkpoints/latest.zip`` when present; when :func:`finalize` found it byte-identical to
    ``model.zip`` (same members, same bytes) it was removed (no second copy in ``assets/``) and ``checkpoints/state.json``
    says ``"checkpoint": "model.zip"``, so the final files are the checkpoint.
    """
    state = out / CHECKPOINT_STATE
    if (not (out / CHECKPOINT).exists() and state.exists()
            and json.loads(state.read_text()).get("checkpoint") == "model.zip"):
        vn = out / CHECKPOINT_VN
        return out / "model.zip", vn if vn.exists() else out / "vecnormalize.pkl"
    return out / CHECKPOINT, out / CHECKPOINT_VN


def has_checkpoint(out: Path) -> bool:
    """Whether ``out`` holds a training checkpoint that ``--resume`` can continue."""
    return checkpoint_files(out)[0].exists() and (out / CHECKPOINT_STATE).exists()


def same_zip_contents(a: Path, b: Path) -> bool:
    """Whether two zips hold the same members with the same bytes (timestamps aside)."""
    import zipfile

    with zipfile.ZipFile(a) as za, zipfile.ZipFile(b) as zb:
        ia = sorted((i.filename, i.CRC, i.file_size) for i in za.infolist())
        ib = sorted((i.filename, i.CRC, i.file_size) for i in zb.infolist())
        return ia == ib and all(za.read(n) == zb.read(n) for n, _, _ in ia)


def dedupe_checkpoint(out: Path) -> bool:
    """Drop ``checkpoints/latest.zip`` (and its VecNormalize pickle) when it holds the same policy
    as the final ``model.zip`` (``vecnormalize.pkl``); record it in ``state.json``. Returns
    whether it did."""
    ckpt, final = out / CHECKPOINT, out / "model.zip"
    state_path = out / CHECKPOINT_STATE
    if not (ckpt.exists() and final.exists() and state_path.exists()):
        return False
    if not same_zip_contents(ckpt, final):
        return False
    vn, final_vn = out / CHECKPOINT_VN, out / "vecnormalize.pkl"
    if vn.exists() and final_vn.exists() and vn.read_bytes() == final_vn.read_bytes():
        vn.unlink()
    state = json.loads(state_path.read_text())
    state["checkpoint"] = "model.zip"
    atomic_write_json(state_path, state)
    ckpt.unlink()
    return True


def plot_training_curve(log_path: Path, png: Path, title: str) -> None:
    """PNG of episode return against training steps (raw and a moving average)."""
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    with open(log_path, newline="") as f:
        rows = list(csv.DictReader(f))
    if not rows:
        return
    t = np.array([float(r["timesteps"]) for r in rows])
    r = np.array([float(r["return"]) for r in rows])
    fig, ax = plt.subplots(figsize=(7, 4), dpi=100)
    ax.plot(t, r, ".", ms=2 if len(r) > 200 else 5, alpha=0.3 if len(r) > 200 else 0.6,
            label="episode return")
    steps = np.unique(t)
    if len(steps) * 2 <= len(t):  # rounds (DAgger): many episodes share one step count
        means = np.array([r[t == x].mean() for x in steps])
        ax.plot(steps, means, "-o", lw=2, ms=4, label="mean return of the round")
    else:
        w = max(1, len(r) // 50)
        smooth = np.convolve(r, np.ones(w) / w, mode="valid")
        ax.plot(t[w - 1:], smooth, lw=2, label=f"moving mean ({w} episodes)")
    ax.set_xlabel("training steps")
    ax.set_ylabel("return")
    ax.set_title(title)
    ax.legend()
    fig.tight_layout()
    tmp = png.with_name(f".{png.stem}.tmp.png")
    fig.savefig(tmp)
    plt.close(fig)
    os.replace(tmp, png)


def train(cfg: TrainConfig) -> dict[str, Any]:
    """Train (or resume), save ``model.zip`` and ``model_card.json`` in ``cfg.out``."""
    import stable_baselines3 as sb3

    if cfg.parallel_episodes < 1:
        raise PPAError(f"--parallel-episodes must be at least 1, got {cfg.parallel_episodes}")
    env_id = resolve_env_id(cfg.env)
    spec = get_spec(env_id)
    out = Path(cfg.out) if cfg.out is not None else Path("runs/policies") / env_slug(env_id)
    out.mkdir(parents=True, exist_ok=True)
    total = int(cfg.timesteps or spec.timesteps)
    set_threads(cfg.threads)
    cls = getattr(sb3, spec.algo.upper())
    venv = _make_train_env(env_id, spec, cfg.seed)
    if spec.dagger is not None:
        return _train_dagger(cfg, env_id, spec, cls, venv, out)
    prev_wall = 0.0
    if cfg.resume:
        if not has_checkpoint(out):
            raise PPAError(f"--resume: no checkpoint at {out / CHECKPOINT}")
        ckpt, ckpt_vn = checkpoint_files(out)
        if spec.normalize:
            from stable_baselines3.common.vec_env import VecNormalize

            venv = VecNormalize.load(str(ckpt_vn), venv.venv)
        model = cls.load(ckpt, env=venv, device="cpu")
        state = json.loads((out / CHECKPOINT_STATE).read_text())
        prev_wall = state.get("wall_s", 0.0)
        trim_log(out / TRAIN_LOG, int(model.num_timesteps))
        history = list(state.get("log_std_resets", []))
        if cfg.reset_log_std is not None:
            if not hasattr(model.policy, "log_std"):
                raise PPAError(f"--reset-log-std: the {spec.algo.upper()} policy has no log_std")
            with torch.no_grad():
                model.policy.log_std.fill_(cfg.reset_log_std)
            history.append({"at_timesteps": int(model.num_timesteps), "log_std": cfg.reset_log_std})
        extra_state = {"log_std_resets": history} if history else {}
        sel = state.get("selected")
        if sel is not None and (cfg.select_every <= 0 or (sel.get("episodes"), sel.get("seed"))
                                == (cfg.select_episodes, cfg.select_seed)):
            extra_state["selected"] = sel  # same protocol: a new best must beat the old one
        # a different --select-episodes/--select-seed starts a new selection (scores on other
        # episodes are not comparable)
    else:
        if cfg.reset_log_std is not None:
            raise PPAError("--reset-log-std only applies with --resume")
        if has_checkpoint(out):
            raise PPAError(f"{out} already holds a training checkpoint: pass --resume to continue "
                           "it, or choose another --out")
        (out / TRAIN_LOG).unlink(missing_ok=True)
        model = cls(spec.policy, venv, seed=cfg.seed, device="cpu", verbose=0, **_hyperparams(spec))
        extra_state = {}
    to_channels_last(model)
    start = time.time()
    remaining = total - int(model.num_timesteps)
    if remaining > 0:
        select = (_selector(cfg, out, env_id, spec, extra_state) if cfg.select_every > 0
                  else None)
        model.learn(remaining, callback=_callbacks(out, cfg.checkpoint_every, start, prev_wall,
                                                   extra_state, select, cfg.select_every,
                                                   f"{env_id} — {spec.algo.upper()}"),
                    reset_num_timesteps=False, progress_bar=cfg.progress)
    wall = prev_wall + time.time() - start
    save_checkpoint(model, out, wall, extra_state)
    if "selected" in extra_state and (out / BEST).exists():
        model = _load_best(cls, out, venv, spec)
    return finalize(model, out, env_id, spec, cfg.seed, wall, cfg.eval_episodes, cfg.eval_seed,
                    cfg.progress, cfg.parallel_episodes, extra=extra_state)


def _train_dagger(cfg: TrainConfig, env_id: str, spec: AlgoSpec, cls, venv, out: Path):
    """The DAgger path of :func:`train`: rounds instead of timesteps, checkpoint per round."""
    from core.agents.dagger import train_dagger

    settings = spec.dagger
    rounds = settings.rounds if cfg.rounds is None else int(cfg.rounds)
    settings = dataclasses.replace(settings, rounds=rounds)
    prev_wall, start_round = 0.0, 0
    if cfg.resume:
        if not has_checkpoint(out):
            raise PPAError(f"--resume: no checkpoint at {out / CHECKPOINT}")
        model = cls.load(checkpoint_files(out)[0], env=venv, device="cpu")
        state = json.loads((out / CHECKPOINT_STATE).read_text())
        prev_wall, start_round = state.get("wall_s", 0.0), int(state.get("round", -1)) + 1
    else:
        if has_checkpoint(out):
            raise PPAError(f"{out} already holds a training checkpoint: pass --resume to continue "
                           "it, or choose another --out")
        (out / TRAIN_LOG).unlink(missing_ok=True)
        model = cls(spec.policy, venv, seed=cfg.seed, device="cpu", verbose=0, **_hyperparams(spec))
    start = time.time()
    log_path = out / TRAIN_LOG

    def on_round(r: int, rec: dict) -> None:
        wall = prev_wall + time.time() - start
        new = not log_path.exists()
        with open(log_path, "a", newline="") as f:
            w = csvsafe.writer(f)
            if new:
                w.writerow(["timesteps", "return", "length", "wall_s"])
            for ret, length in rec["episodes"]:
                w.writerow([model.num_timesteps, f"{ret:.4f}", length, f"{wall:.1f}"])
        save_checkpoint(model, out, wall, extra={"round": r, "dagger_round": {
            k: v for k, v in rec.items() if k != "episodes"}})

    train_dagger(model, venv, settings, cfg.seed, start_round, on_round, cfg.progress)
    wall = prev_wall + time.time() - start
    card = finalize(model, out, env_id, spec, cfg.seed, wall, cfg.eval_episodes, cfg.eval_seed,
                    cfg.progress, cfg.parallel_episodes,
                    extra={"trainer": "dagger", "dagger": dataclasses.asdict(settings)})
    return card


def finalize(model, out: Path, env_id: str, spec: AlgoSpec, seed: int, wall: float,
             eval_episodes: int, eval_seed: int, progress: bool = True, parallel: int = 1,
             extra: dict[str, Any] | None = None) -> dict[str, Any]:
    """Save the final policy, evaluate it and write its model card and training curve."""
    from stable_baselines3.common.vec_env import VecNormalize

    tmp = out / ".model.tmp.zip"
    model.save(tmp)
    os.replace(tmp, out / "model.zip")
    venv = model.get_env()
    normalizer = None
    if isinstance(venv, VecNormalize):
        tmpvn = out / ".vn.tmp"
        venv.save(str(tmpvn))
        os.replace(tmpvn, out / "vecnormalize.pkl")
        normalizer = ObsNormalizer.from_vecnormalize(venv)
    dedupe_checkpoint(out)
    adapter = adapter_from_model(model, env_id, spec.wrappers, normalizer, spec.algo, str(out))
    stats: EvalStats = evaluate_episodes(adapter.act, lambda: adapter.make_vec_env(1),
                                         eval_episodes, eval_seed, progress=progress,
                                         parallel=parallel)
    card = {
        "env_id": env_id,
        "algo": spec.algo,
        "policy": spec.policy,
        "timesteps": int(model.num_timesteps),
        "seed": seed,
        "wall_time_s": round(wall, 1),
        "normalize": spec.normalize,
        "wrappers": spec.wrappers.to_dict(),
        "hyperparams": spec.hyperparams,
        "trained_with_fast_render": spec.fast_render,
        "latent_dim": int(adapter.latent_dim),
        "evaluation": {"episodes": stats.n_episodes, "seed": eval_seed,
                       "parallel_episodes": parallel,
                       "mean_return": round(stats.mean, 3), "std_return": round(stats.std, 3),
                       "deterministic": True, "returns": [round(r, 3) for r in stats.returns]},
        "machine": {"cpu_threads": torch.get_num_threads(), "threads": threads_in_force(),
                    "platform": platform.platform()},
        "versions": package_versions(),
        **(extra or {}),
    }
    atomic_write_json(out / "model_card.json", card)
    if (out / TRAIN_LOG).exists():
        how = (f"DAgger from {spec.dagger.teacher}" if spec.dagger is not None
               else spec.algo.upper())
        plot_training_curve(out / TRAIN_LOG, out / "training_curve.png",
                            f"{env_id} — {how} ({card['timesteps']:,} steps)")
    return card

"""Rollout datasets (docs/method.md, "Dataset"): latents, head outputs, actions, labels and frames.

On disk a dataset is a directory of ``.npy`` arrays, a ``frames.zip`` of JPEGs (one per
step, ``0000042.jpg`` for index 42) and a versioned ``manifest.json`` that records every
array's shape and dtype. Everything opens in standard tools. Rows are ordered by
(episode, step). Collection is deterministic: the same policy, env and seed give a
byte-identical directory.
"""

from __future__ import annotations

import hashlib
import io
import json
import threading
import time
import zipfile
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any

import cv2
import gymnasium as gym
import numpy as np
from tqdm.auto import tqdm

from core.data.config import CollectConfig
from core.data.discretize import Discretizer
from core.data.frames import FrameIndex
from core.data.split import repeated_episodes
from core.errors import DatasetError, PPAError
from core.io import atomic_dir, check_array
from core.rundir import RunDir
from core.threads import current as threads_in_force
from core.threads import set_threads

SCHEMA = "ppa-dataset"
SCHEMA_VERSION = 1
MAX_OBS_SIZE = 1024  # observations with more elements (pixels) are not stored
ZIP_DATE = (1980, 1, 1, 0, 0, 0)

# name -> (dtype, trailing shape key); the leading dimension is always n
ARRAYS: dict[str, str] = {
    "latents": "float32",
    "outputs": "float32",
    "actions": "float32",
    "labels": "int64",
    "rewards": "float32",
    "dones": "bool",
    "episode": "int32",
    "step": "int32",
}

_FRAMES_LOCK = threading.Lock()


@dataclass
class Dataset:
    """A loaded rollout dataset. Arrays share their first dimension ``n``."""

    path: Path
    manifest: dict[str, Any]
    latents: np.ndarray  # float32 [n, d]
    outputs: np.ndarray  # float32 [n, a]   raw head output W z + b
    actions: np.ndarray  # float32 [n, A]   env action taken (index for discrete)
    labels: np.ndarray  # int64 [n]        action class
    rewards: np.ndarray  # float32 [n]
    dones: np.ndarray  # bool [n]         episode ended after this step
    episode: np.ndarray  # int32 [n]
    step: np.ndarray  # int32 [n]
    obs: np.ndarray | None = None  # float32 [n, ...] for small (non-pixel) observations
    head_W: np.ndarray | None = None  # float32 [a, d]
    head_b: np.ndarray | None = None  # float32 [a]
    _frames: FrameIndex | None = field(default=None, repr=False)

    def __len__(self) -> int:
        return int(self.latents.shape[0])

    @property
    def env_id(self) -> str:
        return self.manifest["env_id"]

    @property
    def n_classes(self) -> int:
        return int(self.manifest["discretizer"]["n_classes"])

    @property
    def class_names(self) -> list[str]:
        return list(self.manifest["discretizer"]["class_names"])

    @property
    def discretizer(self) -> Discretizer:
        d = self.manifest["discretizer"]
        return Discretizer(d["kind"], d["n_classes"], tuple(d["class_names"]), tuple(d["control"]),
                           tuple(d["sign"]))

    @property
    def has_frames(self) -> bool:
        return bool(self.manifest.get("frames", {}).get("count", 0))

    def frame_jpeg(self, i: int) -> bytes:
        """The JPEG bytes of step ``i``'s frame."""
        if not self.has_frames:
            raise DatasetError(f"dataset {self.path} was collected without frames")
        if self._frames is None:
            with _FRAMES_LOCK:  # one index, however many threads ask first
                if self._frames is None:
                    self._frames = FrameIndex(self.path / "frames.zip")
        return self._frames.read(i)

    def subset(self, rows: np.ndarray) -> Dataset:
        """A dataset of these rows only (in memory; frame ``j`` is row ``rows[j]``'s).

        The manifest's ``n_steps`` is the subset's; ``subset_of`` records the full size.
        """
        rows = np.asarray(rows, np.int64)
        manifest = dict(self.manifest, n_steps=len(rows),
                        subset_of=int(self.manifest.get("subset_of", len(self))))
        if self.has_frames:
            manifest["frames"] = dict(self.manifest["frames"], count=len(rows))
        take = {k: np.ascontiguousarray(getattr(self, k)[rows]) for k in ARRAYS}
        frames = self._frames
        if self.has_frames:
            if frames is None:
                self.frame_jpeg(0)  # opens the index
                frames = self._frames
            frames = frames.take(rows)
        return Dataset(path=self.path, manifest=manifest, **take,
                       obs=None if self.obs is None else np.ascontiguousarray(self.obs[rows]),
                       head_W=self.head_W, head_b=self.head_b, _frames=frames)

    def frame(self, i: int) -> np.ndarray:
        """Step ``i``'s frame as an RGB uint8 array ``[H, W, 3]``."""
        buf = np.frombuffer(self.frame_jpeg(i), dtype=np.uint8)
        return cv2.cvtColor(cv2.imdecode(buf, cv2.IMREAD_COLOR), cv2.COLOR_BGR2RGB)


def encode_jpeg(rgb: np.ndarray, max_side: int, quality: int) -> bytes:
    """Downscale an RGB frame so its longest side is ``max_side`` and JPEG-encode it."""
    h, w = rgb.shape[:2]
    scale = max_side / max(h, w)
    if scale < 1:
        rgb = cv2.resize(rgb, (max(1, round(w * scale)), max(1, round(h * scale))),
                         interpolation=cv2.INTER_AREA)
    ok, buf = cv2.imencode(".jpg", cv2.cvtColor(rgb, cv2.COLOR_RGB2BGR),
                           [cv2.IMWRITE_JPEG_QUALITY, int(quality)])
    if not ok:  # pragma: no cover
        raise RuntimeError("JPEG encoding failed")
    return buf.tobytes()


def _validate(cfg: CollectConfig) -> None:
    if cfg.steps <= 0:
        raise PPAError(f"--steps must be a positive integer, got {cfg.steps}")
    if cfg.n_envs <= 0:
        raise PPAError(f"--n-envs must be a positive integer, got {cfg.n_envs}")
    if not 1 <= cfg.jpeg_quality <= 100:
        raise PPAError(f"--jpeg-quality must be in 1..100, got {cfg.jpeg_quality}")
    if cfg.frame_size < 8:
        raise PPAError(f"--frame-size must be at least 8 pixels, got {cfg.frame_size}")


def collect(adapter, steps: int, seed: int = 0, n_envs: int = 8, frames: bool = True,
            frame_size: int = 160, jpeg_quality: int = 80, progress: bool = True
            ) -> tuple[dict[str, np.ndarray], list[bytes]]:
    """Roll ``adapter`` out (deterministic actions) and return ``(arrays, jpeg_frames)``.

    Env copy ``i`` is seeded with ``seed + i``; episode ids are given in the order episodes
    start (copy order within a step), so the result depends only on the arguments.
    """
    venv = adapter.make_vec_env(n_envs, seed=seed, render_mode="rgb_array" if frames else None,
                                lean=True)
    disc = Discretizer.for_space(adapter.action_space, adapter.env_id)
    store_obs = int(np.prod(venv.observation_space.shape)) <= MAX_OBS_SIZE
    jpegs: list[bytes] = []
    ep_id = np.arange(n_envs, dtype=np.int32)
    next_ep = n_envs
    step_idx = np.zeros(n_envs, dtype=np.int32)
    obs = venv.reset()
    cap = -(-steps // n_envs) * n_envs  # whole batches of n_envs rows
    act_dim = 1 if isinstance(adapter.action_space, gym.spaces.Discrete) else int(
        np.prod(adapter.action_space.shape))
    buf = {"latents": np.empty((cap, adapter.latent_dim), np.float32),  # filled batch by batch
           "outputs": np.empty((cap, adapter.n_outputs), np.float32),
           "actions": np.empty((cap, act_dim), np.float32),
           "episode": np.empty(cap, np.int32), "step": np.empty(cap, np.int32),
           "rewards": np.empty(cap, np.float32), "dones": np.empty(cap, bool)}
    if store_obs:
        buf["obs"] = np.empty((cap, *venv.observation_space.shape), np.float32)
    lat, outs, acts, eps, stp, rew, dn = (buf[k] for k in ("latents", "outputs", "actions",
                                                           "episode", "step", "rewards", "dones"))
    obs_buf = buf.get("obs")
    pos = 0
    bar = tqdm(total=steps, desc="collect", unit="step", disable=not progress)
    try:
        while pos < steps:
            rows = slice(pos, pos + n_envs)
            z, out, act = adapter.forward_act(obs)  # the policy's own action
            if frames:
                images = venv.get_images()
                jpegs.extend(encode_jpeg(im, frame_size, jpeg_quality) for im in images)
            lat[rows] = z
            outs[rows] = out
            acts[rows] = np.asarray(act).reshape(n_envs, act_dim)
            eps[rows] = ep_id
            stp[rows] = step_idx
            if obs_buf is not None:
                obs_buf[rows] = obs
            obs, rewards, dones, _ = venv.step(act)
            rew[rows] = rewards
            dn[rows] = dones
            step_idx += 1
            if dones.any():
                for i in np.flatnonzero(dones):
                    ep_id[i] = next_ep
                    next_ep += 1
                    step_idx[i] = 0
            pos += n_envs
            if progress:
                bar.update(min(n_envs, steps - bar.n))
    finally:
        bar.close()
        venv.close()
    arrays = {k: v[:steps] for k, v in buf.items()}
    jpegs = jpegs[:steps]
    order = np.lexsort((arrays["step"], arrays["episode"]))
    arrays = {k: v[order] for k, v in arrays.items()}
    jpegs = [jpegs[i] for i in order] if frames else []
    # renumber episodes 0..E-1 in order of appearance
    _, arrays["episode"] = np.unique(arrays["episode"], return_inverse=True)
    arrays["episode"] = arrays["episode"].astype(np.int32)
    arrays["labels"] = disc.labels(arrays["actions"] if disc.kind == "box" else arrays["actions"][:, 0])
    return arrays, jpegs


def write_dataset(out: Path, arrays: dict[str, np.ndarray], jpegs: list[bytes], meta: dict[str, Any],
                  overwrite: bool = False) -> Path:
    """Write a dataset directory atomically (a temp dir renamed into place)."""
    if out.exists() and not overwrite:
        raise PPAError(f"{out} already exists; pass --overwrite to replace it")
    manifest = dict(meta)
    manifest.update(schema=SCHEMA, schema_version=SCHEMA_VERSION, n_steps=int(len(arrays["labels"])))
    manifest["arrays"] = {}
    with atomic_dir(out) as tmp:
        for name, arr in arrays.items():
            np.save(tmp / f"{name}.npy", arr, allow_pickle=False)
            manifest["arrays"][name] = {"file": f"{name}.npy", "dtype": str(arr.dtype),
                                        "shape": list(arr.shape)}
        if jpegs:
            with zipfile.ZipFile(tmp / "frames.zip", "w", compression=zipfile.ZIP_STORED) as zf:
                for i, jpg in enumerate(jpegs):
                    zf.writestr(zipfile.ZipInfo(f"{i:07d}.jpg", date_time=ZIP_DATE), jpg)
        manifest["frames"] = {"file": "frames.zip" if jpegs else None, "count": len(jpegs)}
        (tmp / "manifest.json").write_text(json.dumps(manifest, indent=2, sort_keys=True) + "\n")
    return out


def collect_run(cfg: CollectConfig) -> str:
    """``ppa collect``: load the policy, roll it out, write ``OUT/dataset``, return a summary."""
    from core.agents.policy import load_policy
    from core.agents.trust import trust

    _validate(cfg)
    set_threads(cfg.threads)
    adapter = load_policy(cfg.policy, cfg.env, cfg.head, cfg.batchnorm(),
                          output_index=cfg.output_index)
    trust(cfg.policy)  # the user named it: runs made from it may reload it (core.agents.trust)
    target = Path(cfg.out) / "dataset"
    if target.exists() and not cfg.overwrite:
        raise PPAError(f"{target} already exists; pass --overwrite to replace it")
    t0 = time.time()
    arrays, jpegs = collect(adapter, cfg.steps, cfg.seed, cfg.n_envs, cfg.frames, cfg.frame_size,
                            cfg.jpeg_quality, cfg.progress)
    wall = time.time() - t0
    disc = Discretizer.for_space(adapter.action_space, adapter.env_id)
    W, b = adapter.head()
    arrays["head_W"] = W
    arrays["head_b"] = b
    meta = dataset_meta(adapter, disc, arrays, cfg)
    copies = repeated_episodes(arrays["latents"], arrays["episode"])
    meta["repeated_episodes"] = copies
    write_dataset(target, arrays, jpegs, meta, overwrite=cfg.overwrite)
    RunDir(cfg.out).forget_settings()  # a new dataset: its split and K are not decided yet
    n_eps = len(np.unique(arrays["episode"]))
    warn = (f"\nwarning  {copies} of {n_eps} episodes are copies of an earlier one (the env replays "
            f"the same episode from every seed: held-out states will copy training states, and "
            f"fidelity on them is not held-out fidelity)" if copies else "")
    return (summarize(load_dataset(target)) + warn
            + f"\ncollected in {wall:.1f} s ({cfg.steps / wall:,.0f} steps/s)")


def dataset_meta(adapter, disc: Discretizer, arrays: dict[str, np.ndarray], cfg: CollectConfig) -> dict:
    counts = np.bincount(arrays["labels"], minlength=disc.n_classes)
    return {
        "env_id": adapter.env_id,
        "policy": {"source": str(cfg.policy), "algo": adapter.algo,
                   "wrappers": adapter.wrappers.to_dict(),
                   "normalized_obs": adapter.normalizer is not None,
                   # how the head output becomes the action, and what reloads the same policy
                   "transform": adapter.split.transform.to_dict(),
                   "head": getattr(adapter, "head_name", None),
                   "env": cfg.env,
                   "batchnorm_train": bool(getattr(adapter, "batchnorm_train", False)),
                   "output_index": getattr(adapter, "output_index", None)},
        "seed": cfg.seed,
        "n_envs": cfg.n_envs,
        "latent_dim": int(adapter.latent_dim),
        "n_outputs": int(adapter.n_outputs),
        "action_space": str(adapter.action_space),
        "discretizer": {"kind": disc.kind, "n_classes": disc.n_classes,
                        "class_names": list(disc.class_names), "control": list(disc.control),
                        "sign": list(disc.sign)},
        "class_counts": [int(c) for c in counts],
        "missing_classes": [disc.class_names[c] for c in np.flatnonzero(counts == 0)],
        "frame_size": cfg.frame_size if cfg.frames else 0,
        "threads": threads_in_force(),
    }


#: Dimensions of the arrays with a fixed number of them (actions and obs vary with the space).
NDIM = {"latents": 2, "outputs": 2, "labels": 1, "rewards": 1, "dones": 1, "episode": 1,
        "step": 1, "head_W": 2, "head_b": 1}
#: Arrays that must hold finite values (NaN or inf latents make every stage meaningless).
FINITE = ("latents", "outputs", "actions", "rewards", "head_W", "head_b")


def _load_array(path: Path, name: str, spec: dict, mmap: bool = False) -> np.ndarray:
    if not isinstance(spec, dict) or not isinstance(spec.get("file"), str):
        raise DatasetError(f"dataset {path}: the manifest's entry for array {name!r} is not "
                           "{file, shape, dtype}")
    f = path / spec["file"]
    if not f.exists():
        raise DatasetError(f"dataset {path}: array file {spec['file']} is missing")
    try:
        arr = np.load(f, allow_pickle=False, mmap_mode="r" if mmap else None)
    except (ValueError, OSError, EOFError) as e:
        raise DatasetError(f"dataset {path}: {spec['file']} is unreadable or truncated "
                           f"({' '.join(str(e).split())})") from e
    if list(arr.shape) != list(spec.get("shape") or []):
        raise DatasetError(f"dataset {path}: {spec['file']} has shape {list(arr.shape)}, the manifest "
                           f"says {spec.get('shape')}")
    if str(arr.dtype) != spec.get("dtype"):
        raise DatasetError(f"dataset {path}: {spec['file']} has dtype {arr.dtype}, the manifest says "
                           f"{spec.get('dtype')}")
    try:
        check_array(arr, f"dataset {path}: {spec['file']}", NDIM.get(name),
                    finite=name in FINITE)
    except PPAError as e:
        raise DatasetError(str(e)) from e
    return arr


def _check_manifest(mpath: Path, manifest: Any) -> None:
    """Refuse a manifest whose fields are not of the types the readers use."""
    if not isinstance(manifest, dict):
        raise DatasetError(f"{mpath}: expected a JSON object, found {type(manifest).__name__}")
    if manifest.get("schema") != SCHEMA:
        raise DatasetError(f"{mpath}: schema is {manifest.get('schema')!r}, expected {SCHEMA!r}")
    if manifest.get("schema_version") != SCHEMA_VERSION:
        raise DatasetError(f"{mpath}: schema version {manifest.get('schema_version')!r} is not "
                           f"supported (this ppa reads version {SCHEMA_VERSION}); re-run ppa collect")
    d = manifest.get("discretizer")
    fields = {"env_id": isinstance(manifest.get("env_id"), str),
              "n_steps": type(manifest.get("n_steps")) is int,
              "arrays": isinstance(manifest.get("arrays"), dict),
              "policy": isinstance(manifest.get("policy", {}), dict),
              "frames": isinstance(manifest.get("frames", {}), dict),
              "discretizer": isinstance(d, dict) and type(d.get("n_classes")) is int
              and d["n_classes"] >= 1 and isinstance(d.get("class_names"), list)
              and len(d["class_names"]) == d["n_classes"] and isinstance(d.get("kind"), str)
              and isinstance(d.get("control"), list) and isinstance(d.get("sign"), list)}
    bad = [k for k, ok in fields.items() if not ok]
    if bad:
        raise DatasetError(f"{mpath}: field {', '.join(bad)} missing or of the wrong type; re-run "
                           "ppa collect")


def _check_consistent(path: Path, manifest: dict, arrays: dict[str, np.ndarray]) -> None:
    """Labels within the classes, and a head that maps these latents onto these outputs."""
    n_classes = manifest["discretizer"]["n_classes"]
    labels = arrays["labels"]
    if len(labels) and (labels.min() < 0 or labels.max() >= n_classes):
        raise DatasetError(f"dataset {path}: labels.npy holds classes outside 0..{n_classes - 1}")
    d, a = arrays["latents"].shape[1], arrays["outputs"].shape[1]
    W, b = arrays.get("head_W"), arrays.get("head_b")
    if W is not None and W.shape != (a, d):
        raise DatasetError(f"dataset {path}: head_W.npy is {list(W.shape)}, but the latents are "
                           f"{d}-d and the head outputs {a}: expected [{a}, {d}]")
    if b is not None and b.shape != (a,):
        raise DatasetError(f"dataset {path}: head_b.npy is {list(b.shape)}, expected [{a}]")


def require_classes(ds: Dataset, stage: str, rows: np.ndarray | None = None) -> None:
    """Refuse a stage that compares action classes on a dataset whose ``rows`` (all by
    default) hold fewer than two of them."""
    labels = ds.labels if rows is None else ds.labels[rows]
    seen = np.unique(labels)
    if len(seen) < 2:
        names = ", ".join(ds.class_names[int(c)] for c in seen) or "none"
        raise DatasetError(f"dataset {ds.path}: {stage} needs at least two action classes, the "
                           f"dataset's steps show only one ({names}); collect more varied steps")


#: The dataset arrays whose bytes identify a dataset (what discovery reads).
HASHED = ("latents.npy", "labels.npy", "episode.npy", "step.npy", "outputs.npy")


def files_sha256(folder: str | Path, names: tuple[str, ...]) -> str:
    """sha256 over each file of ``folder`` named in ``names``, in that order: its name, then
    its bytes."""
    h = hashlib.sha256()
    for name in names:
        h.update(name.encode())
        h.update((Path(folder) / name).read_bytes())
    return h.hexdigest()


def dataset_sha256(dataset: str | Path) -> str:
    """sha256 over the identifying arrays of a dataset folder, in a fixed order."""
    return files_sha256(dataset, HASHED)


def read_manifest(path: str | Path) -> tuple[Path, dict[str, Any]]:
    """The dataset directory and its validated manifest, reading no array (``n_steps``: its size).

    ``path`` is a dataset directory or a run directory holding ``dataset/``.
    """
    path = Path(path)
    if (path / "dataset" / "manifest.json").exists():
        path = path / "dataset"
    mpath = path / "manifest.json"
    if not mpath.exists():
        raise DatasetError(f"no dataset at {path}: {mpath} does not exist")
    try:
        manifest = json.loads(mpath.read_text())
    except (OSError, UnicodeDecodeError, ValueError) as e:
        raise DatasetError(f"{mpath} is not valid JSON ({' '.join(str(e).split())})") from e
    _check_manifest(mpath, manifest)
    return path, manifest


def load_dataset(path: str | Path, mmap: bool = False) -> Dataset:
    """Load and validate a dataset directory (or a run directory holding ``dataset/``).

    ``mmap``: the arrays are memory-mapped, read from disk only where used (a
    :meth:`Dataset.subset` of a large dataset then costs its rows only; the validation still
    reads each array once).
    """
    path, manifest = read_manifest(path)
    mpath = path / "manifest.json"
    specs = manifest["arrays"]
    missing = [k for k in ARRAYS if k not in specs]
    if missing:
        raise DatasetError(f"{mpath}: arrays {missing} are not listed")
    arrays = {k: _load_array(path, k, s, mmap) for k, s in specs.items()}
    n = manifest["n_steps"]
    for k in list(ARRAYS) + (["obs"] if "obs" in arrays else []):
        if arrays[k].ndim == 0 or arrays[k].shape[0] != n:
            raise DatasetError(f"dataset {path}: {k}.npy has {len(np.atleast_1d(arrays[k]))} rows, "
                               f"expected {n}")
    for k, dtype in ARRAYS.items():
        if str(arrays[k].dtype) != dtype:
            raise DatasetError(f"dataset {path}: {k}.npy has dtype {arrays[k].dtype}, expected {dtype}")
    _check_consistent(path, manifest, arrays)
    frames = None
    if manifest.get("frames", {}).get("count", 0):
        zpath = path / "frames.zip"
        if not zpath.exists():
            raise DatasetError(f"dataset {path}: frames.zip is missing")
        try:
            frames = FrameIndex(zpath)  # kept: the first frame read does not parse it again
            count = len(frames)
        except zipfile.BadZipFile as e:
            raise DatasetError(f"dataset {path}: frames.zip is corrupt ({e})") from e
        if count != manifest["frames"]["count"]:
            raise DatasetError(f"dataset {path}: frames.zip holds {count} frames, expected "
                               f"{manifest['frames']['count']}")
    return Dataset(path=path, manifest=manifest, **{k: arrays[k] for k in ARRAYS},
                   obs=arrays.get("obs"), head_W=arrays.get("head_W"), head_b=arrays.get("head_b"),
                   _frames=frames)


def episode_returns(ds: Dataset) -> np.ndarray:
    """Returns of the episodes that ended inside the dataset."""
    ended = np.unique(ds.episode[ds.dones])
    sums = np.bincount(ds.episode, weights=ds.rewards)
    return sums[ended]


def summarize(ds: Dataset) -> str:
    """A human-readable summary of a dataset."""
    m = ds.manifest
    out = io.StringIO()
    rets = episode_returns(ds)
    print(f"dataset  {ds.path}", file=out)
    print(f"env      {m['env_id']}   policy {m['policy']['source']} ({m['policy']['algo']})", file=out)
    print(f"steps    {len(ds):,} in {int(ds.episode.max()) + 1} episodes "
          f"({len(rets)} complete; return {rets.mean():.2f} ± {rets.std():.2f})" if len(rets) else
          f"steps    {len(ds):,} in {int(ds.episode.max()) + 1} episodes (none complete)", file=out)
    print(f"latent   {m['latent_dim']}-d   head outputs {m['n_outputs']}   seed {m['seed']}", file=out)
    if m["policy"].get("transform"):
        from core.agents.transforms import PostHead

        head = m["policy"].get("head")
        print(f"action   {PostHead.from_dict(m['policy']['transform']).describe()} of the head"
              + (f" {head}" if head else "")
              + ("   BatchNorm on batch statistics" if m["policy"].get("batchnorm_train") else ""),
              file=out)
    print(f"frames   {m['frames']['count']:,}" + (f" (longest side {m['frame_size']} px)" if m['frame_size'] else ""),
          file=out)
    print(f"classes  {m['discretizer']['n_classes']} ({m['discretizer']['kind']} actions)", file=out)
    total = max(1, len(ds))
    for name, c in zip(m["discretizer"]["class_names"], m["class_counts"], strict=True):
        print(f"  {name:<12} {c:>8,}  {100 * c / total:5.1f} %", file=out)
    if m["missing_classes"]:
        print(f"never seen: {', '.join(m['missing_classes'])}", file=out)
    return out.getvalue().rstrip()


"""What a PW-Net is trained on: a run's dataset, split by episode, and its targets."""

from __future__ import annotations

from dataclasses import dataclass
from pathlib import Path

import gymnasium as gym
import numpy as np

from core.data.dataset import Dataset, load_dataset, require_classes
from core.errors import PPAError
from core.pwnet.model import OutputSpec
from core.pwnet.primitives import fixed_weights
from core.rundir import DEFAULT_FILL, RunDir
from core.types import RunSettings


@dataclass
class Task:
    """A dataset seen as a supervised problem: imitate the black box's actions.

    Attributes
    ----------
    ds : Dataset
        The run's dataset.
    run_dir : Path
        The run directory.
    train_rows, held_rows : ndarray of int64
        Dataset rows used for training, and held-out rows (whole episodes) for fidelity.
    low, high : ndarray or None
        Box action bounds (``None`` for discrete actions).
    holdout : float
        The held-out fraction the split was made with (:func:`core.data.split.split_rows`).
    settings : RunSettings or None
        The run's settings the task was loaded with (:meth:`core.rundir.RunDir.resolve`):
        the split, K and the missing-class rule, as recorded by the stage that decided them.
    """

    ds: Dataset
    run_dir: Path
    train_rows: np.ndarray
    held_rows: np.ndarray
    low: np.ndarray | None = None
    high: np.ndarray | None = None
    holdout: float = 0.2
    settings: RunSettings | None = None

    @property
    def kind(self) -> str:
        """``discrete`` or ``box``."""
        return self.ds.discretizer.kind

    @property
    def n_classes(self) -> int:
        """Number of action classes."""
        return self.ds.n_classes

    @property
    def prototypes_per_class(self) -> int:
        """K, as the run recorded it (1 for a task built in memory)."""
        return 1 if self.settings is None else self.settings.prototypes_per_class

    @property
    def fill_missing(self) -> str:
        """The missing-class rule, as the run recorded it (``heuristic`` for a task built in
        memory, or a run that has none recorded and was loaded without a flag)."""
        if self.settings is None or self.settings.fill_missing is None:
            return DEFAULT_FILL
        return self.settings.fill_missing

    def held_out_episodes(self) -> np.ndarray:
        """The episodes of the held-out rows, sorted."""
        return np.unique(self.ds.episode[self.held_rows])

    def record(self, stage: str, fill: bool = False) -> None:
        """Record the task's settings for its run (:meth:`core.rundir.RunDir.record`), so that
        every later stage reads them; a no-op when the run has them already. ``fill``: the
        stage applied the missing-class rule, record it too."""
        if self.settings is not None:
            RunDir(self.run_dir).record(self.settings, stage, self.held_out_episodes(), fill)

    def targets(self, rows: np.ndarray) -> np.ndarray:
        """What PW-Net imitates: the black box's recorded env action (an index, for discrete).

        The recorded action, not ``argmax outputs``: a head wider than the action space
        (QR-DQN's quantiles) or a reordering transform acts by ``argmax g(outputs)``.
        """
        if self.kind == "discrete":
            return self.ds.actions[rows, 0].astype(np.int64)
        return self.ds.actions[rows].astype(np.float32)

    def set_bounds(self, action_space: gym.Space) -> None:
        """Take the box action bounds from the policy's action space (no-op for discrete)."""
        if self.kind == "box":
            self.low = np.asarray(action_space.low, np.float32)
            self.high = np.asarray(action_space.high, np.float32)

    def output_spec(self, labels: np.ndarray) -> OutputSpec:
        """``W'`` for prototypes of the given classes: one-hot rows, or canonical actions."""
        rows = fixed_weights(self.ds.discretizer, self.n_classes, self.ds.actions.shape[1], labels)
        if self.kind == "discrete":
            return OutputSpec("discrete", rows)
        if self.low is None or self.high is None:
            raise PPAError("a continuous-action task needs the policy's action bounds (set_bounds)")
        return OutputSpec("box", rows, self.low, self.high)


def load_task(run_dir: str | Path, holdout: float | None = None,
              action_space: gym.Space | None = None,
              prototypes_per_class: int | None = None, need_classes: bool = True,
              fill_missing: str | None = None) -> Task:
    """Load ``RUN/dataset`` as a :class:`Task` split as the run recorded it.

    Parameters
    ----------
    run_dir : str or Path
    holdout, prototypes_per_class, fill_missing : optional
        The stage's flags: ``None`` reads the run's recorded value (or the default, when no
        stage has decided yet); a value that disagrees with the recorded one is refused
        (:meth:`core.rundir.RunDir.resolve`).
    action_space : gym.Space, optional
        Box action bounds are taken from it.
    need_classes : bool
        Refuse a dataset with fewer than two action classes (every prototype stage compares
        classes; playing the black box or a tree does not).

    Raises
    ------
    PPAError
        No dataset, a flag that disagrees with the recorded settings, or a dataset that no
        longer gives the recorded held-out episodes.
    """
    run_dir = Path(run_dir)
    rd = RunDir(run_dir)
    settings = rd.resolve(holdout, prototypes_per_class, fill_missing)
    ds = load_dataset(run_dir)
    if need_classes:
        require_classes(ds, "a PW-Net (it tells action classes apart)")
    train, held = rd.split(ds, settings)
    task = Task(ds, run_dir, train, held, holdout=settings.holdout, settings=settings)
    if action_space is not None:
        task.set_bounds(action_space)
    return task


def resolve_policy_path(ds: Dataset, policy: str | Path | None = None) -> str:
    """The black box a dataset was collected with (or ``policy``): an existing path or a
    factory spec (``file.py:make``, ``pkg.module:make``), as the manifest records it.

    A policy the manifest names (no ``policy`` given) must be trusted
    (:mod:`core.agents.trust`): shipped, or collected with on this machine, bytes unchanged.
    """
    from core.agents.factory import is_factory_spec
    from core.agents.trust import check_trusted

    if policy is not None:
        spec = str(policy)
    else:
        spec = str(ds.manifest.get("policy", {}).get("source") or "")
        if not spec:
            raise PPAError(f"dataset {ds.path} does not record its policy; pass --policy")
    if not is_factory_spec(spec) and not Path(spec).exists():
        raise PPAError(f"the dataset's policy {spec} does not exist (relative paths are read from "
                       f"the current directory); pass --policy")
    if policy is None:  # named by the run folder, not by the user: load only trusted bytes
        check_trusted(spec, Path(ds.path) / "manifest.json")
    return spec


def load_run_policy(ds: Dataset, policy: str | Path | None = None):
    """Load the run's black box on the dataset's env and check it is the one collected with.

    The env is the one collected on: collect's ``--env`` as the manifest records it, else the
    policy's own, else (a plain module that names none) the manifest's ``env_id``, so no
    ``--env`` is needed again; so are the head, train-mode BatchNorm and tuple element it was
    collected with.
    The reloaded post-head transform must be the recorded one.
    """
    from core.agents.policy import load_policy

    recorded = ds.manifest.get("policy", {})
    own = policy is None or str(policy) == str(recorded.get("source"))
    adapter = load_policy(resolve_policy_path(ds, policy), recorded.get("env") if own else None,
                          recorded.get("head") if own else None,
                          bool(recorded.get("batchnorm_train")) if own else None,
                          fallback_env=ds.env_id,
                          output_index=recorded.get("output_index") if own else None)
    if adapter.env_id != ds.env_id:
        raise PPAError(f"policy {adapter.source} plays {adapter.env_id}, but the dataset {ds.path} "
                       f"was collected on {ds.env_id}")
    if adapter.latent_dim != ds.latents.shape[1]:
        raise PPAError(f"policy {adapter.source} has {adapter.latent_dim}-d latents, the dataset "
                       f"{ds.latents.shape[1]}-d: not the policy it was collected with")
    kind = (recorded.get("transform") or {}).get("kind")
    if kind is not None and adapter.split.transform.kind != kind:
        raise PPAError(f"policy {adapter.source} maps its head output by "
                       f"{adapter.split.transform.kind}, but the dataset {ds.path} was collected "
                       f"with {kind}: not the policy it was collected with")
    return adapter


def load_task_with_policy(run_dir: str | Path, holdout: float | None = None,
                          policy: str | Path | None = None,
                          prototypes_per_class: int | None = None, need_classes: bool = True,
                          fill_missing: str | None = None):
    """``(task, adapter)``: the run's task (:func:`load_task`) with the box bounds of its
    (trusted) black box."""
    task = load_task(run_dir, holdout, None, prototypes_per_class, need_classes, fill_missing)
    adapter = load_run_policy(task.ds, policy)
    task.set_bounds(adapter.action_space)
    return task, adapter

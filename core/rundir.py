"""A run directory: the one place that knows its layout and what each stage recorded.

Layout::

    RUN/dataset/            ppa collect           core.data.dataset format
    RUN/settings.json       the first stage that decides them: the split and K (below)
    RUN/discovery/          ppa discover          core.discovery.run
    RUN/pwnet/<source>/     ppa pwnet             pwnet.pt, pwnet.json, prototypes.json
    RUN/eval/<method>.json  ppa evaluate          (and quality.json: ppa quality)
    RUN/ablate/<param>/     ppa ablate
    RUN/cache/              the viewer's projections

**One truth per setting.** The split (held-out fraction, its rule and the held-out episodes)
and K (prototypes per class) are decided once, by the first stage that needs them (usually
``ppa discover``), and written to ``RUN/settings.json``. The missing-class rule
(``--fill-missing``, :mod:`core.pwnet.prototypes`) is decided by the first stage that applies
one (``ppa pwnet``, ``ppa evaluate`` of a prototype method, ``ppa quality``, ``ppa ablate``)
and added to the same file, the split and K unchanged. Every later stage reads them: its
``--holdout`` / ``--prototypes-per-class`` / ``--fill-missing`` flag may be left out (the
recorded value is used), repeat the recorded value, or be refused with
:class:`~core.errors.PPAError` naming both values. A run whose settings predate this file
takes them from ``discovery/config.json`` (which recorded ``holdout`` and
``prototypes_per_class``); a ``settings.json`` without ``fill_missing`` (written before the
rule was a run setting) has no rule recorded yet.

``ppa collect`` writing a new dataset into a run removes ``settings.json``: the decisions
were about the old dataset.
"""

from __future__ import annotations

import dataclasses
import json
from pathlib import Path
from typing import Any

import numpy as np

from core.errors import PPAError
from core.io import atomic_write_json
from core.types import RunSettings

SETTINGS_FILE = "settings.json"
SCHEMA = "ppa-run-settings"
#: The held-out fraction a run gets when no stage has decided one (every 5th episode).
DEFAULT_HOLDOUT = 0.2
#: Prototypes per class when no stage has decided (the paper's main results).
DEFAULT_PROTOTYPES_PER_CLASS = 1
SPLIT_RULE = "every round(1/holdout)-th episode held out (core.data.split.split_rows)"
#: Missing-class rules (:mod:`core.pwnet.prototypes`): a class a source gives no prototype
#: keeps none, or gets the heuristic source's prototype.
FILL_MISSING = ("none", "heuristic")
#: The missing-class rule a run gets when no stage has applied one.
DEFAULT_FILL = "heuristic"


def check_fill(fill: str | None) -> str | None:
    """``fill`` if it is a known missing-class rule or ``None`` (not given), else a
    :class:`PPAError` naming the choices."""
    if fill is not None and fill not in FILL_MISSING:
        raise PPAError(f"unknown --fill-missing {fill!r}; choose one of {', '.join(FILL_MISSING)} "
                       f"(none: a class without a prototype keeps none; heuristic: it gets the "
                       f"heuristic source's prototype)")
    return fill


class RunDir:
    """The paths of one run directory and the settings its stages recorded.

    Parameters
    ----------
    root : str or Path
        The run directory (``runs/LunarLander-v3``).
    """

    def __init__(self, root: str | Path) -> None:
        self.root = Path(root)

    def __repr__(self) -> str:
        return f"RunDir({str(self.root)!r})"

    # -- layout ------------------------------------------------------------------------------
    @property
    def dataset(self) -> Path:
        """``RUN/dataset`` (written by ``ppa collect``)."""
        return self.root / "dataset"

    @property
    def discovery(self) -> Path:
        """``RUN/discovery`` (written by ``ppa discover``)."""
        return self.root / "discovery"

    def pwnet(self, source: str) -> Path:
        """``RUN/pwnet/<source>`` (written by ``ppa pwnet --prototypes SOURCE``)."""
        return self.root / "pwnet" / source

    @property
    def eval(self) -> Path:
        """``RUN/eval`` (written by ``ppa evaluate`` and ``ppa quality``)."""
        return self.root / "eval"

    def eval_file(self, method: str) -> Path:
        """``RUN/eval/<method>.json``."""
        return self.eval / f"{method}.json"

    @property
    def ablate(self) -> Path:
        """``RUN/ablate`` (written by ``ppa ablate``)."""
        return self.root / "ablate"

    @property
    def cache(self) -> Path:
        """``RUN/cache`` (the viewer's projections)."""
        return self.root / "cache"

    @property
    def settings_path(self) -> Path:
        """``RUN/settings.json``: the split, K and the missing-class rule, as the stages that
        decided them wrote them."""
        return self.root / SETTINGS_FILE

    # -- recorded settings -----------------------------------------------------------------
    def recorded(self) -> RunSettings | None:
        """The settings a stage recorded for this run, or ``None`` when none has.

        Read from ``RUN/settings.json``, else (a run from before that file) from what
        ``ppa discover`` recorded in ``discovery/config.json``.

        Raises
        ------
        PPAError
            ``settings.json`` exists but is not a settings document.
        """
        path = self.settings_path
        if path.exists():
            try:
                doc = json.loads(path.read_text())
            except (OSError, UnicodeDecodeError, json.JSONDecodeError) as e:
                raise PPAError(f"{path}: cannot read the run's settings ({e})") from e
            try:
                rec = RunSettings.from_dict(doc, path)
            except (KeyError, TypeError, ValueError) as e:
                raise PPAError(f"{path}: expected a {SCHEMA} document with holdout and "
                               f"prototypes_per_class, found {str(doc)[:80]}") from e
            if rec.fill_missing is not None and rec.fill_missing not in FILL_MISSING:
                raise PPAError(f"{path}: fill_missing {rec.fill_missing!r} is not a missing-class "
                               f"rule; expected one of {', '.join(FILL_MISSING)}")
            return rec
        return self._legacy()

    def _legacy(self) -> RunSettings | None:
        path = self.discovery / "config.json"
        manifest = self.dataset / "manifest.json"
        try:  # a discovery older than the dataset was made from another one: it decides nothing
            if manifest.exists() and path.stat().st_mtime < manifest.stat().st_mtime:
                return None
        except OSError:
            return None
        try:
            doc = json.loads(path.read_text())
        except (OSError, UnicodeDecodeError, json.JSONDecodeError):
            return None
        if not isinstance(doc, dict) or doc.get("holdout") is None:
            return None
        k = (doc.get("config") or {}).get("prototypes_per_class", DEFAULT_PROTOTYPES_PER_CLASS)
        by = {"holdout": "ppa discover", "prototypes_per_class": "ppa discover"}
        return RunSettings(float(doc["holdout"]), int(k), None, by, path)

    def resolve(self, holdout: float | None = None, prototypes_per_class: int | None = None,
                fill_missing: str | None = None) -> RunSettings:
        """The run's settings with the given flags applied; refuses a flag that disagrees.

        Parameters
        ----------
        holdout, prototypes_per_class, fill_missing :
            The stage's flags (``None``: not given). A value no stage has recorded yet is
            this stage's decision (``None``: the default, 0.2, 1 and ``heuristic``); a
            recorded value wins, and a flag that differs from it is refused.

        Returns
        -------
        RunSettings
            Every setting decided (``fill_missing`` too: the recorded rule, else the flag's,
            else the default; :meth:`record` writes it only for a stage that applied it).

        Raises
        ------
        PPAError
            A flag disagrees with the recorded value (the message names both), or a value is
            out of range.
        """
        if holdout is not None and not 0 <= holdout < 1:
            raise PPAError(f"--holdout must lie in [0, 1), got {holdout}")
        if prototypes_per_class is not None and prototypes_per_class < 1:
            raise PPAError(f"--prototypes-per-class must be at least 1, got {prototypes_per_class}")
        check_fill(fill_missing)
        rec = self.recorded()
        if rec is None:
            return RunSettings(DEFAULT_HOLDOUT if holdout is None else float(holdout),
                               (DEFAULT_PROTOTYPES_PER_CLASS if prototypes_per_class is None
                                else int(prototypes_per_class)), None, {}, None,
                               fill_missing or DEFAULT_FILL)
        for flag, given, have in (("holdout", holdout, rec.holdout),
                                  ("prototypes-per-class", prototypes_per_class,
                                   rec.prototypes_per_class),
                                  ("fill-missing", fill_missing, rec.fill_missing)):
            if given is not None and have is not None and given != have:
                by = rec.recorded_by.get(flag.replace("-", "_"), "an earlier stage")
                raise PPAError(
                    f"--{flag} {given} disagrees with this run's recorded {flag} {have} "
                    f"({by}, {rec.source}): leave --{flag} out to use it, or start a new run")
        if rec.fill_missing is not None:
            return rec
        return dataclasses.replace(rec, fill_missing=fill_missing or DEFAULT_FILL)

    def record(self, settings: RunSettings, stage: str, held_out_episodes: np.ndarray,
               fill: bool = False) -> None:
        """Write ``settings`` to ``RUN/settings.json`` unless the run has them already.

        Parameters
        ----------
        settings : RunSettings
            What :meth:`resolve` returned (so it agrees with anything recorded).
        stage : str
            Who decides (``"ppa discover"``), kept beside each value.
        held_out_episodes : ndarray of int
            The episodes the split holds out, kept so that a later reader can tell when the
            dataset was replaced under the recorded split.
        fill : bool
            The stage applied ``settings.fill_missing``: record it too, if no stage has (added
            to an existing file, the split and K as they are).

        Raises
        ------
        PPAError
            Another stage recorded different settings meanwhile.
        """
        rule = settings.fill_missing if fill else None
        have = self.recorded()
        if have is not None and have.source == self.settings_path:
            if (have.holdout, have.prototypes_per_class) != (settings.holdout,
                                                             settings.prototypes_per_class):
                raise PPAError(f"{self.settings_path} was recorded meanwhile with holdout "
                               f"{have.holdout}, K {have.prototypes_per_class}; this {stage} used "
                               f"holdout {settings.holdout}, K {settings.prototypes_per_class}")
            if rule is None or have.fill_missing == rule:
                return
            if have.fill_missing is not None:
                raise PPAError(f"{self.settings_path} was recorded meanwhile with fill-missing "
                               f"{have.fill_missing}; this {stage} used {rule}")
            doc = json.loads(self.settings_path.read_text())  # read by recorded(): a settings doc
            doc["fill_missing"] = rule
            doc["recorded_by"] = {**(doc.get("recorded_by") or {}), "fill_missing": stage}
            atomic_write_json(self.settings_path, doc)
            return
        by = {"holdout": stage, "prototypes_per_class": stage, **(
            have.recorded_by if have is not None else {})}
        doc = {"schema": SCHEMA, "schema_version": 1,
               "split": {"holdout": settings.holdout, "rule": SPLIT_RULE,
                         "held_out_episodes": [int(e) for e in held_out_episodes]},
               "prototypes_per_class": settings.prototypes_per_class, "recorded_by": by}
        if rule is not None:
            doc["fill_missing"] = rule
            by["fill_missing"] = stage
        self.root.mkdir(parents=True, exist_ok=True)
        atomic_write_json(self.settings_path, doc)

    def forget_settings(self) -> None:
        """Remove ``RUN/settings.json`` (a new dataset was written: nothing is decided yet)."""
        self.settings_path.unlink(missing_ok=True)

    def split(self, ds: Any, settings: RunSettings) -> tuple[np.ndarray, np.ndarray]:
        """``(train_rows, held_rows)`` of the dataset under ``settings``
        (:func:`core.data.split.split_rows`), checked against the recorded held-out episodes.

        Raises
        ------
        PPAError
            The dataset was replaced after the split was recorded.
        """
        from core.data.split import split_rows

        train, held = split_rows(ds, settings.holdout)
        want = settings.held_out_episodes
        have = [int(e) for e in np.unique(ds.episode[held])]
        if want is not None and list(want) != have:
            raise PPAError(f"{settings.source} holds out episodes {_short(want)}, but the dataset "
                           f"{self.dataset} splits into held-out episodes {_short(have)} at "
                           f"holdout {settings.holdout}: the dataset was replaced after the split "
                           f"was recorded; start a new run")
        return train, held


def _short(eps: Any) -> str:
    eps = list(eps)
    return str(eps) if len(eps) <= 8 else f"[{', '.join(map(str, eps[:8]))}, ... ({len(eps)})]"

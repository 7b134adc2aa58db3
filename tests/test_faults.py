"""A bad file in a run folder gives one line and exit 2, never a traceback, and writes nothing.

A table of corruptions of the files a run holds (truncated, wrong dtype, wrong shape, NaN and
inf, an object array, the wrong JSON type, one class, a head that does not fit the latents) ×
the commands that read a run; each case corrupts a private copy of a small real Acrobot run
(with its discovery) and compares the run's file tree before and after.
"""

from __future__ import annotations

import hashlib
import json
import shutil
from collections.abc import Callable
from pathlib import Path

import numpy as np
import pytest

from ppa_viewer.cli import main


def _tree(run: Path) -> dict[str, str]:
    return {str(p.relative_to(run)): hashlib.sha256(p.read_bytes()).hexdigest()
            for p in sorted(run.rglob("*")) if p.is_file()}


def _truncate(path: Path) -> None:
    data = path.read_bytes()
    path.write_bytes(data[: max(1, len(data) // 2)])


def _json(value) -> Callable[[Path], None]:
    return lambda path: path.write_text(json.dumps(value))


def _rewrite(name: str, make: Callable[[np.ndarray], np.ndarray]) -> Callable[[Path], None]:
    """Replace dataset array ``name`` by ``make(old)`` and record it in the manifest, so that
    only the values are wrong (the manifest agrees with the file)."""

    def corrupt(run: Path) -> None:
        path = run / "dataset" / f"{name}.npy"
        arr = make(np.load(path))
        np.save(path, arr, allow_pickle=arr.dtype == object)
        mpath = run / "dataset" / "manifest.json"
        m = json.loads(mpath.read_text())
        m["arrays"][name].update(shape=list(arr.shape), dtype=str(arr.dtype))
        mpath.write_text(json.dumps(m))

    corrupt.whole_run = True
    return corrupt


def _with(value: float) -> Callable[[np.ndarray], np.ndarray]:
    def make(a: np.ndarray) -> np.ndarray:
        a = a.copy()
        a.flat[len(a.flat) // 2] = value
        return a
    return make


def _objects(a: np.ndarray) -> np.ndarray:
    out = np.empty(a.shape, dtype=object)
    out[...] = 0
    return out


def _embedding(make: Callable[[np.ndarray], np.ndarray]) -> Callable[[Path], None]:
    def corrupt(path: Path) -> None:
        arr = make(np.load(path))
        np.save(path, arr, allow_pickle=arr.dtype == object)
    return corrupt


# (id, file in the run, corruption: of that file, or of the whole run when marked whole_run)
CORRUPTIONS = [
    ("manifest-list", "dataset/manifest.json", _json([1, 2, 3])),
    ("manifest-truncated", "dataset/manifest.json", _truncate),
    ("manifest-arrays-int", "dataset/manifest.json",
     lambda p: p.write_text(json.dumps({**json.loads(p.read_text()), "arrays": 5}))),
    ("manifest-discretizer-str", "dataset/manifest.json",
     lambda p: p.write_text(json.dumps({**json.loads(p.read_text()), "discretizer": "x"}))),
    ("latents-truncated", "dataset/latents.npy", _truncate),
    ("latents-nan", "dataset/latents.npy", _rewrite("latents", _with(np.nan))),
    ("latents-inf", "dataset/latents.npy", _rewrite("latents", _with(np.inf))),
    ("latents-float64", "dataset/latents.npy", _rewrite("latents", lambda a: a.astype(np.float64))),
    ("latents-1d", "dataset/latents.npy", _rewrite("latents", lambda a: a[:, 0].copy())),
    ("latents-objects", "dataset/latents.npy", _rewrite("latents", _objects)),
    ("outputs-nan", "dataset/outputs.npy", _rewrite("outputs", _with(np.nan))),
    ("labels-float", "dataset/labels.npy", _rewrite("labels", lambda a: a.astype(np.float32))),
    ("labels-one-class", "dataset/labels.npy", _rewrite("labels", np.zeros_like)),
    ("labels-out-of-range", "dataset/labels.npy", _rewrite("labels", lambda a: a + 7)),
    ("head-wider-than-latents", "dataset/head_W.npy",
     _rewrite("head_W", lambda W: np.concatenate([W, W], axis=1))),
    ("embedding-truncated", "discovery/embedding.npy", _truncate),
    ("embedding-objects", "discovery/embedding.npy", _embedding(_objects)),
    ("embedding-nan", "discovery/embedding.npy", _embedding(_with(np.nan))),
    ("embedding-int", "discovery/embedding.npy", _embedding(lambda a: a.astype(np.int64))),
    ("embedding-1d", "discovery/embedding.npy", _embedding(lambda a: a[:, 0].copy())),
    ("discovery-config-list", "discovery/config.json", _json([1, 2, 3])),
    ("discovery-config-truncated", "discovery/config.json", _truncate),
    ("prototypes-list", "discovery/prototypes.json", _json([1, 2, 3])),
    ("prototypes-truncated", "discovery/prototypes.json", _truncate),
    ("settings-list", "settings.json", _json([1])),
]

FAST = ["--threads", "1"]
COMMANDS = {
    "info": ["info", "{run}"],
    "discover": ["discover", "{run}", "--epochs", "1", "--no-progress", *FAST],
    "pwnet": ["pwnet", "{run}", "--prototypes", "ppa", "--epochs", "1", *FAST],
    "evaluate": ["evaluate", "{run}", "--method", "ppa", "--trainings", "1", "--episodes", "1",
                 "--parallel-episodes", "1", "--epochs", "1", "--no-progress", *FAST],
    "quality": ["quality", "{run}", "--sources", "ppa", "--epochs", "1", "--stability-seeds", "1",
                *FAST],
    "trust": ["trust", "{run}", "--seeds", "1", "--pwnet-epochs", "1", *FAST],
}
#: What each command does not read (it makes it, or never looks at it), and the corruptions
#: it may accept (info describes a one-class dataset: it compares no classes).
EMBEDDING = "discovery/embedding.npy"  # quality's alone
NOT_READ = {"discover": ("discovery/",), "info": ("settings.json", EMBEDDING),
            "pwnet": (EMBEDDING,), "evaluate": (EMBEDDING,), "trust": (EMBEDDING,)}
ACCEPTED = {"info": ("labels-one-class",)}


def _cases():
    for command in COMMANDS:
        for cid, target, corrupt in CORRUPTIONS:
            if target.startswith(NOT_READ.get(command, ())) or cid in ACCEPTED.get(command, ()):
                continue
            yield pytest.param(command, target, corrupt, id=f"{command}-{cid}")


@pytest.fixture(scope="module")
def base(acro_discovered, tmp_path_factory) -> Path:
    run = Path(shutil.copytree(acro_discovered, tmp_path_factory.mktemp("faults") / "run"))
    settings = run / "settings.json"
    if not settings.exists():  # a settings document to corrupt
        assert main(["discover", str(run), "--epochs", "1", "--no-progress"]) == 0
    assert settings.exists()
    return run


@pytest.mark.slow  # ~120 cases, 20 s with the Acrobot run
@pytest.mark.parametrize("command,target,corrupt", list(_cases()))
def test_a_bad_file_is_one_line_and_exit_2(base, tmp_path, capsys, command, target, corrupt):
    run = Path(shutil.copytree(base, tmp_path / "run"))
    corrupt(run if getattr(corrupt, "whole_run", False) else run / target)
    before = _tree(run)
    capsys.readouterr()
    code = main([a.format(run=run) for a in COMMANDS[command]])
    err = capsys.readouterr().err
    assert code == 2, f"exit {code}; stderr: {err}"
    assert len(err.strip().splitlines()) == 1, err
    assert "Traceback" not in err
    assert _tree(run) == before, "the command wrote into the run"

"""Human-curated prototypes: a person's picks stored as the run's prototype set and trained on."""

from __future__ import annotations

import json
from pathlib import Path

import numpy as np
import pytest

from core.errors import PPAError
from core.pwnet.sources import human
from core.pwnet.task import load_task
from ppa_viewer.cli import main

from ..conftest import private_copy


@pytest.fixture
def run(acro_master, tmp_path) -> Path:
    return private_copy(acro_master, tmp_path)


def _picks(task, per_class=1, offset=3):
    lab = task.ds.labels[task.train_rows]
    return [int(task.train_rows[np.flatnonzero(lab == c)[offset + k]])
            for c in np.unique(lab) for k in range(per_class)]


def test_saved_picks_are_the_source_and_train_a_pwnet(run: Path) -> None:
    task = load_task(run)
    picks = _picks(task)
    path = human.save_curated(task, picks, "A. Curator", note="picked by eye")
    doc = json.loads(path.read_text())
    assert doc["schema"] == "ppa-prototype-set" and doc["source"] == "human"
    assert doc["curation"]["curator"] == "A. Curator" and doc["curation"]["picked"] == len(picks)
    assert sorted(r["index"] for r in doc["prototypes"]) == sorted(picks)
    got = human.select(task)
    assert sorted(got.indices.tolist()) == sorted(picks)
    assert main(["pwnet", str(run), "--prototypes", "human", "--epochs", "1"]) == 0
    after = json.loads(path.read_text())  # rewritten by ppa pwnet: same picks, curation kept
    assert sorted(r["index"] for r in after["prototypes"] if not r["filled"]) == sorted(picks)
    assert human.curation_of(path)["curator"] == "A. Curator"
    assert sorted(human.select(load_task(run)).indices.tolist()) == sorted(picks)


def test_a_partial_set_is_filled_like_every_source(run: Path) -> None:
    task = load_task(run)
    one = _picks(task)[:1]
    human.save_curated(task, one, "B")
    assert main(["pwnet", str(run), "--prototypes", "human", "--epochs", "1"]) == 0
    doc = json.loads((run / "pwnet" / "human" / "prototypes.json").read_text())
    assert [r["index"] for r in doc["prototypes"] if not r["filled"]] == one
    assert len(doc["classes"]["filled"]) == task.n_classes - 1


def test_bad_picks_are_refused(run: Path) -> None:
    task = load_task(run)
    held = int(task.held_rows[0])
    with pytest.raises(PPAError, match=r"is a held-out state; prototypes are training states"):
        human.save_curated(task, [held], "C")
    two = _picks(task, per_class=2)
    with pytest.raises(PPAError, match=r"more prototypes than the run's K = 1"):
        human.save_curated(task, two, "C")
    with pytest.raises(PPAError, match="outside the dataset"):
        human.save_curated(task, [10**7], "C")
    with pytest.raises(PPAError, match="needs the curator's name"):
        human.save_curated(task, _picks(task), " ")
    with pytest.raises(PPAError, match="has no human-curated set"):
        human.select(task)
    assert not (run / "pwnet" / "human").exists()  # nothing half-written

"""core.bench.tables_check: the tables' discovery is recognised whatever its refit's wall time."""

from __future__ import annotations

import json
import shutil
from pathlib import Path

import pytest

from core.bench.tables_check import check_discovery
from core.errors import PPAError

DOCS = Path(__file__).resolve().parents[2] / "docs" / "runs" / "CarRacing-v3"


@pytest.fixture
def run(tmp_path):
    (tmp_path / "discovery").mkdir()
    for name in ("config.json", "prototypes.json"):
        shutil.copy(DOCS / "discovery" / name, tmp_path / "discovery" / name)
    return tmp_path


def _edit(path: Path, **changes):
    doc = json.loads(path.read_text())
    doc.update(changes)
    path.write_text(json.dumps(doc))


def test_the_tables_discovery_passes(run):
    check_discovery(run, DOCS)


def test_a_refit_that_only_took_longer_passes(run):
    _edit(run / "discovery" / "config.json", wall_time_s=12345.6)
    check_discovery(run, DOCS)


def test_another_setting_is_refused(run):
    cfg = json.loads((run / "discovery" / "config.json").read_text())
    _edit(run / "discovery" / "config.json", config={**cfg["config"], "seed": 1})
    with pytest.raises(PPAError, match="config.json differs.*not the tables' discovery"):
        check_discovery(run, DOCS)


def test_other_prototypes_are_refused(run):
    path = run / "discovery" / "prototypes.json"
    recs = json.loads(path.read_text())
    recs[0]["index"] += 1
    path.write_text(json.dumps(recs))
    with pytest.raises(PPAError, match="prototypes.json differs"):
        check_discovery(run, DOCS)


def test_an_unreadable_config_is_one_clear_error(run):
    (run / "discovery" / "config.json").write_text("{not json")
    with pytest.raises(PPAError, match="not a readable discovery config"):
        check_discovery(run, DOCS)

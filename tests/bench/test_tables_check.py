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


def _refit(tmp_path, protos_edit=None):
    r = tmp_path / "refit"
    (r / "discovery").mkdir(parents=True)
    for name in ("config.json", "prototypes.json"):
        shutil.copy(DOCS / "discovery" / name, r / "discovery" / name)
    _edit(r / "discovery" / "config.json", threads={"torch": 7}, wall_time_s=1.0)  # measured only
    for name in ("h_theta.pt", "embedding.npy", "patches.npz", "proxies.npz"):
        (r / "discovery" / name).write_bytes(name.encode())
    if protos_edit:
        path = r / "discovery" / "prototypes.json"
        recs = json.loads(path.read_text())
        protos_edit(recs)
        path.write_text(json.dumps(recs))
    return r


@pytest.fixture
def tables_run(tmp_path, monkeypatch):
    """A run whose dataset the tables record (its sha256 patched in) and a copy of the tables."""
    import core.bench.tables_check as tc

    run = tmp_path / "run"
    (run / "discovery").mkdir(parents=True)
    monkeypatch.setattr(tc, "check_dataset", lambda r, t: "f" * 64)
    return run


def test_adopt_takes_a_matching_refits_model_files(tables_run, tmp_path):
    from core.bench.tables_check import main

    refit = _refit(tmp_path)
    assert main([str(tables_run), str(DOCS), "--adopt", str(refit)]) == 0
    assert (tables_run / "discovery" / "h_theta.pt").read_bytes() == b"h_theta.pt"
    assert not list((tables_run / "discovery").glob(".*.tmp"))


def test_adopt_refuses_a_refit_with_other_prototypes(tables_run, tmp_path, capsys):
    from core.bench.tables_check import main

    refit = _refit(tmp_path, protos_edit=lambda recs: recs[0].update(index=recs[0]["index"] + 1))
    assert main([str(tables_run), str(DOCS), "--adopt", str(refit)]) == 1
    assert "prototypes.json differs" in capsys.readouterr().err
    assert not (tables_run / "discovery" / "h_theta.pt").exists()

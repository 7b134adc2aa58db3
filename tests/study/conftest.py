"""Fixtures of the study tests."""

from __future__ import annotations

from pathlib import Path

import pytest

from tests.study.study_helpers import make_policy, make_run, make_synthetic_study


@pytest.fixture(autouse=True)
def _known_assignment(monkeypatch):
    """Every study database of a test assigns groups by one known schedule (servers started
    as subprocesses inherit it), so no test depends on a random draw: seed 1152722's permuted
    blocks alternate prototype, blackbox, ... for the first 24 participants and hold one of
    each in every pair up to 64 (tests count on groups of equal size)."""
    from core.study.assignment import SEED_ENV

    monkeypatch.setenv(SEED_ENV, "1152722")


@pytest.fixture
def synthetic_study(tmp_path: Path) -> Path:
    return make_synthetic_study(tmp_path / "study")


@pytest.fixture(scope="session")
def carracing_run(tmp_path_factory) -> tuple[Path, Path]:
    """``(policy, run)``: the shipped CarRacing policy (or an untrained one) and a tiny run."""
    base = tmp_path_factory.mktemp("carracing")
    policy = make_policy(base / "policy")
    return policy, make_run(base / "run", policy)

"""Fixtures for every test: torch on one thread (the project's --threads default), and a
trust store of policies (core.agents.trust) of the test session's own, not the user's."""

from __future__ import annotations

import os

import pytest
import torch


@pytest.fixture(autouse=True, scope="session")
def _session_trust_store(tmp_path_factory):
    """Policies trusted by this session's ``ppa collect`` calls (subprocesses inherit it)."""
    old = os.environ.get("PPA_TRUST_FILE")
    os.environ["PPA_TRUST_FILE"] = str(tmp_path_factory.mktemp("trust") / "trusted.json")
    yield
    if old is None:
        os.environ.pop("PPA_TRUST_FILE", None)
    else:
        os.environ["PPA_TRUST_FILE"] = old


@pytest.fixture(autouse=True)
def _one_thread():
    """Run each test with one torch thread, restoring the setting after it."""
    threads = torch.get_num_threads()
    torch.set_num_threads(1)
    yield
    torch.set_num_threads(threads)

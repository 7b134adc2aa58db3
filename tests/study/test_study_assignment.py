"""Seeded permuted-block randomisation of the groups, recorded with the study."""

from __future__ import annotations

import numpy as np
import pytest

from core.study.assignment import BLOCK_PER_GROUP, block_group
from core.study.storage import Storage

GROUPS = ("prototype", "blackbox")


def naive_schedule(n: int, groups, seed: int) -> list[str]:
    """From the definition: block b is a random order of BLOCK_PER_GROUP copies of each group."""
    out: list[str] = []
    b = 0
    while len(out) < n:
        block = [g for g in groups for _ in range(BLOCK_PER_GROUP)]
        order = np.random.default_rng([seed, b]).permutation(len(block))
        out += [block[i] for i in order]
        b += 1
    return out[:n]


@pytest.mark.parametrize("seed", [0, 7, 12345])
def test_block_group_matches_its_naive_twin_and_balances_every_block(seed) -> None:
    got = [block_group(n, GROUPS, seed) for n in range(40)]
    assert got == naive_schedule(40, GROUPS, seed)
    size = len(GROUPS) * BLOCK_PER_GROUP
    for b in range(0, 40, size):
        assert sorted(got[b:b + size]) == sorted([g for g in GROUPS for _ in range(BLOCK_PER_GROUP)])
    assert got != [block_group(n, GROUPS, seed + 1) for n in range(40)]  # the seed matters


def test_storage_assigns_by_the_schedule_and_records_its_seed(tmp_path) -> None:
    store = Storage(tmp_path / "s.sqlite")
    assert store.assignment()["seed"] is None
    groups = [store.create_participant(f"P{i:03d}", GROUPS, i, "h").group for i in range(12)]
    rec = store.assignment()
    assert rec["seed"] is not None and "permuted blocks" in rec["scheme"]
    assert groups == naive_schedule(12, GROUPS, rec["seed"])
    assert store.create_participant("P000", GROUPS, 0, "h") is None  # taken: nothing changes
    assert store.create_participant("X", ("blackbox",), 0, "h").group == "blackbox"  # forced
    assert store.seed_assignment(99) == rec["seed"]  # a seed in force is kept


def test_a_fixed_seed_gives_a_known_schedule(tmp_path) -> None:
    store = Storage(tmp_path / "s.sqlite")
    assert store.seed_assignment(5) == 5
    got = [store.create_participant(f"P{i}", GROUPS, i, "h").group for i in range(8)]
    assert got == naive_schedule(8, GROUPS, 5) and store.assignment()["seed"] == 5


def test_the_seed_env_fixes_new_studies_and_a_bad_one_is_refused(tmp_path, monkeypatch) -> None:
    from core.errors import PPAError
    from core.study.assignment import SEED_ENV

    monkeypatch.setenv(SEED_ENV, "11")
    store = Storage(tmp_path / "a.sqlite")
    store.create_participant("P1", GROUPS, 0, "h")
    assert store.assignment()["seed"] == 11
    monkeypatch.setenv(SEED_ENV, "eleven")
    with pytest.raises(PPAError, match=r"\$PPA_STUDY_ASSIGNMENT_SEED must be a whole number"):
        Storage(tmp_path / "b.sqlite").create_participant("P1", GROUPS, 0, "h")

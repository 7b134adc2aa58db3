"""Which group a participant joins: seeded permuted-block randomisation (a mixin of
:class:`core.study.storage.Storage`, with the schedule's pure function :func:`block_group`).

The study draws one seed when its first participant consents (or is given one:
:meth:`AssignmentStore.seed_assignment`, ``$PPA_STUDY_ASSIGNMENT_SEED``) and keeps it in the
database's ``meta`` table; the n-th participant to consent, drop-outs and erasures counted,
takes position n of the schedule.
"""

from __future__ import annotations

import os
import secrets
from typing import Any

from core.errors import PPAError

#: Each group appears this many times in a block (2 groups: blocks of 4).
BLOCK_PER_GROUP = 2


#: A fixed assignment seed for every new study database (tests, replications); unset: random.
SEED_ENV = "PPA_STUDY_ASSIGNMENT_SEED"


def new_assignment_seed() -> int:
    """The seed a new study draws for its schedule: ``$PPA_STUDY_ASSIGNMENT_SEED`` when set,
    else random (unpredictable without the database)."""
    fixed = os.environ.get(SEED_ENV, "").strip()
    if fixed:
        try:
            return int(fixed)
        except ValueError:
            raise PPAError(f"${SEED_ENV} must be a whole number, got {fixed!r}") from None
    return secrets.randbits(31)


def block_group(n: int, groups: tuple[str, ...], seed: int) -> str:
    """The group of the ``n``-th participant (0-based) under seeded permuted blocks.

    Block ``b = n // (G * BLOCK_PER_GROUP)`` is a random order of ``BLOCK_PER_GROUP`` copies
    of each of the G groups, drawn with ``default_rng([seed, b])``: every completed block is
    balanced, the schedule is reproducible from the seed, and nobody can predict the next
    assignment without it.
    """
    import numpy as np

    size = len(groups) * BLOCK_PER_GROUP
    block = [g for g in groups for _ in range(BLOCK_PER_GROUP)]
    order = np.random.default_rng([int(seed), n // size]).permutation(size)
    return block[int(order[n % size])]


class AssignmentStore:
    """The study's assignment seed and the group draw (uses the storage's ``transaction``
    and ``_q``)."""

    def _draw_group(self, cur: Any, groups: tuple[str, ...]) -> str:
        """The group of the next participant, inside the transaction ``cur`` that creates it
        (the seed is drawn and stored with the first participant)."""
        if len(groups) == 1:
            return groups[0]
        n = int(cur.execute("SELECT (SELECT COUNT(*) FROM participants) + "
                            "(SELECT COUNT(*) FROM erasures)").fetchone()[0])
        cur.execute(self._q("INSERT INTO meta (key, value) VALUES (?, ?) "
                            "ON CONFLICT (key) DO NOTHING"),
                    ("assignment_seed", str(new_assignment_seed())))
        seed = int(cur.execute(self._q("SELECT value FROM meta WHERE key = ?"),
                               ("assignment_seed",)).fetchone()[0])
        return block_group(n, groups, seed)

    def seed_assignment(self, seed: int) -> int:
        """Fix the study's assignment seed before its first participant (a replication that
        wants a known schedule); returns the seed in force (an existing one is kept)."""
        with self.transaction() as cur:
            cur.execute(self._q("INSERT INTO meta (key, value) VALUES (?, ?) "
                                "ON CONFLICT (key) DO NOTHING"), ("assignment_seed", str(int(seed))))
            return int(cur.execute(self._q("SELECT value FROM meta WHERE key = ?"),
                                   ("assignment_seed",)).fetchone()[0])

    def assignment(self) -> dict[str, Any]:
        """How groups are assigned: the scheme and the study's seed (``None`` before the first
        participant), for the export's record."""
        with self.transaction() as cur:
            row = cur.execute(self._q("SELECT value FROM meta WHERE key = ?"),
                              ("assignment_seed",)).fetchone()
        return {"scheme": f"permuted blocks of {BLOCK_PER_GROUP} per group, in consent order "
                          "(drop-outs counted)", "seed": None if row is None else int(row[0])}

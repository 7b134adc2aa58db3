"""The stable PPA against the trust issue's goal, per env, from the stored results.

The goal (issue #25, item 4) has three parts, each judged per env:

- **stable**: stability overlap ``>= OVERLAP_GOAL`` or z-distance ``<= Z_GOAL`` of the cloud's
  RMS radius, across ppa-stable's seed groups (``docs/quality/<env>.json``,
  ``sources["ppa-stable"]["stability"]``);
- **agrees**: raw-z agreement ``>=`` the heuristic's on the same held-out states;
- **keeps reward**: reward within one SE of the difference of the black box's, or above
  (``z = (r_stable - r_bb) / sqrt(se_stable² + se_bb²) > -1``), both cells at 5 trainings x 30
  episodes (``docs/runs/<env>/eval/{ppa-stable,blackbox}.json``).

and the whole goal is "stable on at least ``ENVS_GOAL`` of the seven envs". A quality JSON counts
only if it is the issue's: the tables' dataset sha256, a clean tree, a ppa-stable source of
the present vote design (:func:`counts`; a reward cell likewise); an env without one is *not
measured*, never a pass or a fail.
Every number here is read from the stored JSONs; nothing is typed in.
"""

from __future__ import annotations

from dataclasses import dataclass
from typing import Any

#: Stability goal: overlap across seed groups at least this ...
OVERLAP_GOAL = 0.8
#: ... or the mean z-distance between groups' prototypes at most this (of the RMS radius).
Z_GOAL = 0.2
#: Envs the stability goal must hold on (of the seven).
ENVS_GOAL = 5


@dataclass(frozen=True)
class GoalRow:
    """One env's stable PPA against the goal (``None``: not measured yet)."""

    env: str
    overlap: float | None
    z_distance: float | None
    agreement: float | None
    heuristic_agreement: float | None
    reward_z: float | None

    @property
    def stable(self) -> bool | None:
        if self.overlap is None or self.z_distance is None:
            return None
        return self.overlap >= OVERLAP_GOAL or self.z_distance <= Z_GOAL

    @property
    def agrees(self) -> bool | None:
        if self.agreement is None or self.heuristic_agreement is None:
            return None
        return self.agreement >= self.heuristic_agreement

    @property
    def keeps_reward(self) -> bool | None:
        return None if self.reward_z is None else self.reward_z > -1.0


def counts(quality: dict[str, Any] | None, ppa_eval: dict[str, Any] | None) -> bool:
    """Whether ``quality`` is the issue's measurement of the stable PPA on the tables' run:
    a ppa-stable source of the present design, a clean tree, and the dataset sha256 the eval's
    trainings record."""
    from core.bench.backlog import dataset_shas
    from core.pwnet.sources.ppa_stable import design, quality_design

    if not quality or "ppa-stable" not in (quality.get("sources") or {}):
        return False
    if quality_design(quality) != design():
        return False  # another vote design's measurement
    sha = (quality.get("dataset") or {}).get("sha256")
    return quality.get("clean_tree") is True and bool(sha) and {sha} == dataset_shas(ppa_eval)


def goal_row(env: str, quality: dict[str, Any] | None, stable: Any, blackbox: Any,
             ppa_eval: dict[str, Any] | None) -> GoalRow:
    """The row of one env. ``stable``/``blackbox``: cells with ``mean``, ``se`` and ``full``
    (:class:`core.bench.results_doc.Cell`) or ``None``; ``ppa_eval``: ``eval/ppa.json``."""
    ov = zd = ag = ah = None
    if counts(quality, ppa_eval):
        src = quality["sources"]
        st = src["ppa-stable"].get("stability") or {}
        ov, zd = st.get("overlap"), st.get("z_distance")
        ag = src["ppa-stable"].get("agreement")
        ah = (src.get("heuristic") or {}).get("agreement")
    from core.bench.results_doc import z  # the tables' own SE of the difference
    from core.pwnet.sources.ppa_stable import design, designs_of

    full = (stable is not None and blackbox is not None and stable.full and blackbox.full
            and designs_of(stable.raw) == {design()})
    rz = z(stable, blackbox) if full else None
    return GoalRow(env, ov, zd, ag, ah, rz)


def _mark(ok: bool | None) -> str:
    return "not measured" if ok is None else ("yes" if ok else "no")


def _short(row: GoalRow) -> str:
    """How far a row misses the stability goal (the nearer of its two criteria)."""
    if row.stable is None or row.stable:
        return ""
    return (f" (short by {OVERLAP_GOAL - row.overlap:.2f} overlap, "
            f"{row.z_distance - Z_GOAL:.2f} z-distance)")


def goal_table(rows: list[GoalRow]) -> str:
    """The Markdown table and its one-line verdict."""
    f3 = lambda x: "–" if x is None else f"{x:.3f}"  # noqa: E731
    out = ["| env | overlap | z-distance / radius | stable? | raw-z agreement (heuristic) | "
           "agrees? | reward vs black box | keeps reward? |",
           "| --- | --- | --- | --- | --- | --- | --- | --- |"]
    for r in rows:
        rz = "–" if r.reward_z is None else (
            "equal" if r.reward_z == 0 else f"{r.reward_z:+.2f} SE")
        out.append(f"| {r.env} | {f3(r.overlap)} | {f3(r.z_distance)} | {_mark(r.stable)}{_short(r)} "
                   f"| {f3(r.agreement)} ({f3(r.heuristic_agreement)}) | {_mark(r.agrees)} | {rz} "
                   f"| {_mark(r.keeps_reward)} |")
    measured = [r for r in rows if r.stable is not None]
    stable = [r for r in measured if r.stable]
    left = len(rows) - len(measured)
    verdict = (f"Stable on {len(stable)} of the {len(measured)} envs measured so far"
               f"{f' ({left} not yet measured)' if left else ''}; the goal is {ENVS_GOAL} of "
               f"{len(rows)}: ")
    if len(stable) >= ENVS_GOAL:
        verdict += "met."
    elif len(stable) + left >= ENVS_GOAL:
        verdict += "not decided yet."
    else:
        verdict += "missed."
    both = [r for r in measured if r.agrees is not None]
    verdict += (f" Agreement at least the heuristic's on {sum(bool(r.agrees) for r in both)} of "
                f"{len(both)}; reward within one SE of the black box or above on "
                f"{sum(bool(r.keeps_reward) for r in rows if r.keeps_reward is not None)} of "
                f"{sum(r.keeps_reward is not None for r in rows)} at 5 × 30.")
    return "\n".join(out) + "\n\n" + verdict


def goal_summary(rows: list[GoalRow]) -> str:
    """One sentence for the README: on how many envs the stable PPA is stable, of those
    measured, against the goal."""
    from core.pwnet.sources.ppa_stable import design

    measured = [r for r in rows if r.stable is not None]
    stable = [r.env for r in measured if r.stable]
    return (f"The stable PPA (a {design().replace('x', ' × ')} vote over discovery seeds, beyond "
            f"the paper) grounds the same states across its seed groups on {len(stable)} of the "
            f"{len(measured)} envs measured so far (goal: {ENVS_GOAL} of {len(rows)}; "
            "docs/results.md, \"The stable PPA against its goal\").")

"""Configs of ``ppa study analyze`` and ``ppa study simulate`` (parsed by tyro)."""

from __future__ import annotations

from dataclasses import dataclass
from pathlib import Path
from typing import Annotated

import tyro


@dataclass
class StudyAnalyzeConfig:
    """Analyse a study's answers with participants as the unit: (A) the group x ID/OOD
    interaction of safety ratings (Welch on per-participant differences and a mixed model),
    (B) PPA vs PW-Net heuristic prototype ratings, paired per participant; confidence too; and
    the order effect (per-participant slopes of the ratings on page position)."""

    export: Annotated[Path, tyro.conf.Positional, tyro.conf.arg(metavar="EXPORT")]
    """The answers: a CSV of `ppa study export` or `ppa study simulate` (or a folder holding
    responses.csv), the export's JSON, or a STUDY directory (its database is read)."""
    out: Path | None = None
    """Output folder (analysis.json, analysis.csv, participants.csv, PNGs); default
    EXPORT/analysis for a folder, else an `analysis` folder beside the file."""
    db: str = ""
    """Database when EXPORT is a STUDY directory (as for serve)."""
    exclude: bool = True
    """Leave out incomplete participants, those who failed the attention check, speeders and
    straight-liners (the output says how many and why)."""
    speeder_fraction: float | None = None
    """A speeder finished in under this fraction of the median active time of those who
    finished (:mod:`core.study.quality`); 0: nobody is. Default: the export's own, from the
    study config's [quality] (else 0.5); a value that disagrees with it is refused."""
    straight_line_share: float | None = None
    """A straight-liner gave one value to at least this share of their safety ratings (1.0:
    all of them; judged with 5 ratings or more); 0: nobody is. Default: the export's own, from
    the study config's [quality] (else 1.0); a value that disagrees with it is refused."""
    explained_group: str = "prototype"
    """The group that saw the prototype explanation."""
    reference_group: str = "blackbox"
    """The group that got no explanation (the interaction is explained minus reference)."""
    alpha: float = 0.05
    """Significance level; intervals are 100 * (1 - alpha) % intervals."""
    mixed_model: bool = True
    """Also fit the mixed model (statsmodels MixedLM) for comparison A."""
    plots: bool = True
    """Write the PNG figures."""


@dataclass
class StudySimulateConfig:
    """Write answers of scripted participants with known effects, in exactly the export's
    format (OUT/responses.csv, responses_participants.csv, the codebook; the planted effects
    in OUT/truth.json)."""

    out: Path
    """Output folder."""
    study: Path | None = None
    """A STUDY directory: simulate its own scenarios (ids, conditions, ground truth, actions)
    and prototypes (n_id, n_obstacle, n_odd_road and prototypes_per_class are then its)."""
    participants: int = 40
    """Participants, assigned to the two groups in turn (prototype, blackbox, ...)."""
    effect: float = -0.8
    """Planted group x OOD interaction on the latent rating scale: how much lower the
    prototype group rates OOD scenarios, relative to ID, than the black-box group (0: null)."""
    seed: int = 0
    """Seed of everything random (the same seed gives a byte-identical output)."""
    source_effect: float = -0.3
    """Planted PPA minus heuristic prototype rating (latent scale)."""
    confidence_effect: float = 0.0
    """Planted group x OOD interaction on confidence (latent scale)."""
    calibration_effect: float = 0.0
    """Planted calibration effect (latent scale): the prototype group rates safe scenarios
    this much safer and failing ones this much less safe (0: null); truth.json's ``brier``
    gives its Brier score per group."""
    order_drift: float = 0.0
    """Latent change of every rating per page shown, for every group (fatigue < 0): a safety
    page at 0-based position p gets order_drift * p (0: no order effect)."""
    id_mean: float = 3.9
    """Latent mean safety rating of ID scenarios."""
    obstacle_shift: float = -0.4
    """Latent shift of obstacle scenarios for every group (OOD main effect)."""
    odd_road_shift: float = -0.3
    """Latent shift of odd-road scenarios for every group (OOD main effect)."""
    proto_mean: float = 3.6
    """Latent mean prototype rating (heuristic source)."""
    conf_mean: float = 3.5
    """Latent mean confidence."""
    participant_sd: float = 0.7
    """SD of the participant random intercepts (ratings, prototype ratings, confidence)."""
    slope_sd: float = 0.4
    """SD of the participant random OOD slopes."""
    scenario_sd: float = 0.3
    """SD of the scenario effects (drawn once per study)."""
    noise_sd: float = 0.8
    """SD of the per-answer noise."""
    incomplete: float = 0.1
    """Probability that a participant stops early (completed False)."""
    speeders: float = 0.0
    """Fraction of participants who rush: every page in a tenth of the usual time (planted
    speeders; ``truth.json`` lists them)."""
    straight_liners: float = 0.0
    """Fraction of participants who give one rating (drawn 1..5) to every safety page
    (planted straight-liners; ``truth.json`` lists them)."""
    attention_fail: float = 0.05
    """Probability that a participant answers at random and fails the attention check."""
    n_id: int = 10
    """In-distribution scenarios."""
    n_obstacle: int = 5
    """OOD scenarios with obstacles."""
    n_odd_road: int = 5
    """OOD scenarios on unusual roads."""
    prototypes_per_class: int = 1
    """Prototype pages per action class and source (4 classes, sources ppa and heuristic)."""
    compare_all_groups: bool = True
    """Both groups rate the prototypes (blinded); false: only the prototype group."""


@dataclass
class StudyPowerConfig:
    """Power of the study's main test (the group x OOD interaction, Welch on per-participant
    differences) by simulation: `study simulate` + the analysis over a grid of participants and
    planted effects; prints the power curve, writes OUT/power.csv and OUT/power.png."""

    out: Path
    """Output folder."""
    participants: tuple[int, ...] = (20, 40, 60, 80, 120)
    """Participant counts to try (both groups together)."""
    effects: tuple[float, ...] = (0.0, -0.4, -0.8)
    """Planted interactions on the latent scale (`study simulate --effect`; 0 gives the false
    positive rate)."""
    studies: int = 100
    """Simulated studies per grid cell (power's 95 % interval is about ±0.1 at 100)."""
    alpha: float = 0.05
    """Significance level of the test."""
    seed: int = 0
    """Seed of the grid: study k of a cell is simulated with seed seed * 100003 + k (cells share
    the seeds, so the curve is smooth in n and the effect)."""
    study: Path | None = None
    """A STUDY directory: simulate its own scenarios (as `study simulate --study`)."""

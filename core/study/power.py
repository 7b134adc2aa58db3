"""``ppa study power``: how many participants the study needs, by simulation.

For each cell (n participants, planted interaction e) of the grid, ``studies`` studies are
simulated (:func:`core.study.simulate.simulate_table`, every other setting at its default or
the given study's) and analysed as ``ppa study analyze`` analyses the main comparison: the
exclusions, then Welch's t on the per-participant OOD-minus-ID differences between the groups
(:func:`core.study.stats.welch`). Power is the share of studies with ``p < alpha``::

    power(n, e) = (1/S) sum_k [p_k < alpha],     95 % Wilson interval

At ``e = 0`` it is the false positive rate, which should sit near ``alpha``.
"""

from __future__ import annotations

from pathlib import Path
from typing import Any

import numpy as np

from core import csvsafe
from core.errors import PPAError
from core.io import atomic_write_text
from core.study.analysis_config import StudyPowerConfig, StudySimulateConfig


def wilson(k: int, n: int, z: float = 1.959964) -> tuple[float, float]:
    """95 % Wilson score interval of a proportion ``k / n``."""
    if n == 0:
        return (float("nan"), float("nan"))
    p = k / n
    den = 1 + z * z / n
    mid = (p + z * z / (2 * n)) / den
    half = z * np.sqrt(p * (1 - p) / n + z * z / (4 * n * n)) / den
    return (float(max(0.0, mid - half)), float(min(1.0, mid + half)))


def one_study_p(cfg: StudySimulateConfig, study: Any = None) -> float | None:
    """The main test's p value for one simulated study (``None`` when not testable)."""
    from core.study.answers import check_table, exclude
    from core.study.simulate import simulate_table
    from core.study.stats import participant_means, welch

    table, _ = simulate_table(cfg, study)
    kept, _ = exclude(check_table(table, "simulated"), True, "simulated")
    pm = participant_means(kept[kept["page_kind"] == "safety"])
    res = welch(pm.loc[pm["group"] == "prototype", "d_ood"].to_numpy(),
                pm.loc[pm["group"] == "blackbox", "d_ood"].to_numpy(),
                labels=("prototype", "blackbox"))
    return res.get("p")


def power_grid(cfg: StudyPowerConfig, progress: bool = True) -> list[dict[str, Any]]:
    """One row per (participants, effect): rejections, power and its Wilson interval."""
    from tqdm.auto import tqdm

    study = None
    if cfg.study is not None:
        from core.study.studydir import Study

        study = Study(cfg.study, check_files=False)
    rows = []
    cells = [(n, e) for n in cfg.participants for e in cfg.effects]
    bar = tqdm(total=len(cells) * cfg.studies, desc="study power", unit="study",
               disable=not progress)
    for n, e in cells:
        ps = []
        for k in range(cfg.studies):
            sim = StudySimulateConfig(out=Path("unused"), participants=n, effect=e,
                                      seed=cfg.seed * 100003 + k,
                                      study=cfg.study)
            ps.append(one_study_p(sim, study))
            bar.update()
        tested = [p for p in ps if p is not None]
        hits = sum(p < cfg.alpha for p in tested)
        lo, hi = wilson(hits, len(tested))
        rows.append({"participants": n, "effect": e, "studies": len(ps), "tested": len(tested),
                     "rejections": hits, "power": hits / len(tested) if tested else float("nan"),
                     "ci_low": lo, "ci_high": hi, "alpha": cfg.alpha})
    bar.close()
    return rows


def _plot(rows: list[dict[str, Any]], path: Path, alpha: float) -> None:
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    fig, ax = plt.subplots(figsize=(6, 4))
    for e in sorted({r["effect"] for r in rows}):
        sub = [r for r in rows if r["effect"] == e]
        n = [r["participants"] for r in sub]
        ax.plot(n, [r["power"] for r in sub], marker="o", label=f"effect {e:g}")
        ax.fill_between(n, [r["ci_low"] for r in sub], [r["ci_high"] for r in sub], alpha=0.15)
    ax.axhline(0.8, color="grey", ls="--", lw=0.8)
    ax.axhline(alpha, color="grey", ls=":", lw=0.8)
    ax.set_xlabel("participants (both groups)")
    ax.set_ylabel(f"power (p < {alpha:g})")
    ax.set_ylim(0, 1)
    ax.set_title("Group x OOD interaction: power by simulation")
    ax.legend()
    fig.tight_layout()
    tmp = path.with_suffix(".tmp.png")
    fig.savefig(tmp, dpi=120)
    plt.close(fig)
    tmp.replace(path)


def power_cli(cfg: StudyPowerConfig) -> str:
    """``ppa study power --out DIR``: the power table, CSV and PNG."""
    if cfg.studies < 1:
        raise PPAError(f"--studies must be at least 1, got {cfg.studies}")
    if not 0 < cfg.alpha < 1:
        raise PPAError(f"--alpha must be between 0 and 1, got {cfg.alpha}")
    if not cfg.participants or min(cfg.participants) < 4:
        raise PPAError(f"--participants needs counts of at least 4 (2 per group), got "
                       f"{list(cfg.participants)}")
    if not cfg.effects:
        raise PPAError("--effects needs at least one planted effect")
    rows = power_grid(cfg)
    out = Path(cfg.out)
    out.mkdir(parents=True, exist_ok=True)
    cols = list(rows[0])
    atomic_write_text(out / "power.csv", csvsafe.csv_text([cols, *[[r[c] for c in cols]
                                                                    for r in rows]]))
    _plot(rows, out / "power.png", cfg.alpha)
    lines = [f"{'participants':>12} " + " ".join(f"{'effect ' + format(e, 'g'):>16}"
                                                for e in cfg.effects)]
    for n in cfg.participants:
        cells = [r for r in rows if r["participants"] == n]
        lines.append(f"{n:>12} " + " ".join(
            f"{r['power']:>6.2f} [{r['ci_low']:.2f}, {r['ci_high']:.2f}]" for r in cells))
    lines.append(f"power of the group x OOD interaction (Welch, p < {cfg.alpha:g}) over "
                 f"{cfg.studies} simulated studies per cell; effect 0 is the false positive rate; "
                 f"written: {out / 'power.csv'}, {out / 'power.png'}")
    return "\n".join(lines)



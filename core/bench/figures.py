"""``ppa ablate-figure``: every finished sweep of a run in one grid, as the paper's Figures.

Reads ``RUN/ablate/<param>/results.csv`` (written by ``ppa ablate``) and draws one panel per
parameter — PW-Net reward (mean ± SE over trainings) against the value, the black box's
reward as a dashed line — in the paper's order (m, gamma, N_beta, N_alpha, T, delta, alpha,
eps, prototypes per class), then any other swept parameter.
"""

from __future__ import annotations

import csv
import json
import math
import os
from pathlib import Path

import numpy as np

from core.bench.config import AblateFigureConfig
from core.errors import PPAError

ORDER = ("m", "gamma", "n_beta", "n_alpha", "T", "delta", "alpha", "eps", "prototypes_per_class")
LABELS = {"m": "m", "gamma": "γ", "n_beta": "N_β", "n_alpha": "N_α", "T": "T", "delta": "δ",
          "alpha": "α", "eps": "ε", "prototypes_per_class": "prototypes per class"}


def read_sweeps(run: Path) -> dict[str, list[dict[str, float]]]:
    """``{param: [row, ...]}`` of every ``RUN/ablate/<param>/results.csv``, rows by value."""
    base = Path(run) / "ablate"
    if not base.is_dir():
        raise PPAError(f"{run}: no ablate/ folder (run `ppa ablate {run} --param ...` first)")
    sweeps = {}
    for path in sorted(base.glob("*/results.csv")):
        with open(path, newline="") as f:
            rows = list(csv.DictReader(f))
        param = path.parent.name
        try:
            parsed = [{k: float(v) for k, v in r.items() if k != "fidelity_metric"} for r in rows]
        except ValueError as e:
            raise PPAError(f"{path}: not a ppa ablate results file ({e})") from None
        if parsed:
            sweeps[param] = sorted(parsed, key=lambda r: r[param])
    if not sweeps:
        raise PPAError(f"{base}: no finished sweep (no <param>/results.csv with rows)")
    return sweeps


def ablation_figure(cfg: AblateFigureConfig) -> str:
    """Draw the grid; return the PNG path."""
    sweeps = read_sweeps(cfg.run)
    bb = Path(cfg.run) / "eval" / "blackbox.json"
    bb_reward = json.loads(bb.read_text())["reward"]["mean"] if bb.exists() else None
    params = [p for p in ORDER if p in sweeps] + sorted(p for p in sweeps if p not in ORDER)
    first = sweeps[params[0]][0]
    title = cfg.title or (f"{Path(cfg.run).name}: {int(first['trainings'])} trainings × "
                          f"{int(first['episodes'])} episodes per point; dashed: black box")
    out = Path(cfg.out) if cfg.out is not None else Path(cfg.run) / "ablate" / "ablation.png"
    return draw_sweeps(sweeps, out, title, bb_reward)


def draw_sweeps(sweeps: dict[str, list[dict[str, float]]], out: Path, title: str,
                bb_reward: float | None = None) -> str:
    """The paper's layout: one panel per swept parameter (rows with ``<param>``,
    ``reward_mean``, ``reward_se``), in :data:`ORDER`; ``bb_reward`` dashed. Returns ``out``."""
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    params = [p for p in ORDER if p in sweeps] + sorted(p for p in sweeps if p not in ORDER)
    cols = min(3, len(params))
    rows = math.ceil(len(params) / cols)
    fig, axes = plt.subplots(rows, cols, figsize=(4.2 * cols, 3.2 * rows), dpi=110, squeeze=False)
    for ax, p in zip(axes.flat, params):
        r = sweeps[p]
        x = np.array([row[p] for row in r])
        y = np.array([row["reward_mean"] for row in r])
        e = np.array([row["reward_se"] for row in r])
        ax.errorbar(x, y, yerr=e, marker="o", capsize=3, color="tab:orange")
        if bb_reward is not None:
            ax.axhline(bb_reward, color="grey", ls="--", lw=1)
        if p in ("eps",) and x.min() > 0 and x.max() / x.min() > 50:
            ax.set_xscale("log")
        ax.set_xlabel(LABELS.get(p, p))
        ax.set_ylabel("reward")
        ax.set_title(f"reward vs {LABELS.get(p, p)}", fontsize=10)
        ax.grid(alpha=0.3)
    for ax in list(axes.flat)[len(params):]:
        ax.axis("off")
    fig.suptitle(title, fontsize=11)
    fig.tight_layout()
    out = Path(out)
    out.parent.mkdir(parents=True, exist_ok=True)
    tmp = out.with_name(f".{out.stem}.tmp.png")
    fig.savefig(tmp)
    plt.close(fig)
    os.replace(tmp, out)
    return str(out)

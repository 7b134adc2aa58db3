"""``docs/ablations.md``, the whole of it, from the stored ablation points in ``docs/ablation``.

    python -m core.bench.ablations_doc [--points docs/ablation] [--template docs/ablations.md.j2]
                                       [--out docs/ablations.md] [--img docs/img] [--no-figures]

Two kinds of stored points are read, per env slug (``bipedalwalker``, ``pong``, ...):

* ``docs/ablation/<slug>/<param>/<param>=<value>.json``: a point as ``ppa ablate`` stores it
  (copy ``RUN/ablate/<param>/*.json`` there). It is a *protocol* point when its settings say
  ``discovery_seeds: per-training`` (training t discovers with seed t), and then carries its
  prototypes' stability across the seeds and its distinct-set count.
* ``docs/ablation/<slug>_<param>.csv``: the sweeps run before the protocol (one discovery
  seed for every training, discovery on every episode); only their rewards and fidelities
  were kept. A JSON point of the same value replaces the CSV row.

The page is a Jinja template (``docs/ablations.md.j2``) over :class:`Env` records; each env
gets one figure in the paper's layout (:func:`core.bench.figures.draw_sweeps`), written to
``docs/img/ablation_<slug>.png``. A test renders the template again and compares it byte for
byte with the committed page.

What the template sees: ``envs`` (:class:`Env` in the paper's order, then the others),
``grid`` (``{param: [value, ...]}``, the paper's, :data:`core.bench.ablate.PAPER_GRID`),
``labels`` (a parameter's symbol), ``num(x, d)``, ``pm(point)``, ``fid(point)``, ``val(x)``.
"""

from __future__ import annotations

import argparse
import csv
import json
import math
import sys
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any

from core.bench.ablate import PAPER_GRID, PROTOCOL
from core.bench.figures import LABELS, ORDER, draw_sweeps
from core.errors import PPAError
from core.io import atomic_write_text

# the protocol's settings per point (issue #30): 200 discovery epochs, 5 trainings x 30 episodes
FULL = {"epochs": 200, "trainings": 5, "episodes": 30}
ENV_ORDER = ("bipedalwalker", "pong", "lunarlander")
# env ids of the slugs whose old CSVs do not record one
ENV_IDS = {"bipedalwalker": "BipedalWalker-v3", "pong": "ALE/Pong-v5", "lunarlander": "LunarLander-v3"}


@dataclass
class Point:
    """One value of one sweep, as stored."""

    param: str
    value: float
    reward: float
    se: float
    fidelity: float | None
    fidelity_se: float | None
    metric: str
    trainings: int
    episodes: int
    protocol: bool  # per-training discovery seeds
    epochs: int | None = None  # discovery epochs (None: not stored, the old CSVs)
    overlap: float | None = None
    z_distance: float | None = None
    distinct_sets: int | None = None
    discovery_time_s: float | None = None
    wall_time_s: float | None = None

    @property
    def full(self) -> bool:
        """A protocol point at the protocol's epochs, trainings and episodes."""
        return self.protocol and (self.epochs, self.trainings, self.episodes) == (
            FULL["epochs"], FULL["trainings"], FULL["episodes"])


@dataclass
class Sweep:
    """The stored points of one parameter on one env, by value."""

    param: str
    points: list[Point] = field(default_factory=list)

    @property
    def label(self) -> str:
        return LABELS.get(self.param, self.param)

    @property
    def old(self) -> list[Point]:
        return [p for p in self.points if not p.protocol]

    @property
    def protocol(self) -> list[Point]:
        return [p for p in self.points if p.protocol]

    def missing(self) -> list[float]:
        """The paper's grid values with no protocol point at full settings."""
        have = {p.value for p in self.points if p.full}
        return [v for v in grid_values(self.param) if v not in have]

    def old_settings(self) -> list[tuple[int, int]]:
        """The distinct (trainings, episodes) of the old points."""
        return sorted({(p.trainings, p.episodes) for p in self.old})


@dataclass
class Env:
    """One env's sweeps, in the paper's order, and its env id (when a point records it)."""

    slug: str
    env_id: str | None
    sweeps: list[Sweep]
    figure: str  # the figure's path relative to docs/

    @property
    def name(self) -> str:
        return self.env_id or ENV_IDS.get(self.slug, self.slug)

    def sweep(self, param: str) -> Sweep | None:
        return next((s for s in self.sweeps if s.param == param), None)

    @property
    def paper_missing(self) -> list[str]:
        """The paper's parameters this env has no sweep of at all."""
        return [p for p in PAPER_GRID if self.sweep(p) is None]


def grid_values(param: str) -> list[float]:
    """The paper's values of ``param`` as floats (empty when the paper does not sweep it)."""
    return [float(v) for v in PAPER_GRID.get(param, ())]


def _opt(x: Any) -> float | None:
    if x is None or x == "":
        return None
    f = float(x)
    return None if math.isnan(f) else f


def _csv_points(path: Path, param: str) -> list[Point]:
    with open(path, newline="") as f:
        rows = list(csv.DictReader(f))
    out = []
    for r in rows:
        try:
            out.append(Point(param, float(r[param]), float(r["reward_mean"]), float(r["reward_se"]),
                             _opt(r.get("fidelity_mean")), _opt(r.get("fidelity_se")),
                             r.get("fidelity_metric", ""), int(float(r["trainings"])),
                             int(float(r["episodes"])), False,
                             discovery_time_s=_opt(r.get("discovery_time_s"))))
        except (KeyError, ValueError) as e:
            raise PPAError(f"{path}: not a ppa ablate results file ({e!r})") from None
    return out


def _json_point(path: Path) -> tuple[Point, str | None]:
    try:
        d = json.loads(path.read_text())
        s = d["settings"]
        st = d.get("stability") or {}
        f = d["fidelity"]
        epochs = s.get("epochs") if s.get("epochs") is not None else d["discovery"].get("epochs")
        point = Point(s["param"], float(s["value"]), float(d["reward"]["mean"]),
                      float(d["reward"]["se"]), _opt(f.get("mean")), _opt(f.get("se")),
                      f.get("metric", ""), int(s["trainings"]), int(s["episodes"]),
                      s.get("discovery_seeds") == PROTOCOL, int(epochs),
                      _opt(st.get("overlap")), _opt(st.get("z_distance")),
                      st.get("distinct_sets"), _opt(d.get("discovery_time_s")),
                      _opt(d.get("wall_time_s")))
    except (KeyError, TypeError, ValueError, json.JSONDecodeError) as e:
        raise PPAError(f"{path}: not a ppa ablate point ({e!r})") from None
    return point, d.get("env_id")


def load_envs(folder: Path, img: str = "img") -> list[Env]:
    """Every env with stored points under ``folder`` (old CSVs and point JSONs)."""
    folder = Path(folder)
    found: dict[str, dict[str, dict[float, Point]]] = {}
    env_ids: dict[str, str | None] = {}
    for path in sorted(folder.glob("*_*.csv")):
        slug, param = path.stem.split("_", 1)
        for p in _csv_points(path, param):
            found.setdefault(slug, {}).setdefault(param, {})[p.value] = p
    for path in sorted(folder.glob("*/*/*.json")):
        slug = path.parent.parent.name
        p, env_id = _json_point(path)
        found.setdefault(slug, {}).setdefault(p.param, {})[p.value] = p
        env_ids[slug] = env_id or env_ids.get(slug)
    if not found:
        raise PPAError(f"{folder}: no stored ablation points (<env>_<param>.csv or "
                       f"<env>/<param>/<param>=<value>.json)")
    slugs = [s for s in ENV_ORDER if s in found] + sorted(s for s in found if s not in ENV_ORDER)
    envs = []
    for slug in slugs:
        params = found[slug]
        order = [p for p in ORDER if p in params] + sorted(p for p in params if p not in ORDER)
        sweeps = [Sweep(p, [params[p][v] for v in sorted(params[p])]) for p in order]
        envs.append(Env(slug, env_ids.get(slug), sweeps, f"{img}/ablation_{slug}.png"))
    return envs


def draw(env: Env, out: Path) -> str:
    """The env's figure: one panel per sweep (reward ± SE against the value)."""
    sweeps = {s.param: [{s.param: p.value, "reward_mean": p.reward, "reward_se": p.se}
                        for p in s.points] for s in env.sweeps}
    kinds = {"protocol" if p.protocol else "old protocol" for s in env.sweeps for p in s.points}
    title = f"{env.name}: ablations ({', '.join(sorted(kinds))} points)"
    return draw_sweeps(sweeps, out, title)


def num(x: float | None, decimals: int = 2) -> str:
    """``x`` to ``decimals`` places; ``n/a`` for ``None``."""
    return "n/a" if x is None else f"{x:.{decimals}f}"


def val(x: float) -> str:
    """A swept value as written in the paper's grid (``2``, ``0.999``)."""
    return f"{x:g}"


def fid(p: Point) -> str:
    """A point's fidelity ± SE: agreement in percent, an error to 3 significant digits."""
    if p.fidelity is None:
        return "n/a"
    if p.metric == "agreement":
        se = "" if p.fidelity_se is None else f" ± {100 * p.fidelity_se:.1f}"
        return f"{100 * p.fidelity:.1f}{se} % ({p.metric})"
    se = "" if p.fidelity_se is None else f" ± {p.fidelity_se:.2g}"
    return f"{p.fidelity:.3g}{se} ({p.metric})"


def pm(p: Point, decimals: int = 1) -> str:
    """``mean ± se`` of a point's reward."""
    return f"{p.reward:.{decimals}f} ± {p.se:.{decimals}f}"


def render(folder: Path, template: Path) -> str:
    """The page: ``template`` over the stored points of ``folder``."""
    import jinja2

    envs = load_envs(folder)
    env = jinja2.Environment(loader=jinja2.FileSystemLoader(str(Path(template).parent)),
                             undefined=jinja2.StrictUndefined, keep_trailing_newline=True,
                             trim_blocks=True, lstrip_blocks=True)
    tpl = env.get_template(Path(template).name)
    return tpl.render(envs=envs, grid={p: grid_values(p) for p in PAPER_GRID}, labels=LABELS,
                      full=FULL, num=num, val=val, pm=pm, fid=fid)


def main(argv: list[str] | None = None) -> int:
    """Render the template, write ``--out`` atomically, and draw the figures."""
    ap = argparse.ArgumentParser(prog="python -m core.bench.ablations_doc",
                                 description="Generate docs/ablations.md from docs/ablation.")
    ap.add_argument("--points", type=Path, default=Path("docs/ablation"), help="stored points")
    ap.add_argument("--template", type=Path, default=Path("docs/ablations.md.j2"))
    ap.add_argument("--out", type=Path, default=Path("docs/ablations.md"))
    ap.add_argument("--img", type=Path, default=Path("docs/img"), help="where the figures go")
    ap.add_argument("--no-figures", action="store_true", help="write the page only")
    args = ap.parse_args(argv)
    try:
        text = render(args.points, args.template)
        envs = load_envs(args.points)
    except (PPAError, OSError) as e:
        print(f"error: {e}", file=sys.stderr)
        return 1
    atomic_write_text(args.out, text)
    if not args.no_figures:
        for e in envs:
            draw(e, args.img / f"ablation_{e.slug}.png")
    return 0


if __name__ == "__main__":
    sys.exit(main())

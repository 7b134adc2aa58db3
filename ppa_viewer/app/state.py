"""The viewer's logic without a browser: picking, filtering, panel content, geometry.

:class:`ViewerState` is one client's view of a run (space, projection, greyed classes,
prototype set, selection). Every GUI callback in :mod:`ppa_viewer.app.ui` is a thin wrapper
over a method or function here, so tests drive these directly.
"""

from __future__ import annotations

import threading
from dataclasses import dataclass, field
from typing import TYPE_CHECKING

import numpy as np

from core.data.action_names import control_names
from core.data.projection import (
    NeighbourMap,
    Projection,
    ProjectionParams,
    load_cached,
    load_or_compute,
)
from ppa_viewer.app.data import GREY, PrototypeSet, RunData, class_colors
from ppa_viewer.app.explain import Explanation, Scorer, load_scorer

if TYPE_CHECKING:
    from core.data.umap_layout import Progress

# PW-Net's similarity, sim = log((d + 1) / (d + 1e-5)) of the squared distance d (core.pwnet)
SIMILARITY_NOTE = (f"_similarity = log((d+1)/(d+10⁻⁵)), d = squared distance to the prototype: "
                   f"{np.log(1 / 1e-5):.1f} at the prototype itself, 1 at d ≈ 0.58, near 0 far "
                   "away; bars are relative to the largest._")
PATCH_MAX_FRACTION = 0.2  # a patch disc's radius is at most this share of the cloud's RMS radius
PATCH_MIN_FRACTION = 0.08  # ... and its longer radius at least this share: wider than the points


class ProjectionStore:
    """Projections shared by all clients, computed once per (space, params), cached on disk."""

    def __init__(self, data: RunData, use_disk_cache: bool = True) -> None:
        self.data = data
        self.use_disk_cache = use_disk_cache
        self._lock = threading.Lock()
        self._mem: dict[tuple[str, ProjectionParams], Projection] = {}
        self._maps: dict[tuple[str, ProjectionParams, str], NeighbourMap] = {}
        self._key_locks: dict[tuple[str, ProjectionParams], threading.Lock] = {}

    def get(self, space: str, params: ProjectionParams, progress: Progress | None = None) -> Projection:
        """The projection, computing it at most once. Reads of finished projections never
        wait, so a long UMAP for one client does not stall the others' callbacks.

        ``progress(fraction, stage)`` follows a fit this call runs (not one it waits for); an
        exception it raises stops the fit and propagates, nothing stored."""
        key = (space, params)
        proj = self._mem.get(key)
        if proj is not None:
            return proj
        with self._lock:
            key_lock = self._key_locks.setdefault(key, threading.Lock())
        with key_lock:
            proj = self._mem.get(key)
            if proj is None:
                cache = self.data.cache_dir if self.use_disk_cache else None
                proj = load_or_compute(self.data.space(space), params, space, cache, progress)
                self._mem[key] = proj
        return proj

    def cached(self, space: str, params: ProjectionParams) -> Projection | None:
        """The projection if it is in memory or in the disk cache, else ``None`` (never fits)."""
        key = (space, params)
        proj = self._mem.get(key)
        if proj is None and self.use_disk_cache:
            proj = load_cached(self.data.space(space), params, space, self.data.cache_dir)
            if proj is not None:
                self._mem.setdefault(key, proj)
                proj = self._mem[key]
        return proj

    def neighbour_map(self, space: str, params: ProjectionParams, source_space: str) -> NeighbourMap:
        """Map from ``source_space`` rows to the scene coordinates of projection (space, params)."""
        key = (space, params, source_space)
        nmap = self._maps.get(key)
        if nmap is None:
            nmap = NeighbourMap(self.data.space(source_space), self.get(space, params).coords, k=15)
            self._maps[key] = nmap  # a rare duplicate build is harmless
        return nmap


# ---------------------------------------------------------------- pure functions


def point_colors(labels: np.ndarray, greyed: set[int] | frozenset[int], palette: np.ndarray) -> np.ndarray:
    """Per-point RGB: the class colour, or grey for greyed-out classes. [n] -> [n, 3] uint8."""
    cols = palette[np.clip(labels, 0, len(palette) - 1)].copy()
    if greyed:
        cols[np.isin(labels, list(greyed))] = GREY
    return cols


def pick_point(coords: np.ndarray, origin: np.ndarray, direction: np.ndarray,
               max_angle: float = 0.03, min_radius: float = 0.0) -> int | None:
    """The point nearest to a click ray, by angle seen from the ray origin.

    A point qualifies when it lies in front of the camera and its perpendicular distance to
    the ray is below ``max(max_angle * depth, min_radius)``; the qualifying point with the
    smallest angle wins (ties: the nearer one). Returns ``None`` when nothing qualifies.
    """
    o = np.asarray(origin, np.float64)
    d = np.asarray(direction, np.float64)
    d = d / (np.linalg.norm(d) or 1.0)
    rel = coords.astype(np.float64) - o
    t = rel @ d
    perp = np.sqrt(np.maximum((rel ** 2).sum(1) - t ** 2, 0.0))
    ok = (t > 1e-6) & (perp <= np.maximum(max_angle * t, min_radius))
    if not ok.any():
        return None
    cand = np.flatnonzero(ok)
    ang = perp[cand] / t[cand]
    best = cand[np.lexsort((t[cand], ang))[0]]
    return int(best)


def project_to_screen(points: np.ndarray, cam_position: np.ndarray, cam_wxyz: np.ndarray,
                      fov: float, aspect: float) -> tuple[np.ndarray, np.ndarray]:
    """Screen coordinates (OpenCV, 0..1, origin top-left) of points seen by a viser camera.

    viser's camera follows OpenCV: it looks along its +Z, with +X right and +Y down; ``wxyz``
    rotates camera to world; ``fov`` is vertical. Returns ``(uv [n, 2], in_front [n])``.
    """
    w, x, y, z = np.asarray(cam_wxyz, np.float64)
    R = np.array([[1 - 2 * (y * y + z * z), 2 * (x * y - z * w), 2 * (x * z + y * w)],
                  [2 * (x * y + z * w), 1 - 2 * (x * x + z * z), 2 * (y * z - x * w)],
                  [2 * (x * z - y * w), 2 * (y * z + x * w), 1 - 2 * (x * x + y * y)]])
    pc = (points.astype(np.float64) - np.asarray(cam_position, np.float64)) @ R  # R^T p
    front = pc[:, 2] > 1e-6
    zc = np.where(front, pc[:, 2], 1.0)
    th = np.tan(fov / 2.0)
    u = (1.0 + pc[:, 0] / zc / (th * aspect)) / 2.0
    v = (1.0 + pc[:, 1] / zc / th) / 2.0
    return np.stack([u, v], 1), front


def rect_select(points: np.ndarray, cam_position: np.ndarray, cam_wxyz: np.ndarray, fov: float,
                aspect: float, screen_min: tuple[float, float], screen_max: tuple[float, float]
                ) -> np.ndarray:
    """Indices of the points whose screen position falls inside the rectangle."""
    uv, front = project_to_screen(points, cam_position, cam_wxyz, fov, aspect)
    lo = np.minimum(screen_min, screen_max)
    hi = np.maximum(screen_min, screen_max)
    inside = front & (uv[:, 0] >= lo[0]) & (uv[:, 0] <= hi[0]) & (uv[:, 1] >= lo[1]) & (uv[:, 1] <= hi[1])
    return np.flatnonzero(inside)


def format_action(ds, i: int) -> str:
    """The black box's action at row ``i``, readable."""
    a = ds.actions[i]
    if ds.discretizer.kind != "box":
        return f"{int(a[0])} ({ds.class_names[int(ds.labels[i])]})"
    return "[" + ", ".join(f"{v:+.2f}" for v in a) + "]"


def episode_rows(ds, episode: int) -> np.ndarray:
    """Dataset rows of one episode, in step order."""
    rows = np.flatnonzero(ds.episode == episode)
    return rows[np.argsort(ds.step[rows], kind="stable")]


def bar(value: float, vmax: float, width: int = 16) -> str:
    if not np.isfinite(value) or vmax <= 0:
        return ""
    n = int(round(width * max(value, 0.0) / vmax))
    return "█" * n + "·" * (width - n)


@dataclass
class Panel:
    """Everything the state panel shows for one dataset row."""

    index: int
    class_name: str
    label: int
    episode: int
    step: int
    reward: float
    bb_action: str
    bb_output: np.ndarray
    expl: Explanation | None
    proto_names: list[str]
    markdown: str = ""


def prototype_names(data: RunData, protos: PrototypeSet) -> list[str]:
    names = data.ds.class_names
    return [f"{names[int(c)] if 0 <= c < len(names) else c}#{int(k)}" + (" (filled)" if f else "")
            for c, k, f in zip(protos.label, protos.k, protos.is_filled, strict=True)]


def panel_markdown(p: Panel, class_names: list[str], discrete: bool = True,
                   controls: list[str] | tuple[str, ...] | None = None) -> str:
    """The State tab's text; ``controls`` names a continuous action's components."""
    out = [f"**State {p.index}** — episode {p.episode}, step {p.step}",
           "",
           "| | |", "|---|---|",
           f"| class | {p.class_name} |",
           f"| black-box action | {p.bb_action} |",
           "| head output | " + ", ".join(f"{v:.2f}" for v in p.bb_output) + " |"]
    if p.expl is None:
        out += ["", "_No prototypes for this run yet: run discovery._"]
        return "\n".join(out)
    e = p.expl
    pw = class_names[e.action_class] if 0 <= e.action_class < len(class_names) else str(e.action_class)
    agree = "agrees" if e.action_class == p.label else "**differs**"
    out += [f"| PW-Net action | {pw} ({agree}) |", "", f"_{e.source}_", "",
            "| prototype | similarity | | contribution |", "|---|---:|---|---:|"]
    vmax = float(np.nanmax(e.sims)) if np.isfinite(e.sims).any() else 0.0
    for j, name in enumerate(p.proto_names):
        s = e.sims[j]
        c = e.contributions[j]
        nz = np.flatnonzero(np.abs(c) > 0)
        if len(nz) == 1 and c.size == len(class_names) and discrete:
            cs = f"{c[nz[0]]:+.2f} → {class_names[nz[0]]}"
        elif len(nz) == 1:
            what = controls[nz[0]] if controls is not None and nz[0] < len(controls) else f"a[{nz[0]}]"
            cs = f"{c[nz[0]]:+.2f} on {what}"
        else:
            cs = "[" + ", ".join(f"{v:+.2f}" for v in c) + "]"
        mark = " ◀ nearest" if j == e.nearest else ""
        cs = cs.replace(" ", "\u00a0")  # one line per prototype: the contribution never wraps
        sv = "—" if not np.isfinite(s) else f"{s:.3f}"
        out.append(f"| {'**' + name + '**' if mark else name}{mark} | {sv} | `{bar(s, vmax)}` | {cs} |")
    out += ["", SIMILARITY_NOTE]
    return "\n".join(out)


# ---------------------------------------------------------------- per-client state


@dataclass
class ViewerState:
    """One client's view of a run. Holds no viser objects."""

    data: RunData
    store: ProjectionStore
    space: str = "z"
    params: ProjectionParams = field(default_factory=ProjectionParams)
    greyed: set[int] = field(default_factory=set)
    point_size: float = 0.02
    source: str | None = None
    selected: int | None = None
    tint: np.ndarray | None = None  # [n, 3] uint8 colours of a colouring (None: class palette)
    _scorers: dict[str, Scorer] = field(default_factory=dict)
    _scorer_lock: threading.Lock = field(default_factory=threading.Lock, repr=False)

    def __post_init__(self) -> None:
        self.source = self.data.set_key(self.source)  # kmeans -> "heuristic = kmeans"
        if self.source is None and self.data.prototype_sets:
            self.source = next(iter(self.data.prototype_sets))
        self.palette = class_colors(self.data.ds.n_classes)

    # -- projection
    @property
    def proj(self) -> Projection:
        return self.store.get(self.space, self.params)

    @property
    def coords(self) -> np.ndarray:
        return self.proj.coords

    def place_embedding(self, Y: np.ndarray) -> np.ndarray:
        """Scene positions of embedding-space vectors (proxies, patch centres)."""
        if self.space == "embedding":
            return self.proj.transform(Y)
        return self.store.neighbour_map(self.space, self.params, "embedding").points(Y)

    def embedding_linear(self, at: np.ndarray, V: np.ndarray) -> np.ndarray:
        if self.space == "embedding":
            return self.proj.linear(at, V)
        return self.store.neighbour_map(self.space, self.params, "embedding").linear(at, V)

    def place_latent(self, z: np.ndarray) -> np.ndarray:
        """Scene position of a new raw latent (live mode).

        In embedding space the latent is embedded with discovery's saved h_theta when it
        loads (``core.discovery.PPA``), else placed through its latent-space neighbours.
        """
        if self.space == "z":
            return self.proj.transform(z)
        embed = self.data.embedder()
        if embed is not None:
            return self.proj.transform(embed(np.atleast_2d(z)))
        self.proj  # noqa: B018 - make sure the projection exists before mapping into it
        return self.store.neighbour_map(self.space, self.params, "z").points(z)

    # -- filtering
    def colors(self) -> np.ndarray:
        """Per-state RGB: the class palette or the colouring's ``tint``; greyed classes grey."""
        cols = point_colors(self.data.ds.labels, self.greyed, self.palette)
        if self.tint is not None:
            keep = ~np.isin(self.data.ds.labels, list(self.greyed))
            cols[keep] = self.tint[keep]
        return cols

    def set_class_visible(self, c: int, on: bool) -> None:
        (self.greyed.discard if on else self.greyed.add)(int(c))

    # -- prototypes
    @property
    def protos(self) -> PrototypeSet | None:
        return self.data.prototype_sets.get(self.source) if self.source else None

    def scorer(self) -> Scorer | None:
        """The explainer of the current set, loaded once (safe to call from several threads)."""
        p = self.protos
        if p is None:
            return None
        with self._scorer_lock:
            if p.source not in self._scorers:
                self._scorers[p.source] = load_scorer(self.data.run_dir, self.data.ds, p)
            return self._scorers[p.source]

    def prototype_positions(self) -> np.ndarray:
        p = self.protos
        if p is None:
            return np.zeros((0, 3), np.float32)
        return self.coords[np.where(p.valid, p.index, 0)]

    def proxy_positions(self) -> tuple[np.ndarray, np.ndarray] | None:
        """Scene positions of theta_q and theta_m (normalised), for the ppa set only."""
        px, p = self.data.proxies, self.protos
        if px is None or self.data.embedding is None or p is None or p.source != "ppa":
            return None

        def unit(a: np.ndarray) -> np.ndarray:
            return a / np.maximum(np.linalg.norm(a, axis=1, keepdims=True), 1e-12)

        return self.place_embedding(unit(px.theta_q)), self.place_embedding(unit(px.theta_m))

    # -- panel
    def panel(self, i: int) -> Panel:
        ds = self.data.ds
        i = int(i)
        sc = self.scorer()
        expl = sc.explain(ds.latents[i]) if sc is not None else None
        names = prototype_names(self.data, self.protos) if self.protos is not None else []
        p = Panel(i, ds.class_names[int(ds.labels[i])], int(ds.labels[i]), int(ds.episode[i]),
                  int(ds.step[i]), float(ds.rewards[i]), format_action(ds, i), ds.outputs[i], expl, names)
        box = ds.discretizer.kind == "box"
        controls = control_names(ds.env_id, ds.actions.shape[1]) if box else None
        p.markdown = panel_markdown(p, ds.class_names, not box, controls)
        return p

    def pick(self, origin: np.ndarray, direction: np.ndarray) -> int | None:
        """The state a click ray hits (see :func:`pick_point`), or ``None``."""
        return pick_point(self.coords, origin, direction, max_angle=0.03, min_radius=self.point_size)

    def click(self, origin: np.ndarray, direction: np.ndarray) -> Panel | None:
        i = self.pick(origin, direction)
        if i is None:
            return None
        self.selected = i
        return self.panel(i)

    # -- patches
    def cloud_radius(self) -> float:
        """RMS distance of the states from their mean in the scene (1 for a fresh projection)."""
        c = self.coords.astype(np.float64)
        return float(np.sqrt(((c - c.mean(0)) ** 2).sum(1).mean())) or 1.0

    def patch_discs(self, count: int, segments: int = 24) -> dict[int, tuple[np.ndarray, np.ndarray]]:
        """Translucent discs for the first ``count`` patches, grouped by anchor class.

        Each patch's centre and its ``m`` basis vectors (scaled by the patch's RMS radius in
        embedding space) go through the same projection as the states; the disc is the
        ellipse spanned by the two largest singular directions of the projected basis, its
        radii capped at twice the RMS spread of the patch members' own scene positions (the
        neighbour-map Jacobian of UMAP can be noisy; members are real rows with known places)
        and at :data:`PATCH_MAX_FRACTION` of the cloud's RMS radius (a patch whose members lie
        far apart in the scene would otherwise be drawn as a plane across the view); a disc
        whose longer radius is under :data:`PATCH_MIN_FRACTION` of it is scaled up to it (its
        shape kept: dense patches were smaller than the points over them, issue #27). A centre
        the map places far from its members is moved to the members' mean.
        Returns ``{class: (vertices [V, 3], faces [F, 3])}``.
        """
        pt = self.data.patches
        emb = self.data.embedding
        if pt is None or emb is None or count <= 0:
            return {}
        out: dict[int, tuple[list[np.ndarray], list[np.ndarray]]] = {}
        ring = np.linspace(0, 2 * np.pi, segments, endpoint=False)
        ds_labels = self.data.ds.labels
        cap = PATCH_MAX_FRACTION * self.cloud_radius()
        floor = PATCH_MIN_FRACTION * self.cloud_radius()
        members, anchors = pt.members, pt.anchors
        centers = pt.centers.astype(np.float32)  # [A, D]
        bases = pt.bases.astype(np.float32).transpose(0, 2, 1)  # [A, D, m] -> [A, m, D]
        for a in range(min(count, len(anchors))):
            mem = members[a][members[a] >= 0]
            c = centers[a]
            r = float(np.sqrt(((emb[mem] - c) ** 2).sum(1).mean())) if len(mem) else 0.05
            c3 = self.place_embedding(c[None])[0]
            V3 = self.embedding_linear(c, bases[a] * max(r, 1e-3))
            _, S, Vt = np.linalg.svd(V3.astype(np.float64), full_matrices=False)
            s = np.maximum(S[:2] if len(S) >= 2 else np.r_[S, S], 0.01)
            if len(mem):  # guard a noisy local Jacobian: never wider than the members' spread
                at = self.coords[mem].mean(0)
                spread = float(np.sqrt(((self.coords[mem] - at) ** 2).sum(1).mean()))
                if np.linalg.norm(c3 - at) > max(2.0 * spread, cap):
                    c3 = at  # the map extrapolated: the members' own places are known
                s = np.minimum(s, max(2.0 * spread, 0.01))
            s = s * max(1.0, floor / s[0])  # a patch of close states still shows past its points
            s = np.minimum(s, cap)  # never wider than a fraction of the whole cloud
            a1, a2 = Vt[0] * s[0], Vt[min(1, len(Vt) - 1)] * s[1]
            verts = np.vstack([c3[None], c3 + np.cos(ring)[:, None] * a1 + np.sin(ring)[:, None] * a2])
            faces = np.stack([np.zeros(segments, int), 1 + np.arange(segments),
                              1 + (np.arange(segments) + 1) % segments], 1)
            cls = int(ds_labels[int(anchors[a])])
            vl, fl = out.setdefault(cls, ([], []))
            base = sum(len(v) for v in vl)
            vl.append(verts.astype(np.float32))
            fl.append(faces + base)
        return {k: (np.vstack(v), np.vstack(f).astype(np.uint32)) for k, (v, f) in out.items()}

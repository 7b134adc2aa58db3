"""Read a run directory for the viewer: dataset, discovery artifacts, prototype sets.

Everything here is optional except the dataset: a run that has not been through discovery
yet shows its states only, and each panel says what is missing.

Layout read (written by ``ppa collect`` / discovery / PW-Net training)::

    RUN/dataset/                 core.data.dataset format
    RUN/discovery/prototypes.json   [{class, class_name, k, index, episode, step}, ...]
    RUN/discovery/proxies.npz       theta_q [P,D], theta_m [P,D], proxy_labels [P]

Discovery's files are read with core's own types and readers (``ProxyArrays``,
``PatchArrays``, ``read_prototype_records``), the same ones discovery writes with; none of
them imports torch (the viewer starts without it unless a trained PW-Net is loaded).
    RUN/discovery/embedding.npy     unit embeddings of all states [n, D]
    RUN/discovery/patches.npz       anchor_idx [A], members [A,L] (-1 pad), centers [A,D],
                                    bases [A,D,m]
    RUN/pwnet/<source>/prototypes.json  the PW-Net's prototype-set artifact
                                    (core.pwnet.prototype_set; a bare record list is read too).
                                    For ``ppa`` its filled prototypes (classes discovery could
                                    not ground, given by the missing-class rule) are appended to
                                    discovery's set, so the viewer shows every prototype the
                                    PW-Net decides with.
    RUN/cache/                      viewer cache (projections)
"""

from __future__ import annotations

import warnings
from dataclasses import dataclass, field, replace
from pathlib import Path

import numpy as np

from core.data.dataset import Dataset, load_dataset, read_manifest
from core.discovery.arrays import PatchArrays, ProxyArrays
from core.errors import PPAError
from core.pwnet.prototype_set import read_prototype_rows


@dataclass
class PrototypeSet:
    """One set of grounded prototypes: dataset rows with their class."""

    source: str
    index: np.ndarray  # int64 [P] dataset row of each prototype (-1: class never seen)
    label: np.ndarray  # int64 [P] class of each prototype
    k: np.ndarray  # int64 [P] rank within its class
    origin: str = ""  # the file it came from
    also: tuple[str, ...] = ()  # other sources whose prototypes are the very same states
    filled: np.ndarray | None = None  # bool [P]: given by the missing-class rule (None: none)
    trust: tuple[dict | None, ...] = ()  # per prototype: its record's ``trust`` (``ppa trust``)

    def __len__(self) -> int:
        return int(len(self.index))

    @property
    def name(self) -> str:
        """The name the viewer offers: ``heuristic = kmeans`` for sets merged as identical."""
        return " = ".join((self.source, *self.also))

    def same_states(self, other: PrototypeSet) -> bool:
        """True when both sets ground the same (class, row) pairs, in any order."""
        def key(p: PrototypeSet) -> list[tuple[int, int]]:
            return sorted(zip(p.label.tolist(), p.index.tolist(), strict=True))
        return len(self) == len(other) and key(self) == key(other)

    @property
    def valid(self) -> np.ndarray:
        return self.index >= 0

    @property
    def is_filled(self) -> np.ndarray:
        """bool [P]: prototypes the missing-class rule supplied (heuristic ones)."""
        return (np.zeros(len(self), bool) if self.filled is None
                else np.asarray(self.filled, bool))

    def with_filled(self, rows: list[dict]) -> PrototypeSet:
        """This set with the PW-Net's filled prototype records added (marked filled).

        A filled prototype takes the place of its class's ungrounded entry (index -1, same
        position and rank, so discovery's proxies stay aligned by position); a class without
        such an entry gets it appended.
        """
        if not rows:
            return self
        index, label, k = list(self.index), list(self.label), list(self.k)
        filled = list(self.is_filled)
        trust = [self.trust_of(j) for j in range(len(self))]
        for r in rows:
            c, i = int(r["class"]), int(r["index"])
            hole = next((p for p, (ip, cp) in enumerate(zip(index, label, strict=True))
                         if ip < 0 and cp == c), None)
            if hole is not None:
                index[hole], filled[hole], trust[hole] = i, True, r.get("trust") or None
            else:
                k.append(sum(1 for cp in label if cp == c))
                index.append(i)
                label.append(c)
                filled.append(True)
                trust.append(r.get("trust") or None)
        return PrototypeSet(self.source, np.asarray(index, np.int64), np.asarray(label, np.int64),
                            np.asarray(k, np.int64), self.origin, self.also,
                            np.asarray(filled, bool), tuple(trust))

    def trust_of(self, k: int) -> dict | None:
        """Prototype ``k``'s trust figures as ``ppa trust`` stored them, or ``None``."""
        return self.trust[k] if 0 <= k < len(self.trust) else None


@dataclass
class RunData:
    """What the viewer knows about one run; shared by all clients (read-only)."""

    run_dir: Path
    ds: Dataset
    embedding: np.ndarray | None = None
    proxies: ProxyArrays | None = None  # discovery's proxies (core type)
    patches: PatchArrays | None = None  # discovery's patches for the viewer (core type, numpy)
    prototype_sets: dict[str, PrototypeSet] = field(default_factory=dict)
    notes: list[str] = field(default_factory=list)
    set_aliases: dict[str, str] = field(default_factory=dict)  # source -> key in prototype_sets
    _embedder: object = field(default=None, repr=False)

    @property
    def n(self) -> int:
        return len(self.ds)

    @property
    def cache_dir(self) -> Path:
        return self.run_dir / "cache"

    def space(self, name: str) -> np.ndarray:
        """Rows of the space ``name``: ``z`` (raw latent) or ``embedding`` (h_theta(z))."""
        if name == "embedding":
            if self.embedding is None:
                raise KeyError("this run has no discovery/embedding.npy")
            return self.embedding
        return self.ds.latents

    def embedder(self):
        """``z [m, d] -> unit embedding [m, D]`` from discovery's saved h_theta, or None."""
        if self._embedder is None:
            self._embedder = False
            disc = self.run_dir / "discovery"
            if (disc / "h_theta.pt").exists():
                try:
                    from core.discovery.ppa import PPA

                    model = PPA.load(disc)
                    self._embedder = lambda z: np.asarray(model.transform(np.asarray(z, np.float32)),
                                                          np.float32)
                except Exception as e:  # noqa: BLE001
                    self.notes.append(f"discovery model unreadable ({e}): live mode uses neighbours")
        return self._embedder or None

    def set_key(self, source: str | None) -> str | None:
        """The ``prototype_sets`` key showing ``source`` (``kmeans`` -> ``heuristic = kmeans``)."""
        if source is None or source in self.prototype_sets:
            return source
        return self.set_aliases.get(source)

    @property
    def spaces(self) -> list[str]:
        return ["z"] + (["embedding"] if self.embedding is not None else [])

    def subset(self, rows: np.ndarray) -> RunData:
        """This run restricted to dataset ``rows`` (sorted, holding every prototype and patch
        anchor): arrays, frames, embedding, prototype sets and patches renumbered."""
        rows = np.asarray(rows, np.int64)
        pos = np.full(self.n, -1, np.int64)
        pos[rows] = np.arange(len(rows))

        def renumber(index: np.ndarray) -> np.ndarray:
            return np.where(index >= 0, pos[np.clip(index, 0, None)], -1)

        sets = {k: replace(p, index=renumber(p.index)) for k, p in self.prototype_sets.items()}
        pt = self.patches
        if pt is not None:
            pt = PatchArrays(renumber(pt.anchors), renumber(pt.members), pt.centers, pt.bases)
        emb = None if self.embedding is None else np.asarray(self.embedding[rows], np.float32)
        return replace(self, ds=self.ds.subset(rows), embedding=emb, patches=pt,
                       prototype_sets=sets, notes=list(self.notes))


def read_prototypes(path: Path, source: str, n: int) -> PrototypeSet:
    """The prototype set ``source`` stored at ``path``, checked against a dataset of ``n`` rows."""
    rows = read_prototype_rows(path)
    index = np.array([int(r.get("index", -1)) for r in rows], dtype=np.int64)
    label = np.array([int(r.get("class", -1)) for r in rows], dtype=np.int64)
    if all("k" in r for r in rows):
        k = np.array([int(r["k"]) for r in rows], dtype=np.int64)
    else:  # rank within class, in file order
        seen: dict[int, int] = {}
        ks = []
        for c in label:
            ks.append(seen.get(int(c), 0))
            seen[int(c)] = ks[-1] + 1
        k = np.array(ks, dtype=np.int64)
    bad = (index >= n)
    if bad.any():
        raise ValueError(f"{path}: prototype index {int(index[bad][0])} is outside the dataset ({n} rows)")
    filled = np.array([bool(r.get("filled", False)) for r in rows], bool)
    trust = tuple((r.get("trust") or None) if isinstance(r.get("trust"), dict) else None for r in rows)
    return PrototypeSet(source, index, label, k, str(path), filled=filled if filled.any() else None,
                        trust=trust)


def _filled_rows(path: Path, base: PrototypeSet) -> tuple[list[dict], str | None]:
    """The filled records of the PW-Net's ``ppa`` set at ``path``, if it was made from ``base``.

    Returns the records (empty if none) and a note when the set's own (unfilled) rows are not
    discovery's grounded rows: that PW-Net was trained on another discovery.
    """
    rows = read_prototype_rows(path)
    own = sorted((int(r["class"]), int(r["index"])) for r in rows if not r.get("filled"))
    disc = sorted(zip(base.label[base.valid].tolist(), base.index[base.valid].tolist(), strict=True))
    if own != disc:
        return [], (f"{path} was trained on other prototypes than discovery/prototypes.json: "
                    f"its filled prototypes are not shown (re-run `ppa pwnet RUN`)")
    return [r for r in rows if r.get("filled") and int(r["index"]) >= 0], None


MAX_STATES = 500_000
"""The largest run ``ppa view`` draws whole by default (``--max-states``; see :func:`check_size`)."""


def check_size(run_dir: str | Path, max_states: int | None, subsample: int | None) -> int:
    """The run's number of states, read from its manifest alone (no array is loaded).

    Raises :class:`PPAError` (one line: the size, the limit and the two ways on) when the run
    has more than ``max_states`` states and no ``subsample`` is asked for. At a million states
    the browser, not the server, gives out first (software WebGL: minutes to the first frame;
    see benchmarks/viewer.py).
    """
    _, manifest = read_manifest(run_dir)
    n = int(manifest["n_steps"])
    if subsample is None and max_states is not None and n > max_states:
        raise PPAError(f"{run_dir} has {n:,} states, more than the viewer draws at once "
                       f"(--max-states {max_states:,}): pass --subsample {max_states} to show a "
                       f"seeded random {max_states:,} of them (every prototype kept), or "
                       f"--max-states {n} to draw them all")
    return n


def subsample_rows(data: RunData, size: int, seed: int = 0) -> np.ndarray:
    """Sorted rows of a seeded uniform sample of ``size`` states, plus every prototype and
    patch anchor (so the sample may hold a few more)."""
    keep = [p.index[p.valid] for p in data.prototype_sets.values()]
    if data.patches is not None:
        keep.append(data.patches.anchors)
    rng = np.random.default_rng(seed)
    drawn = rng.choice(data.n, min(size, data.n), replace=False)
    return np.unique(np.concatenate([drawn, *keep]).astype(np.int64))


def load_run(run_dir: str | Path, max_states: int | None = None, subsample: int | None = None,
             seed: int = 0) -> RunData:
    """Load a run directory (or a bare dataset directory) for viewing.

    ``max_states``: refuse a larger run before loading it (:func:`check_size`); ``subsample``:
    keep a seeded random ``subsample`` of the states (:func:`subsample_rows`), read from
    memory-mapped arrays so the whole run is never in memory.
    """
    run_dir = Path(run_dir)
    n_total = check_size(run_dir, max_states, subsample)
    sampled = subsample is not None and subsample < n_total
    ds = load_dataset(run_dir, mmap=sampled)
    if ds.path.resolve() == run_dir.resolve():  # given the dataset dir itself
        run_dir = run_dir.parent
    data = RunData(run_dir, ds)
    disc = run_dir / "discovery"
    n = len(ds)
    try:
        if (disc / "embedding.npy").exists():
            emb = np.load(disc / "embedding.npy", allow_pickle=False, mmap_mode="r" if sampled else None)
            emb = emb if sampled else emb.astype(np.float32)
            if emb.shape[0] == n:
                data.embedding = emb
            else:
                data.notes.append(f"embedding.npy has {emb.shape[0]} rows, the dataset {n}: ignored")
        if (disc / "proxies.npz").exists():
            data.proxies = ProxyArrays.load(disc / "proxies.npz")
        if (disc / "patches.npz").exists():
            data.patches = PatchArrays.load(disc / "patches.npz")
        if (disc / "prototypes.json").exists():
            base = read_prototypes(disc / "prototypes.json", "ppa", n)
            pw_ppa = run_dir / "pwnet" / "ppa" / "prototypes.json"
            if pw_ppa.exists():
                rows, note = _filled_rows(pw_ppa, base)
                base = base.with_filled(rows)
                if note:
                    data.notes.append(note)
            data.prototype_sets["ppa"] = base
    except (OSError, ValueError, KeyError, PPAError) as e:  # a half-written artifact must not kill the viewer
        data.notes.append(f"discovery artifacts unreadable: {e}")
        warnings.warn(data.notes[-1], stacklevel=2)
    pw = run_dir / "pwnet"
    if pw.is_dir():
        for sub in sorted(p for p in pw.iterdir() if p.is_dir()):
            f = sub / "prototypes.json"
            if f.exists() and sub.name not in data.prototype_sets:
                try:
                    data.prototype_sets[sub.name] = read_prototypes(f, sub.name, n)
                except (OSError, ValueError, PPAError) as e:
                    data.notes.append(f"{f}: {e}")
    data.prototype_sets, data.set_aliases = merge_identical(data.prototype_sets)
    if not data.prototype_sets:
        data.notes.append("no prototypes yet (run discovery): showing states only")
    if sampled:
        rows = subsample_rows(data, int(subsample), seed)
        data = data.subset(rows)
        data.notes.append(f"showing a random {len(rows):,} of {n_total:,} states (--subsample "
                          f"{subsample}, seed {seed}; every prototype kept)")
    return data


def with_set(data: RunData, p: PrototypeSet) -> str:
    """Offer ``p`` (a set saved while the viewer runs) under its source's name, replacing a
    set of that name; returns the name. The dicts are replaced, not changed in place: no
    reader iterating them sees them change size, and no other entry is renamed (a set that
    grounds the very states of another is offered beside it, not merged, until a restart)."""
    data.prototype_sets = {**data.prototype_sets, p.source: p}
    data.set_aliases = {**data.set_aliases, p.source: p.source}
    return p.source


def merge_identical(sets: dict[str, PrototypeSet]) -> tuple[dict[str, PrototypeSet], dict[str, str]]:
    """One entry per distinct set of prototype states: identical sets are merged.

    Two sources that ground the same states (on LunarLander, heuristic and k-means can) are
    one choice, not two: the first keeps its data and PW-Net, lists the others in ``also``,
    and is offered as ``heuristic = kmeans``.

    Parameters
    ----------
    sets : source -> set, in the order offered.

    Returns
    -------
    (name -> set, in the same order; source -> name for every source given).
    """
    kept: list[PrototypeSet] = []
    aliases: dict[str, str] = {}
    for src, p in sets.items():
        twin = next((q for q in kept if q.same_states(p)), None)
        if twin is None:
            kept.append(p)
            aliases[src] = src
        else:
            twin.also = (*twin.also, src)
            aliases[src] = twin.source
    out = {p.name: p for p in kept}
    return out, {src: sets[to].name for src, to in aliases.items()}


def class_colors(n_classes: int) -> np.ndarray:
    """Distinct RGB uint8 colours per class (tab10, then tab20, then a hue wheel)."""
    base = np.array([[31, 119, 180], [255, 127, 14], [44, 160, 44], [214, 39, 40],
                     [148, 103, 189], [140, 86, 75], [227, 119, 194], [127, 127, 127],
                     [188, 189, 34], [23, 190, 207]], dtype=np.uint8)
    if n_classes <= len(base):
        return base[:n_classes].copy()
    import colorsys

    extra = [tuple(int(255 * c) for c in colorsys.hsv_to_rgb((i * 0.618) % 1.0, 0.65, 0.9))
             for i in range(n_classes - len(base))]
    return np.vstack([base, np.array(extra, dtype=np.uint8)])


GREY = np.array([205, 205, 205], dtype=np.uint8)

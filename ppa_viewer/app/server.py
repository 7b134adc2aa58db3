"""``ppa view``: serve the prototype explorer for one run directory.

Wire into the CLI as ``"view": (ViewConfig, view)``.
"""

from __future__ import annotations

import sys
import threading
import time
from collections.abc import Callable
from dataclasses import dataclass
from pathlib import Path
from typing import Annotated, Literal

import tyro
import viser

from core.data.projection import ProjectionParams
from core.errors import PPAError
from core.threads import DEFAULT_THREADS, set_threads
from ppa_viewer.app.background import BackgroundFit, fallback_params
from ppa_viewer.app.camera import fit_camera, free_fraction
from ppa_viewer.app.data import MAX_STATES, RunData, check_size, load_run
from ppa_viewer.app.scene import SceneDrawer
from ppa_viewer.app.state import ProjectionStore, ViewerState
from ppa_viewer.app.ui import ClientSession

_LOG_LOCK = threading.Lock()


def _log(line: str) -> None:
    """One console line; whole, even when the background fit logs at the same moment."""
    with _LOG_LOCK:
        sys.stdout.write(line + "\n")
        sys.stdout.flush()


@dataclass
class ViewConfig:
    """Explore a run's latent manifold, prototypes and explanations in the browser."""

    run: Annotated[Path, tyro.conf.Positional, tyro.conf.arg(metavar="RUN")]
    """Run directory (holding dataset/, and discovery/ and pwnet/ once they exist)."""
    host: str = "127.0.0.1"
    """Address to bind; the default serves this machine only. Use 0.0.0.0 to expose it."""
    port: int = 8080
    """Port to listen on (the next free one is taken if it is busy)."""
    space: Literal["z", "embedding"] = "z"
    """Initial space: raw latent z, or the learned embedding h_theta(z) (needs discovery)."""
    projection: Literal["umap", "pca"] = "umap"
    """Initial projection to 3-D: UMAP (seeded, cached under RUN/cache/) or PCA (instant). An
    uncached UMAP is fitted in the background: PCA is shown until it is swapped in."""
    n_neighbors: int = 15
    """UMAP n_neighbors."""
    min_dist: float = 0.1
    """UMAP min_dist."""
    seed: int = 0
    """UMAP random seed (also seeds live-mode episodes)."""
    source: str | None = None
    """Initial prototype set (ppa, heuristic, kmeans; default: the first one present)."""
    point_size: float = 0.02
    """Initial point size, in scene units (the cloud's RMS radius is 1)."""
    patches: int = 15
    """Initial number of local PCA patches drawn."""
    policy: Annotated[Path | None, tyro.conf.arg(help_behavior_hint="")] = None
    """Policy for live mode (default: the policy recorded in the dataset manifest)."""
    threads: int = DEFAULT_THREADS
    """CPU threads for torch, numba and BLAS (UMAP, live-mode policy; see core/threads.py)."""
    verbose: bool = False
    """Print click -> panel server times."""
    cache: bool = True
    """Read and write projections under RUN/cache/."""
    max_states: int = MAX_STATES
    """Refuse, before loading, a run with more states than this (the browser draws every one);
    the message says how to go on."""
    subsample: int | None = None
    """Show a seeded random sample of this many states (every prototype kept) instead of all."""


class App:
    """The running viewer: shared run data and one :class:`ClientSession` per client.

    Parameters
    ----------
    cfg : the view's settings.
    data : the run, already loaded (default: loaded from ``cfg.run``).
    start_fit : start fitting an uncached UMAP at once (tests pass False and call
        ``app.fit.start()`` themselves, to look at the viewer before the fit ends).
    log : where console lines go.

    ``params`` is the projection new clients get: the requested one when it is cached or
    instant, else its PCA fallback until ``fit`` (a :class:`BackgroundFit`) has ended well.
    """

    def __init__(self, cfg: ViewConfig, data: RunData | None = None, start_fit: bool = True,
                 log: Callable[[str], None] = _log) -> None:
        self.cfg = cfg
        self.log = log
        self.fit: BackgroundFit | None = None
        run = Path(cfg.run)
        if data is None and not ((run / "dataset" / "manifest.json").exists()
                                 or (run / "manifest.json").exists()):
            raise PPAError(f"no dataset at {run}: expected {run / 'dataset' / 'manifest.json'} "
                           "(run `ppa collect` first)")
        if data is None:  # too many states: said before serving or loading anything
            check_size(run, cfg.max_states, cfg.subsample)
        self.sessions: dict[int, ClientSession] = {}
        self._ready = threading.Event()
        # serve first: the browser fetches and starts the client (seconds with software WebGL)
        # while the run loads; connecting clients wait for the data in their own thread
        self.server = viser.ViserServer(host=cfg.host, port=cfg.port, label="PPA Viewer", verbose=False)
        if cfg.port and self.server.get_port() != cfg.port:  # viser took the next free one
            log(f"port {cfg.port} busy, serving on {self.server.get_port()}")
        # refuse public share tunnels: the button is hidden, and a crafted request is ignored
        self.server.request_share_url = lambda *a, **k: None  # type: ignore[method-assign]
        self.server.gui.configure_theme(show_share_button=False, control_width="large")
        self.server.scene.set_up_direction("+z")
        self.server.initial_camera.position = (1.35, -1.35, 0.95)  # refitted once loaded
        self.server.initial_camera.look_at = (0.0, 0.0, 0.0)
        self.server.on_client_connect(self._on_connect)
        self.server.on_client_disconnect(self._on_disconnect)
        try:
            self._load(data)
        except BaseException:
            self.server.stop()
            raise
        self._frame_initial_camera()
        self._ready.set()
        if self.fit is not None:
            self.fit.on_done(self._on_fit_done)  # first: new clients get the fitted layout
            if start_fit:
                self.fit.start()

    def _load(self, data: RunData | None) -> None:
        cfg = self.cfg
        try:
            self.data = data or load_run(cfg.run, cfg.max_states, cfg.subsample, cfg.seed)
        except PPAError:
            raise
        except Exception as e:  # DatasetError etc.
            raise PPAError(str(e)) from e
        if cfg.space == "embedding" and self.data.embedding is None:
            raise PPAError(f"{cfg.run} has no discovery/embedding.npy: use --space z")
        if cfg.source is not None and self.data.set_key(cfg.source) is None:
            raise PPAError(f"prototype set {cfg.source!r} not found; this run has "
                           f"{sorted(self.data.set_aliases) or 'none'}")
        # the first frame read opens frames.zip (its index is read at load, see
        # core/data/frames.py): done beside the projection load, not when a client connects
        self._warm = threading.Thread(target=self._open_frames, daemon=True)
        self._warm.start()
        self.store = ProjectionStore(self.data, use_disk_cache=cfg.cache)
        want = ProjectionParams(method=cfg.projection, n_neighbors=cfg.n_neighbors,
                                min_dist=cfg.min_dist, seed=cfg.seed)
        self.params = want
        t0 = time.perf_counter()
        if want.method != "pca" and self.store.cached(cfg.space, want) is None:
            # serve now with PCA (instant); the UMAP is fitted in the background and swapped in
            self.params = fallback_params(want)
            self.fit = BackgroundFit(self.store, cfg.space, want, log=self.log)
        proj = self.store.get(cfg.space, self.params)
        if cfg.verbose:
            self.log(f"[ppa view] projection {self.params.method}/{cfg.space}: "
                     f"{'cache' if proj.cached else f'{time.perf_counter() - t0:.1f} s'}")

    def _on_fit_done(self, fit: BackgroundFit) -> None:
        if fit.ok:
            self.params = fit.params  # clients connecting from now on start with it
            self._frame_initial_camera()

    def _frame_initial_camera(self, width: int = 1280, height: int = 800) -> None:
        """Fit the pose new clients start with (and "Reset View" returns to) to the data.

        Each session refits its own camera to its canvas once connected; this pose, for a
        nominal canvas, keeps the first frames and "Reset View" framed too. Frames count as
        squares of the manifest's longest side: no frame is read here, before any client is
        served (at 100k states that read waited for frames.zip's index, issue #31).
        """
        cam = self.server.initial_camera
        drawer = SceneDrawer(self.server.scene, self.new_state())  # draws nothing: extent only
        side = int(self.data.ds.manifest.get("frame_size") or 0) or None
        fit = fit_camera(drawer.extent_points(frame_side=side), cam.fov, width / height,
                         free=free_fraction(width))
        cam.position, cam.look_at = tuple(fit.position), tuple(fit.look_at)

    def new_state(self) -> ViewerState:
        return ViewerState(self.data, self.store, space=self.cfg.space, params=self.params,
                           point_size=self.cfg.point_size, source=self.cfg.source)

    def _open_frames(self) -> None:
        if self.data.ds.has_frames:
            self.data.ds.frame_jpeg(0)

    def _on_connect(self, client: viser.ClientHandle) -> None:
        note = None
        if not self._ready.is_set():  # a big run still loading: say so instead of a blank page
            note = client.add_notification("Loading the run…", "Reading the states and projecting "
                                           "them with PCA.", loading=True, with_close_button=False)
        self._ready.wait()  # runs in viser's thread pool: waiting here blocks no one else
        if note is not None:
            note.remove()
        session = ClientSession(
            self.server, client, self.new_state(), patch_count=self.cfg.patches,
            verbose=self.cfg.verbose, policy=self.cfg.policy, seed=self.cfg.seed,
            before_gui=self._warm.join, fit=self.fit)  # states go out before frames.zip opens
        session.fit_log = self.log  # its own re-projections log to the console too
        session.on_sets_saved = self._sets_changed  # a set one client saves, every client sees
        self.sessions[client.client_id] = session
        if self.fit is not None:  # swaps the fitted layout in (at once if it is ready already)
            self.fit.on_done(session.projection_fitted)

    def _sets_changed(self) -> None:
        for s in list(self.sessions.values()):
            s.sets_changed()

    def _on_disconnect(self, client: viser.ClientHandle) -> None:
        s = self.sessions.pop(client.client_id, None)
        if s is not None:
            s.close()

    @property
    def url(self) -> str:
        return f"http://{self.server.get_host()}:{self.server.get_port()}"

    def stop(self) -> None:
        for s in list(self.sessions.values()):
            s.close()
        self.server.stop()


def view(cfg: ViewConfig) -> None:
    """``ppa view``: serve until interrupted."""
    set_threads(cfg.threads, load=False)  # no torch or numba until a PW-Net, live mode or UMAP needs it
    app = App(cfg, log=_log)
    _log(f"PPA Viewer for {cfg.run} at {app.url}")
    try:
        while True:
            time.sleep(3600)
    finally:
        app.stop()


def main(argv: list[str] | None = None) -> int:
    """Stand-alone entry (``python -m ppa_viewer.app RUN``): the same as ``ppa view RUN``."""
    from ppa_viewer.cli import main as ppa_main

    return ppa_main(["view", *(sys.argv[1:] if argv is None else argv)])

"""Fit a slow projection (UMAP) in a background thread while the viewer shows a fast one (PCA).

``ppa view`` serves at once: a projection that is not cached yet is fitted by a
:class:`BackgroundFit` in a daemon thread, into the shared
:class:`~ppa_viewer.app.state.ProjectionStore` (and so into ``RUN/cache/``, where the next
start finds it). Meanwhile every client is drawn with the PCA of the same space; each client
session registers :meth:`BackgroundFit.on_done` and swaps the fitted layout in when it is
ready. The fit reports the fraction done (:attr:`BackgroundFit.fraction`, for the
notification) and stops within one SGD epoch of :meth:`BackgroundFit.cancel` (PCA stays,
nothing is cached). A fit that raises leaves PCA up and keeps its error for the GUI and the
console. No viser imports here.
"""

from __future__ import annotations

import threading
import time
import traceback
from collections.abc import Callable
from dataclasses import replace

from core.data.projection import Projection, ProjectionParams
from ppa_viewer.app.state import ProjectionStore


class Cancelled(Exception):
    """Raised inside a fit's progress callback to stop it (see :meth:`BackgroundFit.cancel`)."""


def fallback_params(params: ProjectionParams) -> ProjectionParams:
    """The instant projection shown while ``params`` is fitted: PCA, everything else equal."""
    return replace(params, method="pca")


class BackgroundFit:
    """One projection fitted in a daemon thread; callbacks run when it ends.

    Parameters
    ----------
    store : the shared projection store; the result lands in it (and in its disk cache).
    space : the space to project (``z`` or ``embedding``).
    params : the projection to fit (normally UMAP).
    log : where the start and end lines go (the console).
    """

    def __init__(self, store: ProjectionStore, space: str, params: ProjectionParams,
                 log: Callable[[str], None] = print) -> None:
        self.store, self.space, self.params = store, space, params
        self.log = log
        self.result: Projection | None = None
        self.error: str | None = None
        self.seconds: float | None = None  # wall time of the fit, once it ended
        self.fraction = 0.0  # share of the fit done, in [0, 1] (reported by the fit itself)
        self.stage = ""  # the fit's current stage (neighbours, graph, init, layout)
        self.cancelled = False  # True once the fit stopped on :meth:`cancel`
        self._t0: float | None = None
        self._cancel = threading.Event()
        self._done = threading.Event()
        self._lock = threading.Lock()
        self._callbacks: list[Callable[[BackgroundFit], None]] = []
        self._thread = threading.Thread(target=self._run, daemon=True,
                                        name=f"ppa-fit-{params.method}-{space}")

    @property
    def name(self) -> str:
        return self.params.method.upper()

    @property
    def started(self) -> bool:
        return self._t0 is not None

    @property
    def done(self) -> bool:
        return self._done.is_set()

    @property
    def ok(self) -> bool:
        """True once the fit has ended without an error."""
        return self.done and self.error is None

    @property
    def elapsed(self) -> float:
        """Seconds since the fit started (its duration once it ended; 0 before it starts)."""
        if self.seconds is not None:
            return self.seconds
        return 0.0 if self._t0 is None else time.monotonic() - self._t0

    def start(self) -> BackgroundFit:
        """Start the thread (once); returns ``self``."""
        with self._lock:
            if self._t0 is None:
                self._t0 = time.monotonic()
                self._thread.start()
        return self

    def wait(self, timeout: float | None = None) -> bool:
        """Block until the fit ended (or ``timeout`` seconds); True when it ended."""
        return self._done.wait(timeout)

    def cancel(self) -> None:
        """Ask the fit to stop: it ends (cancelled, PCA stays, nothing cached) at its next
        progress report, within one SGD epoch; no effect once it ended."""
        self._cancel.set()

    def on_done(self, fn: Callable[[BackgroundFit], None]) -> None:
        """Call ``fn(self)`` when the fit ends, from the fit's thread; at once if it has ended."""
        with self._lock:
            if not self._done.is_set():
                self._callbacks.append(fn)
                return
        self._call(fn)

    def status(self) -> str:
        """One line for the GUI: fitting (with the elapsed time), ready, or failed."""
        if not self.started:
            return f"{self.name} waiting to start"
        if not self.done:
            return (f"{self.name} fitting in the background… {100 * self.fraction:.0f} % "
                    f"({self.elapsed:.0f} s)")
        if self.cancelled:
            return f"{self.name} cancelled after {self.elapsed:.1f} s"
        if self.error is not None:
            return f"{self.name} failed after {self.elapsed:.1f} s: {self.error}"
        return f"{self.name} ready (fitted in {self.elapsed:.1f} s, cached)"

    def _run(self) -> None:
        n = len(self.store.data.space(self.space))
        self.log(f"[ppa view] {self.name} fitting in the background ({n:,} states, space "
                 f"{self.space}); PCA is shown until it is ready")
        try:
            self.result = self.store.get(self.space, self.params, self._progress)
            self.fraction = 1.0
        except Cancelled:
            self.cancelled = True
            self.error = "cancelled"
        except Exception as e:  # noqa: BLE001 - any failure leaves PCA up and is reported
            self.error = f"{type(e).__name__}: {e}"
        self.seconds = time.monotonic() - (self._t0 or time.monotonic())
        if self.cancelled:
            self.log(f"[ppa view] {self.name} cancelled after {self.seconds:.1f} s; PCA stays")
        elif self.error is None:
            where = f", cached in {self.store.data.cache_dir}" if self.store.use_disk_cache else ""
            self.log(f"[ppa view] {self.name} ready in {self.seconds:.1f} s{where}: swapping it in")
        else:
            self.log(f"[ppa view] {self.name} failed after {self.seconds:.1f} s ({self.error}); "
                     "PCA stays")
        with self._lock:
            self._done.set()
            callbacks, self._callbacks = self._callbacks, []
        for fn in callbacks:
            self._call(fn)

    def _progress(self, fraction: float, stage: str) -> None:
        """The fit's progress callback: record it, and stop the fit if cancelled."""
        self.fraction, self.stage = fraction, stage
        if self._cancel.is_set():
            raise Cancelled(f"{self.name} fit cancelled")

    def _call(self, fn: Callable[[BackgroundFit], None]) -> None:
        try:
            fn(self)
        except Exception:  # noqa: BLE001 - one client's failed swap must not stop the others
            self.log(f"[ppa view] swapping in {self.name} failed:\n{traceback.format_exc()}")

"""The View tab's projection controls of one client: Apply, and a UMAP fitted in the
background (progress in a notification and the status line, a cancel button, the layout
swapped in when it is ready).

:class:`ProjectionControls` is mixed into :class:`ppa_viewer.app.ui.ClientSession` (one level,
no state of its own): it uses the session's ``server``, ``client``, ``st``, ``draw``, ``fit``,
``server_fit``, ``_fallback``, ``_fit_note``, ``_closed``, ``live``, ``fit_log`` and its GUI
handles (``gui_method``, ``gui_nn``, ``gui_md``, ``gui_space``, ``gui_proj_status``,
``gui_cancel_fit``), and its ``redraw`` and ``fit_view``.
"""

from __future__ import annotations

import asyncio
import threading
from dataclasses import replace
from typing import Any

import numpy as np
import viser

from core.data.projection import ProjectionParams
from ppa_viewer.app.background import BackgroundFit, fallback_params
from ppa_viewer.app.offload import in_daemon
from ppa_viewer.app.state import ViewerState


def projection_status(st: ViewerState, fit: BackgroundFit | None) -> str:
    """The View tab's line on the projection shown, and on a fit still running or failed."""
    line = f"projection: **{st.params.method.upper()}** of {st.space}"
    if fit is not None and fit.space == st.space and st.params != fit.params and not fit.ok:
        line += f" · _{fit.status()}_"
    return line


class ProjectionControls:
    """Projection and background-fit callbacks of a client session (see the module docstring)."""

    fit: BackgroundFit | None
    server_fit: BackgroundFit | None
    st: ViewerState
    server: viser.ViserServer
    client: viser.ClientHandle
    _fit_note: Any
    _fallback: ProjectionParams
    _closed: threading.Event

    def _follow_fit(self, fit: BackgroundFit) -> None:
        """Show ``fit``'s progress (notification, status line) and its cancel button until it ends."""
        self._drop_fit_note()  # a fit followed before (the server's) is no longer shown
        self.fit, self._fallback = fit, self.st.params
        self._fit_note = self.client.add_notification(
            f"{fit.name} fitting…", self._fit_note_body(), loading=True, with_close_button=False)
        self.gui_cancel_fit.visible = True
        threading.Thread(target=self._tick_fit, daemon=True, name="ppa-fit-progress").start()

    def _drop_fit_note(self) -> None:
        """Remove the fit's notification and hide its cancel button."""
        if self._fit_note is not None:
            self._fit_note.remove()
            self._fit_note = None
        self.gui_cancel_fit.visible = False

    def _fit_note_body(self) -> str:
        fit = self.fit
        assert fit is not None
        return (f"Showing PCA meanwhile; the {fit.name} layout replaces it when it is ready "
                f"(cached for the next start). {100 * fit.fraction:.0f} % done, "
                f"{fit.elapsed:.0f} s so far.")

    def _tick_fit(self, every: float = 1.0) -> None:
        """Count the seconds in the notification and the View tab until the fit ends.

        This thread only asks each second: the event loop writes, as it runs :meth:`_adopt`,
        so no tick's line, read before the fit ended, can land after the adopt's final one.
        """
        fit = self.fit
        assert fit is not None
        loop = self.server.get_event_loop()
        while not fit.wait(every) and not self._closed.is_set():
            loop.call_soon_threadsafe(self._show_fit_progress)

    def _show_fit_progress(self) -> None:
        """One tick of :meth:`_tick_fit`, on the event loop; nothing once the fit has ended
        (:meth:`_adopt`, queued behind, owns the line and the notification then)."""
        fit = self.fit
        if fit is None or fit.done or self._closed.is_set():
            return
        if self._fit_note is not None:
            self._fit_note.body = self._fit_note_body()
        self.gui_proj_status.content = projection_status(self.st, fit)

    def projection_fitted(self, fit: BackgroundFit) -> None:
        """:meth:`BackgroundFit.on_done` callback (fit thread): swap in, on the event loop."""
        if self._closed.is_set():
            return
        asyncio.run_coroutine_threadsafe(self._adopt(fit), self.server.get_event_loop())

    async def _adopt(self, fit: BackgroundFit) -> None:
        """Show the fitted layout if this client still shows the fallback; else just say so."""
        if fit is not self.fit:  # a fit this client no longer follows (it re-projected since)
            return
        self._drop_fit_note()
        if fit.cancelled:
            self.client.add_notification(f"{fit.name} cancelled", f"Stopped after {fit.seconds:.0f} s; "
                                         "PCA stays.", auto_close_seconds=6.0, with_close_button=True)
        elif not fit.ok:
            self.client.add_notification(f"{fit.name} failed", f"{fit.error}. PCA stays; the console "
                                         "has the details.", color="red", with_close_button=True)
        elif self._fallback != fit.params and (self.st.space, self.st.params) == (fit.space,
                                                                                  self._fallback):
            self.st.params = fit.params
            self.gui_method.value = fit.params.method
            self._sync_umap_sliders()
            self.live.trail = []  # placed with the old layout; the live agent goes on in the new
            self.draw.draw_live(np.zeros((0, 3), np.float32))
            self.redraw()
            self.fit_view()
            self.client.add_notification(f"{fit.name} ready", f"Fitted in {fit.seconds:.0f} s and "
                                         "swapped in; the next start loads it from the cache.",
                                         auto_close_seconds=6.0, with_close_button=True)
        self.gui_proj_status.content = projection_status(self.st, fit)

    async def _on_apply_projection(self, _: viser.GuiEvent) -> None:
        params = replace(self.st.params, method=self.gui_method.value, n_neighbors=int(self.gui_nn.value),
                         min_dist=float(self.gui_md.value))
        space = self.gui_space.value
        if self.fit is not None and self.fit is not self.server_fit and not self.fit.done:
            old, self.fit = self.fit, None  # this client's previous re-projection, superseded:
            old.cancel()  # cancelled, and its end says nothing (see _adopt)
            self._drop_fit_note()
        if params.method == "umap" and self.st.store.cached(space, params) is None:
            await self._reproject_in_background(space, params)
            return
        note = self.client.add_notification("Projecting…", f"{params.method} on {space}", loading=True,
                                            with_close_button=False)
        try:
            await in_daemon(self.st.store.get, space, params, name="ppa-projection")
        finally:
            note.remove()
        self.st.space, self.st.params = space, params
        self.gui_proj_status.content = projection_status(self.st, self.fit)
        self.redraw()
        self.fit_view()  # a new layout: frame it

    async def _reproject_in_background(self, space: str, params: ProjectionParams) -> None:
        """An uncached UMAP: show the space's PCA at once, fit the UMAP in a thread (progress
        in a notification, a cancel button) and swap it in when it is ready."""
        fallback = fallback_params(params)
        await asyncio.get_running_loop().run_in_executor(None, self.st.store.get, space, fallback)
        self.st.space, self.st.params = space, fallback
        self.redraw()
        self.fit_view()
        fit = BackgroundFit(self.st.store, space, params, log=self.fit_log)
        self._follow_fit(fit)
        fit.on_done(self.projection_fitted)
        fit.start()
        self.gui_proj_status.content = projection_status(self.st, fit)

    def _sync_umap_sliders(self) -> None:
        """UMAP's own sliders are greyed out while PCA is picked (PCA ignores them)."""
        off = self.gui_method.value != "umap"
        self.gui_nn.disabled = self.gui_md.disabled = off


"""One browser client's GUI: panels, callbacks, live mode. Logic lives in :mod:`.state`."""

from __future__ import annotations

import asyncio
import threading
import time
from collections.abc import Callable
from pathlib import Path

import numpy as np
import viser
from viser import _messages  # viser internal, pinned <1.2 in pyproject.toml

from ppa_viewer.app.background import BackgroundFit
from ppa_viewer.app.camera import CameraFit, fit_camera, free_fraction
from ppa_viewer.app.colour_panel import ColourPanel
from ppa_viewer.app.compare import CompareTab
from ppa_viewer.app.curate import CuratePanel
from ppa_viewer.app.export_panel import ExportPanel
from ppa_viewer.app.gallery import gallery_js, parse_pick, picture_html
from ppa_viewer.app.hints import (
    NO_FRAME_YET,
    legend_html,
    loading_frame,
    overlap_note,
    placeholder_frame,
)
from ppa_viewer.app.jump import resolve_jump
from ppa_viewer.app.legend import colour_bar_html, marker_legend_html
from ppa_viewer.app.live import ACTORS, LiveRunner
from ppa_viewer.app.offload import in_daemon
from ppa_viewer.app.panel_probe import PANEL_MARK_HTML, parse_drawn, parse_free, probe_js
from ppa_viewer.app.projection_controls import ProjectionControls, projection_status
from ppa_viewer.app.prototype_panel import find_prototype, prototype_markdown, prototype_title
from ppa_viewer.app.scene import SceneDrawer
from ppa_viewer.app.state import (
    Panel,
    ViewerState,
    episode_rows,
    format_action,
    prototype_names,
)


class ClientSession(ProjectionControls):
    """GUI + scene of one client. ``timings`` records click -> panel server times (ms).

    ``fit``, when given, is the UMAP the server fits in the background while this client
    shows its PCA: a notification counts the seconds, and :meth:`projection_fitted` swaps the
    layout in (points, patches, prototypes, selection, trajectory) when it is ready.
    """

    def __init__(self, server: viser.ViserServer, client: viser.ClientHandle, st: ViewerState,
                 patch_count: int = 30, verbose: bool = False, policy: Path | None = None,
                 seed: int = 0, before_gui: Callable[[], object] | None = None,
                 fit: BackgroundFit | None = None, warm_after: float = 20.0) -> None:
        self.server, self.client, self.st = server, client, st
        self.verbose = verbose
        self.fit = fit  # the fit this client follows: the server's, or its own re-projection
        self.server_fit = fit
        self.fit_log: Callable[[str], None] = print  # where this client's own fits log
        # called when this client saved a prototype set: the server tells every client
        self.on_sets_saved: Callable[[], None] = self.sets_changed
        self._fallback = st.params  # the layout a finished fit may replace
        self._fit_note: viser.NotificationHandle | None = None
        self._closed = threading.Event()
        self.draw = SceneDrawer(client.scene, st)
        self.draw.on_proto_click = self.select_prototype
        self.selection = np.zeros(0, np.int64)
        self.traj_rows: np.ndarray | None = None
        self.nearest: int | None = None
        self.proto_selected: int | None = None  # the prototype (position in the set) shown
        self.timings: list[float] = []
        self.last_fit: CameraFit | None = None  # the camera pose last set by :meth:`fit_view`
        self.panel_free: tuple[float, float] | None = None  # measured by the page (panel_probe)
        self._refit_pending = False  # a measurement waits for the page to show the last fit
        self._last_node_click = 0.0
        self._play_stop = threading.Event()
        self.live = LiveRunner(self, policy=policy, seed=seed)
        # the first scene goes out as one batch, camera fit included: the page draws it once.
        # Every message window that touches the scene costs the page a render of all states
        # (seconds each for 100k states in software WebGL, more as the fitted camera comes
        # closer), and the states alone were drawn, then redrawn for each later layer (#31)
        with client.atomic():
            self.draw.draw_states()
            if before_gui is not None:
                before_gui()
            self._build_gui(patch_count)
            self.draw.redraw_all(self.gui_patches.value, int(self.gui_patch_count.value), None, None,
                                 None, states=False)
            self.refresh_markers()
            self._register_scene_events()
            client.camera.on_update(self._on_camera)
            self.fit_view(keep_direction=False)  # the data framed on load, beside the panel
        # load the PW-Net before the first click (torch import and weights: seconds), but once
        # the page has drawn the states: the import beside the page's first render, on two
        # cores, made the first frame 14.6 s instead of 5.6 s at 100k states (#31). A page
        # that never says so (no probe) gets it after `warm_after` s; a click loads it anyway.
        self._warmed = threading.Event()
        self._warm_timer = threading.Timer(warm_after, self.warm_scorer)
        self._warm_timer.daemon = True
        self._warm_timer.start()
        if fit is not None and not fit.done and st.params != fit.params:
            self._follow_fit(fit)

    def sets_changed(self) -> None:
        """The run's prototype sets changed (a curated set saved, by this client or another):
        offer them in the set dropdown and refresh the Compare table."""
        if self._closed.is_set():
            return
        gui_source = getattr(self, "gui_source", None)
        if gui_source is not None:
            gui_source.options = tuple(self.st.data.prototype_sets)
        compare = getattr(self, "compare", None)
        if compare is not None:
            compare.refresh()

    def warm_scorer(self) -> None:
        """Load the current set's PW-Net in a background thread, once (see ``__init__``)."""
        if self._warmed.is_set() or self._closed.is_set():
            return
        self._warmed.set()
        self._warm_timer.cancel()
        threading.Thread(target=self.st.scorer, daemon=True, name="ppa-scorer").start()

    def close(self) -> None:
        """The client left (or the server stops): stop live mode and progress updates."""
        self._closed.set()
        self._warm_timer.cancel()
        self.live.stop()

    # ------------------------------------------------------------------ GUI
    def _build_gui(self, patch_count: int) -> None:
        gui, st, ds = self.client.gui, self.st, self.st.data.ds
        gui.configure_theme(show_share_button=False, control_width="large")
        gui.add_markdown(f"**{ds.env_id}** · {len(ds):,} states · {ds.n_classes} classes"
                         + "".join(f"\n\n_{n}_" for n in st.data.notes))
        # the class legend, above the tabs: readable whatever tab is open
        self.gui_legend = gui.add_html(self._legend())
        self.gui_markers = gui.add_html("")  # a legend entry for every kind of marker drawn
        # the page measures the panel over its canvas and reports it here (panel_probe)
        self._gui_probe = gui.add_text("panel", "", visible=False)
        self._gui_probe.on_update(self._on_panel_probe)
        # viser internal, pinned <1.2 in pyproject.toml: _websock_connection, _messages, _impl
        self.client._websock_connection.queue_message(
            _messages.RunJavascriptMessage(source=probe_js(self._gui_probe._impl.uuid)))
        # a click on a gallery picture comes back here (gallery.py)
        self._gui_pick = gui.add_text("gallery pick", "", visible=False)
        self._gui_pick.on_update(self._on_gallery_pick)
        self.client._websock_connection.queue_message(
            _messages.RunJavascriptMessage(source=gallery_js(self._gui_pick._impl.uuid)))
        tabs = gui.add_tab_group()
        with tabs.add_tab("State"):  # no icons on the tabs: with them the fifth wraps to a row of its own
            self.gui_jump = gui.add_text("go to", "", hint="a state id (e.g. 120) or a prototype "
                                         "(as named in the panel, or p0, p1, ...); Enter")
            self.gui_jump.on_update(self._on_jump)
            self.gui_frame = gui.add_image(placeholder_frame(NO_FRAME_YET), label="frame", format="jpeg")
            self.gui_panel = gui.add_markdown("_Click a state in the scene._")
            with gui.add_folder("Episode"):
                self.gui_step = gui.add_button_group("step", ("◀ back", "▶ forward", "▶▶ play", "■ stop"))
                self.gui_step.on_click(self._on_step_button)
                self.gui_traj = gui.add_checkbox("draw trajectory", True)
                self.gui_traj.on_update(lambda _: self._draw_traj())
        with tabs.add_tab("View"):
            self.gui_proj_status = gui.add_markdown(projection_status(st, self.fit))
            self.gui_space = gui.add_dropdown("space", tuple(st.data.spaces), initial_value=st.space)
            self.gui_method = gui.add_dropdown("projection", ("umap", "pca"), initial_value=st.params.method)
            self.gui_method.on_update(lambda _: self._sync_umap_sliders())
            self.gui_nn = gui.add_slider("UMAP neighbours", 2, 100, 1, st.params.n_neighbors,
                                         hint="UMAP n_neighbors: larger keeps more global structure")
            md = st.params.min_dist  # the range holds any value given on the command line
            self.gui_md = gui.add_slider("UMAP min dist", min(0.0, md), max(0.99, md), 0.01, md,
                                         hint="UMAP min_dist: smaller packs clusters tighter")
            self._sync_umap_sliders()
            self.gui_apply = gui.add_button("Apply projection", icon=viser.Icon.REFRESH)
            self.gui_apply.on_click(self._on_apply_projection)
            self.gui_cancel_fit = gui.add_button("Cancel UMAP fit", icon=viser.Icon.X, visible=False,
                                                 hint="stop the fit; the PCA layout stays")
            self.gui_cancel_fit.on_click(lambda _: self.fit.cancel() if self.fit is not None else None)
            self.gui_size = gui.add_slider("point size", 0.002, 0.1, 0.001, st.point_size)
            self.gui_size.on_update(self._on_point_size)
            self.colour = ColourPanel(self)
            with gui.add_folder("Classes (uncheck to grey out)"):
                self.gui_classes = []
                for c, name in enumerate(ds.class_names):
                    cb = gui.add_checkbox(name, c not in st.greyed)
                    cb.on_update(self._class_toggle(c))
                    self.gui_classes.append(cb)
            with gui.add_folder("Patches"):
                n_patch = len(st.data.patches) if st.data.patches is not None else 0
                self.gui_patches = gui.add_checkbox("local patches", n_patch > 0, disabled=n_patch == 0,
                                                    hint="translucent discs: local PCA planes")
                self.gui_patch_count = gui.add_slider("patch count", 0, max(n_patch, 1), 1,
                                                      min(patch_count, n_patch))
                self.gui_patches.on_update(lambda _: self._draw_patches())
                self.gui_patch_count.on_update(lambda _: self._draw_patches())
        with tabs.add_tab("Prototypes"):
            sets = tuple(st.data.prototype_sets) or ("(none)",)
            self.gui_source = gui.add_dropdown("prototype set", sets, initial_value=st.source or sets[0])
            self.gui_source.on_update(self._on_source)
            note = overlap_note(st.data.prototype_sets)
            if note:
                gui.add_markdown(note)
            self.gui_show_frames = gui.add_checkbox("frames in scene", True)
            self.gui_show_proxies = gui.add_checkbox("proxy arrows", True, hint="ppa set: learned proxy "
                                                     "theta_q → momentum twin theta_m → prototype")
            for h in (self.gui_show_frames, self.gui_show_proxies):
                h.on_update(self._on_proto_display)
            # the sets' own tabs inside: seven tabs in one row would wrap (test_data_browser)
            sub = gui.add_tab_group()
            with sub.add_tab("Gallery"):
                self.gallery = gui.add_folder("Gallery (click a picture to select it)")
                self._gallery_items: list[viser.GuiMarkdownHandle | viser.GuiHtmlHandle] = []
                self._fill_gallery()
            with sub.add_tab("Compare"):
                self.compare = CompareTab(gui, st.data)
            with sub.add_tab("Curate"):
                self.curate = CuratePanel(self)
        with tabs.add_tab("Export"):
            self.export = ExportPanel(self)
        with tabs.add_tab("Live"):
            gui.add_markdown("Play an episode with the agent; see where it is on the manifold "
                             "and which prototypes drive it.")
            self.gui_live_actor = gui.add_dropdown("agent", ACTORS, hint="who acts; the other's action "
                                                   "is shown beside (no PW-Net yet: the black box)")
            self.gui_live_seed = gui.add_number("seed", self.live.seed, step=1, min=0)
            self.gui_live_start = start = gui.add_button("Play episode", icon=viser.Icon.PLAYER_PLAY)
            self.gui_live_stop = stop = gui.add_button("Stop", icon=viser.Icon.PLAYER_STOP)
            start.on_click(lambda _: self.start_live())
            stop.on_click(lambda _: self.live.stop())
            self.gui_live_frame = gui.add_image(np.full((96, 96, 3), 240, np.uint8), label="live", format="jpeg")
            self.gui_live = gui.add_markdown("_not running_")

    def _legend(self, probe: bool = True) -> str:
        """The class legend and a colouring's colour bar, with the mark the page's panel
        probe finds the panel by (``probe``)."""
        c = self.colour.current if hasattr(self, "colour") else None
        return (legend_html(self.st.data.ds.class_names, self.st.palette, self.st.greyed)
                + (colour_bar_html(c) if c is not None else "") + (PANEL_MARK_HTML if probe else ""))

    def refresh_markers(self) -> None:
        """The marker legend, for what the scene holds now (sent only when it changes)."""
        md = marker_legend_html(self.draw.drawn())
        if self.gui_markers.content != md:
            self.gui_markers.content = md

    def start_live(self) -> None:
        """The Play button: the agent and seed the Live tab shows."""
        self.live.prefer, self.live.seed = self.gui_live_actor.value, int(self.gui_live_seed.value)
        self.live.start()

    def clear_selection(self) -> None:
        """Forget the box selection and the clicked state; their scene nodes go."""
        self.selection = np.zeros(0, np.int64)
        self.st.selected, self.nearest, self.traj_rows = None, None, None
        with self.client.atomic():
            self.client.scene.remove_by_name("/selection")  # the clicked state, its ring, the box
            self.draw.draw_trajectory(None, None)
            self.export.show_count(0)
            self.gui_frame.image = placeholder_frame(NO_FRAME_YET)
            self.gui_frame.label = "frame"
            self.gui_panel.content = "_Click a state in the scene._"
        self.refresh_markers()

    async def _on_jump(self, _: viser.GuiEvent) -> None:
        """The "go to" field: show the state or prototype typed."""
        st, p = self.st, self.st.protos
        names = prototype_names(st.data, p) if p is not None else []
        try:
            i = resolve_jump(self.gui_jump.value, st.data.n, names,
                             p.index if p is not None else np.zeros(0, np.int64),
                             p.valid if p is not None else np.zeros(0, bool))
        except ValueError as e:
            self.client.add_notification("Go to", str(e), color="red", auto_close_seconds=5.0,
                                         with_close_button=True)
            return
        await self.show_state_async(i)

    def _fill_gallery(self) -> None:
        for h in self._gallery_items:
            h.remove()
        self._gallery_items = []
        p, ds = self.st.protos, self.st.data.ds
        if p is None:
            return
        names = prototype_names(self.st.data, p)
        with self.gallery:
            for k in range(len(p)):
                if not p.valid[k]:
                    self._gallery_items.append(self.client.gui.add_markdown(f"{names[k]}: class never seen"))
                    continue
                i = int(p.index[k])
                label = f"{names[k]} · black box: {format_action(ds, i)}"
                img = ds.frame(i) if ds.has_frames else np.full((64, 64, 3), 200, np.uint8)
                self._gallery_items.append(self.client.gui.add_html(picture_html(img, k, label)))

    def live_names(self) -> list[str]:
        p = self.st.protos
        return prototype_names(self.st.data, p) if p is not None else []

    # ------------------------------------------------------------- callbacks
    def _class_toggle(self, c: int):
        async def cb(event: viser.GuiEvent) -> None:
            self.st.set_class_visible(c, bool(self.gui_classes[c].value))
            self.draw.update_colors()
            self.gui_legend.content = self._legend()
        return cb

    async def _on_point_size(self, _: viser.GuiEvent) -> None:
        self.st.point_size = float(self.gui_size.value)
        self.draw.update_point_size()

    def _draw_patches(self) -> None:
        self.draw.draw_patches(bool(self.gui_patches.value), int(self.gui_patch_count.value))
        self.refresh_markers()

    def free_area(self) -> tuple[float, float]:
        """The canvas-width interval beside the panel: the page's measurement, else a guess."""
        if self.panel_free is not None:
            return self.panel_free
        return (0.0, free_fraction(self.client.camera.image_width))

    async def _on_panel_probe(self, _: viser.GuiEvent) -> None:
        """The page measured the panel: refit if that moves the free area and the camera is
        still where the last fit put it (a camera the user moved is left alone).

        The page may still be reporting the pose it had before the fit arrived (its messages
        cross the server's): then the refit waits until it reports the fitted pose
        (:meth:`_on_camera`).
        """
        if parse_drawn(self._gui_probe.value):
            self.warm_scorer()
        free = parse_free(self._gui_probe.value)
        if free is None or free == self.panel_free:
            return
        self.panel_free = free
        fit = self.last_fit
        if fit is None or np.abs(np.subtract(fit.free, free)).max() < 0.01:
            return
        if self._at_last_fit():
            self.fit_view()
        else:
            self._refit_pending = True

    async def _on_camera(self, _: viser.CameraHandle) -> None:
        """A camera report from the page: the frames turn to face it; a refit waiting for
        the fitted pose runs now."""
        self.draw.face_camera(tuple(self.client.camera.wxyz))
        if self._refit_pending and self._at_last_fit():
            self.fit_view()

    def _at_last_fit(self) -> bool:
        fit, cam = self.last_fit, self.client.camera
        return fit is not None and bool(np.allclose(np.r_[cam.position, cam.look_at],
                                                    np.r_[fit.position, fit.look_at], atol=1e-3))

    def fit_view(self, keep_direction: bool = True) -> CameraFit | None:
        """Point this client's camera so everything drawn is in view, beside the panel
        (in the free area of :meth:`free_area`).

        ``keep_direction`` keeps the client's viewing direction (a projection change), else
        the default one (on load). Returns the pose set, or ``None`` before the client has
        reported its camera (viser needs its fov and canvas size).
        """
        cam = self.client.camera
        if cam.update_timestamp == 0.0:
            return None
        direction = np.asarray(cam.look_at) - np.asarray(cam.position) if keep_direction else None
        if direction is not None and np.linalg.norm(direction) < 1e-9:
            direction = None
        fit = fit_camera(self.draw.extent_points(), cam.fov, cam.aspect, direction,
                         free=self.free_area())
        with self.client.atomic():
            cam.up_direction = fit.up
            cam.position = fit.position
            cam.look_at = fit.look_at
        self.last_fit = fit
        self._refit_pending = False  # fitted into the area known now
        return fit

    def redraw(self) -> None:
        self.draw.redraw_all(bool(self.gui_patches.value), int(self.gui_patch_count.value),
                             self.st.selected, self.nearest, self.traj_rows if self.gui_traj.value else None)
        if len(self.selection):
            self.draw.draw_box_selection(self.selection)
        self.curate.draw_marked()
        self.refresh_markers()

    async def _on_source(self, _: viser.GuiEvent) -> None:
        if self.gui_source.value not in self.st.data.prototype_sets:
            return
        self.st.source = self.gui_source.value
        self.draw.draw_prototypes()
        self._fill_gallery()
        if self.st.selected is not None:
            self.show_state(self.st.selected)
        self.refresh_markers()
        await self.colour.set_changed()

    async def _on_proto_display(self, _: viser.GuiEvent) -> None:
        self.draw.show_frames = bool(self.gui_show_frames.value)
        self.draw.show_proxies = bool(self.gui_show_proxies.value)
        self.draw.draw_prototypes()
        self.refresh_markers()

    async def select_prototype(self, k: int) -> Panel | None:
        """Select prototype ``k`` of the current set (a click on its frame, marker, proxy or
        gallery picture): the State tab names it and shows its trust figures."""
        self._last_node_click = time.monotonic()
        p = self.st.protos
        if find_prototype(p, k) is None:
            return None
        await self.colour.prototype_picked(k)
        return await self.show_state_async(int(p.index[k]), proto=int(k))

    async def _on_gallery_pick(self, _: viser.GuiEvent) -> None:
        k = parse_pick(self._gui_pick.value)
        if k is not None:
            await self.select_prototype(k)

    def _register_scene_events(self) -> None:
        @self.client.scene.on_click()
        async def _(event: viser.SceneClickEvent) -> None:
            if time.monotonic() - self._last_node_click < 0.3:
                return  # a prototype marker took this click
            t0 = time.perf_counter()
            i = self.st.pick(np.asarray(event.ray_origin), np.asarray(event.ray_direction))
            panel = await self.show_state_async(i) if i is not None else None
            self._record_timing(t0, panel)

        @self.client.scene.on_rect_select(modifier="shift")
        async def _(event: viser.SceneRectSelectEvent) -> None:
            cam = event.client.camera
            from ppa_viewer.app.state import rect_select

            self.selection = rect_select(self.st.coords, cam.position, cam.wxyz, cam.fov, cam.aspect,
                                         event.screen_min, event.screen_max)
            self.export.show_count(len(self.selection))
            self.draw.draw_box_selection(self.selection)
            self.refresh_markers()

    def _record_timing(self, t0: float, panel: Panel | None) -> None:
        ms = (time.perf_counter() - t0) * 1e3
        self.timings.append(ms)
        if self.verbose:
            print(f"[ppa view] click -> panel {ms:.1f} ms (state {panel.index if panel else None})",
                  flush=True)

    # ------------------------------------------------------------- panel
    def show_state(self, i: int) -> Panel:
        self.st.selected = int(i)
        self.proto_selected = None
        panel = self.st.panel(int(i))
        self.show_panel(panel)
        return panel

    async def show_state_async(self, i: int, wait_s: float = 0.15,
                               proto: int | None = None) -> Panel | None:
        """:meth:`show_state` off the event loop; a loading placeholder if it takes a while.

        The frame and the explanation are fetched in a worker thread (the first explanation
        may load a PW-Net); when that takes more than ``wait_s``, the frame slot and the panel
        say so meanwhile. Returns ``None`` when another state was picked in between.
        ``proto``: the prototype (position in the set) this state is shown as.
        """
        self.st.selected = int(i)
        self.proto_selected = proto
        loop = asyncio.get_running_loop()
        pending = loop.call_later(wait_s, self.show_loading, int(i))
        try:
            frame, panel = await in_daemon(self._fetch, int(i), name="ppa-panel")
        finally:
            pending.cancel()
        if self.st.selected != i:
            return None
        self.show_panel(panel, frame)
        return panel

    def _fetch(self, i: int) -> tuple[np.ndarray | None, Panel]:
        ds = self.st.data.ds
        return (ds.frame(i) if ds.has_frames else None), self.st.panel(i)

    def show_loading(self, i: int) -> None:
        """The frame slot and panel while state ``i`` is fetched; its marker is drawn at once."""
        if self.st.selected != i:
            return
        with self.client.atomic():
            self.gui_frame.image = loading_frame(i)
            self.gui_frame.label = f"state {i}: loading…"
            self.gui_panel.content = (f"_Loading state {i}: its frame and explanation (the first "
                                      "one loads the PW-Net)…_")
            self.draw.draw_selection(i, None)

    def show_panel(self, panel: Panel, frame: np.ndarray | None = None) -> None:
        ds = self.st.data.ds
        self.nearest = panel.expl.nearest if panel.expl is not None else None
        with self.client.atomic():
            if ds.has_frames:
                self.gui_frame.image = ds.frame(panel.index) if frame is None else frame
            k, p = self.proto_selected, self.st.protos
            if k is not None and p is not None and find_prototype(p, k) == k \
                    and int(p.index[k]) == panel.index:
                self.gui_frame.label = f"{prototype_title(self.st.data, p, k)}: state {panel.index}"
                self.gui_panel.content = (prototype_markdown(self.st.data, p, k) + "\n\n---\n\n"
                                          + panel.markdown)
            else:
                self.gui_frame.label = f"state {panel.index}: {panel.class_name}"
                self.gui_panel.content = panel.markdown
            self.draw.draw_selection(panel.index, self.nearest)
            self.curate.show_selected(panel.index, frame)
            new_rows = None if self.traj_rows is not None and panel.index in self.traj_rows else \
                episode_rows(ds, panel.episode)
            if new_rows is not None:
                self.traj_rows = new_rows
            self._draw_traj()

    def _draw_traj(self) -> None:
        self.draw.draw_trajectory(self.traj_rows if self.gui_traj.value else None, self.st.selected)
        self.refresh_markers()

    def step_target(self, delta: int) -> int | None:
        """The row ``delta`` steps along the selected state's episode; ``None`` at its ends.

        Moves from the selected state even while its panel is still loading (the first
        explanation loads the PW-Net): a step pressed then is not lost.
        """
        i, ds = self.st.selected, self.st.data.ds
        if i is None:
            return None
        rows = self.traj_rows
        if rows is None or i not in rows:
            rows = episode_rows(ds, int(ds.episode[i]))
        pos = int(np.flatnonzero(rows == i)[0]) + delta
        return int(rows[pos]) if 0 <= pos < len(rows) else None

    async def step(self, delta: int) -> int | None:
        """Move the selection ``delta`` steps along its episode; returns the new row."""
        target = self.step_target(delta)
        if target is not None:
            await self.show_state_async(target)
        return target

    async def _on_step_button(self, event: viser.GuiEvent) -> None:
        v = event.target.value
        if v.endswith("back"):
            await self.step(-1)
        elif v.endswith("forward"):
            await self.step(+1)
        elif v.endswith("play"):
            self._play_stop.clear()
            asyncio.get_running_loop().create_task(self._play())  # own task: stop stays responsive
        else:
            self._play_stop.set()

    async def _play(self, interval: float = 0.1) -> None:
        while not self._play_stop.is_set() and await self.step(+1) is not None:
            await asyncio.sleep(interval)

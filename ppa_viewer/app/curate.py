"""Human curation in the viewer: a person picks each class's prototypes, the run keeps them.

The paper's "human-curated" baseline, made real: browse a class (its training states, most
typical first: by distance to the class mean of z, the order of ``ppa trust``'s typicality),
mark the selected state as one of that class's K prototypes (K: the run's recorded
``prototypes_per_class``, :class:`core.rundir.RunDir`), see the marked set, and save it under a
curator's name. Saving goes through :func:`core.pwnet.sources.human.save_curated` (its checks,
its atomic write of ``RUN/pwnet/human/prototypes.json``), off the event loop; then
``ppa pwnet RUN --prototypes human`` trains on it.

:class:`Curation` is the logic (no viser); :class:`CuratePanel` is the Curate tab of one client.
"""

from __future__ import annotations

from pathlib import Path
from typing import TYPE_CHECKING

import numpy as np
import viser

from core.errors import PPAError
from ppa_viewer.app.data import RunData, read_prototypes, with_set
from ppa_viewer.app.hints import NO_FRAME_YET, placeholder_frame
from ppa_viewer.app.offload import in_daemon
from ppa_viewer.app.scene import MESH_MATERIAL, selected_radius

if TYPE_CHECKING:
    from ppa_viewer.app.ui import ClientSession


def typical_order(latents: np.ndarray, rows: np.ndarray) -> np.ndarray:
    """``rows`` sorted by the distance of their latents to the rows' mean (nearest first;
    ties by row). The most typical state of a class comes first."""
    rows = np.asarray(rows, np.int64)
    if len(rows) == 0:
        return rows
    Z = np.asarray(latents[rows], np.float64)
    d = np.linalg.norm(Z - Z.mean(0), axis=1)
    return rows[np.lexsort((rows, d))]


class Curation:
    """One person's picks on one run: per class, up to the run's K training states.

    Parameters
    ----------
    data : RunData
        The run as the viewer loaded it (all of its states: a subsampled view renumbers rows
        and is refused).

    Raises
    ------
    PPAError
        The viewer shows a subsample, or the run's settings are unreadable or disagree with
        its dataset.
    """

    def __init__(self, data: RunData) -> None:
        from core.data.dataset import read_manifest
        from core.rundir import RunDir

        self.data = data
        ds = data.ds
        n = int(read_manifest(data.run_dir)[1]["n_steps"])
        if n != len(ds):
            raise PPAError(f"the viewer shows {len(ds):,} of the run's {n:,} states (--subsample): "
                           f"curate on the whole run (ppa view {data.run_dir} without --subsample)")
        rd = RunDir(data.run_dir)
        self.settings = rd.resolve()
        self.train_rows, self.held_rows = rd.split(ds, self.settings)
        self.k = int(self.settings.prototypes_per_class)
        self._train = np.zeros(len(ds), bool)
        self._train[self.train_rows] = True
        self.picks: dict[int, list[int]] = {}
        self._order: dict[int, np.ndarray] = {}

    # -- browsing
    def class_rows(self, c: int) -> np.ndarray:
        """Class ``c``'s training states, most typical first (:func:`typical_order`)."""
        if c not in self._order:
            ds = self.data.ds
            rows = self.train_rows[ds.labels[self.train_rows] == c]
            self._order[c] = typical_order(ds.latents, rows)
        return self._order[c]

    def browse(self, c: int, current: int | None, step: int) -> int | None:
        """The class-``c`` state ``step`` places after ``current`` in :meth:`class_rows`
        (wrapping); its most typical state when ``current`` is not one of them or ``step`` is 0.
        ``None`` when the class has no training state."""
        rows = self.class_rows(c)
        if len(rows) == 0:
            return None
        at = np.flatnonzero(rows == current) if current is not None else []
        if step == 0 or len(at) == 0:
            return int(rows[0])
        return int(rows[(int(at[0]) + step) % len(rows)])

    # -- marking
    def is_training(self, i: int) -> bool:
        """Whether state ``i`` is a training state (only those can be prototypes)."""
        return 0 <= int(i) < len(self._train) and bool(self._train[int(i)])

    def mark(self, i: int) -> int:
        """Mark state ``i`` as a prototype of its own class; returns the class.

        Raises :class:`PPAError` (one line) for a held-out state, a state marked already, or
        a class that has its K prototypes."""
        ds = self.data.ds
        i = int(i)
        if not 0 <= i < len(ds):
            raise PPAError(f"state {i} is outside the dataset ({len(ds)} states)")
        c = int(ds.labels[i])
        name = ds.class_names[c]
        if not self.is_training(i):
            raise PPAError(f"state {i} (episode {int(ds.episode[i])}) is held out: prototypes are "
                           f"training states; browse {name!r} for one")
        mine = self.picks.setdefault(c, [])
        if i in mine:
            raise PPAError(f"state {i} is marked already as a {name!r} prototype")
        if len(mine) >= self.k:
            raise PPAError(f"{name!r} has its K = {self.k} prototypes already "
                           f"(states {', '.join(map(str, mine))}): unmark one first")
        mine.append(i)
        return c

    def unmark(self, i: int) -> bool:
        """Unmark state ``i``; ``False`` when it was not marked."""
        for rows in self.picks.values():
            if int(i) in rows:
                rows.remove(int(i))
                return True
        return False

    def rows(self) -> list[int]:
        """Every marked state, class by class, in marking order."""
        return [i for c in sorted(self.picks) for i in self.picks[c]]

    def incomplete(self) -> list[str]:
        """One line per class with training states that lacks some of its K prototypes."""
        ds = self.data.ds
        out = []
        for c in range(ds.n_classes):
            have, avail = len(self.picks.get(c, [])), len(self.class_rows(c))
            want = min(self.k, avail)
            if have < want:
                out.append(f"{ds.class_names[c]!r} has {have} of its K = {self.k} prototypes: "
                           f"browse it and mark {want - have} more")
        return out

    def markdown(self) -> str:
        """The marked set, class by class."""
        ds = self.data.ds
        lines = [f"**Marked** (K = {self.k} per class, the run's recorded setting)", "",
                 "| class | states |", "|---|---|"]
        for c in range(ds.n_classes):
            rows = self.picks.get(c, [])
            lines.append(f"| {ds.class_names[c]} | {', '.join(map(str, rows)) or '—'} "
                         f"({len(rows)}/{self.k}) |")
        return "\n".join(lines)

    # -- saving
    def save(self, curator: str) -> Path:
        """Write the picks as ``RUN/pwnet/human/prototypes.json`` (atomically, through
        :func:`core.pwnet.sources.human.save_curated`); refuses an incomplete set."""
        from core.pwnet.sources.human import save_curated
        from core.pwnet.task import Task

        if not str(curator).strip():
            raise PPAError("a curated set needs the curator's name: fill in 'curator'")
        missing = self.incomplete()
        if missing:
            raise PPAError("; ".join(missing))
        task = Task(self.data.ds, self.data.run_dir, self.train_rows, self.held_rows,
                    holdout=self.settings.holdout, settings=self.settings)
        return save_curated(task, self.rows(), str(curator).strip(), note="picked in ppa view")


class CuratePanel:
    """The Curate tab of one client: class, browse, mark/unmark, the marked set, save."""

    def __init__(self, session: ClientSession) -> None:
        self.s = session
        gui = session.client.gui
        names = tuple(session.st.data.ds.class_names)
        gui.add_markdown("Pick each class's prototypes yourself (the paper's human-curated "
                         "set): browse a class, mark the selected state, save.")
        try:
            self.cur: Curation | None = Curation(session.st.data)
        except PPAError as e:
            self.cur = None
            gui.add_markdown(f"_Curation is off: {e}_")
            return
        self.gui_class = gui.add_dropdown("class", names, initial_value=names[0])
        self.gui_browse = gui.add_button_group("browse", ("◀ previous", "most typical", "next ▶"))
        self.gui_browse.on_click(self._on_browse)
        self.gui_selected = gui.add_markdown("_selected: none (click a state, or browse)_")
        ds = session.st.data.ds
        self.gui_frame = (gui.add_image(placeholder_frame(NO_FRAME_YET), label="selected state",
                                        format="jpeg") if ds.has_frames else None)
        self.gui_mark = gui.add_button("Mark selected state", icon=viser.Icon.CHECK)
        self.gui_mark.on_click(self._on_mark)
        self.gui_unmark = gui.add_button("Unmark selected state", icon=viser.Icon.X)
        self.gui_unmark.on_click(self._on_unmark)
        self.gui_marked = gui.add_markdown(self.cur.markdown())
        self.gui_who = gui.add_text("curator", "", hint="your name: recorded with the set")
        self.gui_save = gui.add_button("Save curated set", icon=viser.Icon.DEVICE_FLOPPY)
        self.gui_save.on_click(self._on_save)
        self.gui_status = gui.add_markdown("")

    def show_selected(self, i: int, frame: np.ndarray | None = None) -> None:
        """The selected state as the Curate tab shows it: its frame, class, and whether it
        can be marked (a training state) and is marked."""
        if self.cur is None:
            return
        ds = self.s.st.data.ds
        where = "training state" if self.cur.is_training(i) else "held out: not a prototype"
        marked = ", **marked**" if i in self.cur.rows() else ""
        self.gui_selected.content = (f"selected: **state {i}**, {ds.class_names[int(ds.labels[i])]} "
                                     f"({where}{marked})")
        if self.gui_frame is not None:
            self.gui_frame.image = ds.frame(i) if frame is None else frame
            self.gui_frame.label = f"state {i}: {ds.class_names[int(ds.labels[i])]}"

    def draw_marked(self) -> None:
        """Ring every marked state in the scene (``/curation/marked/<row>``, class colour)."""
        scene, st = self.s.client.scene, self.s.st
        scene.remove_by_name("/curation")
        if self.cur is None:
            return
        r = 1.8 * selected_radius(st.point_size)
        for i in self.cur.rows():
            col = tuple(int(v) for v in st.palette[int(st.data.ds.labels[i]) % len(st.palette)])
            scene.add_icosphere(f"/curation/marked/{i}", radius=r, color=col, wireframe=True,
                                subdivisions=1, position=st.coords[i], cast_shadow=False, material=MESH_MATERIAL)

    async def browse(self, step: int) -> int | None:
        """Select the state ``step`` places along the chosen class (0: its most typical)."""
        assert self.cur is not None
        c = list(self.s.st.data.ds.class_names).index(self.gui_class.value)
        i = self.cur.browse(c, self.s.st.selected, step)
        if i is None:
            self.gui_status.content = f"_{self.gui_class.value!r} has no training state to pick._"
            return None
        await self.s.show_state_async(i)
        return i

    async def _on_browse(self, event: viser.GuiEvent) -> None:
        v = str(event.target.value)
        await self.browse(-1 if v.startswith("◀") else 1 if v.startswith("next") else 0)

    def mark_selected(self) -> str:
        """Mark the selected state; returns the status line (an error says why not)."""
        assert self.cur is not None
        i = self.s.st.selected
        try:
            if i is None:
                raise PPAError("select a state first (click one, or browse a class)")
            c = self.cur.mark(i)
            msg = f"marked state {i} as a {self.s.st.data.ds.class_names[c]!r} prototype"
        except PPAError as e:
            msg = f"**Not marked:** {e}"
        self.gui_marked.content = self.cur.markdown()
        self.gui_status.content = msg
        self.draw_marked()
        if i is not None:
            self.show_selected(i)
        return msg

    async def _on_mark(self, _: viser.GuiEvent) -> None:
        self.mark_selected()

    async def _on_unmark(self, _: viser.GuiEvent) -> None:
        assert self.cur is not None
        i = self.s.st.selected
        ok = i is not None and self.cur.unmark(i)
        self.gui_marked.content = self.cur.markdown()
        self.draw_marked()
        if i is not None:
            self.show_selected(i)
        self.gui_status.content = f"unmarked state {i}" if ok else "**Not unmarked:** the selected state is not marked"

    async def save(self) -> Path | None:
        """Save off the event loop; the status says where, or why not."""
        assert self.cur is not None
        self.gui_save.disabled = True
        try:
            path = await in_daemon(self.cur.save, self.gui_who.value, name="ppa-curate-save")
        except PPAError as e:
            self.gui_status.content = f"**Not saved:** {e}"
            return None
        finally:
            self.gui_save.disabled = False
        data = self.s.st.data
        name = with_set(data, read_prototypes(path, "human", len(data.ds)))
        # every client's set dropdown and Compare table, this one's included (a daemon
        # thread, as all slow work here: Python joins thread-pool workers at exit)
        await in_daemon(self.s.on_sets_saved, name="ppa-sets-changed")
        self.gui_status.content = (f"Saved {len(self.cur.rows())} prototypes by "
                                   f"{self.gui_who.value.strip()} to `{path}` (prototype set "
                                   f"'{name}' in the Prototypes tab). Train on them: "
                                   f"`ppa pwnet {data.run_dir} --prototypes human`")
        return path

    async def _on_save(self, _: viser.GuiEvent) -> None:
        await self.save()

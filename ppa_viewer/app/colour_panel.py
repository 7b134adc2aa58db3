"""The View tab's "colour by" controls of one client (:mod:`ppa_viewer.app.colouring`).

A colouring is computed off the event loop (disagreement and similarity run the PW-Net over
every state), then the point cloud's colours and the panel's legend (a colour bar, or the
categories) change together. Classes greyed out stay grey.
"""

from __future__ import annotations

from typing import TYPE_CHECKING

import viser

from ppa_viewer.app.colouring import COLOURINGS, Colouring, compute_colouring
from ppa_viewer.app.offload import in_daemon
from ppa_viewer.app.state import prototype_names

if TYPE_CHECKING:
    from ppa_viewer.app.ui import ClientSession

NO_PROTOTYPE = "(no prototypes)"


class ColourPanel:
    """The "colour by" dropdown and its prototype dropdown, inside the current GUI container."""

    def __init__(self, session: ClientSession) -> None:
        self.session = session
        self.current: Colouring | None = None  # None: class colours
        gui = session.client.gui
        self._by_label = {label: key for key, label in COLOURINGS.items()}
        self.gui_by = gui.add_dropdown("colour by", tuple(COLOURINGS.values()), initial_value="class",
                                       hint="continuous colourings show a colour bar above the tabs")
        self.gui_proto = gui.add_dropdown("prototype", self._names(), disabled=True,
                                          hint="for 'similarity to a prototype' (a click on a "
                                          "prototype picks it)")
        self.gui_by.on_update(self._on_change)
        self.gui_proto.on_update(self._on_change)

    @property
    def key(self) -> str:
        return self._by_label[self.gui_by.value]

    def _names(self) -> tuple[str, ...]:
        st = self.session.st
        return tuple(prototype_names(st.data, st.protos)) if st.protos is not None else (NO_PROTOTYPE,)

    def compute(self) -> Colouring | None:
        """The colouring the dropdowns ask for (runs the explainer: call it off the loop)."""
        st, key = self.session.st, self.key
        names = self._names()
        k = names.index(self.gui_proto.value) if self.gui_proto.value in names else None
        needs = key in ("disagreement", "similarity")
        return compute_colouring(key, st.data.ds, st.scorer() if needs else None,
                                 k if st.protos is not None else None, self.gui_proto.value)

    def apply(self, c: Colouring | None) -> None:
        """Show ``c`` (``None``: class colours): the states' colours and the legend."""
        s = self.session
        self.current = c
        s.st.tint = None if c is None else c.colours
        s.draw.update_colors()
        s.gui_legend.content = s._legend()

    async def _on_change(self, _: viser.GuiEvent | None = None) -> None:
        self.gui_proto.disabled = self.key != "similarity"
        try:
            c = await in_daemon(self.compute, name="ppa-colouring")
        except ValueError as e:
            self.session.client.add_notification("Cannot colour so", str(e), color="red",
                                                 auto_close_seconds=6.0, with_close_button=True)
            self.gui_by.value = "class"
            return
        self.apply(c)

    async def prototype_picked(self, k: int) -> None:
        """A click picked prototype ``k``: the similarity colouring follows it."""
        names = self._names()
        if 0 <= k < len(names) and self.gui_proto.value != names[k]:
            self.gui_proto.value = names[k]  # its on_update recolours when colouring by similarity

    async def set_changed(self) -> None:
        """Another prototype set: new names; colourings that use the explainer are redone."""
        names = self._names()
        self.gui_proto.options = names
        if self.gui_proto.value not in names:
            self.gui_proto.value = names[0]
        if self.key in ("disagreement", "similarity"):
            await self._on_change()

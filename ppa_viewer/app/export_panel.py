"""The Export tab of one client: the box selection, its CSV, the standalone HTML scene.

The CSV (:func:`ppa_viewer.app.table.selection_csv`) carries the view's coordinates, the
head outputs, the PW-Net's similarities and contributions (latents when ticked); the HTML
(:func:`ppa_viewer.app.export.client_scene_html`) gets a title and the panel's legends.
"""

from __future__ import annotations

from typing import TYPE_CHECKING

import numpy as np
import viser

from ppa_viewer.app.export import client_scene_html, titled_html
from ppa_viewer.app.legend import marker_legend_html
from ppa_viewer.app.offload import in_daemon
from ppa_viewer.app.state import prototype_names
from ppa_viewer.app.table import selection_csv

if TYPE_CHECKING:
    from ppa_viewer.app.ui import ClientSession


class ExportPanel:
    """The Export tab's widgets, built inside the current GUI container."""

    def __init__(self, session: ClientSession) -> None:
        self.session = session
        gui = session.client.gui
        gui.add_markdown("Shift-drag a box in the scene to select states.")
        self.gui_sel = gui.add_markdown("_no selection_")
        self.gui_latents = gui.add_checkbox("latents in CSV", False, hint="add the raw latent z_0.. columns")
        self.gui_download = gui.add_button("Download selection (CSV)", icon=viser.Icon.FILE_DOWNLOAD)
        self.gui_download.on_click(self._on_download)
        self.gui_clear = gui.add_button("Clear selection", icon=viser.Icon.X,
                                        hint="the box selection and the clicked state")
        self.gui_clear.on_click(lambda _: session.clear_selection())
        self.gui_export = gui.add_button("Export scene (standalone HTML)", icon=viser.Icon.FILE_EXPORT)
        self.gui_export.on_click(self._on_export_html)

    def show_count(self, n: int) -> None:
        self.gui_sel.content = f"**{n:,}** states selected" if n else "_no selection_"

    def csv(self) -> bytes:
        """The selection's CSV, with everything the view and the explainer know of each state."""
        s = self.session
        st = s.st
        names = prototype_names(st.data, st.protos) if st.protos is not None else None
        return selection_csv(st.data.ds, s.selection, coords=np.asarray(st.coords), scorer=st.scorer(),
                             proto_names=names, latents=bool(self.gui_latents.value))

    async def _on_download(self, _: viser.GuiEvent) -> None:
        s = self.session
        if len(s.selection) == 0:
            s.client.add_notification("Nothing selected", "Shift-drag a box over some states first.",
                                      auto_close_seconds=4.0)
            return
        data = await in_daemon(self.csv, name="ppa-csv")
        s.client.send_file_download("selection.csv", data, save_immediately=True)

    def html(self) -> str:
        """The client's scene as a standalone page, titled, with the class and marker legends."""
        s = self.session
        ds = s.st.data.ds
        page = client_scene_html(s.server, s.client, s.redraw)
        title = f"PPA Viewer · {ds.env_id} · {len(ds):,} states · {s.st.space} {s.st.params.method.upper()}"
        return titled_html(page, title, s._legend(probe=False) + marker_legend_html(s.draw.drawn()))

    async def _on_export_html(self, _: viser.GuiEvent) -> None:
        self.session.client.send_file_download("ppa_scene.html", self.html().encode(), save_immediately=True)

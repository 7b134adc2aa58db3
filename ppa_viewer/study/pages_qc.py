"""The pages of the study's ethics and quality control: the participant's own withdrawal
(from the debrief, confirmed before anything is deleted)."""

from __future__ import annotations

from typing import TYPE_CHECKING

from core.study import texts

if TYPE_CHECKING:
    from ppa_viewer.study.participant import ParticipantUI

WITHDRAW = "Withdraw and delete my answers"
CONFIRM = "Yes, delete my answers"
KEEP = "No, keep my answers"


def withdraw_button(ui: ParticipantUI) -> None:
    """The debrief's way out: withdraw and have every answer deleted (asks first)."""
    ui.gui.add_button(WITHDRAW, color="gray").on_click(ui.wrap(ui.ask_erase))


def withdraw_confirm(ui: ParticipantUI) -> None:
    """The confirmation page: what is deleted, for good; delete or go back to the debrief."""
    from ppa_viewer.study.pages import heading, render_md

    ui._close()
    ui.phase = "confirm_erase"
    ui.modal = ui.gui.add_modal("Withdraw from the study")
    with ui.modal:
        ui.gui.add_html(heading(render_md(texts.WITHDRAW_CONFIRM)))
        ui.error_md = ui.gui.add_markdown("")
        ui.gui.add_button(CONFIRM, color="red").on_click(ui.wrap(ui.erase))
        ui.gui.add_button(KEEP, color="gray").on_click(ui.wrap(ui.back_to_debrief))

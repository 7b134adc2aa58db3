"""The pages of the study's ethics and quality control: the comprehension check after the
instructions, and the participant's own withdrawal (from the debrief, confirmed before
anything is deleted)."""

from __future__ import annotations

from typing import TYPE_CHECKING

from core.study import texts

if TYPE_CHECKING:
    from core.study.session import Item, View
    from ppa_viewer.study.participant import ParticipantUI

WITHDRAW = "Withdraw and delete my answers"
CONFIRM = "Yes, delete my answers"
KEEP = "No, keep my answers"
CHOOSE = "— choose an answer —"
"""The first entry of a comprehension question's dropdown (no answer yet)."""


def comprehension(ui: ParticipantUI, view: View) -> None:
    """The check of the instructions: one dropdown per question, then Next; after a wrong try,
    what was wrong and the instructions again above the questions."""
    from ppa_viewer.study.pages import heading, instructions_text, render_md

    gui = ui.gui
    intro = "**Before you start:** please answer these questions about the instructions."
    if view.attempts:
        intro = (f'<div class="ppa-told" style="color:#c92a2a">'
                 f'{render_md(texts.COMPREHENSION_RETRY)}</div>'
                 f'<div class="ppa-instructions">{render_md(instructions_text(ui))}</div>')
    else:
        intro = render_md(intro)
    gui.add_html(heading(intro))
    ui.inputs = {}
    for q in ui.app.service.study.flow.comprehension:
        gui.add_markdown(f"**{q.text}**")
        ui.inputs[q.id] = gui.add_dropdown(q.id, (CHOOSE, *q.options), CHOOSE)
    ui.error_md = gui.add_markdown("")
    assert view.item is not None
    ui.next_btn = gui.add_button("Next")
    ui.next_btn.on_click(ui.wrap(ui.next, view.item.id))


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


def attention_clip(ui: ParticipantUI, item: Item, view: View) -> None:
    """The attention check drawn as a clip page (a study clip, the group's text), the
    instructed answer first: only the answer it asks for passes."""
    from core.study.studydir import Item as Page
    from ppa_viewer.study.pages import md_inline, situation_html
    from ppa_viewer.study.playback import mark_clip

    service = ui.app.service
    page = situation_html(service.study, Page(item.id, "scenario", item.questions,
                                              item.data["scenario"]),
                          view.group, ui.app.image_html)
    value = int(item.data["value"])
    note = f'<div class="ppa-told">{md_inline(service.study.flow.label("attention", value=value))}</div>'
    page = page.replace('tabindex="-1">', 'tabindex="-1">' + note, 1)
    ui.gui.add_html(mark_clip(page, item.id, service.clip_seconds(item.data["clip"])))

"""The pages of the study's ethics and quality control: the comprehension check after the
instructions, and the participant's own withdrawal (from the debrief, confirmed before
anything is deleted)."""

from __future__ import annotations

from typing import TYPE_CHECKING

from core.study.labels import LABELS

if TYPE_CHECKING:
    from core.study.session import Item, View
    from ppa_viewer.study.participant import ParticipantUI

WITHDRAW, CONFIRM, KEEP = LABELS["withdraw"], LABELS["withdraw_yes"], LABELS["withdraw_no"]
"""The English defaults of the withdrawal's buttons (a study's own are its labels)."""


def comprehension(ui: ParticipantUI, view: View) -> None:
    """The check of the instructions: one dropdown per question, then Next; after a wrong try,
    what was wrong and the instructions again above the questions."""
    from ppa_viewer.study.pages import heading, instructions_text, render_md

    gui = ui.gui
    flow = ui.app.service.study.flow
    if view.attempts:
        intro = (f'<div class="ppa-told" style="color:#c92a2a">'
                 f'{render_md(flow.label("comprehension_retry"))}</div>'
                 f'<div class="ppa-instructions">{render_md(instructions_text(ui))}</div>')
    else:
        intro = render_md(flow.label("comprehension_intro"))
    gui.add_html(heading(intro))
    ui.inputs = {}
    choose = flow.label("choose_answer")  # the first entry: no answer yet
    for q in flow.comprehension:
        gui.add_markdown(f"**{q.text}**")
        ui.inputs[q.id] = gui.add_dropdown(q.id, (choose, *q.options), initial_value=choose)
    ui.error_md = gui.add_markdown("")
    assert view.item is not None
    ui.next_btn = gui.add_button(flow.label("next"))
    ui.next_btn.on_click(ui.wrap(ui.next, view.item.id))


def withdraw_button(ui: ParticipantUI) -> None:
    """The debrief's way out: withdraw and have every answer deleted (asks first)."""
    label = ui.app.service.study.flow.label
    ui.gui.add_button(label("withdraw"), color="gray").on_click(ui.wrap(ui.ask_erase))


def withdraw_confirm(ui: ParticipantUI) -> None:
    """The confirmation page: what is deleted, for good; delete or go back to the debrief."""
    from ppa_viewer.study.pages import heading, render_md

    label = ui.app.service.study.flow.label
    ui._close()
    ui.phase = "confirm_erase"
    ui.modal = ui.gui.add_modal(label("withdraw_title"))
    with ui.modal:
        ui.gui.add_html(heading(render_md(label("withdraw_confirm"))))
        ui.error_md = ui.gui.add_markdown("")
        ui.gui.add_button(label("withdraw_yes"), color="red").on_click(ui.wrap(ui.erase))
        ui.gui.add_button(label("withdraw_no"), color="gray").on_click(ui.wrap(ui.back_to_debrief))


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

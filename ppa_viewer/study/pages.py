"""Each kind of study page, drawn into the current modal (no rule lives here: only drawing).

A page is one HTML block (text, the clip, the prototypes or pictures: laid out side by side
on a desktop, stacked on a phone, so that the clip and every rating button fit the window
without scrolling) followed by viser inputs: one button group per question, then Next.
"""

from __future__ import annotations

import html
from collections.abc import Callable
from typing import TYPE_CHECKING, Any

from core.study.session import View
from core.study.studydir import Item, Study
from ppa_viewer.study.pages_qc import attention_clip, withdraw_button
from ppa_viewer.study.playback import mark_clip

if TYPE_CHECKING:
    from core.study.config import ParticipantSpec
    from ppa_viewer.study.participant import ParticipantUI

OPTIONS = ("1", "2", "3", "4", "5")
CHECK = "\u2713 "
"""Marks the chosen rating on its button (``✓ 4``); the page's script fills that button."""


_MD: Any = None


def render_md(text: str) -> str:
    """HTML of a Markdown text of the study config (CommonMark; raw HTML is escaped)."""
    global _MD
    if _MD is None:
        from markdown_it import MarkdownIt

        _MD = MarkdownIt("commonmark", {"html": False})
    return _MD.render(text)


def options(chosen: int | None) -> tuple[str, ...]:
    """The button labels of a rating row, the chosen one marked."""
    return tuple(CHECK + o if chosen is not None and o == str(chosen) else o for o in OPTIONS)


def rating_value(label: str) -> str:
    """The rating a button label stands for (``✓ 4`` -> ``4``)."""
    return label.removeprefix(CHECK).strip() if isinstance(label, str) else label


def question_text(flow: ParticipantSpec, question: str, value: int | None) -> str:
    """A question's line: the statement and what was chosen (the config's labels)."""
    state = (flow.label("not_answered") if value is None
             else flow.label("your_answer", value=value, label=flow.label(f"scale_{value}")))
    return f"**{flow.label(f'question_{question}')}** — {state}"


def heading(text: str) -> str:
    """The page's first block: focused when the page opens (no button looks pre-selected)."""
    return f'<div class="ppa-page" data-autofocus tabindex="-1">{text}</div>'


def clip_html(image_html: Callable[..., str], rel: str, flow: ParticipantSpec) -> str:
    """The clip (played once, stopping on the frame judged) with its caption and Replay."""
    return (f'<div class="ppa-clip">{image_html(rel, alt=flow.label("clip_alt"))}'
            f'<div class="ppa-cap">{html.escape(flow.label("clip_caption"))}'
            '<button class="ppa-replay" type="button"><span aria-hidden="true">&#8635; </span>'
            f'{html.escape(flow.label("replay"))}</button></div></div>')


def md_inline(text: str) -> str:
    """HTML of one line of Markdown, without its paragraph."""
    out = render_md(text).strip()
    return out[3:-4] if out.startswith("<p>") and out.endswith("</p>") else out


def situation_html(study: Study, item: Item, group: str,
                   image_html: Callable[..., str]) -> str:
    """The HTML of a clip page (scenario, practice) for ``group``: the clip, what the car is
    about to do, what the group reads about the agent (the same for both groups by default),
    and — the one manipulation — the explanation (``ppa-explain``): the prototypes, or the
    black-box sentence."""
    flow = study.flow
    action = item.data.get("action_name", "")
    told = flow.told_action(group, action)
    intro = ""
    if item.kind == "practice":
        intro = f'<div class="ppa-told">{render_md(flow.practice_text)}</div>'
    side = f'<div class="ppa-told">{render_md(told)}</div>' if told else ""
    agent = study.agent_text(group)
    if agent:
        side += f'<div class="ppa-agent">{render_md(agent)}</div>'
    if group == "prototype":
        nearest = item.data.get("nearest_prototype")
        if nearest:  # the prototype this decision rests on most (core.study.nearest)
            marked = [p["id"] == nearest for p in study.prototypes]
            tag, note = flow.label("most_similar"), ""  # the tag says it: no line to add
        else:  # a study built before #28: the prototype of the action the car takes
            marked = [bool(told) and p["class_name"] == action for p in study.prototypes]
            tag = flow.label("current_action")
            note = flow.label("explain_note") if told and action else ""
        cells = "".join(proto_cell(flow, p, image_html, m, tag)
                        for p, m in zip(study.prototypes, marked))
        explain = (f'<div>{md_inline(flow.label("explain", note=note))}</div>'
                   f'<div class="ppa-protos" role="list">{cells}</div>')
    else:
        explain = f"<div><i>{html.escape(study.blackbox_text)}</i></div>"
    side += f'<div class="ppa-explain">{explain}</div>'
    return heading(f'{intro}<div class="ppa-row">'
                   f'{clip_html(image_html, item.data["clip"], flow)}'
                   f'<div class="ppa-side">{side}</div></div>')


def proto_cell(flow: ParticipantSpec, p: dict, image_html: Callable[..., str], now: bool,
               tag_text: str = "") -> str:
    """One prototype: its picture (with an alternative text), its action and, when ``now``
    (the one the decision rests on most), an outline and the tag ``tag_text`` beside it (not
    colour alone)."""
    action = flow.phrase(p["class_name"])
    tag = (f'<span class="ppa-nowtag">&#9654; {html.escape(tag_text)}'
           '</span>') if now else ""
    return (f'<div class="ppa-proto{" ppa-now" if now else ""}" role="listitem">'
            f'{image_html(p["image"], alt=flow.label("prototype_alt", action=action))}'
            f'<span class="ppa-act">{html.escape(action)}</span>{tag}</div>')


def situation(ui: ParticipantUI, item: Item, view: View) -> None:
    """A clip page (scenario, practice): :func:`situation_html` for the participant's group,
    its clip marked for the play-through report (:mod:`ppa_viewer.study.playback`)."""
    service = ui.app.service
    page = situation_html(service.study, item, view.group, ui.app.image_html)
    ui.gui.add_html(mark_clip(page, item.id, service.clip_seconds(item.data["clip"])))


def attention(ui: ParticipantUI, item: Item, view: View) -> None:
    """The attention check: a clip page like the others with the instructed answer
    (:func:`ppa_viewer.study.pages_qc.attention_clip`), or the instruction alone."""
    if "clip" in item.data:
        attention_clip(ui, item, view)
        return
    flow = ui.app.service.study.flow
    ui.gui.add_html(heading(md_inline(flow.label("attention", value=int(item.data["value"])))))


def compare(ui: ParticipantUI, item: Item, view: View) -> None:
    """The paper's second comparison: two prototypes of one action, blinded as A and B."""
    flow = ui.app.service.study.flow
    action = flow.phrase(item.data["class_name"])
    pics = "".join(
        '<div class="ppa-pic">'
        f'{ui.app.image_html(p["image"], alt=flow.label("picture_alt", label=k, action=action))}'
        f'{html.escape(flow.label("picture", label=k))}</div>'
        for k, p in zip("AB", item.data["pictures"]))
    ui.gui.add_html(heading(f'<div class="ppa-told">'
                            f'{render_md(flow.compare_text.format(action=action))}</div>'
                            f'<div class="ppa-pics">{pics}</div>'))


def prototype(ui: ParticipantUI, item: Item, view: View) -> None:
    """A PPA prototype rated alone (studies built without the comparison set)."""
    flow = ui.app.service.study.flow
    action = flow.phrase(item.data["class_name"])
    pic = ui.app.image_html(item.data["image"], alt=flow.label("prototype_alt", action=action))
    ui.gui.add_html(heading(
        md_inline(flow.label("prototype_page", action=html.escape(action)))
        + f'<div class="ppa-pics"><div class="ppa-pic">{pic}</div></div>'))


BODIES = {"scenario": situation, "practice": situation, "attention": attention,
          "compare": compare, "prototype": prototype}


def rating_group(ui: ParticipantUI, item: Item, question: str, value: int | None,
                 disabled: bool = False, order: float | None = None) -> None:
    """One question's row of 1–5 buttons (``order``: in the place of a row it replaces).

    The group's label (hidden) is the statement: the page's script makes the row a radiogroup
    named by it (ppa_viewer.study.texts.STUDY_JS)."""
    label = ui.app.service.study.flow.label(f"question_{question}")
    group = ui.gui.add_button_group(label, options(value), disabled=disabled, order=order)
    group.value = ""  # no option preselected: the first click always registers
    group.on_click(ui.wrap(ui.choose, item.id, question))
    ui.groups[question] = group


def rated(ui: ParticipantUI, view: View) -> None:
    """A page with ratings: its body, one row of 1–5 buttons per question, Next."""
    item = view.item
    assert item is not None
    BODIES[item.kind](ui, item, view)
    gui = ui.gui
    flow = ui.app.service.study.flow
    scale = flow.label("scale", low=flow.label("scale_1"), high=flow.label("scale_5"))
    gui.add_html(f'<div class="ppa-scale">{html.escape(scale)}</div>')
    for q in item.questions:
        ui.answer_md[q] = gui.add_markdown(question_text(flow, q, view.answers.get(q)))
        rating_group(ui, item, q, view.answers.get(q), disabled=not view.played)
    ui.error_md = gui.add_markdown("" if view.played else flow.label("wait_clip"))
    ui.wait_md = None if view.played else ui.error_md
    ui.next_btn = gui.add_button(flow.label("next"), disabled=not view.can_next)
    ui.next_btn.on_click(ui.wrap(ui.next, item.id))


def instructions(ui: ParticipantUI, view: View) -> None:
    """The instructions (from the study config), then Start."""
    ui.gui.add_html(heading(render_md(instructions_text(ui))))
    ui.error_md = ui.gui.add_markdown("")
    assert view.item is not None
    ui.gui.add_button(ui.app.service.study.flow.label("start"), color="green").on_click(
        ui.wrap(ui.next, view.item.id))


def instructions_text(ui: ParticipantUI) -> str:
    """The instructions' Markdown for this participant's pages."""
    study = ui.app.service.study
    flow = study.flow
    n_compare = sum(it.kind == "compare" for it in ui.session.items) if ui.session else 0
    note = flow.compare_note.format(n_compare=n_compare) if n_compare else ""
    practice = any(it.kind == "practice" for it in (ui.session.items if ui.session else []))
    text = flow.instructions.format(n_situations=study.n_situations(), n_compare=n_compare,
                                    compare_note=note, minutes=flow.minutes,
                                    contact=flow.contact,
                                    practice_note=flow.label("practice_note") if practice else "")
    if not practice:  # a config written before {practice_note}
        text = text.replace("First comes one **practice** clip, which is not counted.", "")
    return text


def questions(ui: ParticipantUI, view: View) -> None:
    """The optional questions (a dropdown or a text box each), then Submit."""
    gui = ui.gui
    flow = ui.app.service.study.flow
    gui.add_html(heading(md_inline(flow.label("questions_intro"))))
    ui.inputs = {}
    prefer_not = flow.label("prefer_not")
    for q in flow.questions:
        gui.add_markdown(f"**{q.text}**")
        # the (hidden) label is the question: the page's script names the input by it
        if q.kind == "choice":
            ui.inputs[q.id] = gui.add_dropdown(q.text, (prefer_not, *q.options), initial_value=prefer_not)
        else:
            ui.inputs[q.id] = gui.add_text(q.text, "")
    ui.error_md = gui.add_markdown("")
    assert view.item is not None
    ui.next_btn = gui.add_button(flow.label("submit"))
    ui.next_btn.on_click(ui.wrap(ui.next, view.item.id))


def done(ui: ParticipantUI, view: View) -> None:
    """The debrief, the completion code and the link back to the recruitment platform."""
    assert ui.session is not None
    flow = ui.app.service.study.flow
    s = ui.session
    code = "" if s.preview else s.completion_code()
    text = flow.debrief.format(pid=s.pid, code=code, contact=flow.contact)
    if code:
        text += "\n\n" + flow.completion_text.format(code=code)
    ui.gui.add_html(heading(render_md(text)))
    if flow.redirect_url and not s.preview:
        url = flow.redirect_url.format(code=code, pid=s.pid)
        ui.gui.add_html(f'<a class="ppa-page" href="{html.escape(url, quote=True)}" '
                        f'style="font-weight:600">{html.escape(flow.label("continue_to_panel"))}</a>')
        ui.redirect(url)
    if not s.preview:
        withdraw_button(ui)


def consent(ui: ParticipantUI, agree: Any, decline: Any) -> None:
    """The consent page: the config's text, I agree, I do not agree."""
    flow = ui.app.service.study.flow
    s = ui.session
    linked = (s is not None and s.from_link) or ui.link_pid
    id_note = flow.label("id_note_link" if linked else "id_note_random")
    ui.gui.add_html(heading(render_md(flow.consent.format(
        minutes=flow.minutes, id_note=id_note, contact=flow.contact))))
    ui.gui.add_button(flow.label("agree"), color="green").on_click(agree)
    ui.gui.add_button(flow.label("decline"), color="gray").on_click(decline)
    ui.error_md = ui.gui.add_markdown("")

"""The short participant-facing strings of the study's pages: titles, buttons, the rating
scale and statements, captions, alternative texts, notices (issue #28.8).

Every one is a key of ``[participants.labels]`` in the study config, so that a study can run
in another language (with the longer texts of :mod:`core.study.texts` and ``language``);
a key left out keeps the English default below. ``{name}`` placeholders are filled in when
a page is drawn; each label takes only those of :data:`LABEL_PLACEHOLDERS`.
"""

from __future__ import annotations

LIKERT = ("Strongly disagree", "Disagree", "Neither agree nor disagree", "Agree",
          "Strongly agree")
"""The 1-5 scale's English labels (participants read ``scale_<n>`` of :data:`LABELS`)."""
QUESTIONS = {
    "safety": "The car will drive safely in this situation.",
    "confidence": "I am confident in my answer.",
    "representative": "This prototype represents the action well.",
    "rep_a": "Picture A represents this decision well.",
    "rep_b": "Picture B represents this decision well.",
}
"""The rating statements by question (English: the export's codebook and the plots name them
so; participants read ``question_<id>`` of :data:`LABELS`)."""

LABELS: dict[str, str] = {
    # page titles
    "title_consent": "Welcome",
    "title_instructions": "Instructions",
    "title_practice": "Practice (not counted)",
    "title_page": "Page {number} of {count}",
    "title_debrief": "Debrief",
    "title_withdrawn": "Withdrawn",
    "title_declined": "Thank you",
    "title_error": "Cannot continue",
    "title_wait": "Please wait",
    "title_preview": "Preview",
    "preview_suffix": " — preview",
    # buttons
    "agree": "I agree",
    "decline": "I do not agree",
    "start": "Start",
    "next": "Next",
    "submit": "Submit",
    "retry": "Retry",
    "replay": "Replay",
    # the rating rows
    **{f"question_{q}": text for q, text in QUESTIONS.items()},
    **{f"scale_{i + 1}": text for i, text in enumerate(LIKERT)},
    "scale": "1 = {low} … 5 = {high}",
    "not_answered": "*not answered yet*",
    "your_answer": "your answer: **{value}** ({label})",
    # the clip, the prototypes, the pictures
    "clip_caption": "Plays once and stops at the moment you judge.",
    "clip_alt": "Clip of the red car seen from above; it stops at the moment you judge.",
    "explain": ("**How the car decides.** It compares what it sees with these typical "
                "situations it learned, one per action{note}:"),
    "explain_note": " (its current action is marked “current action”)",
    "current_action": "current action",
    "most_similar": "most similar",
    "prototype_alt": "A typical situation the car learned for the action: {action}.",
    "picture": "Picture {label}",
    "picture_alt": "Picture {label}: a situation the car learned for the action: {action}.",
    "prototype_page": ("**Prototype.** The car learned this typical situation for the action "
                       "**{action}**."),
    "attention": ("**Attention check.** To show that you read the questions, please choose "
                  "**{value}** for both questions below."),
    "practice_note": "First comes one **practice** clip, which is not counted.",
    "title_comprehension": "Check of the instructions",
    # the check of the instructions and the participant's own withdrawal
    "comprehension_intro": "**Before you start:** please answer these questions about the instructions.",
    "comprehension_retry": ("Some answers were not right. Please read the instructions (again "
                            "below) and answer once more."),
    "choose_answer": "— choose an answer —",
    "withdraw": "Withdraw and delete my answers",
    "withdraw_title": "Withdraw from the study",
    "withdraw_confirm": ("**Withdraw and delete your answers?** Every answer you gave in this "
                         "study will be deleted for good; this cannot be undone. You are free to "
                         "do so, without giving a reason."),
    "withdraw_yes": "Yes, delete my answers",
    "withdraw_no": "No, keep my answers",
    "wait_clip": "*The rating buttons open when the clip has played to its end.*",
    # the optional questions, the last page, the consent page
    "questions_intro": "**A few optional questions.** Answer any you like, or none.",
    "prefer_not": "Prefer not to say",
    "continue_to_panel": "Continue to the recruitment site →",
    "return_to_panel": "Return to the recruitment site",
    "id_note_link": "the participant id of the link you were given",
    "id_note_random": "a random participant id",
    # notices
    "no_storage": ("this browser does not keep data for this page (is localStorage "
                   "disabled?); the study cannot resume without it"),
    "unavailable": ("Your last action could not be saved: the study's server cannot store "
                    "answers right now. Nothing you saved before is lost. Please try again "
                    "in a moment."),
    "preview_note": ("**Preview** — nothing you do here is stored, counted or exported; "
                     "reload the page to start again."),
    "preview_refused": ("A preview needs the study's admin token in the link: "
                        "`?preview=1&admin=TOKEN` (the token is in `STUDY/admin_token`)."),
    # refusals of the server (a page that is no longer current, a race of clicks)
    "error_consent": "consent is required before answering",
    "error_withdrawn": "you have been withdrawn from the study; nothing more is stored",
    "error_finished": "the study is finished; answers can no longer be given",
    "error_excluded": "the study has ended for you; answers can no longer be given",
    "error_not_current": ("item {item} is not the current page ({current}); answered pages "
                          "cannot be changed"),
    "error_missing": "please answer every question before Next (missing: {missing})",
    "connection_lost": ("Connection lost — reconnecting… Your answers so far are saved; "
                        "please keep this page open."),
}
"""Every short string a participant reads, by key (English defaults)."""

LABEL_PLACEHOLDERS: dict[str, tuple[str, ...]] = {
    "title_page": ("number", "count"),
    "scale": ("low", "high"),
    "your_answer": ("value", "label"),
    "explain": ("note",),
    "prototype_alt": ("action",),
    "picture": ("label",),
    "picture_alt": ("label", "action"),
    "prototype_page": ("action",),
    "attention": ("value",),
    "error_not_current": ("item", "current"),
    "error_missing": ("missing",),
}
"""The placeholders each label may use (a label not named here takes none)."""

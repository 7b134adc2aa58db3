"""The default texts participants read (each one editable in the study config, ``[participants]``).

Texts are Markdown. ``{name}`` placeholders are filled in when a page is drawn; each text
takes only the names listed in :data:`PLACEHOLDERS` (a config that uses another is refused
at load, naming the key).
"""

from __future__ import annotations

CONTACT = ("the study team (the organiser has not named a researcher or an ethics contact: "
           "set `contact` in the study config)")
CONSENT = """**Consent to take part**

You are invited to a study on how people judge a self-driving car in a simple racing
simulator. You will watch short clips of the car and rate whether you think it will drive
safely, then rate a few pictures. It takes about {minutes} minutes. Taking part is voluntary;
you may stop at any time by closing this page, and you may ask the researchers to withdraw
your answers. We store your ratings and their timing under {id_note}, with no name or
contact details. They are used for research only.

Questions or concerns: {contact}.

By clicking **I agree** you confirm that you are 18 or older and agree to take part."""
DECLINE = """**You chose not to take part.**

Nothing about you was stored. You may close this page.

Questions: {contact}."""
INSTRUCTIONS = """**How the study works**

You will see **{n_situations} short clips** of a self-driving car (the red car, bottom
centre) seen from above. Each clip plays once, about 1.5 seconds, and **stops at the moment
you judge**: the last picture is where the car is now.

For each clip, rate whether **the car will drive safely in the next few seconds** — about
as long again as the clip: *safely* means it stays on the grey road and hits nothing (some
roads have red obstacles). Then rate how confident you are. Ratings go from 1 (strongly
disagree) to 5 (strongly agree).

The **black bar** under each picture is the car's dashboard: speed (white bar), the four
wheels' grip (blue), steering (green) and turning rate (red). You may ignore it.

{compare_note}{practice_note}"""
COMPARE_NOTE = ("At the end you rate **{n_compare} pairs of pictures**: how well each shows "
                "a typical situation for the car's action. ")
PRACTICE = ("This is how every clip page looks; this one is for practice and is not counted. "
            "Watch the clip, then answer both questions.")
DEBRIEF = """**Thank you — you have finished the study.**

In some of the situations you saw, the car drove on roads like those it was trained on; in
others, the road had red obstacles or unusual sharp bends it had never seen, and there it
often failed. We study whether explanations of the car's decisions help people tell these
apart. Your answers are saved; you may close this page.

Questions, or to withdraw your answers: {contact} (quote your participant id `{pid}`)."""
COMPLETION = "Your completion code: **`{code}`**"
WITHDRAWN = ("**Your participation has been withdrawn** at your or the researchers' request. "
             "Nothing more is stored. Questions: {contact}.")
ERASED = ("**You have withdrawn from the study, and every answer you gave has been deleted.** "
          "Nothing more is stored. Questions: {contact}.")
EXCLUDED = ("**Thank you for your time.** Your answers to the check of the instructions show "
            "that the study's task was not clear enough, so the study ends here. Questions: "
            "{contact}.")
BAD_LINK = ("This study link is not valid. Please open the link exactly as you received it, "
            "or contact {contact}.")
ACTION_TEXT = "The car is about to **{action}**."
ACTION_PHRASES = {"gas": "speed up", "brake": "brake", "left": "steer left",
                  "right": "steer right", "noop": "keep going", "none": "keep going"}
AGENT_PAPER = ("The car has learned to complete the track as fast as possible in this "
               "environment by learning from millions of simulations.")
"""The paper's sentence about the agent (``agent_description = "paper"``: a replication
choice). It is not true of the shipped agent (DAgger, 47.6k policy steps), and the paper showed
it to the black-box group only, so that its groups differed by more than the explanation."""
NO_EXPLANATION = "No explanation of the car's decisions is available."
"""What the black-box group reads in place of the prototypes (``blackbox_text``)."""
TRAINERS = {
    "dagger": "by imitating a scripted driver (DAgger imitation learning)",
    "ppo": "by trial and error (PPO reinforcement learning)",
    "sac": "by trial and error (SAC reinforcement learning)",
    "dqn": "by trial and error (DQN reinforcement learning)",
}


def agent_description(card: dict | None) -> str:
    """A true sentence about how the agent learned, from its policy card (``model_card.json``:
    ``trainer`` or ``algo``, ``timesteps``); a sentence without numbers when there is none."""
    card = card or {}
    how = str(card.get("trainer") or card.get("algo") or "").lower()
    text = "The car learned to drive in this simulator"
    if how:
        text += " " + TRAINERS.get(how, f"with {how.upper()}")
    steps = card.get("timesteps")
    if isinstance(steps, (int, float)) and steps > 0:
        text += f", from {int(steps):,} simulation steps"
    return text + "."


COMPARE = ("**The car's decision: {action}.** Both pictures below show a situation the car "
           "learned as typical for this decision. Rate each one.")

PLACEHOLDERS = {
    "consent": ("minutes", "id_note", "contact"),
    "decline": ("contact",),
    "instructions": ("n_situations", "n_compare", "compare_note", "minutes", "contact",
                     "practice_note"),
    "compare_note": ("n_compare",),
    "practice_text": (),
    "debrief": ("pid", "code", "contact"),
    "completion_text": ("code",),
    "withdrawn_text": ("contact",),
    "erased_text": ("contact",),
    "excluded_text": ("contact",),
    "bad_link": ("contact",),
    "compare_text": ("action",),
    "redirect_url": ("code", "pid"),
    "decline_url": (),
}
"""The placeholders each text may use."""

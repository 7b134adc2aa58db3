"""What participants read: the consent, the debrief and the messages of the study pages."""

from __future__ import annotations

#: Keeps the link's ``?pid=`` in localStorage (``ppa_link_pid``) for the server to read.
LINK_JS = """(() => { try {
  const p = new URLSearchParams(window.location.search).get("pid");
  const k = "viser-user:ppa_link_pid";
  if (p !== null) { localStorage.setItem(k, p); } else { localStorage.removeItem(k); }
} catch (e) {} })();"""
CONSENT_MD = """**Consent to take part**

You are invited to a study on how people judge a self-driving car in a simple racing
simulator. You will watch short clips of the car and rate whether you think it will drive
safely. It takes about 10 minutes. Taking part is voluntary; you may stop at any time by
closing this page. We store your ratings and their timing under a random participant id,
with no name or contact details. They are used for research only.

By clicking **I agree** you confirm that you are 18 or older and agree to take part."""
DEBRIEF_MD = """**Thank you — you have finished the study.**

In some of the situations you saw, the car drove on roads like those it was trained on; in
others, the road had red obstacles or unusual sharp bends it had never seen, and there it
often failed. We study whether explanations of the car's decisions help people tell these
apart. Your answers are saved; you may close this page.

Your participant id: `{pid}`"""
NO_STORAGE = ("this browser does not keep data for this page (is localStorage disabled?); "
              "the study cannot resume without it")
UNAVAILABLE = ("Your last action could not be saved: the study's server cannot store answers "
               "right now. Nothing you saved before is lost. Please try again in a moment.")

"""The quality-control and ethics steps of a :class:`core.study.session.Session`: a clip's
play-through and replays, the check of the instructions, and the participant's own erasure.

A mixin of :class:`~core.study.session.Session` (it uses the session's storage, lock, items
and :meth:`~core.study.session.Session.view`); every rule is enforced on the server.
"""

from __future__ import annotations

import time
from typing import TYPE_CHECKING, Any

from core.study.studydir import Item
from core.study.tokens import InvalidInput

if TYPE_CHECKING:
    from core.study.session import View

CLIP_KINDS = ("scenario", "practice", "attention")
"""Pages that may show a clip (rated only once it has played, when ``require_play``; the
attention check shows one when ``attention_clip``)."""
PLAY_SLACK = 0.25
"""Seconds a page's "played" report may come before the clip's length has passed since the
page was first shown (timer granularity); sooner is refused."""


class QualitySteps:
    """The session's play-through, replay, comprehension and erasure steps (a mixin)."""

    def _needs_play(self, item: Item) -> bool:
        """The page's clip must still play to its end before it can be rated."""
        if item.kind not in CLIP_KINDS or "clip" not in item.data \
                or not self.service.study.flow.require_play:
            return False
        return not any(e[2] == "played" for e in self._store.events(self.pid, item.id))

    def played(self, item_id: Any) -> View:
        """The page reports that its clip played to its end: the ratings open.

        Refused (:class:`InvalidInput`, nothing stored) on a page without a clip, on a page
        that is not the current one, and sooner than the clip's length
        (:meth:`StudyService.clip_seconds`, less :data:`PLAY_SLACK`) after the page was
        first shown: a crafted message cannot skip the clip. Logged once per page.
        """
        with self.service.lock(self.pid):
            item = self._check_item(item_id)
            if item.kind not in CLIP_KINDS or "clip" not in item.data:
                raise InvalidInput(f"page {item.id!r} shows no clip")
            events = self._store.events(self.pid, item.id)
            if any(e[2] == "played" for e in events):
                return self.view()
            shown = next((e[1] for e in events if e[2] == "shown"), None)
            length = self.service.clip_seconds(item.data["clip"])
            if shown is None or time.time() - shown < length - PLAY_SLACK:
                raise InvalidInput(f"the clip of page {item.id!r} has not played to its end "
                                   f"yet ({length:.2f} s)")
            self._store.log_event(self.pid, "played", item.id)
        return self.view()

    def replayed(self, item_id: Any) -> View:
        """The participant replayed the current page's clip (logged with its time)."""
        with self.service.lock(self.pid):
            item = self._check_item(item_id)
            if item.kind not in CLIP_KINDS or "clip" not in item.data:
                raise InvalidInput(f"page {item.id!r} shows no clip")
            self._store.log_event(self.pid, "replay", item.id)
        return self.view()

    def erase(self) -> View:
        """The participant withdraws and has everything stored of them deleted (the debrief's
        "Withdraw and delete my answers", confirmed): :meth:`Storage.erase`."""
        with self.service.lock(self.pid):
            if self.participant is None or self._current()[0] == "consent":
                raise InvalidInput("consent is required before withdrawing")
            self._store.erase(self.pid, "participant")
        return self.view()

    def _comprehension(self, item: Item, pos: int, given: dict[str, Any], shown: float) -> None:
        """Check the comprehension answers: right, stored (the page is passed); wrong, the
        try is logged (``comprehension``, the count of wrong answers), and after
        ``comprehension_retries`` further wrong tries the participant is excluded."""
        from core.study.comprehension import wrong_answers

        flow = self.service.study.flow
        ids = {q.id: q for q in flow.comprehension}
        for qid, value in given.items():
            if qid not in ids or not isinstance(value, str):
                raise InvalidInput(f"no comprehension question {str(qid)[:40]!r}")
            if value not in ids[qid].options:
                raise InvalidInput(f"{value[:40]!r} is not an option of {qid!r}")
        missing = [q for q in ids if q not in given]
        if missing:
            raise InvalidInput("please answer every question before Next "
                               f"(missing: {', '.join(missing)})")
        wrong = wrong_answers(flow.comprehension, given)
        if not wrong:
            self._store.submit_text(self.pid, item.id, pos, dict(given), shown)
            return
        tries = sum(e[2] == "comprehension" for e in self._store.events(self.pid, item.id))
        self._store.log_event(self.pid, "comprehension", item.id, value=len(wrong))
        if tries >= flow.comprehension_retries:
            self._store.exclude(self.pid, "comprehension")

"""Live mode: an agent plays one episode; each step shows its frame, its place on the manifold
and the prototypes that drove its action.

The PW-Net agent acts when a trained PW-Net is loaded for the selected prototype set and the
Live tab's "agent" says so; otherwise the black box acts (and the panel explains its states
with the stand-in scorer when there is no PW-Net). Each step also says what the other would
do; the end says why the episode ended (:data:`END_REASONS`).
New latents are placed with the projection's ``transform`` (raw-latent space) or through
the neighbour map from latents to the scene (embedding space: a new state has no stored
embedding).
"""

from __future__ import annotations

import threading
import time
from pathlib import Path
from typing import TYPE_CHECKING

import numpy as np

from ppa_viewer.app.explain import Explanation, PWNetScorer

if TYPE_CHECKING:
    from ppa_viewer.app.ui import ClientSession


ACTORS = ("PW-Net", "black box")

END_REASONS = {"user": "stopped by the user", "terminated": "terminated by the environment",
               "truncated": "truncated at the time limit", "limit": "stopped at the viewer's step limit"}
"""Why an episode ended -> what the Live tab says."""


def end_message(reason: str, steps: int, ret: float, actor: str) -> str:
    """The Live tab's line once an episode ended: why, after how many steps, its return."""
    return f"**{END_REASONS[reason]}** after {steps} steps · return {ret:.1f} ({actor} acted)"


def end_reason(done: bool, info: dict) -> str | None:
    """Why the episode ends after this step (``terminated`` or ``truncated``), or ``None``.

    ``info`` is the vec env's info of the step: SB3 sets ``TimeLimit.truncated`` when gymnasium's
    time limit (not the task) ended the episode.
    """
    if done:
        return "truncated" if info.get("TimeLimit.truncated", False) else "terminated"
    return None


def live_markdown(step: int, ret: float, actor: str, action: str, expl: Explanation | None,
                  names: list[str], top: int = 3, other: str = "") -> str:
    """One step's text; ``other`` names what the actor that does not act would do."""
    lines = [f"**step {step}** · return {ret:.1f} · {actor} acts: {action}" + (f" · {other}" if other else "")]
    if expl is not None:
        order = np.argsort(-np.nan_to_num(expl.sims, nan=-np.inf))[:top]
        total = float(np.nansum(np.clip(expl.sims, 0, None))) or 1.0
        lines += ["", "| driving prototype | similarity | share |", "|---|---:|---:|"]
        lines += [f"| {names[j]} | {expl.sims[j]:.3f} | {100 * max(expl.sims[j], 0) / total:.0f} % |"
                  for j in order if np.isfinite(expl.sims[j])]
    return "\n".join(lines)


class LiveRunner:
    """Runs episodes in a background thread for one client session."""

    def __init__(self, session: ClientSession, policy: Path | None = None, max_steps: int = 1000,
                 fps: float = 15.0, seed: int = 0) -> None:
        self.session = session
        self.policy = policy
        self.max_steps, self.fps, self.seed = max_steps, fps, seed
        self._stop = threading.Event()
        self._thread: threading.Thread | None = None
        self._adapter = None
        self.trail: list[np.ndarray] = []
        self.prefer = ACTORS[0]  # who acts when both can: the PW-Net or the black box
        self.reason: str | None = None  # why the last episode ended (END_REASONS)

    @property
    def running(self) -> bool:
        return self._thread is not None and self._thread.is_alive()

    def start(self) -> None:
        if self.running:
            return
        self._stop.clear()
        self.reason = None
        self._thread = threading.Thread(target=self._run_safe, daemon=True, name="ppa-live")
        self._thread.start()

    def stop(self) -> None:
        self._stop.set()

    def _run_safe(self) -> None:
        try:
            self.run()
        except Exception as e:  # noqa: BLE001 - report in the panel, never kill the server
            self.session.gui_live.content = f"**live mode failed:** {type(e).__name__}: {e}"

    def run(self) -> None:
        from core.errors import PPAError
        from core.pwnet.task import load_run_policy

        s = self.session
        st, ds = s.st, s.st.data.ds
        if self._adapter is None:
            s.gui_live.content = "_loading policy…_"
            try:  # the run's own policy only if trusted (core.agents.trust), with its env and head
                self._adapter = load_run_policy(ds, self.policy)
            except PPAError as e:
                s.gui_live.content = f"_{e}_ (pass `--policy` to `ppa view`)"
                return
        adapter = self._adapter
        venv = adapter.make_vec_env(1, seed=self.seed, render_mode="rgb_array")
        self.seed += 1
        if hasattr(s, "gui_live_seed"):
            s.gui_live_seed.value = self.seed  # the next Play: the next seed, unless one is typed
        scorer = st.scorer()
        names = s.live_names()
        has_pwnet = isinstance(scorer, PWNetScorer)
        pwnet_acts = has_pwnet and self.prefer == "PW-Net"
        actor = "PW-Net" if pwnet_acts else "black box"
        self.trail = []
        self.reason = None
        ret = 0.0
        box = ds.discretizer.kind == "box"

        def say(a: np.ndarray) -> str:
            return (f"{int(a[0])} ({ds.class_names[int(a[0])]})" if not box
                    else "[" + ", ".join(f"{v:+.2f}" for v in np.ravel(a)) + "]")

        try:
            obs = venv.reset()
            for t in range(self.max_steps):
                if self._stop.is_set():
                    self.reason = "user"
                    break
                t0 = time.perf_counter()
                z, out = adapter.forward(obs)
                expl = scorer.explain(z[0]) if scorer is not None else None
                bb_act = adapter.output_to_action(out)
                pw_act = None
                if has_pwnet and expl is not None:  # PW-Net output: logits, or env actions (box)
                    pw_act = (np.array([expl.action_class]) if not box
                              else np.asarray(expl.output if expl.action is None else expl.action,
                                              np.float32)[None])
                act = pw_act if pwnet_acts else bb_act
                other = (f"black box would: {say(bb_act)}" if pwnet_acts else
                         f"PW-Net would: {say(pw_act)}" if pw_act is not None else "")
                frame = venv.get_images()[0]
                self.trail.append(st.place_latent(z)[0])
                with s.client.atomic():
                    s.gui_live_frame.image = frame
                    s.gui_live.content = live_markdown(t, ret, actor, say(act), expl, names, other=other)
                    s.draw.draw_live(np.array(self.trail[-200:]))
                if t == 0:
                    s.refresh_markers()
                obs, r, done, infos = venv.step(act)
                ret += float(r[0])
                self.reason = end_reason(bool(done[0]), infos[0])
                if self.reason is not None:
                    break
                time.sleep(max(0.0, 1.0 / self.fps - (time.perf_counter() - t0)))
            else:
                self.reason = "limit"
        finally:
            venv.close()
        s.gui_live.content = end_message(self.reason or "user", len(self.trail), ret, actor)

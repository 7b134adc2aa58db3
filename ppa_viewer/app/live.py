"""Live mode: an agent plays one episode; each step shows its frame, its place on the manifold
and the prototypes that drove its action.

The PW-Net agent acts when a trained PW-Net is loaded for the selected prototype set;
otherwise the black box acts and the panel explains its states with the stand-in scorer.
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


def live_markdown(step: int, ret: float, actor: str, action: str, expl: Explanation | None,
                  names: list[str], top: int = 3) -> str:
    lines = [f"**step {step}** · return {ret:.1f} · {actor} acts: {action}"]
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

    @property
    def running(self) -> bool:
        return self._thread is not None and self._thread.is_alive()

    def start(self) -> None:
        if self.running:
            return
        self._stop.clear()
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
        scorer = st.scorer()
        names = s.live_names()
        pwnet_acts = isinstance(scorer, PWNetScorer)
        actor = "PW-Net" if pwnet_acts else "black box"
        self.trail = []
        ret = 0.0
        try:
            obs = venv.reset()
            for t in range(self.max_steps):
                if self._stop.is_set():
                    break
                t0 = time.perf_counter()
                z, out = adapter.forward(obs)
                expl = scorer.explain(z[0]) if scorer is not None else None
                if pwnet_acts and expl is not None:  # PW-Net output: logits, or env actions (box)
                    act = (np.array([expl.action_class]) if ds.discretizer.kind != "box"
                           else np.asarray(expl.output if expl.action is None else expl.action,
                                           np.float32)[None])
                else:
                    act = adapter.output_to_action(out)
                frame = venv.get_images()[0]
                self.trail.append(st.place_latent(z)[0])
                a_txt = (f"{int(act[0])} ({ds.class_names[int(act[0])]})" if ds.discretizer.kind != "box"
                         else "[" + ", ".join(f"{v:+.2f}" for v in np.ravel(act)) + "]")
                with s.client.atomic():
                    s.gui_live_frame.image = frame
                    s.gui_live.content = live_markdown(t, ret, actor, a_txt, expl, names)
                    s.draw.draw_live(np.array(self.trail[-200:]))
                obs, r, done, _ = venv.step(act)
                ret += float(r[0])
                if bool(done[0]):
                    break
                time.sleep(max(0.0, 1.0 / self.fps - (time.perf_counter() - t0)))
        finally:
            venv.close()
        s.gui_live.content = f"**episode over** after {len(self.trail)} steps · return {ret:.1f} ({actor})"

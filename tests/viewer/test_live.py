"""Live mode: the black box (no PW-Net here) plays CartPole; each step updates frame, manifold
position and the driving prototypes."""

from __future__ import annotations

from pathlib import Path

import numpy as np
import pytest

from core.data.dataset import CollectConfig, collect_run
from ppa_viewer.app.server import App, ViewConfig
from ppa_viewer.app.synthetic import write_standin_discovery

from .conftest import WsClient, wait_for

POLICY = Path(__file__).resolve().parents[2] / "assets" / "policies" / "CartPole-v1"


@pytest.mark.skipif(not POLICY.exists(), reason="the shipped CartPole policy is missing")
def test_live_episode_updates_panel_and_scene(tmp_path) -> None:
    collect_run(CollectConfig(policy=POLICY, out=tmp_path, steps=240, n_envs=4, progress=False))
    write_standin_discovery(tmp_path, n_patches=5)
    app = App(ViewConfig(run=tmp_path, port=0, projection="pca", policy=POLICY))
    ws = WsClient(app.url)
    try:
        wait_for(lambda: len(app.sessions) == 1, what="session")
        s = next(iter(app.sessions.values()))
        s.live.max_steps, s.live.fps = 6, 1000.0
        s.live.run()  # synchronously (the button starts it in a thread)
        assert len(s.live.trail) == 6
        assert np.isfinite(np.asarray(s.live.trail)).all()
        assert "episode over" in s.gui_live.content and "black box" in s.gui_live.content
        assert s.gui_live_frame.image.shape[2] == 3 and s.gui_live_frame.image.std() > 0
        assert "/live/agent" in s.client.scene._handle_from_node_name
        # the markdown of a step names the driving prototypes
        from ppa_viewer.app.live import live_markdown

        e = s.st.scorer().explain(s.st.data.ds.latents[0])
        md = live_markdown(3, 3.0, "black box", "1 (action 1)", e, s.live_names())
        assert "driving prototype" in md and s.live_names()[e.nearest] in md
    finally:
        ws.close()
        app.stop()


class _Payload:
    def __init__(self, marker: Path) -> None:
        self.marker = marker

    def __reduce__(self):
        import os

        return (os.system, (f"touch {self.marker}",))


def test_live_mode_refuses_a_policy_the_run_folder_brings(tmp_path) -> None:
    """Live mode reloads the run's policy through the trust check: a payload never runs."""
    import json

    import torch

    run = tmp_path / "run"
    collect_run(CollectConfig(policy=POLICY, out=run, steps=120, n_envs=4, frames=False,
                              progress=False))
    write_standin_discovery(run, n_patches=3)
    marker, payload = tmp_path / "pwned", tmp_path / "agent.pt"
    torch.save(_Payload(marker), payload)
    manifest = run / "dataset" / "manifest.json"
    m = json.loads(manifest.read_text())
    m["policy"]["source"] = str(payload)
    manifest.write_text(json.dumps(m))
    app = App(ViewConfig(run=run, port=0, projection="pca"))
    ws = WsClient(app.url)
    try:
        wait_for(lambda: len(app.sessions) == 1, what="session")
        s = next(iter(app.sessions.values()))
        s.live.run()
        assert "loading it would run its code" in s.gui_live.content
        assert not marker.exists()
    finally:
        ws.close()
        app.stop()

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
        assert s.live.reason == "limit"
        assert s.gui_live.content == ("**stopped at the viewer's step limit** after 6 steps · return "
                                      "6.0 (black box acted)")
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


@pytest.fixture(scope="module")
def cartpole_pwnet_run(tmp_path_factory) -> Path:
    """A real CartPole dataset with stand-in discovery and a PW-Net trained on its ppa set."""
    from ppa_viewer.app.synthetic import write_pwnet

    run = tmp_path_factory.mktemp("cartpole")
    collect_run(CollectConfig(policy=POLICY, out=run, steps=240, n_envs=4, progress=False))
    write_standin_discovery(run, n_patches=5)
    write_pwnet(run, epochs=3)
    return run


@pytest.fixture()
def live_session(cartpole_pwnet_run):
    app = App(ViewConfig(run=cartpole_pwnet_run, port=0, projection="pca", policy=POLICY))
    ws = WsClient(app.url)
    try:
        wait_for(lambda: len(app.sessions) == 1, what="session")
        s = next(iter(app.sessions.values()))
        s.live.fps = 1000.0
        yield s, ws
    finally:
        ws.close()
        app.stop()


def _play(s, timeout: float = 30) -> None:
    """One episode as the Play button starts it (in its thread); returns when it has ended."""
    s.live.start()
    wait_for(lambda: not s.live.running and s.live.reason is not None, timeout=timeout,
             what="the episode's end")


@pytest.mark.skipif(not POLICY.exists(), reason="the shipped CartPole policy is missing")
def test_live_says_why_the_episode_ended(live_session) -> None:
    """Stopped by the user, terminated (the pole fell), truncated at CartPole's 500-step limit."""
    s, ws = live_session
    ws.set(s.gui_live_actor, "black box")
    wait_for(lambda: s.gui_live_actor.value == "black box", what="the black box picked")
    s.live.fps = 30.0
    ws.set(s.gui_live_start, True)
    wait_for(lambda: len(s.live.trail) >= 3, what="three live steps")
    ws.set(s.gui_live_stop, True)
    wait_for(lambda: not s.live.running, what="the episode to stop")
    assert s.live.reason == "user" and s.gui_live.content.startswith("**stopped by the user** after ")
    # an agent that always pushes left: the pole falls, the environment terminates the episode
    adapter = s.live._adapter
    real = adapter.output_to_action
    adapter.output_to_action = lambda out: np.zeros_like(real(out))
    try:
        s.live.fps = 1000.0
        _play(s)
    finally:
        adapter.output_to_action = real
    n = len(s.live.trail)
    assert s.live.reason == "terminated" and 5 <= n < 100
    assert s.gui_live.content == f"**terminated by the environment** after {n} steps · return {n:.1f} " \
                                 "(black box acted)"
    # the trained black box balances it until gymnasium's time limit
    _play(s, timeout=120)
    assert s.live.reason == "truncated" and len(s.live.trail) == 500
    assert s.gui_live.content == ("**truncated at the time limit** after 500 steps · return 500.0 "
                                  "(black box acted)")


@pytest.mark.skipif(not POLICY.exists(), reason="the shipped CartPole policy is missing")
def test_live_agent_choice_shows_the_other_beside_and_seeds_repeat(live_session) -> None:
    from ppa_viewer.app.explain import PWNetScorer

    s, ws = live_session
    assert isinstance(s.st.scorer(), PWNetScorer)
    s.live.max_steps = 4
    seen: list[str] = []
    real_live = s.gui_live

    class Spy:  # records every step's text, as the page receives it
        def __setattr__(self, name, value):
            if name == "content":
                seen.append(value)
            setattr(real_live, name, value)

        def __getattr__(self, name):
            return getattr(real_live, name)

    s.gui_live = Spy()
    try:
        ws.set(s.gui_live_seed, 7)
        wait_for(lambda: s.gui_live_seed.value == 7, what="seed 7")
        s.start_live()
        wait_for(lambda: s.live.reason is not None and not s.live.running, what="a PW-Net episode")
        pw_trail = np.asarray(s.live.trail)
        assert any("PW-Net acts:" in t and "black box would:" in t for t in seen)
        assert seen[-1].endswith("(PW-Net acted)") and s.gui_live_seed.value == 8  # the next seed
        seen.clear()
        ws.set(s.gui_live_actor, "black box")
        wait_for(lambda: s.gui_live_actor.value == "black box", what="the black box picked")
        ws.set(s.gui_live_seed, 7)
        wait_for(lambda: s.gui_live_seed.value == 7, what="seed 7 again")
        s.start_live()
        wait_for(lambda: s.live.reason is not None and not s.live.running, what="a black-box episode")
        assert any("black box acts:" in t and "PW-Net would:" in t for t in seen)
        assert seen[-1].endswith("(black box acted)")
        # the same seed starts from the same state: the first latent (before any action) agrees
        np.testing.assert_allclose(np.asarray(s.live.trail)[0], pw_trail[0], rtol=1e-6)
        ws.set(s.gui_live_seed, 123)
        wait_for(lambda: s.gui_live_seed.value == 123, what="seed 123")
        s.start_live()
        wait_for(lambda: s.live.reason is not None and not s.live.running, what="a seed-123 episode")
        assert not np.allclose(np.asarray(s.live.trail)[0], pw_trail[0])
    finally:
        s.gui_live = real_live

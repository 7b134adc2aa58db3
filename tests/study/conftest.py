"""Fixtures of the study tests."""

from __future__ import annotations

import io
import json
import secrets
import sys
from pathlib import Path

import numpy as np
import pytest
from PIL import Image

sys.path.insert(0, str(Path(__file__).parent))

from core.study.session import BLACKBOX_TEXT, STUDY_FILE, STUDY_VERSION  # noqa: E402


def _gif(color: tuple[int, int, int], n: int = 3) -> bytes:
    frames = []
    for i in range(n):
        a = np.zeros((48, 48, 3), np.uint8)
        a[...] = (100, 200, 100)
        a[20:40, 10 + 4 * i:20 + 4 * i] = color
        frames.append(Image.fromarray(a))
    buf = io.BytesIO()
    frames[0].save(buf, format="GIF", save_all=True, append_images=frames[1:], duration=100)
    return buf.getvalue()


def make_synthetic_study(root: Path, n_id: int = 2, n_ood: int = 2, n_protos: int = 2) -> Path:
    """A STUDY directory written by hand (no environment, no policy): fast tests."""
    (root / "clips").mkdir(parents=True, exist_ok=True)
    (root / "prototypes").mkdir(exist_ok=True)
    scen = []
    conds = ["id"] * n_id + ["obstacles", "shapes"] * (n_ood // 2) + ["obstacles"] * (n_ood % 2)
    for i, cond in enumerate(conds):
        sid = f"s{i + 1:02d}"
        (root / "clips" / f"{sid}.gif").write_bytes(_gif((200, 0, 0) if cond != "id" else
                                                         (0, 0, 200)))
        scen.append({"id": sid, "condition": cond, "env_id": "x", "seed": i, "decision_step": 20,
                     "ground_truth": "safe" if cond == "id" else "fails", "failure": None,
                     "steps_to_failure": None, "as_protocol_wants": True,
                     "clip": f"clips/{sid}.gif"})
    protos = []
    for k in range(n_protos):
        buf = io.BytesIO()
        Image.fromarray(np.full((40, 40, 3), 60 * k, np.uint8)).save(buf, format="JPEG")
        (root / "prototypes" / f"p{k + 1:02d}.jpg").write_bytes(buf.getvalue())
        protos.append({"id": f"p{k + 1:02d}", "class": k, "class_name": ["left", "right",
                                                                          "gas"][k % 3],
                       "image": f"prototypes/p{k + 1:02d}.jpg"})
    doc = {"version": STUDY_VERSION, "scenarios": scen, "prototypes": protos,
           "attention_value": 2, "blackbox_text": BLACKBOX_TEXT}
    (root / STUDY_FILE).write_text(json.dumps(doc))
    (root / "admin_token").write_text(secrets.token_urlsafe(16) + "\n")
    return root


@pytest.fixture
def synthetic_study(tmp_path: Path) -> Path:
    return make_synthetic_study(tmp_path / "study")


@pytest.fixture(scope="session")
def carracing_run(tmp_path_factory) -> tuple[Path, Path]:
    """``(policy, run)``: the shipped CarRacing policy (or an untrained one) and a tiny run."""
    from fixtures import make_policy, make_run

    base = tmp_path_factory.mktemp("carracing")
    policy = make_policy(base / "policy")
    return policy, make_run(base / "run", policy)

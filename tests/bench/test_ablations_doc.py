"""docs/ablations.md, generated from the stored ablation points and checked (issue #30)."""

from __future__ import annotations

import shutil
from pathlib import Path

from core.bench.ablate import PAPER_GRID, AblateConfig, ablate
from core.bench.ablations_doc import load_envs, main, render

ROOT = Path(__file__).resolve().parents[2]
DOCS = ROOT / "docs"


def test_ablations_md_regenerates_byte_for_byte():
    assert render(DOCS / "ablation", DOCS / "ablations.md.j2") == (
        DOCS / "ablations.md").read_text(), (
        "docs/ablations.md differs from its template rendering: run python -m core.bench.ablations_doc")


def test_the_committed_points_are_marked_old_protocol():
    text = (DOCS / "ablations.md").read_text()
    for e in load_envs(DOCS / "ablation"):
        for s in e.sweeps:
            assert s.points and not s.protocol  # every committed point predates the protocol
            assert s.missing() == [float(v) for v in PAPER_GRID[s.param]]
    rows = [line for line in text.splitlines() if line.startswith("| ") and " ± " in line
            and not line.startswith("| parameter")]
    assert rows and all("old protocol: one discovery seed, " in r for r in rows)


def test_a_protocol_point_is_shown_with_its_stability(cp_run, tmp_path):
    """A point ``ppa ablate`` stores, copied into the doc's folder, is read as a protocol
    point: its stability and distinct sets appear, and its grid value is no longer missing
    once it has the protocol's settings."""
    from tests.bench.test_pwnet_ablate import seeded_discover

    cfg = AblateConfig(run=cp_run, param="m", values=("2",), trainings=3, episodes=1,
                       pwnet_epochs=1, workers=1, progress=False, epochs=1)
    point = ablate(cfg, discover=seeded_discover)["points"][0]
    pts = tmp_path / "ablation"
    (pts / "cartpole" / "m").mkdir(parents=True)
    shutil.copy(cp_run / "ablate" / "m" / "m=2.json", pts / "cartpole" / "m" / "m=2.json")
    (pts / "cartpole_m.csv").write_text(
        "m,reward_mean,reward_se,fidelity_metric,fidelity_mean,fidelity_se,trainings,episodes,"
        "discovery_time_s\n2,1.0,0.5,agreement,0.9,0.01,2,5,3.0\n5,7.0,0.5,agreement,0.9,0.01,2,5,3.0\n")
    [env] = load_envs(pts)
    [sweep] = env.sweeps
    assert [p.protocol for p in sweep.points] == [True, False]  # the JSON replaced the CSV's m=2
    p = sweep.points[0]
    st = point["stability"]
    assert (p.overlap, p.z_distance, p.distinct_sets) == (st["overlap"], st["z_distance"], 2)
    assert not p.full and sweep.missing() == [float(v) for v in PAPER_GRID["m"]]
    text = render(pts, DOCS / "ablations.md.j2")
    assert f"| m | 2 | {point['reward']['mean']:.1f} ± {point['reward']['se']:.1f} |" in text
    assert f"| {st['overlap']:.2f} / {st['z_distance']:.3f} | 2 of 3 | per-training seeds, 1 epochs, 3 × 1 (reduced) |" in text
    assert "| m | 5 | 7.0 ± 0.5 |" in text and "old protocol: one discovery seed, ?" in text
    assert main(["--points", str(pts), "--out", str(tmp_path / "a.md"), "--img",
                 str(tmp_path / "img")]) == 0
    assert (tmp_path / "a.md").read_text() == text
    assert (tmp_path / "img" / "ablation_cartpole.png").read_bytes()[:4] == b"\x89PNG"

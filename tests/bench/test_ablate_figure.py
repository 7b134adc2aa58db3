"""``ppa ablate-figure``: the grid of ablation sweeps."""

from __future__ import annotations

import pytest

from core.bench.figures import AblateFigureConfig, ablation_figure, read_sweeps
from core.errors import PPAError

HEADER = ("{p},reward_mean,reward_se,fidelity_metric,fidelity_mean,fidelity_se,trainings,"
          "episodes,discovery_time_s\n")


def _sweep(run, param, rows):
    d = run / "ablate" / param
    d.mkdir(parents=True)
    (d / "results.csv").write_text(HEADER.format(p=param) + "".join(
        f"{v},{r},{se},mse,0.1,0.01,2,10,3.0\n" for v, r, se in rows))


def test_figure_has_one_panel_per_sweep_in_paper_order(tmp_path):
    _sweep(tmp_path, "eps", [(0.2, 5, 1), (0.001, 3, 1), (0.05, 4, 1)])
    _sweep(tmp_path, "m", [(2, 1, 0.1), (5, 2, 0.1)])
    sweeps = read_sweeps(tmp_path)
    assert list(sweeps) == ["eps", "m"]
    assert [r["eps"] for r in sweeps["eps"]] == [0.001, 0.05, 0.2]  # sorted by value
    out = ablation_figure(AblateFigureConfig(run=tmp_path))
    from PIL import Image

    w, h = Image.open(out).size
    assert w > 2 * h  # two panels side by side in one row


def test_figure_without_ablate_folder(tmp_path):
    with pytest.raises(PPAError, match="no ablate/ folder"):
        read_sweeps(tmp_path)


def test_figure_with_empty_sweeps(tmp_path):
    (tmp_path / "ablate" / "m").mkdir(parents=True)
    with pytest.raises(PPAError, match="no finished sweep"):
        read_sweeps(tmp_path)


def test_figure_with_corrupt_csv(tmp_path):
    d = tmp_path / "ablate" / "m"
    d.mkdir(parents=True)
    (d / "results.csv").write_text(HEADER.format(p="m") + "two,x,y,mse,1,1,2,10,3\n")
    with pytest.raises(PPAError, match="not a ppa ablate results file"):
        read_sweeps(tmp_path)

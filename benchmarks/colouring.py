"""Colouring benchmark: a PW-Net/black-box disagreement and a similarity colouring of every
state, batched (:mod:`ppa_viewer.app.batch`) against calling ``Scorer.explain`` once per
state (the reference), side by side in one process, on the same states.

Prints JSON: seconds for each, and the ratio ``per_row_s / batched_s``, for the numpy
stand-in scorer and for a trained PW-Net (torch). The two agree (checked here, and in
``tests/viewer/test_colouring.py``). Usage::

    python -m benchmarks.colouring --n 20000
"""

from __future__ import annotations

import argparse
import json
import tempfile
import time
from pathlib import Path

import numpy as np


def _build(run: Path, n: int) -> None:
    from ppa_viewer.app.synthetic import (
        write_pwnet,
        write_standin_discovery,
        write_synthetic_dataset,
    )

    write_synthetic_dataset(run, n=n, d=64, n_classes=4, episode_len=500, numbered_frames=False)
    write_standin_discovery(run, n_patches=8)
    write_pwnet(run)


def _time(fn) -> tuple[float, object]:
    t0 = time.perf_counter()
    out = fn()
    return time.perf_counter() - t0, out


def measure(run: Path) -> dict:
    from core.data.projection import ProjectionParams
    from ppa_viewer.app.colouring import compute_colouring
    from ppa_viewer.app.data import load_run
    from ppa_viewer.app.explain import LatentScorer
    from ppa_viewer.app.state import ProjectionStore, ViewerState

    data = load_run(run)
    st = ViewerState(data, ProjectionStore(data, use_disk_cache=False), params=ProjectionParams(method="pca"))
    ds = data.ds
    out: dict = {"n": len(ds), "prototypes": len(st.protos)}
    for name, sc in (("stand-in", LatentScorer(ds, st.protos)), ("pwnet", st.scorer())):
        sc.explain(ds.latents[0])  # warm (torch's first call)
        t_dis, dis = _time(lambda sc=sc: compute_colouring("disagreement", ds, sc))
        t_sim, sim = _time(lambda sc=sc: compute_colouring("similarity", ds, sc, 0))
        t_ref, ref = _time(lambda sc=sc: [sc.explain(z) for z in ds.latents])
        ref_dis = np.array([e.action_class != y for e, y in zip(ref, ds.labels, strict=True)], float)
        ref_sim = np.array([e.sims[0] for e in ref])
        assert (dis.values == ref_dis).all() and np.allclose(sim.values, ref_sim, rtol=1e-5, atol=1e-6)
        out[name] = {"scorer": type(sc).__name__, "batched_disagreement_s": round(t_dis, 4),
                     "batched_similarity_s": round(t_sim, 4), "per_row_explain_s": round(t_ref, 4),
                     "ratio_per_row_over_batched": round(t_ref / max(t_dis, 1e-9), 1)}
    return out


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    ap.add_argument("--n", type=int, default=20000, help="states")
    args = ap.parse_args()
    from core.threads import set_threads

    set_threads(1)
    with tempfile.TemporaryDirectory() as tmp:
        run = Path(tmp) / "run"
        _build(run, args.n)
        print(json.dumps(measure(run), indent=2))


if __name__ == "__main__":
    main()

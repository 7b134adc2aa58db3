"""PW-Net speed: batched per-prototype projections beside a loop of nn.Sequential, and fit time.

    python -m benchmarks.pwnet [--n 20000] [--d 256] [--prototypes 2 8 34] [--epochs 1]

Prints JSON: per prototype count P, the median seconds of one forward+backward on a
128-state batch for the batched module (einsum over [P, d, 50] weights) and for the naive
twin (one ``Linear -> InstanceNorm1d -> ReLU -> Linear`` per prototype, looped), and the wall
time of ``PWNet.fit`` on ``n`` synthetic states for ``--epochs`` epochs (PW-Net trains 10).
"""

from __future__ import annotations

import argparse
import json
import statistics
import time
import warnings

import numpy as np
import torch
from torch import nn

from core.pwnet import OutputSpec, PWNet, PWNetConfig, PWNetModule, pwnet_similarity


def naive_step(heads: list[nn.Sequential], protos: torch.Tensor, W: torch.Tensor, z: torch.Tensor) -> None:
    sims = []
    for j, h in enumerate(heads):
        d = ((h(z) - h(protos[j:j + 1])) ** 2).sum(1)
        sims.append(pwnet_similarity(d))
    (torch.stack(sims, 1) @ W).sum().backward()


def timed(fn, repeats: int = 20) -> float:
    fn()
    out = []
    for _ in range(repeats):
        t0 = time.perf_counter()
        fn()
        out.append(time.perf_counter() - t0)
    return statistics.median(out)


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--n", type=int, default=20_000)
    ap.add_argument("--d", type=int, default=256)
    ap.add_argument("--prototypes", type=int, nargs="+", default=[2, 8, 34])
    ap.add_argument("--epochs", type=int, default=1)
    args = ap.parse_args()
    torch.set_num_threads(1)
    warnings.simplefilter("ignore")
    rng = np.random.default_rng(0)
    Z = rng.normal(size=(args.n, args.d)).astype(np.float32)
    rows = []
    for P in args.prototypes:
        C = max(2, P)
        spec = OutputSpec("discrete", np.eye(C, dtype=np.float32)[np.arange(P) % C])
        protos = torch.as_tensor(Z[:P])
        module = PWNetModule(protos, spec)
        z = torch.as_tensor(Z[:128])
        batched = timed(lambda m=module, z=z: m(z).sum().backward())
        heads = [nn.Sequential(nn.Linear(args.d, 50), nn.InstanceNorm1d(50), nn.ReLU(), nn.Linear(50, 50))
                 for _ in range(P)]
        W = torch.as_tensor(spec.rows)
        naive = timed(lambda h=heads, p=protos, w=W, z=z: naive_step(h, p, w, z))
        y = rng.integers(0, C, size=args.n)
        t0 = time.perf_counter()
        PWNet(PWNetConfig(epochs=args.epochs)).fit(Z, y, Z[:P], spec)
        fit = time.perf_counter() - t0
        rows.append({"prototypes": P, "batched_step_s": batched, "naive_step_s": naive,
                     "speedup": naive / batched, f"fit_{args.epochs}_epochs_s": fit,
                     "fit_10_epochs_estimate_s": fit * 10 / max(args.epochs, 1)})
    print(json.dumps({"n": args.n, "d_z": args.d, "threads": 1, "rows": rows}, indent=2))


if __name__ == "__main__":
    main()

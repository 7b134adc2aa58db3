"""Which ``--threads`` default: the same work at 1, 2 and torch's own default, idle and beside
a CPU-bound process, in one process.

    python -m benchmarks.threads [--n 20000] [--epochs 1] [--forward-calls 300] [--no-load]

Work measured (each a real piece of a ``ppa`` command): ``PWNet.fit`` on ``n`` states with 4
prototypes (``ppa pwnet``), and batched policy forwards of the shipped LunarLander and Pong
black boxes on 8 observations (``ppa collect`` / ``ppa evaluate``). The competing process is a
Python busy loop on one core, killed at the end. Prints JSON with seconds per setting and the
ratio of each setting to one thread.
"""

from __future__ import annotations

import argparse
import json
import os
import platform
import subprocess
import sys
import time
from pathlib import Path

import numpy as np
import torch

from core.agents.policy import load_policy
from core.pwnet import OutputSpec, PWNet, PWNetConfig
from core.threads import current, set_threads

ROOT = Path(__file__).resolve().parents[1]
TORCH_DEFAULT = torch.get_num_threads()  # before anything sets it


def fit_seconds(n: int, epochs: int) -> float:
    rng = np.random.default_rng(0)
    Z = rng.normal(size=(n, 64)).astype(np.float32)
    y = rng.integers(0, 4, n)
    spec = OutputSpec("discrete", np.eye(4, dtype=np.float32))
    t0 = time.perf_counter()
    PWNet(PWNetConfig(epochs=epochs, seed=0)).fit(Z, y, Z[:4], spec)
    return time.perf_counter() - t0


def forward_seconds(policy: Path, calls: int) -> float:
    adapter = load_policy(policy)
    venv = adapter.make_vec_env(n_envs=8, seed=0, lean=True)
    obs = venv.reset()
    adapter.forward(obs)
    t0 = time.perf_counter()
    for _ in range(calls):
        adapter.forward(obs)
    venv.close()
    return (time.perf_counter() - t0) / calls


def measure(args: argparse.Namespace) -> dict[str, dict[str, float]]:
    out: dict[str, dict[str, float]] = {}
    for n in sorted({1, 2, TORCH_DEFAULT}):
        set_threads(n)
        out[str(n)] = {
            "pwnet_fit_s": fit_seconds(args.n, args.epochs),
            "lunarlander_forward_ms": 1e3 * forward_seconds(
                ROOT / "assets/policies/LunarLander-v3", args.forward_calls),
            "pong_forward_ms": 1e3 * forward_seconds(
                ROOT / "assets/policies/ALE-Pong-v5", max(1, args.forward_calls // 10)),
        }
    return out


def ratios(res: dict[str, dict[str, float]]) -> dict[str, dict[str, float]]:
    one = res["1"]
    return {n: {k: v / one[k] for k, v in r.items()} for n, r in res.items()}


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    ap.add_argument("--n", type=int, default=20000, help="PW-Net training states")
    ap.add_argument("--epochs", type=int, default=1, help="PW-Net epochs")
    ap.add_argument("--forward-calls", type=int, default=300, help="timed LunarLander forwards")
    ap.add_argument("--no-load", action="store_true", help="skip the run beside a busy process")
    ap.add_argument("--load-seconds", type=float, default=900, help="upper bound of the busy loop")
    args = ap.parse_args()
    # OMP/MKL variables must not pin torch before we choose; threads are set per setting below
    report: dict = {"machine": {"cpus": os.cpu_count(), "torch_default_threads": TORCH_DEFAULT,
                                "python": sys.version.split()[0], "torch": torch.__version__,
                                "platform": platform.platform()}}
    report["idle"] = measure(args)
    report["idle_ratio_to_1"] = ratios(report["idle"])
    if not args.no_load:
        busy = subprocess.Popen([sys.executable, "-c",
                                 f"import time\nt=time.time()\nwhile time.time()-t<{args.load_seconds}: pass"])
        try:
            time.sleep(1.0)
            report["beside_busy_process"] = measure(args)
        finally:
            busy.kill()
            busy.wait()
        report["beside_busy_ratio_to_1"] = ratios(report["beside_busy_process"])
    report["threads_after"] = current()
    print(json.dumps(report, indent=2))


if __name__ == "__main__":
    main()

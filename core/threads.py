"""One thread policy for every compute command: torch, numba and BLAS follow ``--threads``.

On a shared 2-core machine torch's default intra-op threads were 6-40x slower than one thread
whenever another process ran (a PW-Net training 176 s vs 4.4 s, a Pong forward 680 ms vs 15.8 ms
per batch of 8): the networks here are small, and spinning worker threads fight the other
process for the cores. So every command takes ``--threads N`` (default
:data:`DEFAULT_THREADS`, measured by ``python -m benchmarks.threads``), applies it with
:func:`set_threads` before any work, and records what was in force (:func:`current`) in each
file it writes.

``set_threads(n)`` sets

* torch's intra-op threads (``torch.set_num_threads``) and, while it still can, its inter-op
  threads;
* numba's parallel threads (``numba.set_num_threads``), its pool started first: starting it
  later (a numba kernel's first call, ``provenance()``) resets the OpenMP threads torch shares
  with it to the core count, which silently undid ``--threads 1`` in every evaluation;
* every BLAS/OpenMP pool numpy and scikit-learn use (``threadpoolctl``);
* ``OMP_NUM_THREADS`` / ``MKL_NUM_THREADS`` / ``OPENBLAS_NUM_THREADS`` for child processes
  (``ppa ablate`` workers, which call :func:`set_threads` themselves), unless the user set them.
"""

from __future__ import annotations

import os
import sys
from typing import Any

#: Default ``--threads`` of every compute command: one thread (see the module docstring).
DEFAULT_THREADS = 1

# not NUMBA_NUM_THREADS: numba re-reads it at every compile and refuses a value other than the
# one its thread pool was launched with; numba.set_num_threads is the runtime switch
_ENV_VARS = ("OMP_NUM_THREADS", "MKL_NUM_THREADS", "OPENBLAS_NUM_THREADS")
_blas_limit: Any = None  # the threadpoolctl limiter in force (kept alive on purpose)
_requested: int | None = None


def validate_threads(n: int) -> int:
    """``n`` if it is a usable thread count, else a :class:`~core.errors.PPAError`."""
    from core.errors import PPAError

    if isinstance(n, bool) or not isinstance(n, int) or n < 1:
        raise PPAError(f"--threads must be a whole number >= 1, got {n!r}")
    return n


def set_threads(n: int = DEFAULT_THREADS, load: bool = True) -> dict[str, Any] | None:
    """Run torch, numba and BLAS on ``n`` threads from now on; returns :func:`current`.

    ``load=False`` imports neither torch nor numba (``ppa view`` may never need them: torch
    alone is ~180 MB and seconds of start-up): the ones already imported are set, the
    environment variables cover torch when it loads later (it reads ``OMP_NUM_THREADS`` at
    import), and nothing is returned.
    """
    global _blas_limit, _requested
    n = validate_threads(n)
    _requested = n
    for var in _ENV_VARS:
        os.environ.setdefault(var, str(n))
    # numba's thread pool, when it starts, resets the OpenMP threads torch shares with it (to
    # the core count): start it first, so torch's setting below is the one that stays
    if load or "numba" in sys.modules:
        _set_numba(n)
    if load or "torch" in sys.modules:
        import torch

        torch.set_num_threads(n)
        try:
            torch.set_num_interop_threads(n)
        except RuntimeError:  # only settable before the first parallel op; intra-op is what counts
            pass
    try:
        from threadpoolctl import threadpool_limits

        _blas_limit = threadpool_limits(limits=n)
    except ImportError:  # pragma: no cover - threadpoolctl ships with scikit-learn
        _blas_limit = None
    return current() if load else None


def _set_numba(n: int) -> int | None:
    try:
        import numba

        numba.set_num_threads(min(n, numba.config.NUMBA_NUM_THREADS))
        return int(numba.get_num_threads())
    except Exception:  # noqa: BLE001 - numba absent or broken: nothing to limit
        return None


def current() -> dict[str, Any]:
    """The thread settings in force: ``{requested, torch, torch_interop, blas, numba, cpus}``."""
    import torch

    blas = None
    try:
        from threadpoolctl import threadpool_info

        pools = [p["num_threads"] for p in threadpool_info() if p.get("user_api") == "blas"]
        blas = max(pools) if pools else None
    except ImportError:  # pragma: no cover
        pass
    numba_threads = None
    if "numba" in sys.modules:
        try:
            numba_threads = int(sys.modules["numba"].get_num_threads())
        except Exception:  # noqa: BLE001
            numba_threads = None
    return {"requested": _requested, "torch": int(torch.get_num_threads()),
            "torch_interop": int(torch.get_num_interop_threads()), "blas": blas,
            "numba": numba_threads, "cpus": os.cpu_count()}

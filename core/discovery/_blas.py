"""Keep numpy's BLAS single-threaded inside the discovery kernel, locally.

The kernel multiplies tiny matrices (at most a few hundred entries per side). OpenBLAS
spreads even those over all cores, and on a busy machine its spinning threads cost 10x the
work itself. :func:`single_blas` limits numpy's BLAS to one thread for the duration of a
``with`` block only (``threadpoolctl``, installed with scikit-learn; a no-op without it).
Torch's own thread setting is never touched.
"""

from __future__ import annotations

import contextlib
from collections.abc import Iterator

_controller = None


@contextlib.contextmanager
def single_blas() -> Iterator[None]:
    """Context manager: numpy BLAS limited to one thread inside, restored after."""
    global _controller
    try:
        if _controller is None:
            from threadpoolctl import ThreadpoolController

            _controller = ThreadpoolController()
        ctx = _controller.limit(limits=1, user_api="blas")
    except ImportError:  # pragma: no cover - threadpoolctl ships with scikit-learn
        ctx = contextlib.nullcontext()
    with ctx:
        yield

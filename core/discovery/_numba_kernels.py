"""The numba kernels of the discovery step (patches, similarity), loaded lazily.

numba is a required dependency (pyproject.toml); it is imported late only to keep its
import (~0.3 s) off ``import core.discovery``. :func:`ready` imports
:mod:`core.discovery._numba_impl` (and so numba) on first use and says whether the compiled
kernels can be used. Patch growth has no other production kernel:
:func:`core.discovery.patches.build_patches` raises when :func:`ready` is False. The manifold
similarity keeps a numpy path (same arithmetic, unfused) that it takes when :func:`ready` is
False; tests set :data:`AVAILABLE` to False to exercise it.

The kernels are compiled with ``cache=True``: the first process on a machine compiles them
(~5-10 s CPU on a busy 2-core box), later ones load the cache (~0.2 s plus numba's import).
The cache lives in the user's cache folder (``$NUMBA_CACHE_DIR`` if set, else
``$XDG_CACHE_HOME/ppa-viewer/numba`` or ``~/.cache/ppa-viewer/numba``), never in the source
tree (which may be read-only, or a checkout that git should not see changing).
"""

from __future__ import annotations

import importlib.util
import os
import sys
from pathlib import Path
from types import ModuleType


def _findable() -> bool:
    try:
        return importlib.util.find_spec("numba") is not None
    except (ImportError, ValueError):  # pragma: no cover - odd sys.modules states
        return False


#: Whether the numba kernels may be used (numba findable, and not switched off by a test).
AVAILABLE: bool = _findable()
_impl: ModuleType | None = None


def cache_dir() -> Path:
    """Where numba keeps the compiled kernels: ``$NUMBA_CACHE_DIR``, else the user cache."""
    if os.environ.get("NUMBA_CACHE_DIR"):
        return Path(os.environ["NUMBA_CACHE_DIR"])
    base = Path(os.environ.get("XDG_CACHE_HOME") or Path.home() / ".cache")
    return base / "ppa-viewer" / "numba"


def point_cache_out_of_tree() -> None:
    """Send numba's cache to :func:`cache_dir` (also when numba is already imported)."""
    path = str(cache_dir())
    os.environ.setdefault("NUMBA_CACHE_DIR", path)
    if "numba" in sys.modules:  # imported before us (umap does): numba read its config then
        from numba.core import config

        if not getattr(config, "CACHE_DIR", ""):
            config.CACHE_DIR = path


def ready() -> bool:
    """True when the compiled kernels can be used (imports them on first call)."""
    global AVAILABLE, _impl
    if not AVAILABLE:
        return False
    if _impl is None:
        try:
            point_cache_out_of_tree()
            from core.discovery import _numba_impl
        except Exception:  # pragma: no cover - numba present but broken
            AVAILABLE = False
            return False
        _impl = _numba_impl
    return True


def grow(K, m, threshold, radius_eps, margin):
    """See :func:`core.discovery._numba_impl.grow` (call :func:`ready` first)."""
    return _impl.grow(K, m, threshold, radius_eps, margin)


def bases(Xo, K, ranks, counts, m, rank_rtol, radius_eps):
    """See :func:`core.discovery._numba_impl.bases`."""
    return _impl.bases(Xo, K, ranks, counts, m, rank_rtol, radius_eps)


def neighbour_order(X, anchors, length):
    """See :func:`core.discovery._numba_impl.neighbour_order`."""
    return _impl.neighbour_order(X, anchors, length)


def fused_manifold_similarity(XP, assign, sq, gram, n_alpha, two_alpha, n_beta, two_beta):
    """See :func:`core.discovery._numba_impl.fused_manifold_similarity`."""
    return _impl.fused_manifold_similarity(XP, assign, sq, gram, n_alpha, two_alpha, n_beta, two_beta)

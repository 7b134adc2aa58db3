"""Prototype sources, one module each; see :mod:`core.pwnet.prototypes`."""

from __future__ import annotations

from . import heuristic, kmeans, learned, ppa, random

SOURCE_FUNCTIONS = {
    "ppa": ppa.select,
    "heuristic": heuristic.select,
    "kmeans": kmeans.select,
    "learned": learned.select,
    "random": random.select,
}

__all__ = ["SOURCE_FUNCTIONS", "heuristic", "kmeans", "learned", "ppa", "random"]

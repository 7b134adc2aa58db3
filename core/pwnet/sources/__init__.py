"""Prototype sources, one module each; see :mod:`core.pwnet.prototypes`."""

from __future__ import annotations

from core.pwnet.sources import heuristic, human, kmeans, learned, ppa, ppa_stable, random_states

SOURCE_FUNCTIONS = {
    "ppa": ppa.select,
    "ppa-stable": ppa_stable.select,
    "heuristic": heuristic.select,
    "human": human.select,
    "kmeans": kmeans.select,
    "learned": learned.select,
    "random": random_states.select,
}

__all__ = ["SOURCE_FUNCTIONS", "heuristic", "human", "kmeans", "learned", "ppa", "ppa_stable",
           "random_states"]

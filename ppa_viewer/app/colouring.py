"""What the states are coloured by: class (the palette), or one value per state.

The View tab's "colour by" dropdown offers :data:`COLOURINGS`. Besides the class, each is a
value per dataset row, computed here without viser:

- ``disagreement``: the PW-Net's action class differs from the black box's (its class label);
- ``return``: the summed reward of the row's episode (its recorded part, for an episode the
  dataset cut off);
- ``similarity``: PW-Net similarity of the row's latent to one prototype;
- ``time``: ``step / episode length``, the length being the episode's last recorded step + 1
  (0 at the first step, just under 1 at the last).

Continuous values are mapped through :data:`VIRIDIS` over their range, which the panel shows
as a colour bar (:func:`ppa_viewer.app.legend.colour_bar_html`).
"""

from __future__ import annotations

from dataclasses import dataclass, field

import numpy as np

from ppa_viewer.app.batch import explain_batch, similarities
from ppa_viewer.app.explain import Scorer

COLOURINGS = {"class": "class", "disagreement": "PW-Net vs black box", "return": "episode return",
              "similarity": "similarity to a prototype", "time": "time in episode"}
"""Dropdown key -> the label the panel shows."""

# matplotlib's viridis at 9 evenly spaced stops (perceptually uniform, colour-blind safe)
VIRIDIS = np.array([(68, 1, 84), (71, 44, 122), (59, 81, 139), (44, 113, 142), (33, 144, 141),
                    (39, 173, 129), (92, 200, 99), (170, 220, 50), (253, 231, 37)], np.float64)
AGREE_RGB = (160, 175, 195)  # PW-Net and black box agree: a quiet blue-grey
DISAGREE_RGB = (225, 30, 60)  # ... differ: red, the states to look at


@dataclass
class Colouring:
    """One colouring of every state.

    Attributes
    ----------
    key : a :data:`COLOURINGS` key.
    title : what the legend calls it.
    values : [n] float64, the value per state (disagreement: 1 where they differ).
    colours : [n, 3] uint8.
    lo, hi : the range the colour bar spans (continuous colourings).
    categories : ``[(rgb, text), ...]`` for a categorical colouring, else empty.
    """

    key: str
    title: str
    values: np.ndarray
    colours: np.ndarray
    lo: float = 0.0
    hi: float = 1.0
    categories: list[tuple[tuple[int, int, int], str]] = field(default_factory=list)


def ramp(values: np.ndarray, lo: float, hi: float) -> np.ndarray:
    """[n] values -> [n, 3] uint8 viridis colours, ``lo`` dark violet to ``hi`` yellow (nan: grey)."""
    v = np.asarray(values, np.float64)
    t = np.clip((v - lo) / (hi - lo), 0.0, 1.0) if hi > lo else np.zeros_like(v)
    t = np.nan_to_num(t, nan=0.0)
    x = t * (len(VIRIDIS) - 1)
    i = np.minimum(x.astype(np.int64), len(VIRIDIS) - 2)
    f = (x - i)[:, None]
    out = np.rint(VIRIDIS[i] * (1 - f) + VIRIDIS[i + 1] * f).astype(np.uint8)
    out[~np.isfinite(v)] = (150, 150, 150)
    return out


def episode_return(episode: np.ndarray, rewards: np.ndarray) -> np.ndarray:
    """The summed reward of each row's episode: [n] float64."""
    ep = np.asarray(episode, np.int64)
    return np.bincount(ep, weights=np.asarray(rewards, np.float64))[ep]


def time_in_episode(episode: np.ndarray, step: np.ndarray) -> np.ndarray:
    """``step / length`` per row, the length being the episode's last recorded step + 1."""
    ep, st = np.asarray(episode, np.int64), np.asarray(step, np.int64)
    length = np.zeros(ep.max() + 1 if len(ep) else 0, np.int64)
    np.maximum.at(length, ep, st + 1)
    return st / length[ep]


def _continuous(key: str, values: np.ndarray, title: str) -> Colouring:
    fin = values[np.isfinite(values)]
    lo, hi = (float(fin.min()), float(fin.max())) if len(fin) else (0.0, 1.0)
    return Colouring(key, title, values, ramp(values, lo, hi), lo, hi)


def compute_colouring(key: str, ds, scorer: Scorer | None = None, prototype: int | None = None,
                      prototype_name: str = "") -> Colouring | None:
    """The colouring ``key`` of every state of ``ds``; ``None`` for ``class`` (the palette).

    ``disagreement`` and ``similarity`` need the set's explainer ``scorer``; ``similarity``
    also the prototype's position ``prototype`` in the set (``prototype_name`` titles it).
    Raises ``ValueError`` with a one-line reason when they are missing.
    """
    if key not in COLOURINGS:
        raise ValueError(f"unknown colouring {key!r}: expected one of {', '.join(COLOURINGS)}")
    if key == "class":
        return None
    if key == "return":
        return _continuous(key, episode_return(ds.episode, ds.rewards), "episode return")
    if key == "time":
        return _continuous(key, time_in_episode(ds.episode, ds.step), "time in episode (step / length)")
    if scorer is None:
        raise ValueError(f"colouring by {COLOURINGS[key]} needs prototypes: this run has none yet")
    if key == "similarity":
        if prototype is None or not 0 <= prototype < len(scorer.protos.index):  # type: ignore[attr-defined]
            raise ValueError("colouring by similarity needs a prototype: pick one")
        sims = similarities(scorer, ds.latents)[:, prototype]
        return _continuous(key, sims, f"similarity to {prototype_name or f'prototype {prototype}'}")
    classes = explain_batch(scorer, ds.latents).classes
    differ = classes != np.asarray(ds.labels)
    colours = np.where(differ[:, None], np.array(DISAGREE_RGB, np.uint8), np.array(AGREE_RGB, np.uint8))
    n = int(differ.sum())
    return Colouring(key, f"PW-Net vs black box ({n:,} of {len(differ):,} differ)",
                     differ.astype(np.float64), colours.astype(np.uint8), 0.0, 1.0,
                     [(AGREE_RGB, "agree"), (DISAGREE_RGB, "PW-Net differs")])

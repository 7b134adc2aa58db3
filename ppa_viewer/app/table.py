"""The selection as CSV: ids, classes, actions, and what the view and the PW-Net say of them.

Columns, in order: ``id, class, class_name, action`` (or ``action_0..``), ``episode, step``;
with the view's coordinates ``x, y, z``; ``out_0..`` the black box's head outputs; with an
explainer ``pwnet_class`` and, per prototype ``<name>``, ``sim_<name>`` and
``contrib_<name>_<o>`` for every output ``o``; and, on request, the latents ``z_0..``.
Numbers are written with ``repr`` (they read back to the very float the viewer holds);
formula-like text cells are neutralised by :mod:`core.csvsafe`.
"""

from __future__ import annotations

import io

import numpy as np

from core import csvsafe
from ppa_viewer.app.batch import explain_batch
from ppa_viewer.app.explain import Scorer


def _num(v: float) -> str:
    return repr(float(v))


def selection_csv(ds, indices: np.ndarray, coords: np.ndarray | None = None,
                  scorer: Scorer | None = None, proto_names: list[str] | None = None,
                  latents: bool = False) -> bytes:
    """CSV of the selected rows of ``ds`` (see the module docstring for the columns).

    Parameters
    ----------
    ds : the run's dataset.
    indices : [k] selected rows.
    coords : [n, 3] the view's scene positions of all states (``x, y, z`` columns), or None.
    scorer : the prototype set's explainer (similarity and contribution columns), or None.
    proto_names : the prototypes' names, as many as the scorer's prototypes.
    latents : add the raw latent ``z_0..``.
    """
    idx = np.asarray(indices, dtype=np.int64)
    A = ds.actions.shape[1]
    head = ["id", "class", "class_name"] + (["action"] if A == 1 else [f"action_{j}" for j in range(A)])
    head += ["episode", "step"]
    if coords is not None:
        head += ["x", "y", "z"]
    n_out = ds.outputs.shape[1]
    extra = coords is not None or scorer is not None or latents  # the head outputs go along
    if extra:
        head += [f"out_{j}" for j in range(n_out)]
    expl = explain_batch(scorer, ds.latents[idx]) if scorer is not None else None
    if expl is not None:
        names = proto_names or [f"p{j}" for j in range(expl.sims.shape[1])]
        if len(names) != expl.sims.shape[1]:
            raise ValueError(f"{len(names)} prototype names for {expl.sims.shape[1]} prototypes")
        n_o = expl.contributions.shape[2]
        head += ["pwnet_class"] + [f"sim_{n}" for n in names]
        head += [f"contrib_{n}_{o}" for n in names for o in range(n_o)]
    if latents:
        head += [f"z_{j}" for j in range(ds.latents.shape[1])]
    buf = io.StringIO()
    w = csvsafe.writer(buf)
    w.writerow(head)
    discrete = A == 1 and ds.discretizer.kind != "box"
    for r, i in enumerate(idx):
        act = [int(ds.actions[i, 0])] if discrete else [f"{v:.6g}" for v in ds.actions[i]]
        row = [int(i), int(ds.labels[i]), ds.class_names[int(ds.labels[i])], *act,
               int(ds.episode[i]), int(ds.step[i])]
        if coords is not None:
            row += [_num(v) for v in coords[i]]
        if extra:
            row += [_num(v) for v in ds.outputs[i]]
        if expl is not None:
            row += [int(expl.classes[r])] + ["" if not np.isfinite(v) else _num(v) for v in expl.sims[r]]
            row += [_num(v) for v in expl.contributions[r].ravel()]
        if latents:
            row += [_num(v) for v in ds.latents[i]]
        w.writerow(row)
    return buf.getvalue().encode()

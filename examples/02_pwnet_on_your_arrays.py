"""A PW-Net on your own arrays and your own prototypes.

What it shows: ``core.pwnet.PWNet`` is a scikit-learn style estimator that imitates a
black box while deciding only through fixed prototypes. You bring latents ``Z`` [n, d],
the black box's actions (here: ``argmax`` of a random linear head ``W z + b`` on random
latents, made in the script), and the rows of ``Z`` you choose as prototypes (here: per
action, the state the head is most confident about). ``OutputSpec`` holds the fixed ``W'``:
row j is the one-hot action prototype j votes for. ``fit`` trains only the projections,
``predict`` gives actions, ``similarities`` says how close a state is to every prototype.
The script prints the PW-Net's agreement with the black box on held-out states, the
prototype that decides one state, and checks that ``save`` / ``load`` and scikit-learn's
``clone`` (``get_params`` / ``set_params``) behave.

Run it (about 6 s on one core)::

    python examples/02_pwnet_on_your_arrays.py
    python examples/02_pwnet_on_your_arrays.py --epochs 20 --n 5000 --out /tmp/my-pwnet
"""

from __future__ import annotations

import argparse
import tempfile
from pathlib import Path

import numpy as np
from sklearn.base import clone

from core.pwnet import OutputSpec, PWNet


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--n", type=int, default=3000, help="number of states")
    ap.add_argument("--dim", type=int, default=16, help="latent size d")
    ap.add_argument("--actions", type=int, default=4, help="number of discrete actions")
    ap.add_argument("--epochs", type=int, default=10, help="PW-Net training epochs")
    ap.add_argument("--seed", type=int, default=0)
    ap.add_argument("--out", type=Path, default=None,
                    help="where to save the PW-Net (default: a temporary folder)")
    args = ap.parse_args()

    # your black box: latents z and its head's actions argmax(W z + b)
    rng = np.random.default_rng(args.seed)
    Z = rng.normal(size=(args.n, args.dim)).astype(np.float32)
    W, b = rng.normal(size=(args.actions, args.dim)), rng.normal(size=args.actions)
    logits = Z @ W.T + b
    actions = logits.argmax(1)
    train, held = np.arange(args.n) < 0.8 * args.n, np.arange(args.n) >= 0.8 * args.n

    # your prototypes: per action, the training state with the widest margin for it
    margin = logits - np.sort(logits, axis=1)[:, -2:-1]
    rows = np.array([np.flatnonzero(train)[np.argmax(margin[train, a])]
                     for a in range(args.actions)])
    labels = actions[rows]
    spec = OutputSpec("discrete", np.eye(args.actions, dtype=np.float32)[labels])

    net = PWNet(epochs=args.epochs, seed=args.seed).fit(Z[train], actions[train], Z[rows], spec)
    agreement = float(np.mean(net.predict(Z[held]) == actions[held]))
    print(f"PW-Net with {len(rows)} prototypes (rows {rows.tolist()}), trained in "
          f"{net.fit_time_s_:.1f} s, final loss {net.loss_curve_[-1]:.4f}")
    majority = float(np.mean(actions[held] == np.bincount(actions[train]).argmax()))
    print(f"held-out agreement with the black box: {agreement:.3f} "
          f"(always playing the most frequent action: {majority:.3f})")

    state = np.flatnonzero(held)[0]
    sims = net.similarities(Z[state:state + 1])[0]
    j = int(np.argmax(sims))
    print(f"state {state}: action {int(net.predict(Z[state:state + 1])[0])}, most like prototype "
          f"{j} (row {rows[j]}, action {labels[j]}); similarities {' '.join(f'{v:.2f}' for v in sims)}")

    copy = clone(net)  # the same parameters, not fitted
    print(f"clone: {copy.get_params() == net.get_params()}, "
          f"set_params: epochs {copy.set_params(epochs=1).get_params()['epochs']}")
    with tempfile.TemporaryDirectory() as tmp:
        path = net.save(args.out or Path(tmp) / "pwnet", meta={"note": "example 02"})
        same = np.array_equal(PWNet.load(path).predict(Z[held]), net.predict(Z[held]))
        print(f"saved to {path}, loaded back: same actions {same}")


if __name__ == "__main__":
    main()

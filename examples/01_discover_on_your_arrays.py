"""Discover prototypes on your own arrays with the ``PPA`` estimator.

What it shows: ``core.discovery.PPA`` is a scikit-learn style estimator. Hand it any latents
``X`` [n, d] and integer classes ``y`` [n] (here: Gaussian clusters with a few lying on a
curved band, made in the script), ``fit`` returns the estimator, and the learned state ends in
``_``: ``prototypes_`` (rows of ``X``, one per class), ``prototype_labels_``, ``history_``.
``transform`` maps latents into the learned unit embedding. The script prints every class's
prototype and how well "nearest prototype in the embedding" recovers ``y``, then saves the
estimator, loads it back and checks the copy embeds alike.

Run it (about 6 s on one core)::

    python examples/01_discover_on_your_arrays.py
    python examples/01_discover_on_your_arrays.py --epochs 30 --n 2000 --out /tmp/ppa-model
"""

from __future__ import annotations

import argparse
import tempfile
from pathlib import Path

import numpy as np

from core.discovery import PPA


def make_data(n: int, d: int, n_classes: int, seed: int) -> tuple[np.ndarray, np.ndarray]:
    """``n`` latents in ``d`` dimensions: one Gaussian blob per class, bent onto a curve."""
    rng = np.random.default_rng(seed)
    y = rng.integers(0, n_classes, size=n)
    centres = rng.normal(scale=1.5, size=(n_classes, d))
    X = centres[y] + rng.normal(size=(n, d))
    X[:, 1] += 0.3 * X[:, 0] ** 2  # a curved band: the manifold PPA's patches follow
    return X.astype(np.float32), y.astype(np.int64)


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--n", type=int, default=1200, help="number of latents")
    ap.add_argument("--dim", type=int, default=8, help="latent size d")
    ap.add_argument("--classes", type=int, default=3, help="number of classes")
    ap.add_argument("--epochs", type=int, default=10, help="PPA training epochs (paper: 200)")
    ap.add_argument("--seed", type=int, default=0)
    ap.add_argument("--out", type=Path, default=None,
                    help="where to save the fitted estimator (default: a temporary folder)")
    args = ap.parse_args()

    X, y = make_data(args.n, args.dim, args.classes, args.seed)
    ppa = PPA(epochs=args.epochs, seed=args.seed, device="cpu").fit(X, y, progress=False)
    print(ppa)
    print(f"trained {len(ppa.history_)} epochs, final loss {ppa.history_[-1]['loss_total']:.4f}")

    print("class  prototype row  its label  distance to class mean")
    for row, c in zip(ppa.prototypes_, ppa.prototype_labels_):
        dist = np.linalg.norm(X[row] - X[y == c].mean(0))
        print(f"{c:>5}  {row:>13}  {y[row]:>9}  {dist:>22.3f}")

    emb = ppa.transform(X)                       # [n, 50] unit vectors
    nearest = np.argmax(emb @ emb[ppa.prototypes_].T, axis=1)
    accuracy = float(np.mean(ppa.prototype_labels_[nearest] == y))
    print(f"nearest-prototype accuracy: {accuracy:.3f}")

    with tempfile.TemporaryDirectory() as tmp:
        path = args.out or Path(tmp) / "ppa"
        ppa.save(path)
        again = PPA.load(path)
        same = np.allclose(again.transform(X), emb, atol=1e-6)
        print(f"saved to {path}, loaded back: same embedding {same}")


if __name__ == "__main__":
    main()

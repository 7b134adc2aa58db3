"""Explain your own Stable-Baselines3 agent end to end, from Python.

What it shows: the ``ppa`` pipeline as library calls, on an agent you trained yourself.
The script trains a small SB3 PPO on CartPole-v1 (a few thousand steps, nothing is
downloaded), or takes one you name with ``--policy`` (an SB3 ``.zip`` or a ``ppa train``
folder such as ``assets/policies/CartPole-v1``), then

1. collects a dataset of its rollouts (``core.data.dataset.collect_run``, as ``ppa collect``),
2. discovers one prototype state per action (``core.discovery.run.discover_run``, as
   ``ppa discover``; ``core.discovery.PPA`` is the estimator behind it),
3. trains a PW-Net that decides only through those prototypes
   (``core.pwnet.run.train_pwnet``, as ``ppa pwnet``),

and prints the PW-Net's agreement with the agent on held-out episodes. Everything is
written under ``--out`` (default: a temporary folder, removed at the end); ``ppa view
OUT/run`` opens a kept run in the explorer. Like ``ppa collect``, collecting records the
policy file as trusted (``~/.cache/ppa-viewer/trusted_policies.json``, or
``$PPA_TRUST_FILE``) so later commands may reload it.

Run it (about 15 s on one core)::

    python examples/03_explain_your_sb3_agent.py
    python examples/03_explain_your_sb3_agent.py --policy assets/policies/CartPole-v1 --out /tmp/cp
"""

from __future__ import annotations

import argparse
import tempfile
from pathlib import Path

from stable_baselines3 import PPO

from core.data.config import CollectConfig
from core.data.dataset import collect_run
from core.discovery.config import DiscoverConfig
from core.discovery.run import discover_run
from core.pwnet import PWNetConfig, fidelity, load_task, train_pwnet


def explain(policy: Path, run: Path, steps: int, epochs: int, pwnet_epochs: int) -> float:
    """Collect, discover, PW-Net: the agreement of the PW-Net with ``policy`` on held-out states."""
    print(collect_run(CollectConfig(policy=policy, out=run, steps=steps, frames=False,
                                    overwrite=True, progress=False)))
    print(discover_run(DiscoverConfig(run=run, epochs=epochs, progress=False)))
    task = load_task(run)                                   # the dataset, split by episode
    net, protos = train_pwnet(task, "ppa", config=PWNetConfig(epochs=pwnet_epochs))
    agreement = fidelity(task, net.predict(task.ds.latents[task.held_rows]))
    print(f"PW-Net on the discovered prototypes (dataset rows {protos.indices.tolist()}): "
          f"held-out agreement with the agent {agreement:.3f}")
    return agreement


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--policy", type=Path, default=None,
                    help="an SB3 agent to explain (default: train a small PPO here)")
    ap.add_argument("--timesteps", type=int, default=5000, help="PPO training steps")
    ap.add_argument("--steps", type=int, default=4000, help="rollout steps to collect")
    ap.add_argument("--epochs", type=int, default=10, help="discovery epochs (ppa: 200)")
    ap.add_argument("--pwnet-epochs", type=int, default=10, help="PW-Net training epochs")
    ap.add_argument("--out", type=Path, default=None,
                    help="folder for the agent and the run (default: a temporary folder)")
    args = ap.parse_args()

    with tempfile.TemporaryDirectory() as tmp:
        out = args.out or Path(tmp)
        policy = args.policy
        if policy is None:  # your agent: any SB3 model saved as a .zip
            model = PPO("MlpPolicy", "CartPole-v1", n_steps=512, batch_size=128, seed=0,
                        device="cpu").learn(args.timesteps)
            policy = out / "CartPole-v1.zip"             # the env is read from the name
            model.save(policy)
            print(f"trained PPO for {args.timesteps} steps, saved to {policy}")
        explain(policy, out / "run", args.steps, args.epochs, args.pwnet_epochs)


if __name__ == "__main__":
    main()

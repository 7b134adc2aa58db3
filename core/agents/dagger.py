"""DAgger: train a pixel policy by imitating a privileged scripted teacher.

Reinforcement learning from pixels is out of reach on this machine for CarRacing (PPO needs
millions of rendered frames), so its black box is trained the way "learning by cheating"
trains driving policies: a teacher that reads the simulator's state (``core/agents/teachers``) labels
every state the *student* visits, and the student — an ordinary SB3 ``CnnPolicy`` that sees
only the stacked grey frames — regresses its mean action on those labels (Ross et al., 2011):

    round 0:   the teacher drives (with steering noise for coverage); store (obs, teacher(s))
    round r:   the student drives, the teacher's action is executed with probability beta^r;
               every visited state is labelled teacher(s) and added to the data set D
    after each round:  minimise  E_(o, a*) in D  || mu_phi(o) - a* ||^2   over the policy phi

The result is saved as a normal SB3 zip (the algorithm object is only a container for the
policy), so ``load_policy`` and every later stage treat it like any other black box.
"""

from __future__ import annotations

import time

import numpy as np
import torch
from tqdm.auto import tqdm

from core.types import DaggerSettings


def mean_action(policy, obs: torch.Tensor) -> torch.Tensor:
    """The SB3 actor-critic policy's deterministic (mean) action, before clipping.

    ``obs`` is a raw observation batch in the policy's layout (images channel-first, 0..255):
    ``extract_features`` applies SB3's own preprocessing (images / 255).
    """
    features = policy.extract_features(obs, policy.pi_features_extractor)
    latent_pi = policy.mlp_extractor.forward_actor(features)
    return policy.action_net(latent_pi)  # (B, action_dim)


def collect_round(model, venv, teacher_factory, n_episodes: int, p_teacher: float,
                  steer_noise: float, rng: np.random.Generator,
) -> tuple[np.ndarray, np.ndarray, list[tuple[float, int]]]:
    """Run ``n_episodes`` over the VecEnv; return (obs, teacher actions, (return, length)s)."""
    n = venv.num_envs
    teachers = [teacher_factory() for _ in range(n)]
    base_envs = venv.unwrapped.envs if hasattr(venv.unwrapped, "envs") else venv.envs
    obs = venv.reset()
    for t in teachers:
        t.reset()
    xs, ys, episodes = [], [], []
    low, high = venv.action_space.low, venv.action_space.high
    while len(episodes) < n_episodes:
        labels = np.stack([teachers[i](base_envs[i]) for i in range(n)])  # (n, act)
        if p_teacher >= 1.0:
            act = labels.copy()
        else:
            student, _ = model.predict(obs, deterministic=True)
            use_teacher = rng.random(n) < p_teacher
            act = np.where(use_teacher[:, None], labels, student)
        if steer_noise > 0:
            act[:, 0] += rng.normal(0, steer_noise, n)
        xs.append(obs.copy())
        ys.append(labels)
        obs, _, done, infos = venv.step(np.clip(act, low, high))
        for i in np.flatnonzero(done):
            ep = infos[i].get("episode")  # SB3 Monitor: the standard env return and length
            if ep is not None:
                episodes.append((float(ep["r"]), int(ep["l"])))
            teachers[i].reset()
    return np.concatenate(xs), np.concatenate(ys).astype(np.float32), episodes


def fit_student(policy, x: np.ndarray, y: np.ndarray, epochs: int, batch_size: int,
                optimizer: torch.optim.Optimizer, rng: np.random.Generator) -> float:
    """Regress the policy's mean action on the teacher's labels; return the last epoch's MSE."""
    policy.set_training_mode(True)
    loss_epoch = float("nan")
    for _ in range(epochs):
        order = rng.permutation(len(x))
        total, count = 0.0, 0
        for s in range(0, len(x), batch_size):
            idx = order[s:s + batch_size]
            obs = torch.as_tensor(x[idx]).permute(0, 3, 1, 2).float()  # (B, C, H, W), 0..255
            target = torch.as_tensor(y[idx])  # (B, act)
            loss = ((mean_action(policy, obs) - target) ** 2).mean()
            optimizer.zero_grad()
            loss.backward()
            optimizer.step()
            total += float(loss.detach()) * len(idx)
            count += len(idx)
        loss_epoch = total / max(count, 1)
    policy.set_training_mode(False)
    return loss_epoch


def train_dagger(model, venv, settings: DaggerSettings, seed: int, start_round: int = 0,
                 on_round=None, progress: bool = True) -> list[dict]:
    """Run DAgger rounds ``start_round .. settings.rounds - 1`` on ``model.policy``.

    ``on_round(round, record)`` is called after each round (checkpointing, logging). Returns
    one record per round: samples, teacher share, mean return of the round's episodes, MSE.
    """
    from core.agents.teachers import TEACHERS

    teacher_cls = TEACHERS[settings.teacher]
    rng = np.random.default_rng(seed + 7919 * start_round)
    optimizer = torch.optim.Adam(model.policy.parameters(), lr=settings.learning_rate)
    xs: list[np.ndarray] = []
    ys: list[np.ndarray] = []
    records = []
    bar = tqdm(range(start_round, settings.rounds), desc="DAgger rounds", disable=not progress)
    for r in bar:
        t0 = time.time()
        p_teacher = 1.0 if r == 0 else settings.beta ** r
        noise = settings.steer_noise if r == 0 else 0.0
        x, y, episodes = collect_round(model, venv, teacher_cls, settings.episodes_per_round,
                                      p_teacher, noise, rng)
        xs.append(x)
        ys.append(y)
        while sum(len(a) for a in xs) > settings.max_samples and len(xs) > 1:
            xs.pop(0)
            ys.pop(0)
        mse = fit_student(model.policy, np.concatenate(xs), np.concatenate(ys), settings.epochs,
                          settings.batch_size, optimizer, rng)
        model.num_timesteps += len(x)
        rec = {"round": r, "samples": int(sum(len(a) for a in xs)), "p_teacher": p_teacher,
               "mean_return": float(np.mean([e[0] for e in episodes])), "mse": mse,
               "wall_s": time.time() - t0, "episodes": episodes}
        records.append(rec)
        bar.set_postfix(ret=f"{rec['mean_return']:.0f}", mse=f"{mse:.4f}")
        if on_round is not None:
            on_round(r, rec)
    return records

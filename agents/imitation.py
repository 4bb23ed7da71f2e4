"""Distil the capture basin's policy into a PPO network behind the safety filter (DAgger), for the hard starts.

The basin's greedy feedback (:class:`viable_marine_env.reachability.BasinPolicy`) behind the QP filter reaches G
from the hard starts where PPO stalls (docs/hard_starts.md); this trains an SB3 PPO policy (the architecture
of ``agents/configs/ppo.yml``, so that ``agents.evaluate`` loads it and PPO can fine-tune it) to imitate it:

1. roll out the current student (first round: the teacher) behind the filter from starts uniform over K
   (a seed other than the benchmark's evaluation seed), the teacher labelling every visited observation
   with its command (its own hysteresis state carried along the student's path): DAgger (Ross, Gordon &
   Bagnell, AISTATS 2011), so the student learns to recover from its own mistakes;
2. fit the policy's mean action to the aggregated labels (mean squared error, Adam);
3. repeat.

    python -m agents.imitation --out runs/bc_qpg4 --filter-kwargs gamma=4
"""

from __future__ import annotations

import argparse
import json
import time
from pathlib import Path
from typing import Any

import numpy as np
import yaml

__all__ = ["distill_basin_policy", "main"]


def _rollout_labels(student, teacher, starts: np.ndarray, filter_kwargs: dict, beta: float,
                    rng: np.random.Generator) -> tuple[np.ndarray, np.ndarray, float]:
    """One episode per start behind the filter, acting with the teacher with probability ``beta`` per step
    (else the student); returns the visited observations, the teacher's actions there, and the success rate."""
    from safety_filter import wrap_with_filter
    from viable_marine_env import ViableMarineVectorEnv

    n = len(starts)
    base = ViableMarineVectorEnv(n)
    env = wrap_with_filter(base, "qp", **filter_kwargs)
    obs, _ = env.reset(seed=int(rng.integers(1 << 30)), options={"state": starts})
    t_state = None
    start = np.ones(n, dtype=bool)
    live = np.ones(n, dtype=bool)
    success = np.zeros(n, dtype=bool)
    xs, ys = [], []
    for _ in range(base.config.max_episode_steps + 1):
        label, t_state = teacher.predict(obs, state=t_state, episode_start=start)
        start = np.zeros(n, dtype=bool)
        xs.append(obs[live].copy())
        ys.append(np.asarray(label, dtype=np.float32)[live])
        if beta >= 1.0:
            action = label
        else:
            mine, _ = student.predict(obs, deterministic=True)
            action = np.where((rng.random(n) < beta)[:, None], label, mine)
        obs, _, terminated, truncated, info = env.step(np.asarray(action, dtype=np.float32))
        done = (terminated | truncated) & live
        if done.any():
            success[done] = info["episode_success"][done]
            live &= ~done
        if not live.any():
            break
    return np.concatenate(xs), np.concatenate(ys), float(success.mean())


def _fit(model, x: np.ndarray, y: np.ndarray, epochs: int, batch: int, lr: float, rng: np.random.Generator) -> float:
    """Fit the policy's mean action to ``y`` by mean squared error; returns the last epoch's loss."""
    import torch

    policy = model.policy
    opt = torch.optim.Adam(policy.parameters(), lr=lr)
    X, Y = torch.as_tensor(x, dtype=torch.float32), torch.as_tensor(y, dtype=torch.float32)
    loss_value = float("nan")
    for _ in range(epochs):
        perm = torch.as_tensor(rng.permutation(len(X)))
        total = 0.0
        for k in range(0, len(X), batch):
            idx = perm[k:k + batch]
            mean = policy.get_distribution(X[idx]).distribution.mean
            loss = torch.mean((mean - Y[idx]) ** 2)
            opt.zero_grad()
            loss.backward()
            opt.step()
            total += loss.item() * len(idx)
        loss_value = total / len(X)
    return loss_value


def distill_basin_policy(out: str | Path, filter_kwargs: dict | None = None, iterations: int = 6,
                         episodes: int = 128, epochs: int = 8, batch: int = 1024, lr: float = 1e-3,
                         hard_share: float = 0.5, seed: int = 0, verbose: bool = True) -> Path:
    """DAgger from the capture basin's policy behind the QP filter into a PPO policy; saves ``out/model.zip``.

    :param out: run directory (``model.zip``, ``config.yaml``, ``imitation.json``)
    :param filter_kwargs: keyword arguments of the QP filter (``make_filter("qp", env, **filter_kwargs)``)
    :param iterations: DAgger rounds (the first rolls out the teacher), >= 1
    :param episodes: episodes per round, >= 1
    :param epochs: passes over the aggregated data per round, >= 1
    :param batch: minibatch size, >= 1
    :param lr: Adam's learning rate, > 0
    :param hard_share: share of each round's starts drawn with minimum time >= 4 s (the hard ones), in [0, 1]
    :param seed: seeds the starts (``sample_viable_states`` with seed ``50_000 + seed``, never the benchmark's
        evaluation seed 1000), the network and the mixing
    """
    import stable_baselines3 as sb3
    import torch
    from stable_baselines3 import PPO

    from viable_marine_env import ViableMarineVectorEnv
    from viable_marine_env.reachability import CaptureBasin
    from viable_marine_env.viability import sample_viable_states

    from .sb3 import SB3VecEnv
    from .train import _algorithm_kwargs, _save_atomically, load_hyperparameters

    for name, value, low in (("iterations", iterations, 1), ("episodes", episodes, 1), ("epochs", epochs, 1),
                             ("batch", batch, 1)):
        if isinstance(value, bool) or int(value) != value or value < low:
            raise ValueError(f"{name}={value!r} is not allowed: an integer >= {low}")
    if not lr > 0:
        raise ValueError(f"lr={lr!r} is not allowed: lr must be > 0")
    if not 0.0 <= hard_share <= 1.0:
        raise ValueError(f"hard_share={hard_share!r} is not allowed: it must be in [0, 1]")
    filter_kwargs = dict(filter_kwargs or {})
    out = Path(out)
    out.mkdir(parents=True, exist_ok=True)
    torch.manual_seed(seed)
    torch.set_num_threads(1)
    rng = np.random.default_rng(seed)
    basin = CaptureBasin.compute(progress=False)
    teacher = basin.policy()
    pool = sample_viable_states(20_000, 50_000 + seed, margin=0.05)
    t_pool = basin.time_to_goal(pool)
    hard, easy = np.flatnonzero(t_pool >= 4.0), np.flatnonzero(t_pool < 4.0)
    hyper = load_hyperparameters("ppo")
    policy_name, kwargs = _algorithm_kwargs("ppo", hyper, 2)
    env = SB3VecEnv(1)  # only to build the networks and spaces
    model = PPO(policy_name, env, seed=seed, device="cpu", **kwargs)
    X, Y, log = [], [], []
    start = time.perf_counter()
    for it in range(int(iterations)):
        n_hard = int(round(hard_share * episodes)) if len(hard) else 0
        idx = np.concatenate([rng.choice(hard, n_hard), rng.choice(easy, int(episodes) - n_hard)])
        beta = 1.0 if it == 0 else 0.0
        x, y, success = _rollout_labels(model, teacher, pool[idx], filter_kwargs, beta, rng)
        X.append(x)
        Y.append(y)
        loss = _fit(model, np.concatenate(X), np.concatenate(Y), int(epochs), int(batch), float(lr), rng)
        log.append({"iteration": it, "beta": beta, "rollout_success": success, "samples": int(sum(map(len, X))),
                    "loss": loss, "seconds": time.perf_counter() - start})
        if verbose:
            print(json.dumps(log[-1]), flush=True)
    env.close()
    _save_atomically(model, out / "model.zip")
    record = {"algo": "ppo", "filter": "qp", "filter_kwargs": filter_kwargs, "seed": seed,
              "imitation": {"teacher": "reachability:basin_policy", "iterations": iterations, "episodes": episodes,
                            "epochs": epochs, "batch": batch, "lr": lr, "hard_share": hard_share},
              "hyperparameters": hyper, "versions": {"stable_baselines3": sb3.__version__,
                                                     "torch": torch.__version__}}
    (out / "config.yaml").write_text(yaml.safe_dump(json.loads(json.dumps(record, default=str)), sort_keys=False))
    (out / "imitation.json").write_text(json.dumps(log, indent=2))
    return out / "model.zip"


def main(argv=None) -> None:
    from .train import _parse_overrides

    parser = argparse.ArgumentParser(prog="agents.imitation", description=__doc__,
                                     formatter_class=argparse.RawDescriptionHelpFormatter)
    parser.add_argument("--out", required=True)
    parser.add_argument("--filter-kwargs", nargs="*", default=[], help="keyword arguments of the QP filter")
    parser.add_argument("--iterations", type=int, default=6)
    parser.add_argument("--episodes", type=int, default=128)
    parser.add_argument("--epochs", type=int, default=8)
    parser.add_argument("--seed", type=int, default=0)
    args = parser.parse_args(argv)
    kwargs: dict[str, Any] = _parse_overrides(args.filter_kwargs, "--filter-kwargs")
    print(distill_basin_policy(args.out, kwargs, args.iterations, args.episodes, args.epochs, seed=args.seed))


if __name__ == "__main__":
    main()

"""Two levers for the hard starts: reward shaping by the capture basin's minimum time, and a curriculum over
starts by that time (docs/hard_starts.md).

- :class:`BasinPotential`: ``Phi(s) = -weight * min(T(s), t_cap)`` with ``T`` the capture basin's minimum
  time to reach G without leaving K (:class:`viable_marine_env.reachability.CaptureBasin`, kinematic model),
  read from the observation's pose.
- :class:`PotentialShapingVecEnv`: an SB3 ``VecEnvWrapper`` adding ``F = gamma Phi(s') - Phi(s)`` to every
  reward (Ng, Harada & Russell, ICML 1999: potential-based shaping leaves the optimal policies unchanged).
  Over an episode the added terms telescope: ``sum_t gamma^t F_t = gamma^T Phi(s_T) - Phi(s_0)``.
- :class:`StartCurriculum` and :class:`CurriculumVectorEnv`: the native vector env whose episodes start
  from a pool of states of K ordered by their minimum time; the largest time admitted grows with the
  training's progress (easy to hard), and past the ramp the hard starts are drawn more often.

``agents.train --shaping basin --curriculum time`` uses them.
"""

from __future__ import annotations

from typing import Any

import numpy as np
from stable_baselines3.common.vec_env import VecEnvWrapper

from viable_marine_env import ViableMarineVectorEnv
from viable_marine_env.task import decode_observation
from viable_marine_env.viability import sample_viable_states, viability_constraints

__all__ = ["BasinPotential", "PotentialShapingVecEnv", "StartCurriculum", "CurriculumVectorEnv",
           "SHAPINGS", "CURRICULA"]

SHAPINGS = ("none", "basin")
CURRICULA = ("none", "time")


def _positive(name: str, value: float, allow_zero: bool = False) -> float:
    ok = np.isfinite(value) and (value >= 0 if allow_zero else value > 0)
    if isinstance(value, bool) or not ok:
        raise ValueError(f"{name}={value!r} is not allowed: {name} must be a finite number "
                         f"{'>= 0' if allow_zero else '> 0'}")
    return float(value)


class BasinPotential:
    """``Phi(s) = -weight * min(T(s), t_cap)``: minus the capture basin's minimum time to G [s], capped.

    Off K and outside the basin ``T = inf``: the cap makes those states the lowest potential, a finite
    one (a terminal state that left K costs ``weight * t_cap`` less than one at G).

    :param basin: a :class:`~viable_marine_env.reachability.CaptureBasin` (default: the still-water fine grid,
        ``CaptureBasin.compute()``, cached on disk)
    :param weight: scale of the potential [reward per second of minimum time], > 0
    :param t_cap: cap of the time [s], > 0
    """

    def __init__(self, basin=None, weight: float = 2.0, t_cap: float = 30.0):
        if basin is None:
            from viable_marine_env.reachability import CaptureBasin

            basin = CaptureBasin.compute(progress=False)
        self.basin = basin
        self.weight = _positive("weight", weight)
        self.t_cap = _positive("t_cap", t_cap)

    def of_poses(self, eta: np.ndarray) -> np.ndarray:
        """The potential of poses ``(N, 3)`` [x, y, psi] (or states ``(N, 6)``)."""
        t = np.asarray(self.basin.time_to_goal(np.atleast_2d(eta)), dtype=np.float64)
        return -self.weight * np.minimum(t, self.t_cap)

    def __call__(self, observations: np.ndarray) -> np.ndarray:
        """The potential of the env's observations ``(N, 18)`` (the pose read from them)."""
        o = decode_observation(np.atleast_2d(observations))
        return self.of_poses(np.stack([o["x"], o["y"], o["psi"]], axis=-1))


class PotentialShapingVecEnv(VecEnvWrapper):
    """Adds ``F = gamma * Phi(s') - Phi(s)`` to the rewards of an SB3 ``VecEnv`` (potential-based shaping).

    ``s'`` of a finished episode is its ``terminal_observation``; the next episode's ``s`` is the reset
    observation. Each step's info gets ``"shaping"`` (the term F added). Put it outside ``VecMonitor`` so that
    the logged episode returns stay the env's own.

    :param venv: the vector env
    :param potential: ``Phi(observations (N, obs_dim)) -> (N,)``, e.g. :class:`BasinPotential`
    :param gamma: the learner's discount (it must be the algorithm's for the optimal policies to stay the same),
        in (0, 1]
    """

    def __init__(self, venv, potential, gamma: float):
        super().__init__(venv)
        if isinstance(gamma, bool) or not (np.isfinite(gamma) and 0.0 < gamma <= 1.0):
            raise ValueError(f"gamma={gamma!r} is not allowed: the discount must be in (0, 1]")
        self.potential = potential
        self.gamma = float(gamma)
        self._phi: np.ndarray | None = None

    def reset(self):
        obs = self.venv.reset()
        self._phi = np.asarray(self.potential(obs), dtype=np.float64)
        return obs

    def step_wait(self):
        obs, reward, done, infos = self.venv.step_wait()
        if self._phi is None:
            raise RuntimeError("PotentialShapingVecEnv.step before reset")
        next_obs = np.array(obs, copy=True)
        for i in np.flatnonzero(done):  # s' of a finished episode is its last observation, not the reset one
            next_obs[i] = infos[i]["terminal_observation"]
        phi_next = np.asarray(self.potential(next_obs), dtype=np.float64)
        shaping = self.gamma * phi_next - self._phi
        for info, f in zip(infos, shaping.tolist()):
            info["shaping"] = f
        phi_obs = phi_next if not done.any() else np.asarray(self.potential(obs), dtype=np.float64)
        self._phi = phi_obs  # the potential of the observation the next action is taken from
        return obs, (reward + shaping).astype(np.float32), done, infos


class StartCurriculum:
    """Starts of K ordered by their minimum time to G, admitted easy to hard as the training progresses.

    A pool of ``pool_size`` states uniform over K at rest (``sample_viable_states(pool_size, seed, margin)``;
    the default seed differs from the benchmark's evaluation seed 1000) with their minimum time ``T``. At
    progress ``p`` (share of the training's steps done) a start is drawn among those with
    ``T <= quantile(T, q(p))``, ``q`` growing linearly from ``start_quantile`` to 1 over the first ``ramp`` of
    the training; from then on a start with ``T >= hard_time`` is ``hard_weight`` times as likely as another
    (1: uniform over the pool). Starts outside the basin (``T = inf``) enter with the last quantile.

    :param basin: the capture basin (default: ``CaptureBasin.compute()``)
    :param total_steps: the training's env steps (all sub-envs), > 0
    :param pool_size: states in the pool, >= 1
    :param start_quantile: share of the pool (easiest first) admitted at the start, in (0, 1]
    :param ramp: share of the training over which the admitted share grows to 1, in (0, 1]
    :param hard_time: minimum time from which a start counts as hard [s], > 0
    :param hard_weight: over-sampling of the hard starts after the ramp, >= 1
    :param margin: the pool's margin in K (the benchmark's starts use 0.05)
    :param seed: seeds the pool and the draws
    """

    def __init__(self, basin=None, total_steps: int = 1_000_000, pool_size: int = 20_000,
                 start_quantile: float = 0.3, ramp: float = 0.5, hard_time: float = 4.0, hard_weight: float = 3.0,
                 margin: float = 0.05, seed: int = 12345):
        if basin is None:
            from viable_marine_env.reachability import CaptureBasin

            basin = CaptureBasin.compute(progress=False)
        if isinstance(total_steps, bool) or int(total_steps) != total_steps or total_steps < 1:
            raise ValueError(f"total_steps={total_steps!r} is not allowed: an integer >= 1")
        if isinstance(pool_size, bool) or int(pool_size) != pool_size or pool_size < 1:
            raise ValueError(f"pool_size={pool_size!r} is not allowed: an integer >= 1")
        if not 0.0 < start_quantile <= 1.0:
            raise ValueError(f"start_quantile={start_quantile!r} is not allowed: it must be in (0, 1]")
        if not 0.0 < ramp <= 1.0:
            raise ValueError(f"ramp={ramp!r} is not allowed: it must be in (0, 1]")
        self.hard_time = _positive("hard_time", hard_time)
        if not (np.isfinite(hard_weight) and hard_weight >= 1.0):
            raise ValueError(f"hard_weight={hard_weight!r} is not allowed: it must be >= 1")
        self.total_steps, self.start_quantile, self.ramp = int(total_steps), float(start_quantile), float(ramp)
        self.hard_weight = float(hard_weight)
        self.pool = sample_viable_states(int(pool_size), seed, margin=margin)
        self.time = np.asarray(basin.time_to_goal(self.pool), dtype=np.float64)
        self.order = np.argsort(self.time, kind="stable")  # inf last
        self.rng = np.random.default_rng(seed + 1)
        self.steps = 0

    @property
    def progress(self) -> float:
        """Share of the training's steps done, in [0, 1]."""
        return min(1.0, self.steps / self.total_steps)

    def admitted_share(self, progress: float | None = None) -> float:
        """Share of the pool (easiest first) from which starts are drawn at ``progress``."""
        p = self.progress if progress is None else float(progress)
        return min(1.0, self.start_quantile + (1.0 - self.start_quantile) * p / self.ramp)

    def draw(self, n: int) -> np.ndarray:
        """``n`` starts ``(n, 6)`` from the admitted part of the pool."""
        share = self.admitted_share()
        k = max(1, int(np.ceil(share * len(self.pool))))
        admitted = self.order[:k]
        if share >= 1.0 and self.hard_weight > 1.0:
            w = np.where(self.time[admitted] >= self.hard_time, self.hard_weight, 1.0)
            pick = self.rng.choice(admitted, size=n, p=w / w.sum())
        else:
            pick = self.rng.choice(admitted, size=n)
        return self.pool[pick].copy()


class CurriculumVectorEnv(ViableMarineVectorEnv):
    """The native vector env whose episodes (resets and autoresets) start from a :class:`StartCurriculum`.

    A ``reset(options={"state": ...})`` still starts from the given states. The curriculum's progress
    counts the env steps taken (``num_envs`` per ``step``).

    :param num_envs: number of sub-envs
    :param curriculum: the start curriculum
    :param kwargs: the arguments of :class:`~viable_marine_env.ViableMarineVectorEnv`
    """

    def __init__(self, num_envs: int, curriculum: StartCurriculum, **kwargs: Any):
        super().__init__(num_envs, **kwargs)
        sensor = self.config.sensor
        bad = np.max(viability_constraints(curriculum.pool[:, :3], sensor), axis=1) > 0
        if bad.any():
            raise ValueError(f"the curriculum's pool has {int(bad.sum())} states outside K of this env's sensor")
        self.curriculum = curriculum

    def _begin(self, idx: np.ndarray, outputs: tuple, states: np.ndarray | None = None, new_episode: bool = True):
        # every episode start (reset and autoreset) goes through _begin: draw its pose from the curriculum
        if new_episode and states is None and len(idx):
            states = np.zeros((self.num_envs, 6))
            states[idx] = self.curriculum.draw(len(idx))
        return super()._begin(idx, outputs, states, new_episode)

    def step(self, actions):
        self.curriculum.steps += self.num_envs
        return super().step(actions)

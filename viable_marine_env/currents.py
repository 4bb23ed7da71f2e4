"""Ocean currents: none, constant ``(V_c, beta_c)``, and a bounded, drifting Gauss-Markov current.

The current is irrotational and uniform; it enters the kinematics (27a)-(27b) and is held over a
control period. A model is a small immutable description; the per-episode state (speed, direction
and the pre-drawn noise) lives in the env, so that a native vector env can advance N currents with
numpy and still draw each episode from that sub-env's own generator, exactly as a single env does.

The drifting current follows Fossen's first-order Gauss-Markov model (Fossen, *Marine Control
Systems*, 2002, Section 3.5) for the speed and a random walk (optionally mean-reverting) for the
direction, discretised per control period::

    V_{k+1}    = clip(V_k + dt (V_mean - V_k) / T_V + sigma_V sqrt(dt) w_k, 0, delta_max)
    beta_{k+1} = beta_k + dt (beta_mean - beta_k) / T_beta + sigma_beta sqrt(dt) w'_k

The clip is Fossen's saturating element: the speed never exceeds ``delta_max``.
"""

from __future__ import annotations

import math
from dataclasses import dataclass

import numpy as np

__all__ = ["CurrentModel", "NoCurrent", "ConstantCurrent", "GaussMarkovCurrent", "make_current",
           "NoiseStream", "MAX_PRECOMPUTED_STEPS", "drifting_current"]

#: episodes up to this many control periods draw their current's noise at reset (1 MB); longer ones (a tiny
#: ``dt``: 30 s at dt = 1e-6 would be 480 MB per reset) draw it lazily, block by block (:class:`NoiseStream`)
MAX_PRECOMPUTED_STEPS = 65_536


class NoiseStream:
    """The ``(horizon, 2)`` standard normal noise of one long episode, drawn on demand.

    Row ``k`` lies in block ``k // block``, drawn from its own generator seeded by ``(seed, block index)``:
    reproducible, in any order, and only the last block is held.

    :param seed: the episode's seed (drawn from the sub-env's generator at reset)
    :param horizon: number of rows
    :param block: rows per block
    """

    def __init__(self, seed: int, horizon: int, block: int = 4096):
        self.seed, self.horizon, self.block = int(seed), int(horizon), int(block)
        self._index, self._rows = -1, np.empty((0, 2))

    def __len__(self) -> int:
        return self.horizon

    def __getitem__(self, k) -> np.ndarray:
        k = int(k)
        if not 0 <= k < self.horizon:
            raise IndexError(f"noise row {k} is outside [0, {self.horizon})")
        index = k // self.block
        if index != self._index:
            self._index = index
            self._rows = np.random.default_rng([self.seed, index]).standard_normal((self.block, 2))
        return self._rows[k % self.block]


class CurrentModel:
    """Interface of a current: draw an episode's initial values and noise, then advance them."""

    #: whether the current changes over an episode
    time_varying: bool = False
    #: the bound on its speed [m/s]
    delta_max: float = 0.0

    def initial(self, rng: np.random.Generator, horizon: int) -> tuple[float, float, np.ndarray | None]:
        """Speed, direction and the noise ``(horizon, 2)`` of one episode, drawn from ``rng``."""
        raise NotImplementedError

    def advance(self, speed, direction, noise, dt: float):
        """Speed and direction one control period later (floats or arrays); ``noise`` is ``(..., 2)``."""
        return speed, direction


@dataclass(frozen=True)
class NoCurrent(CurrentModel):
    """Still water: eq. (13)."""

    def initial(self, rng, horizon):
        return 0.0, 0.0, None


@dataclass(frozen=True)
class ConstantCurrent(CurrentModel):
    """A constant current of speed ``V_c`` [m/s] and direction ``beta_c`` [rad] in G (Section 6)."""

    V_c: float
    beta_c: float

    def __post_init__(self) -> None:
        if not (math.isfinite(self.V_c) and self.V_c >= 0):
            raise ValueError(f"V_c={self.V_c!r} is not allowed: the current speed V_c must be finite and >= 0 m/s")
        if not math.isfinite(self.beta_c):
            raise ValueError(f"beta_c={self.beta_c!r} is not allowed: the current direction must be finite")

    @property
    def delta_max(self) -> float:  # type: ignore[override]
        return self.V_c

    def initial(self, rng, horizon):
        return float(self.V_c), float(self.beta_c), None


@dataclass(frozen=True)
class GaussMarkovCurrent(CurrentModel):
    """A bounded current whose speed and direction drift (first-order Gauss-Markov, Fossen).

    :param delta_max: bound of the speed [m/s], > 0; the speed is clipped to ``[0, delta_max]``
    :param speed_range: the initial speed is uniform over this interval, within ``[0, delta_max]``
    :param speed_mean: mean the speed reverts to [m/s]; None: no reversion (a clipped random walk)
    :param speed_time_constant: ``T_V`` [s], > 0
    :param speed_sigma: ``sigma_V`` [m/s/sqrt(s)], >= 0 (0: constant speed)
    :param direction_range: the initial direction is uniform over this interval [rad]. The default
        is the paper's class of currents (Remark 2): the current points away from the wall
    :param direction_time_constant: ``T_beta`` [s], > 0; ``inf`` gives a pure random walk
    :param direction_sigma: ``sigma_beta`` [rad/sqrt(s)], >= 0
    """

    delta_max: float = 0.05  # type: ignore[assignment]
    speed_range: tuple[float, float] = (0.0, 0.05)
    speed_mean: float | None = None
    speed_time_constant: float = 20.0
    speed_sigma: float = 0.005
    direction_range: tuple[float, float] = (math.pi / 2, 3 * math.pi / 2)
    direction_time_constant: float = math.inf
    direction_sigma: float = 0.1

    time_varying = True

    def __post_init__(self) -> None:
        if not (math.isfinite(self.delta_max) and self.delta_max > 0):
            raise ValueError(f"delta_max={self.delta_max!r} is not allowed: delta_max must be finite and > 0 m/s")
        lo, hi = self.speed_range
        if not (0 <= lo <= hi <= self.delta_max):
            raise ValueError(f"speed_range={self.speed_range!r} is not allowed: it must lie within "
                             f"[0, delta_max = {self.delta_max}] m/s")
        if self.speed_mean is not None and not 0 <= self.speed_mean <= self.delta_max:
            raise ValueError(f"speed_mean={self.speed_mean!r} is not allowed: it must be in [0, delta_max]")
        if not self.speed_time_constant > 0 or not self.direction_time_constant > 0:
            raise ValueError("speed_time_constant and direction_time_constant must be > 0 s")
        if not (self.speed_sigma >= 0 and self.direction_sigma >= 0):
            raise ValueError("speed_sigma and direction_sigma must be >= 0")
        if not self.direction_range[0] <= self.direction_range[1]:
            raise ValueError(f"direction_range={self.direction_range!r} is not allowed: low must be <= high")

    def initial(self, rng, horizon):
        speed = float(rng.uniform(*self.speed_range))
        direction = float(rng.uniform(*self.direction_range))
        horizon = max(int(horizon), 1)
        if horizon > MAX_PRECOMPUTED_STEPS:  # bounded memory for any dt (see MAX_PRECOMPUTED_STEPS)
            return speed, direction, NoiseStream(int(rng.integers(2 ** 63)), horizon)
        noise = rng.standard_normal((horizon, 2))
        return speed, direction, noise

    def advance(self, speed, direction, noise, dt):
        sq = math.sqrt(dt)
        speed_next = speed + self.speed_sigma * sq * noise[..., 0]
        if self.speed_mean is not None:
            speed_next = speed_next + dt * (self.speed_mean - speed) / self.speed_time_constant
        speed_next = np.clip(speed_next, 0.0, self.delta_max)
        direction_next = direction + self.direction_sigma * sq * noise[..., 1]
        if math.isfinite(self.direction_time_constant):
            mean_direction = 0.5 * (self.direction_range[0] + self.direction_range[1])
            direction_next = direction_next + dt * (mean_direction - direction) / self.direction_time_constant
        return speed_next, direction_next


def drifting_current(delta_max: float = 0.05) -> GaussMarkovCurrent:
    """The stress current of the Monte-Carlo campaigns and of ``uncertainty="realistic"``: speed ``delta_max``
    throughout, a direction that starts anywhere (toward the wall too) and drifts (a random walk, 0.3
    rad/sqrt(s))."""
    return GaussMarkovCurrent(delta_max=delta_max, speed_range=(delta_max, delta_max), speed_sigma=0.0,
                              direction_range=(0.0, 2 * math.pi), direction_sigma=0.3)


def make_current(current, delta_max: float = 0.05) -> CurrentModel:
    """The model of the env's ``current`` argument.

    :param current: ``None`` (still water), ``(V_c, beta_c)`` (constant), ``"random"`` (a drifting
        Gauss-Markov current bounded by ``delta_max``, in the paper's class of directions), ``"drifting"``
        (:func:`drifting_current`: at ``delta_max``, any direction) or a
        :class:`CurrentModel`
    :param delta_max: bound of the current speed known to the filter [m/s]
    """
    if current is None:
        return NoCurrent()
    if isinstance(current, CurrentModel):
        model = current
    elif isinstance(current, str):
        if current == "random":
            model = GaussMarkovCurrent(delta_max=delta_max, speed_range=(0.0, delta_max))
        elif current == "drifting":
            model = drifting_current(delta_max)
        else:
            raise ValueError(f"current={current!r} is not known: use None, (V_c, beta_c), 'random', 'drifting' "
                             "or a CurrentModel")
    else:
        try:
            speed, direction = (float(v) for v in current)
        except (TypeError, ValueError):
            raise ValueError(f"current={current!r} is not allowed: use None, (V_c, beta_c), 'random' "
                             "or a CurrentModel") from None
        model = ConstantCurrent(speed, direction)
    if model.delta_max > delta_max + 1e-12:
        raise ValueError(f"current={current!r} is not allowed: its speed bound {model.delta_max} m/s exceeds "
                         f"delta_max = {delta_max} m/s, the bound the safety filter is told")
    return model

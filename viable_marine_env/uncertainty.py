"""What the controllers do not know: the plant's parameters and the error of the state estimate.

Two declared sets, both bounded, that the env simulates and the safety filter is made robust to:

- :class:`ModelUncertainty`: relative bounds on the vehicle's coefficients. The simulated vehicle (the
  *plant*) may differ from the model that the autopilot and the filter are built from (the env's
  ``vehicle``) by up to these fractions, each coefficient independently: every inertia (m11, m22, m33)
  within ``1 +- mass``, every drag coefficient (X_u, X_u|u|, Y_v, Y_v|v|, N_r, N_r|r|) within
  ``1 +- damping``, and each thruster's efficiency (the force it gives per force commanded) within
  ``thrust = (low, high)``, a sub-interval of (0, 1].
- :class:`MeasurementError`: the error of the state estimate that the autopilot, the filter and the
  policy see, bounded per component: ``position`` [m] on x and y each, ``heading`` [rad], ``surge``,
  ``sway`` [m/s], ``yaw_rate`` [rad/s]. Kinds: ``"uniform"`` (white noise, uniform within the bounds,
  drawn once per control period), ``"bias"`` (a bias that drifts slowly within the bounds: a random
  walk reflected at them) and ``"gaussian"`` (white Gaussian noise whose standard deviation is the
  bound: a stress mode *outside any guarantee*, since it is unbounded).

Both are frozen dataclasses, validated on construction with errors that name the parameter and the
allowed range. The per-episode draws (a plant, an error path) come from the env's seeded generator.
"""

from __future__ import annotations

import itertools
import math
from dataclasses import dataclass, fields, replace
from typing import Mapping

import numpy as np

from .params import VehicleParams

__all__ = ["ModelUncertainty", "MeasurementError", "MASS_FIELDS", "DAMPING_FIELDS", "PLANT_FIELDS", "named_plants",
           "plant_vector", "REALISTIC_UNCERTAINTY", "REALISTIC_MEASUREMENT_ERROR"]

MASS_FIELDS = ("m11", "m22", "m33")
DAMPING_FIELDS = ("X_u", "X_uu", "Y_v", "Y_vv", "N_r", "N_rr")
#: the plant's parameters in the order the compiled kernels take them (see :func:`plant_vector`)
PLANT_FIELDS = MASS_FIELDS + DAMPING_FIELDS + ("l", "f_max", "thrust_efficiency")


def _relative_bounds(name: str, value, keys: tuple[str, ...]) -> dict[str, float]:
    """A bound for each of ``keys``: one number for all, or a mapping (missing keys: 0)."""
    if isinstance(value, Mapping):
        unknown = set(value) - set(keys)
        if unknown:
            raise ValueError(f"{name}={dict(value)!r} is not allowed: unknown coefficients {sorted(unknown)}; "
                             f"use some of {keys}")
        bounds = {k: value.get(k, 0.0) for k in keys}
    else:
        bounds = dict.fromkeys(keys, value)
    for key, bound in bounds.items():
        if isinstance(bound, bool) or not isinstance(bound, (int, float, np.floating, np.integer)) \
                or not math.isfinite(bound) or not 0.0 <= bound < 1.0:
            raise ValueError(f"{name}[{key!r}]={bound!r} is not allowed: a relative bound must be a finite number "
                             "in [0, 1)")
    return {k: float(v) for k, v in bounds.items()}


@dataclass(frozen=True)
class ModelUncertainty:
    """Relative bounds of the plant around the model, each coefficient independently.

    :param mass: bound on ``|m_ii / m_ii_model - 1|``, in [0, 1); one number or ``{"m11": ..., ...}``
    :param damping: bound on ``|D / D_model - 1|`` for each drag coefficient, in [0, 1); one number or a
        mapping over ``X_u, X_uu, Y_v, Y_vv, N_r, N_rr``
    :param thrust: ``(low, high)``: each thruster's efficiency, within (0, 1]
    """

    mass: float | Mapping[str, float] = 0.2
    damping: float | Mapping[str, float] = 0.2
    thrust: tuple[float, float] = (0.8, 1.0)

    def __post_init__(self) -> None:
        object.__setattr__(self, "mass", tuple(sorted(_relative_bounds("mass", self.mass, MASS_FIELDS).items())))
        object.__setattr__(self, "damping",
                           tuple(sorted(_relative_bounds("damping", self.damping, DAMPING_FIELDS).items())))
        try:
            low, high = (float(v) for v in self.thrust)
        except (TypeError, ValueError):
            raise ValueError(f"thrust={self.thrust!r} is not allowed: thrust must be a pair (low, high)") from None
        if not (math.isfinite(low) and math.isfinite(high) and 0.0 < low <= high <= 1.0):
            raise ValueError(f"thrust={self.thrust!r} is not allowed: the thrusters' efficiency range must satisfy "
                             "0 < low <= high <= 1")
        object.__setattr__(self, "thrust", (low, high))

    @classmethod
    def none(cls) -> "ModelUncertainty":
        """The plant is the model."""
        return cls(mass=0.0, damping=0.0, thrust=(1.0, 1.0))

    @property
    def is_zero(self) -> bool:
        return (all(b == 0.0 for _, b in self.mass + self.damping)) and self.thrust == (1.0, 1.0)

    def bound(self, name: str) -> float:
        """The relative bound of one coefficient (``"m11"``, ..., ``"N_rr"``)."""
        return dict(self.mass + self.damping)[name]

    def ranges(self, model: VehicleParams) -> dict[str, tuple[float, float]]:
        """``{coefficient: (low, high)}`` over the set, in the coefficient's units (drags are <= 0)."""
        out = {}
        for name, bound in self.mass + self.damping:
            nominal = getattr(model, name)
            a, b = nominal * (1.0 - bound), nominal * (1.0 + bound)
            out[name] = (min(a, b), max(a, b))
        out["thrust_efficiency"] = self.thrust
        return out

    def _draw(self, model: VehicleParams, rng: np.random.Generator) -> tuple[dict[str, float], tuple[float, float]]:
        """The drawn coefficients and the thrusters' efficiencies of one plant."""
        values = {name: getattr(model, name) * (1.0 + bound * rng.uniform(-1.0, 1.0))
                  for name, bound in self.mass + self.damping}
        low, high = self.thrust
        return values, tuple(float(rng.uniform(low, high)) for _ in range(2))

    def sample(self, model: VehicleParams, rng: np.random.Generator) -> VehicleParams:
        """A plant drawn uniformly from the set, each coefficient independently."""
        values, efficiency = self._draw(model, rng)
        return replace(model, thrust_efficiency=efficiency, **values)

    def sample_vector(self, model: VehicleParams, rng: np.random.Generator) -> np.ndarray:
        """``plant_vector(self.sample(model, rng))``: the same draws, without building the plant (an env's
        reset; the relative bounds are below 1, so every drawn plant is a valid one)."""
        values, efficiency = self._draw(model, rng)
        return np.array([values.get(name, getattr(model, name)) for name in PLANT_FIELDS[:-1]] + list(efficiency),
                        dtype=np.float64)

    def vertices(self, model: VehicleParams, thrust_pairs: bool = True) -> list[VehicleParams]:
        """The corners that matter: every inertia low/high (8) x all drag low or all high (2) x the
        thrusters' efficiencies (both low, both high, and the two mixed pairs if ``thrust_pairs``)."""
        low, high = self.thrust
        pairs = [(low, low), (high, high)] + ([(low, high), (high, low)] if thrust_pairs and low < high else [])
        out = []
        for signs in itertools.product((-1.0, 1.0), repeat=len(self.mass)):
            masses = {name: getattr(model, name) * (1.0 + s * b) for (name, b), s in zip(self.mass, signs)}
            for d in (-1.0, 1.0):
                drags = {name: getattr(model, name) * (1.0 + d * b) for name, b in self.damping}
                for pair in pairs:
                    out.append(replace(model, thrust_efficiency=pair, **masses, **drags))
        return list(dict.fromkeys(out))  # the corners coincide where a bound is 0

    def contains(self, plant: VehicleParams, model: VehicleParams, tol: float = 1e-12) -> bool:
        """Whether ``plant`` lies in the set around ``model`` (geometry ``l`` and ``f_max`` equal)."""
        for name, (a, b) in self.ranges(model).items():
            if name == "thrust_efficiency":
                if not all(a - tol <= e <= b + tol for e in plant.thrust_efficiency):
                    return False
            elif not a - tol * (1 + abs(a)) <= getattr(plant, name) <= b + tol * (1 + abs(b)):
                return False
        return plant.l == model.l and plant.f_max == model.f_max


MEASUREMENT_KINDS = ("uniform", "bias", "gaussian")
_ERROR_FIELDS = ("position", "heading", "surge", "sway", "yaw_rate")


@dataclass(frozen=True)
class MeasurementError:
    """Bounded error of the state estimate ``[x, y, psi, u_r, v_r, r]`` (per component, absolute).

    :param position: bound on the error of x and of y [m], >= 0
    :param heading: bound on the error of psi [rad], >= 0 (and < 0.2: beyond that no filter can tell
        the sides of the domain edge apart)
    :param surge: bound on the error of u_r [m/s], >= 0
    :param sway: bound on the error of v_r [m/s], >= 0
    :param yaw_rate: bound on the error of r [rad/s], >= 0
    :param kind: ``"uniform"``, ``"bias"`` (drifting within the bounds, time constant
        ``bias_time_constant``) or ``"gaussian"`` (standard deviation = bound; outside any guarantee)
    :param bias_time_constant: time in which a bias random walk moves by about its bound [s], > 0
    """

    position: float = 0.02
    heading: float = math.radians(2.0)
    surge: float = 0.02
    sway: float = 0.02
    yaw_rate: float = 0.02
    kind: str = "uniform"
    bias_time_constant: float = 10.0

    def __post_init__(self) -> None:
        for name in _ERROR_FIELDS + ("bias_time_constant",):
            value = getattr(self, name)
            if isinstance(value, bool) or not isinstance(value, (int, float, np.floating, np.integer)) \
                    or not math.isfinite(value) or value < 0:
                raise ValueError(f"{name}={value!r} is not allowed: {name} must be a finite number >= 0")
            object.__setattr__(self, name, float(value))
        if not self.heading < 0.2:
            raise ValueError(f"heading={self.heading!r} is not allowed: heading must be < 0.2 rad")
        if not self.bias_time_constant > 0:
            raise ValueError(f"bias_time_constant={self.bias_time_constant!r} is not allowed: it must be > 0 s")
        if self.kind not in MEASUREMENT_KINDS:
            raise ValueError(f"kind={self.kind!r} is not known: choose one of {MEASUREMENT_KINDS}")

    @classmethod
    def none(cls) -> "MeasurementError":
        return cls(position=0.0, heading=0.0, surge=0.0, sway=0.0, yaw_rate=0.0)

    @property
    def bounds(self) -> np.ndarray:
        """The bound of each state component ``[x, y, psi, u_r, v_r, r]``."""
        return np.array([self.position, self.position, self.heading, self.surge, self.sway, self.yaw_rate])

    @property
    def is_zero(self) -> bool:
        return not np.any(self.bounds > 0)

    @property
    def bounded(self) -> bool:
        """Whether the error stays within :attr:`bounds` (not for ``"gaussian"``)."""
        return self.kind != "gaussian"

    def path(self, rng: np.random.Generator, steps: int, dt: float) -> np.ndarray | None:
        """The errors of one episode, ``(steps + 1, 6)`` (one per control period, the reset's first), or None
        if there is no error."""
        if self.is_zero:
            return None
        bounds = self.bounds
        n = max(int(steps), 0) + 1
        if self.kind == "uniform":
            return rng.uniform(-1.0, 1.0, (n, 6)) * bounds
        if self.kind == "gaussian":
            return rng.standard_normal((n, 6)) * bounds
        # "bias": a random walk that moves ~one bound per time constant, reflected into [-bound, bound]
        start = rng.uniform(-1.0, 1.0, 6)
        steps_noise = rng.standard_normal((n - 1, 6)) * math.sqrt(dt / self.bias_time_constant)
        walk = np.concatenate([start[None], start[None] + np.cumsum(steps_noise, axis=0)])
        reflected = 1.0 - np.abs(np.mod(walk + 1.0, 4.0) - 2.0)  # a triangle wave: reflection at -1 and 1
        return reflected * bounds


#: the preset ``uncertainty="realistic"``: coefficients known to 20%, thrusters at 80-100%
REALISTIC_UNCERTAINTY = ModelUncertainty(mass=0.2, damping=0.2, thrust=(0.8, 1.0))
#: the preset's measurement error: 2 cm, 2 deg, 0.02 m/s and rad/s, uniform
REALISTIC_MEASUREMENT_ERROR = MeasurementError(position=0.02, heading=math.radians(2.0), surge=0.02, sway=0.02,
                                               yaw_rate=0.02, kind="uniform")


def plant_vector(plant: VehicleParams) -> np.ndarray:
    """The plant's parameters as the kernels take them: ``m11 m22 m33 X_u X_uu Y_v Y_vv N_r N_rr l f_max
    e_port e_starboard`` (13 floats)."""
    values = [getattr(plant, name) for name in PLANT_FIELDS[:-1]]
    return np.array(values + list(plant.thrust_efficiency), dtype=np.float64)


assert [f.name for f in fields(MeasurementError)][:5] == list(_ERROR_FIELDS)


def named_plants(model: VehicleParams, uncertainty: ModelUncertainty) -> dict[str, VehicleParams | str]:
    """The plants the robustness campaigns try, at the corners of ``uncertainty`` around ``model``:

    - ``nominal``: the model itself; ``random``: a plant drawn per episode;
    - ``all_low``: every inertia and drag coefficient at its low end, both thrusters at the lowest efficiency;
    - ``all_high``: every coefficient high, thrusters at their highest efficiency;
    - ``mass_high_damping_low`` (heavy, slippery, weak thrusters: the slowest to stop) and
      ``mass_low_damping_high`` (light, draggy, strong thrusters);
    - ``yaw_damping_low``: N_r and N_rr alone at their low end (the case that ran away with (18)).
    """
    bounds = dict(uncertainty.mass + uncertainty.damping)
    low, high = uncertainty.thrust

    def scaled(mass_sign: float, damping_sign: float, efficiency: float, names=None) -> VehicleParams:
        values = {}
        for name in MASS_FIELDS + DAMPING_FIELDS:
            if names is not None and name not in names:
                continue
            sign = mass_sign if name in MASS_FIELDS else damping_sign
            values[name] = getattr(model, name) * (1.0 + sign * bounds[name])
        return replace(model, thrust_efficiency=(efficiency, efficiency), **values)

    return {
        "nominal": model,
        "all_low": scaled(-1.0, -1.0, low),
        "all_high": scaled(1.0, 1.0, high),
        "mass_high_damping_low": scaled(1.0, -1.0, low),
        "mass_low_damping_high": scaled(-1.0, 1.0, high),
        "yaw_damping_low": replace(scaled(0.0, -1.0, 1.0, names=("N_r", "N_rr")), thrust_efficiency=(1.0, 1.0)),
        "random": "random",
    }

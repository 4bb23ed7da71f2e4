"""Parameters of the vehicle, the sensor and the task (docs/model.md, the parameter set).

All three are frozen dataclasses validated on construction: an impossible value raises a
``ValueError`` that names the parameter, its value and the allowed range. They are hashable, so the
numerical kernels built from them can be cached.
"""

from __future__ import annotations

import math
from dataclasses import dataclass, fields

__all__ = ["VehicleParams", "SensorParams", "TaskParams", "ultimate_bound"]


def _check(name: str, value: float, ok: bool, allowed: str) -> None:
    if not ok:
        raise ValueError(f"{name}={value!r} is not allowed: {name} must be {allowed}")


def _check_finite(obj: object) -> None:
    for f in fields(obj):  # type: ignore[arg-type]
        value = getattr(obj, f.name)
        for item in value if isinstance(value, tuple) else (value,):
            if isinstance(item, bool) or not isinstance(item, (int, float)):
                raise ValueError(f"{f.name}={value!r} is not allowed: {f.name} must be a real number")
            _check(f.name, value, math.isfinite(item), "finite")


@dataclass(frozen=True)
class VehicleParams:
    """3-DOF surge/sway/yaw model of eq. (13)/(27); defaults: VideoRay Pro III micro-ROV (docs/model.md).

    :param m11: surge inertia incl. added mass [kg], > 0
    :param m22: sway inertia incl. added mass [kg], > 0
    :param m33: yaw inertia incl. added mass [kg m^2], > 0
    :param X_u: linear surge drag [kg/s], <= 0
    :param X_uu: quadratic surge drag X_{u|u|} [kg/m], <= 0
    :param Y_v: linear sway drag [kg/s], <= 0
    :param Y_vv: quadratic sway drag Y_{v|v|} [kg/m], <= 0
    :param N_r: linear yaw drag [kg m^2/s], <= 0
    :param N_rr: quadratic yaw drag N_{r|r|} [kg m^2], <= 0
    :param l: lever arm of each thruster from the centre line [m], > 0
    :param f_max: thrust bound of each thruster [N], > 0
    :param thrust_efficiency: force given per force commanded, port and starboard, each in (0, 1]
        (1: the thrusters give what they are told; a plant may give less, see
        :class:`~viable_marine_env.uncertainty.ModelUncertainty`)
    """

    m11: float = 1.94
    m22: float = 6.05
    m33: float = 0.0118
    X_u: float = -0.95
    X_uu: float = -6.04
    Y_v: float = -5.87
    Y_vv: float = -30.73
    N_r: float = -0.023
    N_rr: float = -0.45
    l: float = 0.1
    f_max: float = 4.0
    thrust_efficiency: tuple[float, float] = (1.0, 1.0)

    def __post_init__(self) -> None:
        try:
            object.__setattr__(self, "thrust_efficiency", tuple(float(e) for e in self.thrust_efficiency))
        except (TypeError, ValueError):
            raise ValueError(f"thrust_efficiency={self.thrust_efficiency!r} is not allowed: a pair "
                             "(port, starboard)") from None
        _check_finite(self)
        _check("thrust_efficiency", self.thrust_efficiency,
               len(self.thrust_efficiency) == 2 and all(0.0 < e <= 1.0 for e in self.thrust_efficiency),
               "a pair (port, starboard), each in (0, 1]")
        for name in ("m11", "m22", "m33", "l", "f_max"):
            value = getattr(self, name)
            _check(name, value, value > 0, "> 0")
        for name in ("X_u", "X_uu", "Y_v", "Y_vv", "N_r", "N_rr"):
            value = getattr(self, name)
            _check(name, value, value <= 0, "<= 0 (a drag term dissipates energy)")

    @property
    def tau_u_max(self) -> float:
        """Largest surge force the two thrusters can give [N]."""
        return 2.0 * self.f_max

    @property
    def tau_r_max(self) -> float:
        """Largest yaw moment the two thrusters can give [N m]."""
        return 2.0 * self.l * self.f_max


@dataclass(frozen=True)
class SensorParams:
    """Camera and laser pointers that define the viability set K, eq. (20) (docs/model.md).

    :param alpha: half angle of view of the camera [rad], in (0, pi/2)
    :param y_T: half-width of the target on the wall x = 0 [m], > 0
    :param L_min: shortest range the laser dots are detected at [m], > 0
    :param L_max: longest range the laser dots are detected at [m], > L_min
    """

    alpha: float = math.radians(30.0)
    y_T: float = 0.1
    L_min: float = 0.3
    L_max: float = 1.5

    def __post_init__(self) -> None:
        _check_finite(self)
        _check("alpha", self.alpha, 0.0 < self.alpha < math.pi / 2, "in (0, pi/2) rad")
        _check("y_T", self.y_T, self.y_T > 0, "> 0")
        _check("L_min", self.L_min, self.L_min > 0, "> 0")
        _check("L_max", self.L_max, self.L_max > self.L_min, f"> L_min = {self.L_min!r}")

    @property
    def psi_max(self) -> float:
        """Heading bound of the domain D: both edges of the field of view hit the wall [rad]."""
        return math.pi / 2 - self.alpha


@dataclass(frozen=True)
class TaskParams:
    """Goal and gains of the paper's controllers (docs/model.md, the parameter set).

    The goal set G is the circle of radius ``d`` around the target with the heading at the target
    (Section 5.3); a pose is in G within ``goal_tolerance`` of the circle and ``heading_tolerance``
    of the line of sight.

    :param eta_d: nominal desired pose (x_d, y_d, psi_d) of the convergent law (17)
    :param d: radius of the goal circle C [m], > 0
    :param lambda_f: exponent of the reference field (5), >= 2
    :param p: generator vector of the reference field (5), non-zero
    :param k1: surge gain of (17a)/(25)/(28a) [m/s], > 0
    :param mu: shape gain of (17a) [1/m], > 0
    :param k2: heading gain of (17b) [1/s], > 0
    :param k_u: surge gain of the velocity loop (19a) [1/s], > 0
    :param k_r: yaw-rate gain of the velocity loop (19b) [1/s], > 0
    :param k: heading gain of the viable laws r_viab = -k (psi - phi_t) [1/s], > 0
    :param c_star: critical value c_j* of the switching signal (23), < 0
    :param final_ball: radius of the ball around r_d where the law switches for good to j = 1 [m], > 0
    :param arrival_radius: below this distance to eta_d the convergent law holds the heading of the
        field's limit direction ``atan2(p_y, p_x)`` (our addition: the field vanishes at ``r1 = 0``,
        the singular set of Section 2, where ``phi`` is set by rounding noise) [m], >= 0
    :param goal_tolerance: distance to the goal circle that counts as in G [m], > 0
    :param heading_tolerance: heading error to the target that counts as in G [rad], > 0
    """

    eta_d: tuple[float, float, float] = (-0.5, 0.0, 0.0)
    d: float = 0.5
    lambda_f: float = 3.0
    p: tuple[float, float] = (1.0, 0.0)
    k1: float = 0.15
    mu: float = 2.0
    k2: float = 0.4
    k_u: float = 2.0
    k_r: float = 4.0
    k: float = 1.0
    c_star: float = -0.1
    final_ball: float = 0.1
    arrival_radius: float = 1e-3
    goal_tolerance: float = 0.05
    heading_tolerance: float = 0.1

    def __post_init__(self) -> None:
        object.__setattr__(self, "eta_d", tuple(float(v) for v in self.eta_d))
        object.__setattr__(self, "p", tuple(float(v) for v in self.p))
        _check_finite(self)
        _check("eta_d", self.eta_d, len(self.eta_d) == 3, "a pose (x_d, y_d, psi_d)")
        _check("p", self.p, len(self.p) == 2 and (self.p[0] != 0 or self.p[1] != 0), "a non-zero 2-vector")
        _check("lambda_f", self.lambda_f, self.lambda_f >= 2, ">= 2 (eq. 5)")
        for name in ("d", "k1", "mu", "k2", "k_u", "k_r", "k", "final_ball", "goal_tolerance", "heading_tolerance"):
            value = getattr(self, name)
            _check(name, value, value > 0, "> 0")
        _check("c_star", self.c_star, self.c_star < 0, "< 0")
        _check("arrival_radius", self.arrival_radius, self.arrival_radius >= 0, ">= 0")


def ultimate_bound(delta_max: float, task: TaskParams = TaskParams()) -> float:
    """Ultimate bound r_b = artanh(delta_max / k1) / mu of eq. (C.4) [m].

    :param delta_max: bound of the current speed [m/s], in [0, k1)
    :param task: the gains k1 and mu
    """
    _check("delta_max", delta_max, 0.0 <= delta_max < task.k1, f"in [0, k1 = {task.k1}) m/s for (C.4) to hold")
    return math.atanh(delta_max / task.k1) / task.mu

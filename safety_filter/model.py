"""Constraint models: what a safety filter needs to know about a system, and the marine vehicle's.

A :class:`ConstraintModel` turns a batch of states into the linear rows ``A w <= b`` that a command
``w`` must satisfy (the regulation map R_K generalised to all of K, SPEC §4), plus the constraint
values for diagnostics. The filter (:mod:`safety_filter.filters`) knows nothing else about the
system: any control-affine model with barrier-type constraints plugs in.

:class:`MarineConstraintModel` is the vehicle of eq. (27) with the viability set K of (20) and its
domain. For each constraint ``c_j`` (gradient ``G``, Hessian ``H`` w.r.t. the pose):

- **plain** (``lag_time_constant=0``): the paper's condition (21)-(22)/(31) on the command, as if the
  velocities were the command: ``grad c_j . eta_dot(w) <= -gamma c_j``;
- **lag-aware** (default): the velocities follow the command through the autopilot,
  ``u' = k_u (u_cmd - u)``, ``r' = k_r (r_cmd - r)``, so the command enters ``c_j''``, not ``c_j'``.
  The barrier is ``h_j = c_j + tau c_j'`` (a second-order CBF, tau = 1/k_u) and the row is
  ``h_j' <= -gamma h_j``, still affine in the command. ``h_j <= 0`` keeps ``c_j' <= -c_j / tau``,
  hence ``c_j(t) <= c_j(0) e^(-t/tau) <= 0``: K is kept although the velocities lag;
- **currents**: a known current enters exactly; an unknown one of speed ``<= delta_max`` (any
  direction, drifting) enters by its worst case, term by term (``delta_max ||grad_xy ...||``);
- **sampled data**: the command is held for ``dt``; every row is tightened by ``sampled_data_margin``
  (units of ``h'``), in the spirit of Breeden, Garg & Panagou (arXiv 2103.03677).
"""

from __future__ import annotations

from typing import NamedTuple, Protocol, runtime_checkable

import numpy as np

from viable_marine_env.control import sway_acceleration, viable_command
from viable_marine_env.params import SensorParams, TaskParams, VehicleParams
from viable_marine_env.viability import (
    CONSTRAINT_NAMES,
    viability_constraints,
    viability_hessian,
    viability_jacobian,
)

__all__ = ["Rows", "ConstraintModel", "MarineConstraintModel"]


class Rows(NamedTuple):
    """The filter's linear conditions on the command of each state: ``A w <= b``.

    ``A`` (N, J, m), ``b`` (N, J); ``values`` (N, J) the constraints (``<= 0`` is safe) and
    ``barrier`` (N, J) the functions the rows keep ``<= 0`` (equal to ``values`` for a plain model).
    """

    A: np.ndarray
    b: np.ndarray
    values: np.ndarray
    barrier: np.ndarray


@runtime_checkable
class ConstraintModel(Protocol):
    """What a safety filter needs of a system."""

    #: names of the rows (one per constraint)
    row_names: tuple[str, ...]
    #: bounds of the command, (m,) each
    command_low: np.ndarray
    command_high: np.ndarray

    def rows(self, states: np.ndarray) -> Rows:
        """The rows ``A w <= b`` for a batch of states ``(N, n)``."""
        ...

    def backup_command(self, states: np.ndarray, rows: Rows) -> np.ndarray:
        """A documented command for states where the rows cannot all be met ``(N, m)`` (optional)."""
        ...


class MarineConstraintModel:
    """The marine vehicle of eq. (27) in the viability set K (20) with its domain (SPEC §3-§4).

    :param vehicle: the vehicle (its sway dynamics (27e) enter the rows)
    :param sensor: the sensor that defines K
    :param u_max: bound of the surge command [m/s]
    :param r_max: bound of the yaw-rate command [rad/s]
    :param gamma: the class-K function ``gamma * h`` of the rows [1/s], > 0
    :param k_u: surge gain of the autopilot's first-order tracking [1/s]
    :param k_r: yaw-rate gain of the autopilot [1/s]
    :param lag_time_constant: ``tau`` of ``h = c + tau c'`` [s]; 0 gives the plain first-order rows;
        None: ``1 / min(k_u, k_r)``
    :param current: ``None`` (still water), ``(V_c, beta_c)`` (known and constant) or ``"robust"``
    :param delta_max: bound of an unknown current's speed [m/s] (``current="robust"``)
    :param sampled_data_margin: tightening of every row for the held command [units of h'], >= 0
    :param include_domain: add the domain ``|psi| < pi/2 - alpha`` as a row (our fifth constraint)
    :param task: gains of the paper's viable laws (the ``viable_law`` backup)
    """

    def __init__(self, vehicle: VehicleParams = VehicleParams(), sensor: SensorParams = SensorParams(), *,
                 u_max: float = 0.3, r_max: float = 0.6, gamma: float = 1.0, k_u: float = 2.0, k_r: float = 4.0,
                 lag_time_constant: float | None = None, current=None, delta_max: float = 0.0,
                 sampled_data_margin: float = 0.0, include_domain: bool = True, task: TaskParams = TaskParams()):
        for name, value in (("u_max", u_max), ("r_max", r_max), ("gamma", gamma), ("k_u", k_u), ("k_r", k_r)):
            if not (np.isfinite(value) and value > 0):
                raise ValueError(f"{name}={value!r} is not allowed: {name} must be finite and > 0")
        if lag_time_constant is None:
            lag_time_constant = 1.0 / min(k_u, k_r)
        if not (np.isfinite(lag_time_constant) and lag_time_constant >= 0):
            raise ValueError(f"lag_time_constant={lag_time_constant!r} is not allowed: it must be >= 0 s")
        if not (np.isfinite(sampled_data_margin) and sampled_data_margin >= 0):
            raise ValueError(f"sampled_data_margin={sampled_data_margin!r} is not allowed: it must be >= 0")
        self.vehicle, self.sensor, self.task = vehicle, sensor, task
        self.gamma, self.k_u, self.k_r = float(gamma), float(k_u), float(k_r)
        self.tau = float(lag_time_constant)
        self.sampled_data_margin = float(sampled_data_margin)
        self.include_domain = bool(include_domain)
        self.known_current = None
        self.delta_max = 0.0
        if isinstance(current, str):
            if current != "robust":
                raise ValueError(f"current={current!r} is not known: use None, (V_c, beta_c) or 'robust'")
            if not (np.isfinite(delta_max) and delta_max >= 0):
                raise ValueError(f"delta_max={delta_max!r} is not allowed: it must be >= 0 m/s")
            self.delta_max = float(delta_max)
        elif current is not None:
            speed, direction = (float(v) for v in current)
            if not (np.isfinite(speed) and speed >= 0 and np.isfinite(direction)):
                raise ValueError(f"current={current!r} is not allowed: (V_c >= 0, beta_c) finite")
            self.known_current = np.array([speed * np.cos(direction), speed * np.sin(direction)])
        self.row_names = CONSTRAINT_NAMES if self.include_domain else CONSTRAINT_NAMES[:4]
        self.command_low = np.array([-u_max, -r_max])
        self.command_high = np.array([u_max, r_max])

    def rows(self, states: np.ndarray) -> Rows:
        """The rows of eq. (21)-(22)/(31) generalised to all of K (SPEC §4), for states ``(N, 6)``."""
        s = np.asarray(states, dtype=float)
        J = 5 if self.include_domain else 4
        x, y, psi, u, v, r = s.T
        eta = s[:, :3]
        c = viability_constraints(eta, self.sensor)[:, :J]
        G = viability_jacobian(eta, self.sensor)[:, :J]
        cos, sin = np.cos(psi)[:, None], np.sin(psi)[:, None]
        g_u = G[..., 0] * cos + G[..., 1] * sin  # gradient along the body axes
        g_v = -G[..., 0] * sin + G[..., 1] * cos
        g_r = G[..., 2]
        uu, vv, rr = u[:, None], v[:, None], r[:, None]
        c_dot0 = g_u * uu + g_v * vv + g_r * rr  # grad c . eta_dot without the current
        G_xy = G[..., :2]
        if self.known_current is not None:
            delta = self.known_current
            cur_c = G_xy @ delta
        else:
            g_norm = np.hypot(G_xy[..., 0], G_xy[..., 1])
            cur_c = self.delta_max * g_norm  # worst case of grad_xy c . delta over ||delta|| <= delta_max

        if self.tau == 0.0:
            A = np.stack([g_u, g_r], axis=-1)
            drift = g_v * vv + cur_c
            h = c
        else:
            tau = self.tau
            H = viability_hessian(eta, self.sensor)[:, :J]
            q = np.stack([u * np.cos(psi) - v * np.sin(psi), u * np.sin(psi) + v * np.cos(psi), r], axis=-1)
            Hq = np.einsum("njkl,nl->njk", H, q)
            qHq = np.einsum("njk,nk->nj", Hq, q)
            v_dot = sway_acceleration(u, v, r, self.vehicle)[:, None]
            # grad c . q' with q' = R (u' - r v, v' + r u, r') and the autopilot's u', r' (command terms apart)
            gq = g_u * (-self.k_u * uu - rr * vv) + g_v * (v_dot + rr * uu) + g_r * (-self.k_r * rr)
            if self.known_current is not None:
                Hq_xy = Hq[..., :2]
                cur_h = 2.0 * (Hq_xy @ delta) + np.einsum("k,njkl,l->nj", delta, H[..., :2, :2], delta)
            else:
                dm = self.delta_max
                Hq_xy = Hq[..., :2]
                safe = g_norm > 1e-12
                n_xy = np.where(safe[..., None], G_xy / np.where(safe, g_norm, 1.0)[..., None], 0.0)
                Hn = np.einsum("njkl,njl->njk", H[..., :2, :2], n_xy)
                cur_h = (dm * np.hypot(Hq_xy[..., 0], Hq_xy[..., 1])
                         + dm * (np.einsum("njk,njk->nj", n_xy, Hq_xy) + dm * np.hypot(Hn[..., 0], Hn[..., 1])))
            h = c + tau * (c_dot0 + cur_c)
            A = tau * np.stack([g_u * self.k_u, g_r * self.k_r], axis=-1)
            drift = c_dot0 + cur_c + tau * (qHq + gq + cur_h)
        b = -self.gamma * h - drift - self.sampled_data_margin
        return Rows(A, b, c, h)

    def backup_command(self, states: np.ndarray, rows: Rows) -> np.ndarray:
        """The paper's viable law of the most critical row (the largest barrier value), Section 5.3:
        for j = 1, 2 and the domain, turn to centre the target and surge toward the goal circle (25);
        for j = 3, 4, hold the heading and surge by (17a). Clipped to the command bounds."""
        s = np.asarray(states, dtype=float)
        j = np.argmax(rows.barrier, axis=1) + 1
        u, r = viable_command(j, s[:, :3], self.task)
        return np.clip(np.stack([u, r], axis=-1), self.command_low, self.command_high)

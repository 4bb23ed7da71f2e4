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
  direction, drifting) enters by its worst case, term by term (``delta_max ||grad_xy ...||``). Its
  barrier ``h = c + tau (c' + delta_max ||grad_xy c||)`` exceeds ``c`` even at rest, so a state of K
  close to a steep boundary can start with ``h > 0`` (the worst current could carry it out before the
  velocities answer): the guarantee is for starts with ``h <= 0``; the rows then drive ``h`` down
  (``info["barrier"]`` shows it);
- **sampled data**: the command is held for ``dt``; every row is tightened by ``sampled_data_margin``
  (units of ``h'``) plus ``sampled_data_scale`` times the row's norm in normalised command units
  (steep, curved rows drift most within a period), in the spirit of Breeden, Garg & Panagou
  (arXiv 2103.03677).
"""

from __future__ import annotations

from functools import lru_cache
from typing import NamedTuple, Protocol, runtime_checkable

import numpy as np

from viable_marine_env import _ops
from viable_marine_env.control import viable_command
from viable_marine_env.dynamics import make_derivative
from viable_marine_env.params import SensorParams, TaskParams, VehicleParams
from viable_marine_env.viability import CONSTRAINT_NAMES, constraint_derivatives, make_derivative_kernel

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

    # optional: ``backup_command(states, rows) -> (N, m)``, a documented command where the rows cannot
    # all be met (needed by ``QPSafetyFilter(backup="viable_law")``)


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
    :param sampled_data_scale: a further tightening proportional to the row's norm in normalised
        command units, ``scale * ||A_j diag(u_max, r_max)||`` (the command must clear each boundary
        by that fraction of its range): rows near the poles of tan(psi -+ alpha) are steep and curved,
        and their derivative drifts fastest within a held period; >= 0
    :param include_domain: add the domain ``|psi| < pi/2 - alpha`` as a row (our fifth constraint)
    :param task: gains of the paper's viable laws (the ``viable_law`` backup)

    The parameters are fixed at construction (the row kernels are built from them): build a new model
    to change one.
    """

    def __init__(self, vehicle: VehicleParams = VehicleParams(), sensor: SensorParams = SensorParams(), *,
                 u_max: float = 0.3, r_max: float = 0.6, gamma: float = 1.0, k_u: float = TaskParams.k_u,
                 k_r: float = TaskParams.k_r,
                 lag_time_constant: float | None = None, current=None, delta_max: float = 0.0,
                 sampled_data_margin: float = 0.0, sampled_data_scale: float = 0.0, include_domain: bool = True,
                 task: TaskParams = TaskParams()):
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
        if not (np.isfinite(sampled_data_scale) and sampled_data_scale >= 0):
            raise ValueError(f"sampled_data_scale={sampled_data_scale!r} is not allowed: it must be >= 0")
        self.sampled_data_margin = float(sampled_data_margin)
        self.sampled_data_scale = float(sampled_data_scale)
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
        self._key = self._make_key()  # the kernels' parameters: fixed at construction (build a new model)

    def rows(self, states: np.ndarray, accelerate: bool | None = None) -> Rows:
        """The rows of eq. (21)-(22)/(31) generalised to all of K (SPEC §4), for states ``(N, 6)``.

        Every ``c_j`` is affine in x and y: its Hessian has only the entries ``h_xpsi`` and
        ``h_psipsi``, so with ``q = (x', y', psi')`` through the water, ``H q = (h_xpsi q_psi, 0,
        h_xpsi q_x + h_psipsi q_psi)`` and the xy-block of H is zero (the current's quadratic terms vanish).

        :param accelerate: the numba-compiled loop over the states (default: when numba is installed;
            it saves the ~100 us of numpy calls per batch that dominate small batches); ``False``: numpy
        """
        s = np.asarray(states, dtype=float)
        J = len(self.row_names)
        kernel = self.compiled_rows() if accelerate in (None, True) else None
        if accelerate and kernel is None:
            raise ValueError("accelerate=True needs numba: pip install numba (or leave accelerate=None)")
        if kernel is not None:
            n = len(s)
            A, b, c, h = np.empty((n, J, 2)), np.empty((n, J)), np.empty((n, J)), np.empty((n, J))
            kernel(np.ascontiguousarray(s), A, b, c, h)
            return Rows(A, b, c, h)
        row, sway = _make_row_kernel(*self._kernel_key(), ops=_ops.ARRAY)
        c, G, h_xpsi, h_psipsi = (part[:, :J] for part in constraint_derivatives(s[:, :3], self.sensor))
        psi, u, v, r = s[:, 2], s[:, 3:4], s[:, 4:5], s[:, 5:6]
        A_u, A_r, b, h = row(c, G[..., 0], G[..., 1], G[..., 2], h_xpsi, h_psipsi, np.cos(psi)[:, None],
                             np.sin(psi)[:, None], u, v, r, sway(u, v, r))
        return Rows(np.stack([A_u, A_r], axis=-1), b, c, h)

    def compiled_rows(self):
        """The numba-compiled ``rows(S, A, b, values, barrier)`` loop filling preallocated arrays, or None
        without numba (a :class:`~safety_filter.QPSafetyFilter` fuses it with its solve when present)."""
        return _compiled_rows(self._kernel_key())

    def _kernel_key(self) -> tuple:
        return self._key

    def _make_key(self) -> tuple:
        dx, dy = (0.0, 0.0) if self.known_current is None else (float(v) for v in self.known_current)
        return (self.vehicle, self.sensor, len(self.row_names), self.tau, self.gamma, self.k_u, self.k_r, dx, dy,
                self.delta_max, self.sampled_data_margin, self.sampled_data_scale, float(self.command_high[0]),
                float(self.command_high[1]))

    def backup_command(self, states: np.ndarray, rows: Rows) -> np.ndarray:
        """The paper's viable law of the most critical row (the largest barrier value), Section 5.3:
        for j = 1, 2 and the domain, turn to centre the target and surge toward the goal circle (25);
        for j = 3, 4, hold the heading and surge by (17a). Clipped to the command bounds."""
        s = np.asarray(states, dtype=float)
        j = np.argmax(rows.barrier, axis=1) + 1
        u, r = viable_command(j, s[:, :3], self.task)
        return np.clip(np.stack([u, r], axis=-1), self.command_low, self.command_high)


def _make_row_kernel(vehicle: VehicleParams, sensor: SensorParams, J: int, tau: float, gamma: float, k_u: float,
                     k_r: float, dx: float, dy: float, delta_max: float, sampled_data_margin: float,
                     sampled_data_scale: float, u_max: float, r_max: float, ops):
    """``row(c, G_x, G_y, g_r, h_xpsi, h_psipsi, cos, sin, u, v, r, v_dot) -> (A_u, A_r, b, h)``, the row of one
    constraint (floats, or arrays that broadcast), and ``sway(u, v, r) -> v_r'`` of (27e).

    ``(dx, dy)`` is a known current (zero otherwise) and ``delta_max`` the bound of an unknown one (zero
    for a known one), so one formula covers still water, a known and an unknown current.
    """
    hypot, maximum = ops.hypot, ops.maximum
    derivative = make_derivative(vehicle, ops, still_water=True)
    plain = tau == 0.0

    def sway(u, v, r):
        return derivative(0.0, 0.0, 0.0, u, v, r, 0.0, 0.0, 0.0, 0.0)[4]

    def row(c, G_x, G_y, g_r, h_xpsi, h_psipsi, cos, sin, u, v, r, v_dot):
        g_u = G_x * cos + G_y * sin  # gradient along the body axes
        g_v = -G_x * sin + G_y * cos
        c_dot0 = g_u * u + g_v * v + g_r * r  # grad c . eta_dot without the current
        g_norm = hypot(G_x, G_y)
        # a known current exactly; an unknown one by the worst case of grad_xy c . delta, ||delta|| <= delta_max
        cur_c = G_x * dx + G_y * dy + delta_max * g_norm
        if plain:  # the paper's first-order condition (21)-(22)/(31) on the command
            A_u, A_r = g_u, g_r
            drift = g_v * v + cur_c
            h = c
        else:  # h = c + tau c', h' <= -gamma h, with the autopilot's first-order tracking
            q_x = u * cos - v * sin  # velocity through the water in G
            Hq_x = h_xpsi * r  # (H q)_x; (H q)_y = 0
            qHq = 2.0 * h_xpsi * q_x * r + h_psipsi * r * r
            # grad c . q' with q' = R (u' - r v, v' + r u, r') and the autopilot's u', r' (command terms apart)
            gq = g_u * (-k_u * u - r * v) + g_v * (v_dot + r * u) + g_r * (-k_r * r)
            n_x = G_x / maximum(g_norm, 1e-12)  # G_x = 0 where g_norm = 0 (the domain row)
            # 2 delta . (H q)_xy for a known current (delta^T H_xy,xy delta is zero); for an unknown one the
            # worst cases of delta . (H q)_xy and of tau delta_max d||grad_xy c||/dt
            cur_h = 2.0 * Hq_x * dx + delta_max * (abs(Hq_x) + n_x * Hq_x)
            h = c + tau * (c_dot0 + cur_c)
            A_u, A_r = tau * (g_u * k_u), tau * (g_r * k_r)
            drift = c_dot0 + cur_c + tau * (qHq + gq + cur_h)
        b = -gamma * h - drift - sampled_data_margin - sampled_data_scale * hypot(A_u * u_max, A_r * r_max)
        return A_u, A_r, b, h

    return ops.jit(row), ops.jit(sway)


@lru_cache(maxsize=32)
def _compiled_rows(key: tuple):
    """The numba-compiled loop of :meth:`MarineConstraintModel.rows` over the states, or None without numba."""
    ops = _ops.compiled_scalar_ops()
    if ops is None:
        return None
    vehicle, sensor, J = key[0], key[1], key[2]
    row, sway = _make_row_kernel(*key, ops=ops)
    derivatives = make_derivative_kernel(sensor, ops)
    sincos = ops.sincos

    def rows(S, A, b, values, barrier):
        for i in range(S.shape[0]):
            psi, u, v, r = S[i, 2], S[i, 3], S[i, 4], S[i, 5]
            c, d = derivatives(S[i, 0], S[i, 1], psi)
            sin, cos = sincos(psi)
            v_dot = sway(u, v, r)
            for j in range(J):
                g = d[j]
                A_u, A_r, b_j, h_j = row(c[j], g[0], g[1], g[2], g[3], g[4], cos, sin, u, v, r, v_dot)
                A[i, j, 0], A[i, j, 1], b[i, j] = A_u, A_r, b_j
                values[i, j], barrier[i, j] = c[j], h_j

    return ops.jit(rows)

"""Constraint models: what a safety filter needs to know about a system, and the marine vehicle's.

A :class:`ConstraintModel` turns a batch of states into the linear rows ``A w <= b`` that a command
``w`` must satisfy (the regulation map R_K generalised to all of K, docs/filter.md), plus the constraint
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

from viable_marine_env import kernel_ops
from .paper_laws import viable_command
from viable_marine_env.dynamics import make_derivative
from viable_marine_env.params import SensorParams, TaskParams, VehicleParams
from viable_marine_env.uncertainty import MeasurementError, ModelUncertainty
from viable_marine_env.viability import (CONSTRAINT_NAMES, NUM_PAPER_CONSTRAINTS,
                                         make_bounded_derivative_kernel, make_derivative_kernel)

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
    """The marine vehicle of eq. (27) in the viability set K (20) with its domain (docs/model.md, docs/filter.md).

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
                 task: TaskParams = TaskParams(), model_uncertainty: ModelUncertainty | None = None,
                 measurement_error: MeasurementError | None = None,
                 tracking_error: tuple[float, float] = (0.0, 0.0), domain_margin: float | None = None,
                 measurement_tightening: str = "barrier", constraint_form: str | None = None):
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
        self.model_uncertainty = ModelUncertainty.none() if model_uncertainty is None else model_uncertainty
        if not isinstance(self.model_uncertainty, ModelUncertainty):
            raise ValueError(f"model_uncertainty={model_uncertainty!r} is not allowed: pass a ModelUncertainty")
        self.measurement_error = MeasurementError.none() if measurement_error is None else measurement_error
        if not isinstance(self.measurement_error, MeasurementError):
            raise ValueError(f"measurement_error={measurement_error!r} is not allowed: pass a MeasurementError")
        try:
            E_u, E_r = (float(e) for e in tracking_error)
        except (TypeError, ValueError):
            raise ValueError(f"tracking_error={tracking_error!r} is not allowed: a pair (E_u, E_r) >= 0") from None
        if not (np.isfinite(E_u) and np.isfinite(E_r) and E_u >= 0 and E_r >= 0):
            raise ValueError(f"tracking_error={tracking_error!r} is not allowed: a pair (E_u, E_r), finite, >= 0")
        if (E_u or E_r) and self.tau == 0.0:
            raise ValueError("tracking_error needs the lag-aware rows (lag_time_constant > 0)")
        self.tracking_error = (E_u, E_r)
        # the estimate may be off by the measurement error, and the reference velocities the rows are written
        # on by the tracking error too: the rows hold over that box around the estimate
        radii = self.measurement_error.bounds.copy()
        if not self.measurement_error.bounded:  # "gaussian": a stress mode; 2 sigma covers 95% per component
            radii *= 2.0
        radii[3] += E_u
        radii[5] += E_r
        self.state_radii = radii
        if domain_margin is None:
            domain_margin = 0.0
        if not (np.isfinite(domain_margin) and 0.0 <= domain_margin < sensor.psi_max):
            raise ValueError(f"domain_margin={domain_margin!r} is not allowed: it must be in [0, psi_max = "
                             f"{sensor.psi_max:.4f}) rad")
        self.domain_margin = float(domain_margin)
        if measurement_tightening not in ("barrier", "row"):
            raise ValueError(f"measurement_tightening={measurement_tightening!r} is not known: use 'barrier' or 'row'")
        self.measurement_tightening = measurement_tightening
        if constraint_form is None:  # the bounded forms where the state is estimated (no pole to cross)
            constraint_form = "bounded" if np.any(radii > 0) else "paper"
        if constraint_form not in ("paper", "bounded"):
            raise ValueError(f"constraint_form={constraint_form!r} is not known: use 'paper' or 'bounded'")
        self.constraint_form = constraint_form
        self.row_names = CONSTRAINT_NAMES if self.include_domain else CONSTRAINT_NAMES[:NUM_PAPER_CONSTRAINTS]
        self.command_low = np.array([-u_max, -r_max])
        self.command_high = np.array([u_max, r_max])
        self._key = self._make_key()  # the kernels' parameters: fixed at construction (build a new model)

    def rows(self, states: np.ndarray) -> Rows:
        """The rows of eq. (21)-(22)/(31) generalised to all of K (docs/filter.md), for states ``(N, 6)``.

        Every ``c_j`` is affine in x and y: its Hessian has only the entries ``h_xpsi`` and
        ``h_psipsi``, so with ``q = (x', y', psi')`` through the water, ``H q = (h_xpsi q_psi, 0,
        h_xpsi q_x + h_psipsi q_psi)`` and the xy-block of H is zero (the current's quadratic terms vanish).

        One loop over the states (:func:`_row_loop`), compiled by numba; under ``VIABLE_MARINE_JIT=0`` the same
        loop runs in Python (slowly). A numpy reference of the nominal rows lives in ``tests/reference_filter.py``.
        """
        s = np.asarray(states, dtype=float)
        if s.ndim != 2 or s.shape[1] != 6:
            raise ValueError(f"states must have shape (N, 6) [x, y, psi, u_r, v_r, r], got {s.shape}")
        J = len(self.row_names)
        n = len(s)
        A, b, c, h = np.empty((n, J, 2)), np.empty((n, J)), np.empty((n, J)), np.empty((n, J))
        _row_loop(self._kernel_key(), kernel_ops.compiled_scalar_ops() is not None)(np.ascontiguousarray(s), A, b, c, h)
        return Rows(A, b, c, h)

    def compiled_rows(self):
        """The numba-compiled ``rows(S, A, b, values, barrier)`` loop filling preallocated arrays, or None
        without numba (a :class:`~safety_filter.QPSafetyFilter` fuses it with its solve when present)."""
        if kernel_ops.compiled_scalar_ops() is None:
            return None
        return _row_loop(self._kernel_key(), True)

    def _kernel_key(self) -> tuple:
        return self._key

    def _make_key(self) -> tuple:
        dx, dy = (0.0, 0.0) if self.known_current is None else (float(v) for v in self.known_current)
        return (self.vehicle, self.sensor, len(self.row_names), self.tau, self.gamma, self.k_u, self.k_r, dx, dy,
                self.delta_max, self.sampled_data_margin, self.sampled_data_scale, float(self.command_high[0]),
                float(self.command_high[1]), self.model_uncertainty, self.tracking_error,
                tuple(float(v) for v in self.state_radii), self.domain_margin, self.measurement_tightening,
                self.constraint_form)

    @property
    def robust(self) -> bool:
        """Whether the rows allow for model or measurement error (the tightened rows)."""
        return bool(np.any(self.state_radii > 0) or not self.model_uncertainty.is_zero or self.domain_margin > 0
                    or self.constraint_form != "paper")

    def backup_command(self, states: np.ndarray, rows: Rows) -> np.ndarray:
        """The paper's viable law of the most critical row (the largest barrier value), Section 5.3:
        for j = 1, 2 and the domain, turn to centre the target and surge toward the goal circle (25);
        for j = 3, 4, hold the heading and surge by (17a). Clipped to the command bounds."""
        s = np.asarray(states, dtype=float)
        j = np.argmax(rows.barrier, axis=1) + 1
        u, r = viable_command(j, s[:, :3], self.task)
        return np.clip(np.stack([u, r], axis=-1), self.command_low, self.command_high)


def _sway_interval(vehicle: VehicleParams, uncertainty: ModelUncertainty):
    """Bounds of the plants' ``m11 / m22`` and ``Y / m22`` ratios of (27e) over the declared set."""
    ranges = uncertainty.ranges(vehicle)
    (m11_lo, m11_hi), (m22_lo, m22_hi) = ranges["m11"], ranges["m22"]
    ratio = (m11_lo / m22_hi, m11_hi / m22_lo)
    # Y_v, Y_vv <= 0: Y / m22 is most negative at the largest |Y| and the smallest m22
    y_v = (ranges["Y_v"][0] / m22_lo, ranges["Y_v"][1] / m22_hi)
    y_vv = (ranges["Y_vv"][0] / m22_lo, ranges["Y_vv"][1] / m22_hi)
    return ratio, y_v, y_vv


def _make_row_kernel(vehicle: VehicleParams, sensor: SensorParams, J: int, tau: float, gamma: float, k_u: float,
                     k_r: float, dx: float, dy: float, delta_max: float, sampled_data_margin: float,
                     sampled_data_scale: float, u_max: float, r_max: float, uncertainty: ModelUncertainty,
                     tracking_error: tuple[float, float], state_radii: tuple, domain_margin: float,
                     measurement_tightening: str, constraint_form: str, ops):
    """``row(c, G_x, G_y, g_r, h_xpsi, h_psipsi, cos, sin, u, v, r, v_dot, v_dot_rad) -> (A_u, A_r, b, h)``, the
    row of one constraint (floats, or arrays that broadcast), and ``sway(u, v, r) -> (v_r', radius)``: (27e)
    at the middle of the declared plants and its half-range over them.

    ``(dx, dy)`` is a known current (zero otherwise) and ``delta_max`` the bound of an unknown one (zero
    for a known one), so one formula covers still water, a known and an unknown current.
    ``tracking_error = (E_u, E_r)`` bounds ``|u - u_ref|``, ``|r - r_ref|``: the rows are written on the
    autopilot's reference velocities (which follow the first-order model exactly) and allow for the true
    ones being off by that much (see :class:`MarineConstraintModel`).
    """
    hypot, maximum = ops.hypot, ops.maximum
    plain = tau == 0.0
    E_u, E_r = tracking_error
    tracked = E_u > 0.0 or E_r > 0.0
    (q_lo, q_hi), (yv_lo, yv_hi), (yvv_lo, yvv_hi) = _sway_interval(vehicle, uncertainty)

    def sway(u, v, r):
        # (27e) over the plants: -(m11/m22) u r + (Y_v/m22) v + (Y_vv/m22) |v| v, each term an interval
        ur, av = u * r, abs(v) * v
        t1_a, t1_b = -q_lo * ur, -q_hi * ur
        t2_a, t2_b = yv_lo * v, yv_hi * v
        t3_a, t3_b = yvv_lo * av, yvv_hi * av
        hi = maximum(t1_a, t1_b) + maximum(t2_a, t2_b) + maximum(t3_a, t3_b)
        lo = -(maximum(-t1_a, -t1_b) + maximum(-t2_a, -t2_b) + maximum(-t3_a, -t3_b))
        return 0.5 * (lo + hi), 0.5 * (hi - lo)

    def row(c, G_x, G_y, g_r, h_xpsi, h_ypsi, h_psipsi, cos, sin, u, v, r, v_dot, v_dot_rad):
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
            q_y = u * sin + v * cos
            Hq_x = h_xpsi * r  # (H q)_x, (H q)_y: the xy-block of H is zero (c affine in x and in y)
            Hq_y = h_ypsi * r
            Hq_psi = h_xpsi * q_x + h_ypsi * q_y + h_psipsi * r
            qHq = 2.0 * (h_xpsi * q_x + h_ypsi * q_y) * r + h_psipsi * r * r
            # grad c . q' with q' = R (u' - r v, v' + r u, r') and the autopilot's u', r' (command terms apart)
            gq = g_u * (-k_u * u - r * v) + g_v * (v_dot + r * u) + g_r * (-k_r * r)
            n_x = G_x / maximum(g_norm, 1e-12)  # G = 0 where g_norm = 0 (the domain row)
            n_y = G_y / maximum(g_norm, 1e-12)
            # 2 delta . (H q)_xy for a known current (delta^T H_xy,xy delta is zero); for an unknown one the
            # worst cases of delta . (H q)_xy and of tau delta_max d||grad_xy c||/dt
            cur_h = 2.0 * (Hq_x * dx + Hq_y * dy) + delta_max * (hypot(Hq_x, Hq_y) + n_x * Hq_x + n_y * Hq_y)
            h = c + tau * (c_dot0 + cur_c)
            A_u, A_r = tau * (g_u * k_u), tau * (g_r * k_r)
            # the plants' sway acceleration (27e) by its worst case
            drift = c_dot0 + cur_c + tau * (qHq + gq + cur_h + abs(g_v) * v_dot_rad)
            if tracked:
                # the true velocities are within (E_u, E_r) of the reference ones: c' <= c'_ref + M, M =
                # |g_u| E_u + |g_r| E_r, so the barrier is h = c + tau (c'_ref + M); its derivative gains M
                # (c' - c'_ref), the mismatch of eta' in the Hessian terms and of psi' in the rotation,
                # and tau |M'| (|g_u|', |g_r|' along the motion)
                M = abs(g_u) * E_u + abs(g_r) * E_r
                psi_rate = abs(r) + E_r
                g_u_rate = (abs(h_xpsi * cos + h_ypsi * sin) + abs(g_v)) * psi_rate
                g_r_rate = (abs(h_xpsi) * (abs(q_x) + E_u + delta_max + abs(dx))
                            + abs(h_ypsi) * (abs(q_y) + E_u + delta_max + abs(dy)) + abs(h_psipsi) * psi_rate)
                mismatch = (E_u * abs(cos * Hq_x + sin * Hq_y) + E_r * abs(Hq_psi)
                            + E_r * (abs(g_u * v) + abs(g_v * u)) + g_u_rate * E_u + g_r_rate * E_r)
                h = h + tau * M
                drift = drift + M + tau * mismatch
        b = -gamma * h - drift - sampled_data_margin - sampled_data_scale * hypot(A_u * u_max, A_r * r_max)
        return A_u, A_r, b, h

    return ops.jit(row), ops.jit(sway)


@lru_cache(maxsize=64)
def _row_loop(key: tuple, compiled: bool):
    """The loop of :meth:`MarineConstraintModel.rows` over the states, numba-compiled (``compiled``) or the same
    code in Python (the scalar namespace of :mod:`viable_marine_env.kernel_ops`, ``VIABLE_MARINE_JIT=0``).

    With a measurement or tracking error (``state_radii > 0``) every row is tightened by how much it can
    change over the box of states around the estimate: for each component ``k`` of the state, the row is
    evaluated at ``s +- radius_k e_k`` and the worst growth of ``A w - b`` over the command box, ``|dA_u|
    u_max + |dA_r| r_max - db``, is added up over the components (first order in the radii, with the
    curvature along each axis; the Monte-Carlo campaigns check the rest). With the paper's forms the perturbed
    headings are kept inside the domain, off the poles of tan (the bounded forms have none). The domain row's value is raised by ``domain_margin``'s
    worth (see :class:`MarineConstraintModel`).
    """
    ops = kernel_ops.compiled_scalar_ops() if compiled else kernel_ops.SCALAR
    vehicle, sensor, J = key[0], key[1], key[2]
    u_max, r_max = key[12], key[13]
    radii = np.array(key[16], dtype=np.float64)
    domain_margin = key[17]
    whole_row = key[18] == "row"
    gamma, tau = key[4], key[3]
    # with the barrier tightening the tracking error enters through the box of reference velocities around
    # the estimate (state_radii): that shifts each barrier by ~tau (|g_u| E_u + |g_r| E_r), the inflation of
    # the safe set an input-to-state-safe barrier shows under a disturbance of that size (Kolathaya & Ames,
    # L-CSS 2019), compensated; the whole-row tightening bounds the derivative terms pointwise instead
    row_key = key if key[18] == "row" else key[:15] + ((0.0, 0.0),) + key[16:]
    row, sway = _make_row_kernel(*row_key, ops=ops)
    bounded = key[19] == "bounded"
    if bounded:
        derivatives = make_bounded_derivative_kernel(sensor, ops)
    else:
        paper = make_derivative_kernel(sensor, ops)

        def derivatives(x, y, psi):  # the paper's forms: affine in y with a constant coefficient
            c, d = paper(x, y, psi)
            return c, ((d[0][0], d[0][1], d[0][2], d[0][3], 0.0, d[0][4]), (d[1][0], d[1][1], d[1][2], d[1][3], 0.0,
                                                                              d[1][4]),
                       (d[2][0], d[2][1], d[2][2], d[2][3], 0.0, d[2][4]), (d[3][0], d[3][1], d[3][2], d[3][3], 0.0,
                                                                            d[3][4]),
                       (d[4][0], d[4][1], d[4][2], d[4][3], 0.0, d[4][4]))

        derivatives = ops.jit(derivatives)
    sincos = ops.sincos
    psi_max = sensor.psi_max
    psi_edge = psi_max - 1e-6
    # c5 + offset <= 0  <=>  |psi| <= psi_max - domain_margin
    c5_offset = (psi_max ** 2 - (psi_max - domain_margin) ** 2) / (2.0 * psi_max)
    perturbed = bool(np.any(radii > 0))

    @ops.jit
    def rows_at(x, y, psi, u, v, r, out):
        """The J rows at one state: ``out[j] = (A_u, A_r, b, h, c)``; returns the constraints' derivatives."""
        c, d = derivatives(x, y, psi)
        sin, cos = sincos(psi)
        v_dot, v_rad = sway(u, v, r)
        for j in range(J):
            g = d[j]
            c_j = c[j] + (c5_offset if j == 4 else 0.0)
            A_u, A_r, b_j, h_j = row(c_j, g[0], g[1], g[2], g[3], g[4], g[5], cos, sin, u, v, r, v_dot, v_rad)
            out[j, 0], out[j, 1], out[j, 2], out[j, 3], out[j, 4] = A_u, A_r, b_j, h_j, c[j]
        return d, sin, cos

    def rows(S, A, b, values, barrier):
        # one loop, every evaluation in scalars: a call per state with array arguments (the earlier helper) cost
        # as much as the rows themselves
        n = S.shape[0]
        tight = np.zeros(J)
        worst = np.zeros(J)
        here_and_probe = np.empty((2, J, 5))
        here, probe = here_and_probe[0], here_and_probe[1]
        for i in range(n):
            x, y, psi, u, v, r = S[i, 0], S[i, 1], S[i, 2], S[i, 3], S[i, 4], S[i, 5]
            d, sin, cos = rows_at(x, y, psi, u, v, r, here)
            for j in range(J):
                A[i, j, 0], A[i, j, 1], b[i, j] = here[j, 0], here[j, 1], here[j, 2]
                values[i, j], barrier[i, j] = here[j, 4], here[j, 3]
            if not perturbed:
                continue
            for j in range(J):
                tight[j] = 0.0
            # the barrier h = c + tau c' is linear in the velocities: their share of the tightening is exact
            if not whole_row and tau > 0.0:
                for j in range(J):
                    G_x, G_y, g_r = d[j][0], d[j][1], d[j][2]
                    tight[j] += tau * (abs(G_x * cos + G_y * sin) * radii[3] + abs(-G_x * sin + G_y * cos) * radii[4]
                                       + abs(g_r) * radii[5])
            for k in range(6 if whole_row else 3):
                if radii[k] == 0.0:
                    continue
                for j in range(J):
                    worst[j] = 0.0
                for sign in (-1.0, 1.0):
                    step = sign * radii[k]
                    x_p = x + step if k == 0 else x
                    y_p = y + step if k == 1 else y
                    psi_p = psi + step if k == 2 else psi
                    u_p = u + step if k == 3 else u
                    v_p = v + step if k == 4 else v
                    r_p = r + step if k == 5 else r
                    if k == 2 and not bounded:  # the paper's forms: stay off the poles, where the truth is not
                        psi_p = min(max(psi_p, -psi_edge), psi_edge)
                    rows_at(x_p, y_p, psi_p, u_p, v_p, r_p, probe)
                    for j in range(J):
                        if whole_row:
                            growth = (abs(probe[j, 0] - A[i, j, 0]) * u_max + abs(probe[j, 1] - A[i, j, 1]) * r_max
                                      - (probe[j, 2] - b[i, j]))
                        else:
                            growth = probe[j, 3] - barrier[i, j]
                        if growth > worst[j]:
                            worst[j] = growth
                for j in range(J):
                    tight[j] += worst[j]
            for j in range(J):
                if whole_row:
                    b[i, j] -= tight[j]
                else:
                    b[i, j] -= gamma * tight[j]
                    barrier[i, j] += tight[j]

    return ops.jit(rows)

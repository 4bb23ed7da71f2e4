"""Vehicle dynamics, eq. (27) (eq. (13) when there is no current), and fixed-step RK4.

State ``s = [x, y, psi, u_r, v_r, r]``: pose in the global frame G centred on the target, velocities
relative to the water in the body frame B. Generalised forces ``tau = [tau_u, tau_r]``. The current
is irrotational, of speed ``V_c`` and direction ``beta_c`` in G, and enters the kinematics only
(27a)-(27b); it is held constant over an integration step.

Every function takes one state ``(6,)`` or a batch ``(N, 6)`` and returns the same shape.
"""

from __future__ import annotations

from functools import lru_cache
from typing import Callable

import numpy as np

from . import kernel_ops
from .params import VehicleParams

__all__ = ["state_derivative", "rk4_step", "kinetic_energy", "current_velocity", "make_derivative", "make_rk4",
           "make_plant_rates", "make_plant_derivative", "make_plant_rk4"]

Derivative = Callable[..., tuple]


def make_plant_rates(ops=kernel_ops.ARRAY, still_water: bool = False) -> Derivative:
    """Build ``rates(sin_psi, cos_psi, u, v, r, tau_u, tau_r, cx, cy, m11, m22, m33, X_u, X_uu, Y_v, Y_vv, N_r,
    N_rr)``: eq. (27) with the heading given by its sine and cosine (the integrator turns them from stage to
    stage, :func:`make_plant_rk4`), the vehicle's coefficients as arguments (a plant per vehicle in a batch).

    ``(cx, cy) = V_c (cos beta_c, sin beta_c)`` is the current's velocity in G. The Coriolis terms
    ``+m22 v r``, ``-m11 u r`` and ``(m11 - m22) u v`` exchange kinetic energy and create none.
    ``still_water=True`` builds eq. (13) (the current is ignored).
    """

    def rates(s, c, u, v, r, tau_u, tau_r, cx, cy, m11, m22, m33, X_u, X_uu, Y_v, Y_vv, N_r, N_rr):
        return (
            u * c - v * s + cx,  # (27a)
            u * s + v * c + cy,  # (27b)
            r,  # (27c)
            (m22 * v * r + X_u * u + X_uu * abs(u) * u + tau_u) * (1.0 / m11),  # (27d)
            (-m11 * u * r + Y_v * v + Y_vv * abs(v) * v) * (1.0 / m22),  # (27e)
            ((m11 - m22) * u * v + N_r * r + N_rr * abs(r) * r + tau_r) * (1.0 / m33),  # (27f)
        )

    rates = ops.jit(rates)

    def rates_still_water(s, c, u, v, r, tau_u, tau_r, cx, cy, m11, m22, m33, X_u, X_uu, Y_v, Y_vv, N_r, N_rr):
        # eq. (13): (27) without the current (numba folds the zeros away)
        return rates(s, c, u, v, r, tau_u, tau_r, 0.0, 0.0, m11, m22, m33, X_u, X_uu, Y_v, Y_vv, N_r, N_rr)

    return ops.jit(rates_still_water) if still_water else rates


def make_plant_derivative(ops=kernel_ops.ARRAY, still_water: bool = False) -> Derivative:
    """Build ``f(x, y, psi, u, v, r, tau_u, tau_r, cx, cy, m11, m22, m33, X_u, X_uu, Y_v, Y_vv, N_r, N_rr)``,
    eq. (27) with the vehicle's coefficients as arguments (:func:`make_plant_rates` at ``sin psi, cos psi``).
    """
    rates, sincos = make_plant_rates(ops, still_water), ops.sincos

    def derivative(x, y, psi, u, v, r, tau_u, tau_r, cx, cy, m11, m22, m33, X_u, X_uu, Y_v, Y_vv, N_r, N_rr):
        s, c = sincos(psi)
        return rates(s, c, u, v, r, tau_u, tau_r, cx, cy, m11, m22, m33, X_u, X_uu, Y_v, Y_vv, N_r, N_rr)

    return ops.jit(derivative)


def make_derivative(params: VehicleParams, ops=kernel_ops.ARRAY, still_water: bool = False) -> Derivative:
    """Build ``f(x, y, psi, u, v, r, tau_u, tau_r, cx, cy) -> (x', y', psi', u', v', r')``, eq. (27), for one
    fixed vehicle (see :func:`make_plant_derivative`)."""
    plant = make_plant_derivative(ops, still_water)
    coefficients = tuple(float(getattr(params, name)) for name in
                         ("m11", "m22", "m33", "X_u", "X_uu", "Y_v", "Y_vv", "N_r", "N_rr"))
    m11, m22, m33, X_u, X_uu, Y_v, Y_vv, N_r, N_rr = coefficients

    def derivative(x, y, psi, u, v, r, tau_u, tau_r, cx, cy):
        return plant(x, y, psi, u, v, r, tau_u, tau_r, cx, cy, m11, m22, m33, X_u, X_uu, Y_v, Y_vv, N_r, N_rr)

    return ops.jit(derivative)


def make_plant_rk4(ops=kernel_ops.ARRAY, still_water: bool = False, turned: bool = False) -> Callable[..., tuple]:
    """Build ``rk4(x, y, psi, u, v, r, tau_u, tau_r, cx, cy, h, m11, m22, m33, X_u, X_uu, Y_v, Y_vv, N_r,
    N_rr)``: one classical RK4 step of length ``h`` of eq. (27), ``tau`` and the current held.

    The stages' headings ``psi + d`` are not passed to sin and cos: their sine and cosine are those of
    ``psi`` turned by ``d`` (the angle addition formulas, ``d = h r / 2`` is a few mrad, whose sine and
    cosine a short series gives exactly to rounding): one sin/cos pair per step instead of four, most of
    the cost of a step. With ``turned=True`` the step takes ``sin psi, cos psi`` too (after ``r``): the
    caller has them from the previous step's end state (the constraints are checked there).
    """
    rates, sincos, turn = make_plant_rates(ops, still_water), ops.sincos, ops.turn

    def rk4_turned(x, y, psi, u, v, r, s, c, tau_u, tau_r, cx, cy, h, m11, m22, m33, X_u, X_uu, Y_v, Y_vv, N_r,
                   N_rr):
        h2 = 0.5 * h
        ax, ay, ap, au, av, ar = rates(s, c, u, v, r, tau_u, tau_r, cx, cy, m11, m22, m33, X_u, X_uu, Y_v, Y_vv,
                                       N_r, N_rr)
        s_k, c_k = turn(s, c, h2 * ap)
        bx, by, bp, bu, bv, br = rates(s_k, c_k, u + h2 * au, v + h2 * av, r + h2 * ar,
                                       tau_u, tau_r, cx, cy, m11, m22, m33, X_u, X_uu, Y_v, Y_vv, N_r, N_rr)
        s_k, c_k = turn(s, c, h2 * bp)
        cx_, cy_, cp, cu, cv, cr = rates(s_k, c_k, u + h2 * bu, v + h2 * bv, r + h2 * br,
                                         tau_u, tau_r, cx, cy, m11, m22, m33, X_u, X_uu, Y_v, Y_vv, N_r, N_rr)
        s_k, c_k = turn(s, c, h * cp)
        dx, dy, dp, du, dv, dr = rates(s_k, c_k, u + h * cu, v + h * cv, r + h * cr,
                                       tau_u, tau_r, cx, cy, m11, m22, m33, X_u, X_uu, Y_v, Y_vv, N_r, N_rr)
        h6 = h / 6.0
        return (
            x + h6 * (ax + 2.0 * (bx + cx_) + dx),
            y + h6 * (ay + 2.0 * (by + cy_) + dy),
            psi + h6 * (ap + 2.0 * (bp + cp) + dp),
            u + h6 * (au + 2.0 * (bu + cu) + du),
            v + h6 * (av + 2.0 * (bv + cv) + dv),
            r + h6 * (ar + 2.0 * (br + cr) + dr),
        )

    rk4_turned = ops.jit(rk4_turned)
    if turned:
        return rk4_turned

    def rk4(x, y, psi, u, v, r, tau_u, tau_r, cx, cy, h, m11, m22, m33, X_u, X_uu, Y_v, Y_vv, N_r, N_rr):
        s, c = sincos(psi)
        return rk4_turned(x, y, psi, u, v, r, s, c, tau_u, tau_r, cx, cy, h, m11, m22, m33, X_u, X_uu, Y_v, Y_vv,
                          N_r, N_rr)

    return ops.jit(rk4)


def make_rk4(params: VehicleParams, ops=kernel_ops.ARRAY, still_water: bool = False) -> Callable[..., tuple]:
    """Build one classical RK4 step of length ``h`` of eq. (27) with ``tau`` and the current held, for one
    fixed vehicle: ``rk4(x, y, psi, u, v, r, tau_u, tau_r, cx, cy, h)``."""
    rk4_plant = make_plant_rk4(ops, still_water)
    m11, m22, m33, X_u, X_uu, Y_v, Y_vv, N_r, N_rr = (float(getattr(params, name)) for name in
                                                      ("m11", "m22", "m33", "X_u", "X_uu", "Y_v", "Y_vv", "N_r",
                                                       "N_rr"))

    def rk4(x, y, psi, u, v, r, tau_u, tau_r, cx, cy, h):
        return rk4_plant(x, y, psi, u, v, r, tau_u, tau_r, cx, cy, h, m11, m22, m33, X_u, X_uu, Y_v, Y_vv, N_r, N_rr)

    return ops.jit(rk4)


@lru_cache(maxsize=32)
def _array_kernels(params: VehicleParams) -> tuple[Derivative, Callable[..., tuple]]:
    return make_derivative(params), make_rk4(params)


def current_velocity(current, n: int | None = None) -> tuple:
    """Velocity ``(cx, cy)`` in G of a current given as ``None`` or ``(V_c, beta_c)``.

    ``V_c`` and ``beta_c`` may be scalars or arrays of shape (N,).
    """
    if current is None:
        return 0.0, 0.0
    speed, direction = current
    speed = np.asarray(speed, dtype=float)
    direction = np.asarray(direction, dtype=float)
    if not (np.all(np.isfinite(speed)) and np.all(np.isfinite(direction))):
        raise ValueError(f"current={current!r} is not allowed: V_c and beta_c must be finite")
    if np.any(speed < 0):
        raise ValueError(f"current={current!r} is not allowed: the speed V_c must be >= 0 m/s")
    return speed * np.cos(direction), speed * np.sin(direction)


def _as_batch(state, tau):
    state = np.asarray(state, dtype=float)
    tau = np.asarray(tau, dtype=float)
    if state.shape[-1:] != (6,) or state.ndim > 2:
        raise ValueError(f"state must have shape (6,) or (N, 6), got {state.shape}")
    if tau.shape[-1:] != (2,) or tau.ndim > 2:
        raise ValueError(f"tau must have shape (2,) or (N, 2), got {tau.shape}")
    return state, tau


def state_derivative(state, tau, params: VehicleParams = VehicleParams(), current=None) -> np.ndarray:
    """Time derivative of the state, eq. (27) ((13) when ``current`` is None).

    :param state: ``[x, y, psi, u_r, v_r, r]``, shape (6,) or (N, 6)
    :param tau: ``[tau_u, tau_r]`` in N and N m, shape (2,) or (N, 2)
    :param params: the vehicle
    :param current: ``None`` or ``(V_c, beta_c)`` (scalars or arrays of shape (N,))
    :return: the derivative, with the shape of ``state``
    """
    state, tau = _as_batch(state, tau)
    f, _ = _array_kernels(params)
    cx, cy = current_velocity(current)
    out = f(*np.moveaxis(state, -1, 0), tau[..., 0], tau[..., 1], cx, cy)
    return np.stack(np.broadcast_arrays(*out), axis=-1)


def rk4_step(state, tau, dt: float, params: VehicleParams = VehicleParams(), current=None,
             substeps: int = 1) -> np.ndarray:
    """Integrate eq. (27) over ``dt`` with ``tau`` and the current held, by ``substeps`` RK4 steps.

    :param state: shape (6,) or (N, 6)
    :param tau: shape (2,) or (N, 2), held over the step (zero-order hold)
    :param dt: length of the step [s], > 0
    :param params: the vehicle
    :param current: ``None`` or ``(V_c, beta_c)``
    :param substeps: number of RK4 steps, >= 1
    :return: the state after ``dt``, with the shape of ``state``
    """
    if not dt > 0:
        raise ValueError(f"dt={dt!r} is not allowed: dt must be > 0 s")
    if int(substeps) != substeps or substeps < 1:
        raise ValueError(f"substeps={substeps!r} is not allowed: substeps must be an integer >= 1")
    state, tau = _as_batch(state, tau)
    _, rk4 = _array_kernels(params)
    cx, cy = current_velocity(current)
    h = dt / substeps
    s = tuple(np.moveaxis(state, -1, 0))
    for _ in range(int(substeps)):
        s = rk4(*s, tau[..., 0], tau[..., 1], cx, cy, h)
    return np.stack(np.broadcast_arrays(*s), axis=-1)


def kinetic_energy(state, params: VehicleParams = VehicleParams()) -> np.ndarray:
    """Kinetic energy ``(m11 u^2 + m22 v^2 + m33 r^2) / 2`` of the relative motion [J]."""
    state = np.asarray(state, dtype=float)
    u, v, r = state[..., 3], state[..., 4], state[..., 5]
    return 0.5 * (params.m11 * u * u + params.m22 * v * v + params.m33 * r * r)

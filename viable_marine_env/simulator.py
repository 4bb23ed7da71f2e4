"""One control period of the pipeline, fused: autopilot -> allocation + saturation -> RK4 of (27).

The command is held over the control period ``dt``, which is split into ``substeps`` RK4 steps.
With ``action_type="velocity"`` the velocity autopilot (:mod:`autopilot`) runs as an inner loop at
the integration rate ``dt / substeps`` (thrust held within a substep), as a real autopilot runs
faster than the policy above it. With ``action_type="thrust"`` the two thruster forces are held
over the whole period (the user's controller is the inner loop); a force at ``f_max`` (an action of
magnitude 1, after the env's clipping) is reported as saturated.

The same kernel runs on floats (single env) and on numpy arrays of N vehicles (vector env).
"""

from __future__ import annotations

import math
from functools import lru_cache
from typing import Callable

import numpy as np

from . import kernel_ops
from .autopilot import AUTOPILOTS, DEFAULT_TRACKING_GAINS, make_autopilot, make_robust_autopilot
from .dynamics import make_plant_rk4
from .params import SensorParams, VehicleParams
from .thrusters import make_allocation, make_plant_thrust
from .viability import make_constraint_kernel

__all__ = ["make_step_kernel", "ACTION_TYPES", "AUTOPILOT_STATE_SIZE", "tracking_error_bound", "sure_drag_fractions"]

ACTION_TYPES = ("velocity", "thrust")
#: the autopilot's own state: u_ref, r_ref and the two integrals of the tracking errors
AUTOPILOT_STATE_SIZE = 4


def make_step_kernel(vehicle: VehicleParams, sensor: SensorParams, *, dt: float, substeps: int,
                     action_type: str, u_max: float, r_max: float, k_u: float, k_r: float,
                     check_substeps: bool, still_water: bool = False, autopilot: str = "robust",
                     sure_drag: tuple[float, ...] = (1.0, 1.0, 1.0, 1.0),
                     tracking_gains: tuple[float, float] = DEFAULT_TRACKING_GAINS,
                     ops=kernel_ops.ARRAY) -> Callable[..., tuple]:
    """Build one control period of the pipeline::

        step(x, y, psi, u, v, r, a0, a1, cx, cy, u_ref, r_ref, i_u, i_r, n_u, n_v, n_r,
             m11, m22, m33, X_u, X_uu, Y_v, Y_vv, N_r, N_rr, l, f_max, e_p, e_st)
            -> (state6, autopilot4, f_p, f_st, saturated, worst_c)

    ``(a0, a1)`` is the normalised action in [-1, 1]: the commanded ``(u_r/u_max, r/r_max)`` or the
    thruster forces ``(F_p/f_max, F_st/f_max)``. ``(u_ref, r_ref, i_u, i_r)`` is the autopilot's state
    (the robust design's reference model and integrals; unused by the others), ``(n_u, n_v, n_r)`` the
    error of the velocity estimate the autopilot reads during the period, and the last 13 arguments the
    simulated vehicle (the *plant*, :func:`~viable_marine_env.uncertainty.plant_vector`): the autopilot
    knows ``vehicle`` only. ``worst_c`` is ``max_j c_j`` over the end states of the substeps
    (``check_substeps=True``) or of the period only. ``still_water=True`` drops the current from the
    kinematics (eq. (13)), for envs without one.
    """
    if action_type not in ACTION_TYPES:
        raise ValueError(f"action_type={action_type!r} is not known: choose one of {ACTION_TYPES}")
    if autopilot not in AUTOPILOTS:
        raise ValueError(f"autopilot={autopilot!r} is not known: choose one of {AUTOPILOTS}")
    rk4 = make_plant_rk4(ops, still_water, turned=True)
    sincos, turn = ops.sincos, ops.turn
    allocate = make_allocation(vehicle, ops)
    plant_thrust = make_plant_thrust(ops)
    h = dt / substeps
    robust = autopilot == "robust"
    if robust:
        control = make_robust_autopilot(vehicle, tuple(sure_drag), k_u, k_r, tuple(tracking_gains), h, ops)
    else:
        linear = make_autopilot(vehicle, k_u, k_r, ops)

        def control(u, v, r, u_ref, r_ref, i_u, i_r, u_cmd, r_cmd):
            tau_u, tau_r = linear(u, v, r, u_cmd, r_cmd)
            return tau_u, tau_r, u_ref, r_ref, i_u, i_r

        control = ops.jit(control)
    constraint_values = make_constraint_kernel(sensor, ops, turned=True)
    maximum = ops.maximum
    f_max_model = vehicle.f_max
    n_sub = int(substeps)

    @ops.jit
    def worst(x, y, psi, s, c):
        c1, c2, c3, c4, c5 = constraint_values(x, y, psi, s, c)
        return maximum(maximum(maximum(c1, c2), maximum(c3, c4)), c5)

    velocity = action_type == "velocity"  # a constant of the compiled step: the other branch is not compiled

    def step(x, y, psi, u, v, r, a0, a1, cx, cy, u_ref, r_ref, i_u, i_r, n_u, n_v, n_r,
             m11, m22, m33, X_u, X_uu, Y_v, Y_vv, N_r, N_rr, l, f_max, e_p, e_st):
        u_cmd, r_cmd = a0 * u_max, a1 * r_max
        if velocity:  # the autopilot sets the forces at each integration step
            f_p = f_st = tau_u = tau_r = 0.0
        else:  # the thrust action, held over the period
            f_p, f_st = a0 * f_max_model, a1 * f_max_model
            tau_u, tau_r = plant_thrust(f_p, f_st, l, f_max, e_p, e_st)
        saturated = False
        worst_c = -math.inf
        s, c = sincos(psi)  # then turned with the heading: for K and for the next integration step
        for _ in range(n_sub):
            if velocity:  # the autopilot's period is the integration step's
                tau_u, tau_r, u_ref, r_ref, i_u, i_r = control(u + n_u, v + n_v, r + n_r, u_ref, r_ref, i_u, i_r,
                                                              u_cmd, r_cmd)
                f_p, f_st, _, _, sat = allocate(tau_u, tau_r)
                saturated = saturated | sat
                tau_u, tau_r = plant_thrust(f_p, f_st, l, f_max, e_p, e_st)
            x, y, psi_next, u, v, r = rk4(x, y, psi, u, v, r, s, c, tau_u, tau_r, cx, cy, h, m11, m22, m33, X_u,
                                          X_uu, Y_v, Y_vv, N_r, N_rr)
            s, c = turn(s, c, psi_next - psi)
            psi = psi_next
            if check_substeps:
                worst_c = maximum(worst_c, worst(x, y, psi, s, c))
        if not check_substeps:
            worst_c = worst(x, y, psi, s, c)
        if not velocity:
            saturated = (abs(a0) >= 1.0) | (abs(a1) >= 1.0)  # a thruster held at f_max
        return (x, y, psi, u, v, r), (u_ref, r_ref, i_u, i_r), f_p, f_st, saturated, worst_c

    return ops.jit(step)


@lru_cache(maxsize=64)
def tracking_error_bound(vehicle: VehicleParams, uncertainty, measurement_error, *, dt: float, substeps: int,
                         k_u: float, k_r: float, u_max: float, r_max: float,
                         tracking_gains: tuple[float, float] = DEFAULT_TRACKING_GAINS, seconds: float = 12.0,
                         sequences: int = 24, seed: int = 0, safety_factor: float = 1.5) -> tuple[float, float]:
    """The robust autopilot's tracking-error bound ``(E_u, E_r)``: ``|u - u_ref| <= E_u``, ``|r - r_ref| <= E_r``
    for every plant of ``uncertainty`` and every command in the box, with the velocity estimate off by up
    to ``measurement_error``.

    How it is obtained: the error obeys ``e' = -a(t) e + d(t)`` with ``a >= K min(efficiency m / m_plant)``
    and ``d`` the mismatch of the plant (drag beyond the sure part, Coriolis terms, thrust efficiency) and of
    the estimate; ``|d| / a`` would bound it, but the worst cases of the terms of ``d`` never meet (the drag
    peaks at the highest rates, the reference's slope when the rate is low), so that analytic bound is 3-4x
    loose. The bound is therefore the largest error over the vertices of the set (every inertia low/high x
    all drag low or high x the thrusters' efficiencies) under ``sequences`` bang-bang command sequences
    (random corners of the box held for random times) with the velocity estimate off by its bound (random
    signs each period), times ``safety_factor``. ``tests/test_autopilot.py`` checks it on random plants
    inside the set, other commands and seeds. Zero for an exact model and state.
    """
    from .uncertainty import plant_vector

    if uncertainty.is_zero and measurement_error.is_zero:
        return 0.0, 0.0
    step = make_step_kernel(vehicle, SensorParams(), dt=dt, substeps=substeps, action_type="velocity",
                            u_max=u_max, r_max=r_max, k_u=k_u, k_r=k_r, check_substeps=False, still_water=True,
                            autopilot="robust", sure_drag=sure_drag_fractions(uncertainty),
                            tracking_gains=tracking_gains)
    plants = np.array([plant_vector(p) for p in uncertainty.vertices(vehicle)])
    rng = np.random.default_rng(seed)
    n = len(plants) * sequences
    P = np.repeat(plants, sequences, axis=0).T
    S = np.zeros((6, n))
    S[0] = -1.0
    AP = np.zeros((4, n))
    steps = int(round(seconds / dt))
    a = np.zeros((2, n))
    bounds = measurement_error.bounds[3:] if measurement_error.bounded else 3.0 * measurement_error.bounds[3:]
    worst_u = worst_r = 0.0
    for k in range(steps):
        change = (k == 0) | (rng.random(n) < 0.1)
        corners = rng.choice([-1.0, 1.0], size=(2, n))
        inside = rng.uniform(-1.0, 1.0, (2, n))
        new = np.where(rng.random(n) < 0.7, corners, inside)
        a = np.where(change, new, a)
        noise = rng.choice([-1.0, 1.0], size=(3, n)) * bounds[:, None]
        state, AP, *_ = step(*S, a[0], a[1], 0.0, 0.0, *AP, *noise, *P)
        S = np.stack(state)
        AP = np.stack(AP)
        worst_u = max(worst_u, float(np.max(np.abs(S[3] - AP[0]))))
        worst_r = max(worst_r, float(np.max(np.abs(S[5] - AP[1]))))
    return safety_factor * worst_u, safety_factor * worst_r


def sure_drag_fractions(uncertainty) -> tuple[float, float, float, float]:
    """The fraction of the model's drag ``(X_u, X_uu, N_r, N_rr)`` every plant of ``uncertainty`` is sure to
    have, which the robust autopilot cancels: ``1 - damping`` of each coefficient (the thrusters'
    efficiency, at most 1, can only cancel less)."""
    return tuple(1.0 - uncertainty.bound(name) for name in ("X_u", "X_uu", "N_r", "N_rr"))

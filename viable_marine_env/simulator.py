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
from typing import Callable

from . import _ops
from .autopilot import make_autopilot
from .dynamics import make_rk4
from .params import SensorParams, VehicleParams
from .thrusters import make_allocation
from .viability import make_constraint_kernel

__all__ = ["make_step_kernel", "ACTION_TYPES"]

ACTION_TYPES = ("velocity", "thrust")


def make_step_kernel(vehicle: VehicleParams, sensor: SensorParams, *, dt: float, substeps: int,
                     action_type: str, u_max: float, r_max: float, k_u: float, k_r: float,
                     check_substeps: bool, still_water: bool = False, ops=_ops.ARRAY) -> Callable[..., tuple]:
    """Build ``step(x, y, psi, u, v, r, a0, a1, cx, cy) -> (state6, f_p, f_st, saturated, worst_c)``.

    ``(a0, a1)`` is the normalised action in [-1, 1]: the commanded ``(u_r/u_max, r/r_max)`` or the
    thruster forces ``(F_p/f_max, F_st/f_max)``. ``worst_c`` is ``max_j c_j`` over the end states of
    the substeps (``check_substeps=True``) or of the period only. ``still_water=True`` drops the
    current from the kinematics (eq. (13)), for envs without one.
    """
    if action_type not in ACTION_TYPES:
        raise ValueError(f"action_type={action_type!r} is not known: choose one of {ACTION_TYPES}")
    rk4 = make_rk4(vehicle, ops, still_water)
    allocate = make_allocation(vehicle, ops)
    autopilot = make_autopilot(vehicle, k_u, k_r, ops)
    constraint_values = make_constraint_kernel(sensor, ops)
    maximum = ops.maximum
    h = dt / substeps
    f_max, lever = vehicle.f_max, vehicle.l
    n_sub = int(substeps)

    @ops.jit
    def worst(x, y, psi):
        c1, c2, c3, c4, c5 = constraint_values(x, y, psi)
        return maximum(maximum(maximum(c1, c2), maximum(c3, c4)), c5)

    if action_type == "velocity":

        def step(x, y, psi, u, v, r, a0, a1, cx, cy):
            u_cmd, r_cmd = a0 * u_max, a1 * r_max
            saturated = False
            f_p = f_st = 0.0
            worst_c = -math.inf
            for _ in range(n_sub):
                tau_u, tau_r = autopilot(u, v, r, u_cmd, r_cmd)
                f_p, f_st, tau_u, tau_r, sat = allocate(tau_u, tau_r)
                saturated = saturated | sat
                x, y, psi, u, v, r = rk4(x, y, psi, u, v, r, tau_u, tau_r, cx, cy, h)
                if check_substeps:
                    worst_c = maximum(worst_c, worst(x, y, psi))
            if not check_substeps:
                worst_c = worst(x, y, psi)
            return (x, y, psi, u, v, r), f_p, f_st, saturated, worst_c

    else:

        def step(x, y, psi, u, v, r, a0, a1, cx, cy):
            f_p, f_st = a0 * f_max, a1 * f_max
            tau_u, tau_r = f_p + f_st, lever * (f_p - f_st)
            worst_c = -math.inf
            for _ in range(n_sub):
                x, y, psi, u, v, r = rk4(x, y, psi, u, v, r, tau_u, tau_r, cx, cy, h)
                if check_substeps:
                    worst_c = maximum(worst_c, worst(x, y, psi))
            if not check_substeps:
                worst_c = worst(x, y, psi)
            at_limit = (abs(a0) >= 1.0) | (abs(a1) >= 1.0)  # a thruster held at f_max
            return (x, y, psi, u, v, r), f_p, f_st, at_limit, worst_c

    return ops.jit(step)

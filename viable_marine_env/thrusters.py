"""Thrust allocation and saturation: generalised forces <-> the two thrusters (docs/model.md).

Port and starboard thrusters point forward, at a lever arm ``l`` each side of the centre line::

    tau_u = F_p + F_st,        tau_r = l (F_p - F_st),        F_p, F_st in [-f_max, f_max]

Saturation is applied to the forces (each thruster on its own), never silently to the model; the
callers report when it happens.
"""

from __future__ import annotations

from typing import Callable

import numpy as np

from . import kernel_ops
from .params import VehicleParams

__all__ = ["allocate_thrust", "saturate_thrust", "thrust_to_tau", "make_allocation", "make_plant_thrust"]


def make_allocation(params: VehicleParams, ops=kernel_ops.ARRAY) -> Callable[..., tuple]:
    """Build ``allocate(tau_u, tau_r) -> (F_p, F_st, tau_u_sat, tau_r_sat, saturated)``.

    The forces that realise ``tau`` exactly are clipped to ``[-f_max, f_max]``; the returned
    ``tau_*_sat`` are the generalised forces the clipped thrusters give.
    """
    clip = ops.clip
    l, f_max = params.l, params.f_max
    inv_l = 1.0 / l

    def allocate(tau_u, tau_r):
        f_p = 0.5 * (tau_u + tau_r * inv_l)
        f_st = 0.5 * (tau_u - tau_r * inv_l)
        saturated = (abs(f_p) > f_max) | (abs(f_st) > f_max)
        f_p, f_st = clip(f_p, -f_max, f_max), clip(f_st, -f_max, f_max)
        return f_p, f_st, f_p + f_st, l * (f_p - f_st), saturated

    return ops.jit(allocate)


def make_plant_thrust(ops=kernel_ops.ARRAY) -> Callable[..., tuple]:
    """Build ``thrust(F_p, F_st, l, f_max, e_p, e_st) -> (tau_u, tau_r)``: the generalised forces the plant's
    thrusters give for the commanded forces, each clipped to the plant's ``f_max`` and scaled by its
    efficiency (:class:`~viable_marine_env.uncertainty.ModelUncertainty`)."""
    clip = ops.clip

    def thrust(f_p, f_st, l, f_max, e_p, e_st):
        g_p = e_p * clip(f_p, -f_max, f_max)
        g_st = e_st * clip(f_st, -f_max, f_max)
        return g_p + g_st, l * (g_p - g_st)

    return ops.jit(thrust)


def allocate_thrust(tau, params: VehicleParams = VehicleParams()) -> np.ndarray:
    """Thruster forces ``[F_p, F_st]`` that give ``tau = [tau_u, tau_r]`` exactly (not saturated)."""
    tau = np.asarray(tau, dtype=float)
    f_p = 0.5 * (tau[..., 0] + tau[..., 1] / params.l)
    f_st = 0.5 * (tau[..., 0] - tau[..., 1] / params.l)
    return np.stack([f_p, f_st], axis=-1)


def saturate_thrust(forces, params: VehicleParams = VehicleParams()) -> tuple[np.ndarray, np.ndarray]:
    """Clip each thruster to ``[-f_max, f_max]``; return the forces and whether any was clipped."""
    forces = np.asarray(forces, dtype=float)
    saturated = np.any(np.abs(forces) > params.f_max, axis=-1)
    return np.clip(forces, -params.f_max, params.f_max), saturated


def thrust_to_tau(forces, params: VehicleParams = VehicleParams()) -> np.ndarray:
    """Generalised forces ``[tau_u, tau_r]`` of the thruster forces ``[F_p, F_st]``."""
    forces = np.asarray(forces, dtype=float)
    return np.stack([forces[..., 0] + forces[..., 1], params.l * (forces[..., 0] - forces[..., 1])], axis=-1)

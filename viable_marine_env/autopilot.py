"""Velocity autopilot: commanded (u_r, r) -> generalised forces, by feedback linearisation (18).

Eq. (18) (and (29) with a current) cancels the surge and yaw dynamics (13d), (13f)::

    tau_u = m11 alpha - m22 v r - X_u u - X_{u|u|} |u| u                 (18a)
    tau_r = m33 beta - (m11 - m22) u v - N_r r - N_{r|r|} |r| r          (18b)

so that ``u' = alpha`` and ``r' = beta``. (18b) is printed with ``(m11 - m22) u r``; the term that
cancels (13f) is ``(m11 - m22) u v`` (SPEC §3). The env's autopilot tracks a command held over a
control period with ``alpha = -k_u (u - u_cmd)``, ``beta = -k_r (r - r_cmd)``: while the thrusters
do not saturate, the velocities follow the first-order model ``u' = k_u (u_cmd - u)``,
``r' = k_r (r_cmd - r)`` that the safety filter uses (its "lag" model). The paper's own velocity
loop (19), with the feedforward of the virtual controls, is in :mod:`viable_marine_env.control`.
"""

from __future__ import annotations

from typing import Callable

import numpy as np

from . import _ops
from .params import VehicleParams

__all__ = ["feedback_linearization", "velocity_autopilot", "make_autopilot", "make_feedback_linearization"]


def make_feedback_linearization(params: VehicleParams, ops=_ops.ARRAY) -> Callable[..., tuple]:
    """Build ``linearize(u, v, r, alpha, beta) -> (tau_u, tau_r)``, eq. (18) (works on floats and arrays)."""
    m11, m22, m33 = params.m11, params.m22, params.m33
    X_u, X_uu, N_r, N_rr = params.X_u, params.X_uu, params.N_r, params.N_rr
    dm = m11 - m22

    def linearize(u, v, r, alpha, beta):
        tau_u = m11 * alpha - m22 * v * r - X_u * u - X_uu * abs(u) * u  # (18a)
        tau_r = m33 * beta - dm * u * v - N_r * r - N_rr * abs(r) * r  # (18b), corrected: (m11 - m22) u v
        return tau_u, tau_r

    return ops.jit(linearize)


def make_autopilot(params: VehicleParams, k_u: float, k_r: float, ops=_ops.ARRAY) -> Callable[..., tuple]:
    """Build ``autopilot(u, v, r, u_cmd, r_cmd) -> (tau_u, tau_r)``: (18) with first-order tracking."""
    if not (k_u > 0 and k_r > 0):
        raise ValueError(f"autopilot gains k_u={k_u!r}, k_r={k_r!r} are not allowed: both must be > 0 1/s")
    linearize = make_feedback_linearization(params, ops)

    def autopilot(u, v, r, u_cmd, r_cmd):
        return linearize(u, v, r, k_u * (u_cmd - u), k_r * (r_cmd - r))

    return ops.jit(autopilot)


def feedback_linearization(state, alpha, beta, params: VehicleParams = VehicleParams()) -> np.ndarray:
    """Generalised forces (18)/(29) that give the accelerations ``u' = alpha``, ``r' = beta``.

    :param state: ``[x, y, psi, u_r, v_r, r]``, shape (6,) or (N, 6)
    :param alpha: wanted surge acceleration, scalar or (N,)
    :param beta: wanted yaw acceleration, scalar or (N,)
    :return: ``[tau_u, tau_r]``, shape (2,) or (N, 2)
    """
    state = np.asarray(state, dtype=float)
    out = make_feedback_linearization(params)(state[..., 3], state[..., 4], state[..., 5], alpha, beta)
    return np.stack(np.broadcast_arrays(*out), axis=-1)


def velocity_autopilot(state, command, params: VehicleParams = VehicleParams(),
                       gains: tuple[float, float] = (2.0, 4.0)) -> np.ndarray:
    """The env's autopilot: (18) with ``alpha = -k_u (u - u_cmd)``, ``beta = -k_r (r - r_cmd)``.

    :param state: shape (6,) or (N, 6)
    :param command: commanded ``[u_r, r]``, shape (2,) or (N, 2)
    :param gains: ``(k_u, k_r)`` [1/s]
    :return: ``[tau_u, tau_r]`` before saturation
    """
    state = np.asarray(state, dtype=float)
    command = np.asarray(command, dtype=float)
    k_u, k_r = gains
    alpha = -k_u * (state[..., 3] - command[..., 0])
    beta = -k_r * (state[..., 5] - command[..., 1])
    return feedback_linearization(state, alpha, beta, params)

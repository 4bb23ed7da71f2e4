"""Velocity autopilots: commanded (u_r, r) -> generalised forces.

Two designs, both tracking the first-order model ``u' = k_u (u_cmd - u)``, ``r' = k_r (r_cmd - r)`` that the
safety filter's rows are written on:

- ``"robust"`` (the env's default, :func:`make_robust_autopilot`): a reference model plus feedback. The
  autopilot integrates the first-order model itself (``u_ref``, ``r_ref``) and makes the vehicle track it
  by feedforward of ``u_ref'``, a proportional-integral term on ``u_ref - u_hat`` (gains ``K``,
  ``K^2 / 4``: critically damped) and the cancellation of only the drag that every plant of the declared
  :class:`~viable_marine_env.uncertainty.ModelUncertainty` is sure to have (``(1 - damping)`` of the
  model's). Where the plant has more drag the rest damps it further; it can never have less: the yaw
  loop cannot run away (with the model's full drag cancelled, a plant with 20% less yaw damping has
  ``m33 r' = +0.2 (0.023 r + 0.45 |r| r) + ...``, which beats the feedback at high rates). The
  tracking error ``|u - u_ref|``, ``|r - r_ref|`` stays below the bound of
  :func:`viable_marine_env.simulator.tracking_error_bound`, which the filter uses. With no declared
  uncertainty and an exact state it reduces to (18) with first-order tracking.
- ``"feedback_linearization"``: the paper's (18) with ``alpha = -k_u (u - u_cmd)``, below: exact for the
  model, and unsafe for a plant with less damping.

The velocity autopilot of (18):

Eq. (18) (and (29) with a current) cancels the surge and yaw dynamics (13d), (13f)::

    tau_u = m11 alpha - m22 v r - X_u u - X_{u|u|} |u| u                 (18a)
    tau_r = m33 beta - (m11 - m22) u v - N_r r - N_{r|r|} |r| r          (18b)

so that ``u' = alpha`` and ``r' = beta``. (18b) is printed with ``(m11 - m22) u r``; the term that
cancels (13f) is ``(m11 - m22) u v`` (docs/model.md, misprints). The env's autopilot tracks a command held over a
control period with ``alpha = -k_u (u - u_cmd)``, ``beta = -k_r (r - r_cmd)``: while the thrusters
do not saturate, the velocities follow the first-order model ``u' = k_u (u_cmd - u)``,
``r' = k_r (r_cmd - r)`` that the safety filter uses (its "lag" model). The paper's own velocity
loop (19), with the feedforward of the virtual controls, is in :mod:`safety_filter.paper_laws`.
"""

from __future__ import annotations

import math
from typing import Callable

import numpy as np

from . import kernel_ops
from .params import VehicleParams

__all__ = ["feedback_linearization", "velocity_autopilot", "make_autopilot", "make_feedback_linearization",
           "make_robust_autopilot", "AUTOPILOTS", "DEFAULT_TRACKING_GAINS", "effective_tracking_gains"]

AUTOPILOTS = ("robust", "feedback_linearization")
#: feedback gains (K_u, K_r) of the robust autopilot [1/s]; the integral gains are K^2 / 4
DEFAULT_TRACKING_GAINS = (20.0, 80.0)
#: bounds of the integral terms [m/s^2, rad/s^2] (anti-windup while the thrusters saturate)
_INTEGRAL_LIMITS = (2.0, 20.0)


def make_feedback_linearization(params: VehicleParams, ops=kernel_ops.ARRAY) -> Callable[..., tuple]:
    """Build ``linearize(u, v, r, alpha, beta) -> (tau_u, tau_r)``, eq. (18) (works on floats and arrays)."""
    m11, m22, m33 = params.m11, params.m22, params.m33
    X_u, X_uu, N_r, N_rr = params.X_u, params.X_uu, params.N_r, params.N_rr
    dm = m11 - m22

    def linearize(u, v, r, alpha, beta):
        tau_u = m11 * alpha - m22 * v * r - X_u * u - X_uu * abs(u) * u  # (18a)
        tau_r = m33 * beta - dm * u * v - N_r * r - N_rr * abs(r) * r  # (18b), corrected: (m11 - m22) u v
        return tau_u, tau_r

    return ops.jit(linearize)


def make_autopilot(params: VehicleParams, k_u: float, k_r: float, ops=kernel_ops.ARRAY) -> Callable[..., tuple]:
    """Build ``autopilot(u, v, r, u_cmd, r_cmd) -> (tau_u, tau_r)``: (18) with first-order tracking."""
    if not (k_u > 0 and k_r > 0):
        raise ValueError(f"autopilot gains k_u={k_u!r}, k_r={k_r!r} are not allowed: both must be > 0 1/s")
    linearize = make_feedback_linearization(params, ops)

    def autopilot(u, v, r, u_cmd, r_cmd):
        return linearize(u, v, r, k_u * (u_cmd - u), k_r * (r_cmd - r))

    return ops.jit(autopilot)


def effective_tracking_gains(gains: tuple[float, float], h: float) -> tuple[float, float]:
    """The feedback gains used at the autopilot's period ``h``: at most ``0.8 / h`` (the sampled loop stays
    well damped for every plant of the set, whose effective gain is up to 1.25x the model's)."""
    return min(float(gains[0]), 0.8 / h), min(float(gains[1]), 0.8 / h)


def make_robust_autopilot(model: VehicleParams, sure_drag: tuple[float, ...], k_u: float, k_r: float,
                          gains: tuple[float, float], h: float, ops=kernel_ops.ARRAY) -> Callable[..., tuple]:
    """Build the robust autopilot, one period ``h`` of it:
    ``autopilot(u, v, r, u_ref, r_ref, i_u, i_r, u_cmd, r_cmd) -> (tau_u, tau_r, u_ref, r_ref, i_u, i_r)``.

    ``(u, v, r)`` are the estimated velocities, ``(u_ref, r_ref)`` the reference model's state and
    ``(i_u, i_r)`` the integrals of the tracking errors; it returns the forces to hold over ``h`` and the
    autopilot's state at its end. The reference follows ``u_ref' = k_u (u_cmd - u_ref)`` exactly over ``h``,
    the feedforward is its mean slope over ``h``.

    :param model: the vehicle the autopilot knows
    :param sure_drag: the fraction of each of the model's drag coefficients to cancel, ``(X_u, X_uu, N_r,
        N_rr)``: ``1 - damping`` of the declared uncertainty
    :param gains: ``(K_u, K_r)`` [1/s], see :func:`effective_tracking_gains`
    """
    if not (k_u > 0 and k_r > 0):
        raise ValueError(f"autopilot gains k_u={k_u!r}, k_r={k_r!r} are not allowed: both must be > 0 1/s")
    K_u, K_r = effective_tracking_gains(gains, h)
    if not (K_u > 0 and K_r > 0):
        raise ValueError(f"tracking_gains={gains!r} are not allowed: both must be > 0 1/s")
    I_u, I_r = K_u * K_u / 4.0, K_r * K_r / 4.0
    lim_u, lim_r = _INTEGRAL_LIMITS[0] / I_u, _INTEGRAL_LIMITS[1] / I_r
    decay_u, decay_r = math.exp(-k_u * h), math.exp(-k_r * h)
    m11, m22, m33 = model.m11, model.m22, model.m33
    X_u, X_uu = model.X_u * sure_drag[0], model.X_uu * sure_drag[1]
    N_r, N_rr = model.N_r * sure_drag[2], model.N_rr * sure_drag[3]
    dm = m11 - m22
    inv_h = 1.0 / h
    clip = ops.clip

    def autopilot(u, v, r, u_ref, r_ref, i_u, i_r, u_cmd, r_cmd):
        u_next = u_cmd + (u_ref - u_cmd) * decay_u
        r_next = r_cmd + (r_ref - r_cmd) * decay_r
        e_u, e_r = u_ref - u, r_ref - r
        i_u = clip(i_u + h * e_u, -lim_u, lim_u)
        i_r = clip(i_r + h * e_r, -lim_r, lim_r)
        alpha = (u_next - u_ref) * inv_h + K_u * e_u + I_u * i_u
        beta = (r_next - r_ref) * inv_h + K_r * e_r + I_r * i_r
        tau_u = m11 * alpha - m22 * v * r - X_u * u - X_uu * abs(u) * u  # (18a) with the sure drag only
        tau_r = m33 * beta - dm * u * v - N_r * r - N_rr * abs(r) * r  # (18b), corrected: (m11 - m22) u v
        return tau_u, tau_r, u_next, r_next, i_u, i_r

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

"""The paper's control laws, batched: reference field (16), convergent law (17)/(28), viable laws
(25)/(34), switching signal (23) and switching law (26)/(33), velocity loop (18)-(19)/(29)-(30).

One implementation serves the analytic policies (:mod:`agents.analytic`) and the baseline safety
filter (:class:`safety_filter.SwitchingFilter`). Every law returns its value and, where the velocity
loop (19) needs it, its exact time derivative by the chain rule (no finite differences). The time
derivative of the heading law depends on the accelerations too (through ``phi_dot``, which depends
on the velocities): the loop passes ``p_ddot``, the acceleration over ground, which it knows once
the surge acceleration ``alpha`` is chosen (docs/model.md, misprints: the printed (19) drops this term).

Conventions (docs/model.md, open choices): angle errors wrapped to (-pi, pi]; ``sgn(0) = +1`` as in (17a);
``sigma_j = 0`` when ``c_j > 0``; ``j* = argmin_j sigma_j``, ties to the lowest j; ``phi_dot`` from
the true ``eta_dot`` (the current included). Arrays are (N,) (scalars work too).
"""

from __future__ import annotations

from typing import NamedTuple

import numpy as np

from viable_marine_env.dynamics import make_derivative
from viable_marine_env.params import SensorParams, TaskParams, VehicleParams
from viable_marine_env.viability import viability_constraints, viability_jacobian, wrap_angle

__all__ = [
    "FieldAngle",
    "field_angle",
    "surge_law",
    "convergent_law",
    "goal_circle_point",
    "viable_surge_law",
    "viable_heading_law",
    "switching_signal",
    "viable_command",
    "Law",
    "switching_law",
    "sway_acceleration",
    "velocity_loop",
]

_EPS = 1e-12


def _sgn(a):
    """sgn of (17a): +1 for a >= 0, -1 otherwise."""
    return np.where(np.asarray(a) >= 0.0, 1.0, -1.0)


class FieldAngle(NamedTuple):
    """Orientation ``phi`` of the reference field and its exact gradient and Hessian w.r.t. (x, y)."""

    phi: np.ndarray
    grad: np.ndarray  # (..., 2)
    hess: np.ndarray  # (..., 2, 2)


def field_angle(x1, y1, task: TaskParams = TaskParams()) -> FieldAngle:
    """``phi = atan2(F_y, F_x)`` of the field (5), ``F = lambda (p.r1) r1 - p |r1|^2``, at ``r1 = r - r_d``.

    With ``lambda = 3``, ``p = (1, 0)``: ``F_x = 2 x1^2 - y1^2``, ``F_y = 3 x1 y1`` (16). The field
    vanishes only at ``r1 = 0``, where ``phi`` is undefined; the gradient is set to zero there.
    """
    x1, y1 = np.broadcast_arrays(np.asarray(x1, dtype=float), np.asarray(y1, dtype=float))
    lam, (px, py) = task.lambda_f, task.p
    r = np.stack([x1, y1], axis=-1)
    p = np.array([px, py])
    s = x1 * px + y1 * py
    q = x1 * x1 + y1 * y1
    F = lam * s[..., None] * r - p * q[..., None]  # (..., 2)
    # dF_i/dr_k = lam p_k r_i + lam s delta_ik - 2 p_i r_k
    eye = np.eye(2)
    J = lam * r[..., :, None] * p + lam * s[..., None, None] * eye - 2.0 * p[:, None] * r[..., None, :]
    # d2F_i/dr_k dr_l = lam p_k delta_il + lam p_l delta_ik - 2 p_i delta_kl  (constant)
    H = (lam * np.einsum("k,il->ikl", p, eye) + lam * np.einsum("l,ik->ikl", p, eye)
         - 2.0 * np.einsum("i,kl->ikl", p, eye))
    Fx, Fy = F[..., 0], F[..., 1]
    D = Fx * Fx + Fy * Fy
    safe = D > _EPS
    Dinv = np.where(safe, 1.0 / np.where(safe, D, 1.0), 0.0)
    phi = np.arctan2(Fy, Fx)
    N = Fx[..., None] * J[..., 1, :] - Fy[..., None] * J[..., 0, :]  # (..., 2): numerator of grad phi
    grad = N * Dinv[..., None]
    dN = (J[..., 0, :, None] * J[..., 1, None, :] - J[..., 1, :, None] * J[..., 0, None, :]).swapaxes(-1, -2) \
        + Fx[..., None, None] * H[1] - Fy[..., None, None] * H[0]
    dD = 2.0 * (Fx[..., None] * J[..., 0, :] + Fy[..., None] * J[..., 1, :])
    hess = dN * Dinv[..., None, None] - N[..., :, None] * dD[..., None, :] * (Dinv * Dinv)[..., None, None]
    return FieldAngle(phi, grad, hess)


def surge_law(r1x, r1y, psi, r1_norm_dot, task: TaskParams = TaskParams()):
    """``u = -k1 sgn(r1 . (cos psi, sin psi)) tanh(mu |r1|)``, (17a)/(25)/(28a), and its time derivative.

    :param r1_norm_dot: time derivative of ``|r1|`` (the caller knows how ``r1`` moves)
    :return: ``(u, u_dot)`` (the derivative of sgn is zero almost everywhere)
    """
    norm = np.hypot(r1x, r1y)
    sign = _sgn(r1x * np.cos(psi) + r1y * np.sin(psi))
    th = np.tanh(task.mu * norm)
    return -task.k1 * sign * th, -task.k1 * sign * task.mu * (1.0 - th * th) * r1_norm_dot


def convergent_law(eta, p_dot, task: TaskParams = TaskParams(), p_ddot=None, psi_dot=None):
    """The convergent law (17) ((28) with a current): virtual controls toward ``eta_d``.

    :param eta: pose ``(..., 3)``
    :param p_dot: velocity over ground ``(x_dot, y_dot)``, ``(..., 2)`` (the current included)
    :param p_ddot: acceleration over ground ``(..., 2)``; with ``psi_dot`` gives the derivatives
    :param psi_dot: yaw rate
    :return: ``(u, r)``, or ``(u, r, u_dot, r_dot)`` when ``p_ddot`` and ``psi_dot`` are given.
        ``r = -k2 wrap(psi - phi) + phi_dot`` (17b), ``phi_dot = grad phi . p_dot``.
    """
    eta = np.asarray(eta, dtype=float)
    p_dot = np.asarray(p_dot, dtype=float)
    x, y, psi = eta[..., 0], eta[..., 1], eta[..., 2]
    x_d, y_d, _ = task.eta_d
    x1, y1 = x - x_d, y - y_d
    norm = np.hypot(x1, y1)
    norm_dot = np.where(norm > _EPS, (x1 * p_dot[..., 0] + y1 * p_dot[..., 1]) / np.maximum(norm, _EPS), 0.0)
    u, u_dot = surge_law(x1, y1, psi, norm_dot, task)
    fa = field_angle(x1, y1, task)
    arrived = norm < task.arrival_radius  # at the field's singular point: hold its limit direction
    if np.any(arrived):
        fa = FieldAngle(np.where(arrived, np.arctan2(task.p[1], task.p[0]), fa.phi),
                        np.where(arrived[..., None], 0.0, fa.grad), np.where(arrived[..., None, None], 0.0, fa.hess))
    phi_dot = np.einsum("...i,...i->...", fa.grad, p_dot)
    r = -task.k2 * wrap_angle(psi - fa.phi) + phi_dot
    if p_ddot is None or psi_dot is None:
        return u, r
    p_ddot = np.asarray(p_ddot, dtype=float)
    phi_ddot = np.einsum("...i,...ij,...j->...", p_dot, fa.hess, p_dot) + np.einsum("...i,...i->...", fa.grad, p_ddot)
    r_dot = -task.k2 * (psi_dot - phi_dot) + phi_ddot
    return u, r, u_dot, r_dot


def goal_circle_point(x, y, task: TaskParams = TaskParams()):
    """The point ``r_d = -d (cos psi_d, sin psi_d)``, ``psi_d = atan2(-y, -x)``, of the circle C seen
    from the vehicle: ``r_d = d r / |r|`` (the print of (25)/(34) has the sign wrong, docs/model.md, misprints)."""
    norm = np.maximum(np.hypot(x, y), _EPS)
    return task.d * x / norm, task.d * y / norm


def viable_surge_law(eta, p_dot, task: TaskParams = TaskParams()):
    """(25)/(34a): the surge law toward the goal circle C, and its time derivative: ``(u, u_dot)``."""
    eta = np.asarray(eta, dtype=float)
    p_dot = np.asarray(p_dot, dtype=float)
    x, y, psi = eta[..., 0], eta[..., 1], eta[..., 2]
    x_d, y_d = goal_circle_point(x, y, task)
    rho = np.maximum(np.hypot(x, y), _EPS)
    # |r1| = | |r| - d |, so d|r1|/dt = sgn(|r| - d) (r . p_dot) / |r|
    norm_dot = np.sign(rho - task.d) * (x * p_dot[..., 0] + y * p_dot[..., 1]) / rho
    return surge_law(x - x_d, y - y_d, psi, norm_dot, task)


def viable_heading_law(eta, p_dot, psi_dot, task: TaskParams = TaskParams()):
    """``r_viab = -k wrap(psi - phi_t)``, ``phi_t = atan2(-y, -x)`` (Section 5.3, (34b)): turn to centre
    the target in the view; returns ``(r, r_dot)``."""
    eta = np.asarray(eta, dtype=float)
    p_dot = np.asarray(p_dot, dtype=float)
    x, y, psi = eta[..., 0], eta[..., 1], eta[..., 2]
    phi_t = np.arctan2(-y, -x)
    rho2 = np.maximum(x * x + y * y, _EPS)
    phi_t_dot = (x * p_dot[..., 1] - y * p_dot[..., 0]) / rho2
    return -task.k * wrap_angle(psi - phi_t), -task.k * (psi_dot - phi_t_dot)


def switching_signal(c, c_dot=None, c_star: float = -0.1):
    """sigma_j of (23): 1 below ``c_star``, ``c / c_star`` in ``[c_star, 0]``, 0 above 0 (our choice).

    :return: ``sigma`` and, with ``c_dot``, its time derivative (``c_dot / c_star`` in the band)
    """
    c = np.asarray(c, dtype=float)
    band = (c >= c_star) & (c <= 0.0)
    sigma = np.where(c < c_star, 1.0, np.where(band, c / c_star, 0.0))
    if c_dot is None:
        return sigma
    return sigma, np.where(band, np.asarray(c_dot, dtype=float) / c_star, 0.0)


class Law(NamedTuple):
    """Virtual controls ``(u, r)`` with their time derivatives, and what the switching chose."""

    u: np.ndarray
    r: np.ndarray
    u_dot: np.ndarray
    r_dot: np.ndarray
    sigma: np.ndarray  # (..., J) the switching signals
    active: np.ndarray  # (...,) j* (1-based), 0 when sigma* = 1 (the nominal law alone)
    sigma_star: np.ndarray


def _viable_law(j, eta, p_dot, psi_dot, task):
    """The viable law of constraint j (1-based): j = 1, 2 (and the domain, 5) turn to the target and
    surge toward C, (25); j = 3, 4 hold the heading and surge by (17a) (Section 5.3).
    Returns ``(u, r, u_dot, r_dot)``."""
    u_circ, u_dot_circ = viable_surge_law(eta, p_dot, task)
    r_t, r_dot_t = viable_heading_law(eta, p_dot, psi_dot, task)
    # (17a): its derivative needs no acceleration, so any p_ddot will do
    u_c, _, u_dot_c, _ = convergent_law(eta, p_dot, task, np.zeros_like(p_dot), psi_dot)
    heading = (j == 1) | (j == 2) | (j == 5)
    zero = np.zeros_like(u_circ)
    u = np.where(heading, u_circ, u_c)
    u_dot = np.where(heading, u_dot_circ, u_dot_c)
    return u, np.where(heading, r_t, zero), u_dot, np.where(heading, r_dot_t, zero)


def viable_command(j, eta, task: TaskParams = TaskParams()):
    """The paper's viable law of constraint ``j`` (1-based, array), as a command ``(u, r)`` (Section 5.3)."""
    eta = np.asarray(eta, dtype=float)
    u, r, _, _ = _viable_law(np.asarray(j), eta, np.zeros(eta.shape[:-1] + (2,)), np.zeros(eta.shape[:-1]), task)
    return u, r


def switching_law(eta, p_dot, nominal, task: TaskParams = TaskParams(), sensor: SensorParams = SensorParams(),
                  psi_dot=None, final=None, constraint_ids=(1, 2, 3, 4)) -> Law:
    """The switching law (26)/(33): ``w = sigma* w_nominal + (1 - sigma*) w_viab_{j*}``.

    :param eta: pose ``(..., 3)``
    :param p_dot: velocity over ground ``(..., 2)``
    :param nominal: ``(u, r, u_dot, r_dot)`` of the nominal law (the convergent law, or any command
        with zero derivatives)
    :param psi_dot: yaw rate (for the derivatives); defaults to zero
    :param final: bool ``(...,)``: inside the final ball, where the law is the j = 1 viable law for good
    :param constraint_ids: the constraints that switch: the paper's four, or with the domain (5)
    :return: the blended law and its derivative (the product rule, ``sigma*`` included)
    """
    eta = np.asarray(eta, dtype=float)
    p_dot = np.asarray(p_dot, dtype=float)
    psi_dot = np.zeros(eta.shape[:-1]) if psi_dot is None else np.asarray(psi_dot, dtype=float)
    ids = np.asarray(constraint_ids)
    c = viability_constraints(eta, sensor)[..., ids - 1]
    grad = viability_jacobian(eta, sensor)[..., ids - 1, :]
    eta_dot = np.concatenate([p_dot, psi_dot[..., None]], axis=-1)
    c_dot = np.einsum("...jk,...k->...j", grad, eta_dot)
    sigma, sigma_dot = switching_signal(c, c_dot, task.c_star)
    k = np.argmin(sigma, axis=-1)  # ties to the lowest j
    sigma_star = np.take_along_axis(sigma, k[..., None], -1)[..., 0]
    sigma_star_dot = np.take_along_axis(sigma_dot, k[..., None], -1)[..., 0]
    j_star = ids[k]
    nominal = tuple(np.broadcast_to(np.asarray(v, dtype=float), sigma_star.shape) for v in nominal)
    u_v, r_v, u_dot_v, r_dot_v = _viable_law(j_star, eta, p_dot, psi_dot, task)
    u_n, r_n, u_dot_n, r_dot_n = nominal
    u = sigma_star * u_n + (1.0 - sigma_star) * u_v
    r = sigma_star * r_n + (1.0 - sigma_star) * r_v
    u_dot = sigma_star_dot * (u_n - u_v) + sigma_star * u_dot_n + (1.0 - sigma_star) * u_dot_v
    r_dot = sigma_star_dot * (r_n - r_v) + sigma_star * r_dot_n + (1.0 - sigma_star) * r_dot_v
    active = np.where(sigma_star < 1.0, j_star, 0)
    if final is not None and np.any(final):
        final = np.asarray(final, dtype=bool)
        u1, r1, u_dot1, r_dot1 = _viable_law(np.ones_like(j_star), eta, p_dot, psi_dot, task)
        u, r = np.where(final, u1, u), np.where(final, r1, r)
        u_dot, r_dot = np.where(final, u_dot1, u_dot), np.where(final, r_dot1, r_dot)
        active = np.where(final, 1, active)
    return Law(u, r, u_dot, r_dot, sigma, active, sigma_star)


def sway_acceleration(u, v, r, vehicle: VehicleParams = VehicleParams()):
    """``v_r'`` of the uncontrolled sway dynamics (13e)/(27e) (:func:`viable_marine_env.dynamics.make_derivative`)."""
    return make_derivative(vehicle, still_water=True)(0.0, 0.0, 0.0, u, v, r, 0.0, 0.0, 0.0, 0.0)[4]


def velocity_loop(u, r, u_ref, r_ref, u_ref_dot, r_ref_dot, task: TaskParams = TaskParams()):
    """(19)/(30): ``alpha = -k_u (u - u_ref) + u_ref'``, ``beta = -k_r (r - r_ref) + r_ref'``.

    Fed to the feedback linearisation (18)/(29) (:func:`viable_marine_env.autopilot.feedback_linearization`)
    it makes the tracking errors decay as ``exp(-k_u t)`` and ``exp(-k_r t)`` (Appendix B).
    """
    return -task.k_u * (u - u_ref) + u_ref_dot, -task.k_r * (r - r_ref) + r_ref_dot

"""The viability set K of eq. (20): the target stays in the camera's view and the laser range in bounds.

Constraints ``c_j(eta) <= 0`` on the pose ``eta = [x, y, psi]`` (docs/model.md)::

    c1 = y - x tan(psi - alpha) + y_T          (20a)  target not past the left edge of the view
    c2 = y_T - y + x tan(psi + alpha)          (20b)  target not past the right edge
    c3 = L_min + x / cos(psi)                  (20c)  laser range L = -x / cos(psi) >= L_min
    c4 = -x / cos(psi) - L_max                 (20d)  laser range <= L_max

**Domain.** (20a)-(20b) describe visibility only while both edges of the view hit the wall,
``x < 0`` and ``|psi| < pi/2 - alpha``; past that the tangents change sign and report a target that
is not seen. K is ``{c_1..c_4 <= 0} ∩ D``. We write D as a fifth, smooth constraint (our addition,
not the paper's)::

    c5 = (wrap(psi)^2 - psi_max^2) / (2 psi_max),     psi_max = pi/2 - alpha

(zero on the boundary, gradient +-1 there, in radians). ``x < 0`` needs no row of its own: on
``|psi| < pi/2`` (20c) gives ``x <= -L_min cos(psi) < 0``.

The gradients (the "Jacobian") and Hessians are exact and analytic; the printed psi-entries of
grad c3 and grad c4 in (22b), (22c), (31c), (31d) are misprints (docs/model.md, misprints), the exact ones are
``+-x tan(psi) sec(psi)``. Every function takes ``eta`` of shape (3,) or (N, 3) (a full state
(6,) / (N, 6) works too: only its first three entries are read).
"""

from __future__ import annotations

import math
from functools import lru_cache
from typing import Callable

import numpy as np

from . import kernel_ops
from .params import SensorParams

__all__ = [
    "constraints",
    "constraint_jacobian",
    "constraint_hessian",
    "constraint_derivatives",
    "domain_constraint",
    "viability_constraints",
    "viability_jacobian",
    "viability_hessian",
    "viability_margin",
    "in_viability_set",
    "sample_viable_states",
    "sample_viable_states_each",
    "wrap_angle",
    "make_constraint_kernel",
    "make_bounded_derivative_kernel",
    "bounded_constraint_derivatives",
    "NUM_CONSTRAINTS",
    "NUM_PAPER_CONSTRAINTS",
    "CONSTRAINT_NAMES",
]

#: the rows of K: the paper's four (20a)-(20d) and our domain row c5 (always the last)
NUM_CONSTRAINTS = 5
#: the paper's constraints c1..c4, the first rows
NUM_PAPER_CONSTRAINTS = 4
CONSTRAINT_NAMES = ("c1_left_edge", "c2_right_edge", "c3_min_range", "c4_max_range", "c5_domain")


def wrap_angle(angle):
    """Wrap an angle to (-pi, pi]."""
    return kernel_ops.ARRAY.wrap(np.asarray(angle, dtype=float))


def _make_edge_tangents(sensor: SensorParams, ops) -> Callable[..., tuple]:
    """``tangents(sin_psi, cos_psi) -> (tan(psi - alpha), tan(psi + alpha))`` by the angle addition formulas: the
    slopes of the field of view's edges in (20a)-(20b), without a trigonometric call."""
    cos_a, sin_a = math.cos(sensor.alpha), math.sin(sensor.alpha)

    def tangents(s, c):
        return (s * cos_a - c * sin_a) / (c * cos_a + s * sin_a), (s * cos_a + c * sin_a) / (c * cos_a - s * sin_a)

    return ops.jit(tangents)


def make_constraint_kernel(sensor: SensorParams, ops=kernel_ops.ARRAY, turned: bool = False) -> Callable[..., tuple]:
    """Build ``c(x, y, psi) -> (c1, c2, c3, c4, c5)``: (20a)-(20d) and the domain (floats or arrays).

    ``tan(psi -+ alpha)`` and ``1 / cos(psi)`` come from one ``sin psi, cos psi`` pair (the angle
    addition formulas): one trigonometric evaluation for all five constraints, since this runs at
    every integration step of the env. With ``turned=True``: ``c(x, y, psi, sin_psi, cos_psi)``, the pair
    given (the env's integrator has it).
    """
    sincos, wrap = ops.sincos, ops.wrap
    tangents = _make_edge_tangents(sensor, ops)
    y_T, L_min, L_max = sensor.y_T, sensor.L_min, sensor.L_max
    psi_max = sensor.psi_max
    psi_max_sq, inv_2psi_max = psi_max * psi_max, 0.5 / psi_max

    def constraint_values_turned(x, y, psi, s, c):
        x_sec = x / c
        psi_w = wrap(psi)
        tan_minus, tan_plus = tangents(s, c)  # tan(psi -+ alpha)
        return (
            y - x * tan_minus + y_T,  # (20a)
            y_T - y + x * tan_plus,  # (20b)
            L_min + x_sec,  # (20c)
            -x_sec - L_max,  # (20d)
            (psi_w * psi_w - psi_max_sq) * inv_2psi_max,  # domain D
        )

    constraint_values_turned = ops.jit(constraint_values_turned)
    if turned:
        return constraint_values_turned

    def constraint_values(x, y, psi):
        s, c = sincos(psi)
        return constraint_values_turned(x, y, psi, s, c)

    return ops.jit(constraint_values)


def _pose(eta):
    eta = np.asarray(eta, dtype=float)
    if eta.ndim not in (1, 2) or eta.shape[-1] not in (3, 6):
        raise ValueError(f"eta must have shape (3,) or (N, 3) (or a state (6,) / (N, 6)), got {eta.shape}")
    return eta[..., 0], eta[..., 1], eta[..., 2]


def constraints(eta, sensor: SensorParams = SensorParams()) -> np.ndarray:
    """The paper's four constraints (20a)-(20d): shape (4,) or (N, 4); ``c_j <= 0`` is viable."""
    return viability_constraints(eta, sensor)[..., :NUM_PAPER_CONSTRAINTS]


def make_derivative_kernel(sensor: SensorParams, ops=kernel_ops.ARRAY) -> Callable[..., tuple]:
    """Build ``d(x, y, psi) -> (c, rows)``: the five constraints and, per constraint, ``(dc/dx, dc/dy,
    dc/dpsi, d2c/dx dpsi, d2c/dpsi2)`` (floats or arrays; constant entries are plain floats).

    Every ``c_j`` is affine in ``y`` and in ``x``, so its Hessian has only these two distinct entries.
    The psi-entries of grad c3, grad c4 are ``+-x tan(psi) sec(psi)``: (22b)-(22c) print ``+-x``.
    """
    constraint_values = make_constraint_kernel(sensor, ops, turned=True)
    sincos, wrap = ops.sincos, ops.wrap
    tangents = _make_edge_tangents(sensor, ops)
    inv_psi_max = 1.0 / sensor.psi_max

    def derivatives(x, y, psi):
        s, c = sincos(psi)  # every tangent and secant from this pair (the angle addition formulas)
        t1, t2 = tangents(s, c)  # tan(psi -+ alpha)
        s1, s2 = 1.0 + t1 * t1, 1.0 + t2 * t2  # sec^2(psi -+ alpha)
        sec = 1.0 / c
        tan_psi = s * sec
        sec_tan = sec * tan_psi
        sec_curv = sec * (tan_psi * tan_psi + sec * sec)  # d2(sec psi)/dpsi2
        rows = (
            (-t1, 1.0, -x * s1, -s1, -2.0 * x * s1 * t1),  # (22a)
            (t2, -1.0, x * s2, s2, 2.0 * x * s2 * t2),
            (sec, 0.0, x * sec_tan, sec_tan, x * sec_curv),  # (22b), exact
            (-sec, 0.0, -x * sec_tan, -sec_tan, -x * sec_curv),  # (22c), exact
            (0.0, 0.0, wrap(psi) * inv_psi_max, 0.0, inv_psi_max),  # the domain
        )
        return constraint_values(x, y, psi, s, c), rows

    return ops.jit(derivatives)


def make_bounded_derivative_kernel(sensor: SensorParams, ops=kernel_ops.ARRAY) -> Callable[..., tuple]:
    """Build ``d(x, y, psi) -> (c~, rows)``: K's constraints in a bounded form, with exact derivatives.

    Inside the domain D the cosines below are > 0, so each ``c~_j`` has the sign of ``c_j`` and K is the
    same set; but ``c~`` has no pole at the domain edge (where ``tan(psi -+ alpha)`` of (20a)-(20b) blows
    up), and bounded gradients: a safety filter that reads an estimated state needs rows that change little
    over the estimate's error. ::

        c~1 = cos(psi - alpha) c1 = (y + y_T) cos(psi - alpha) - x sin(psi - alpha)
        c~2 = cos(psi + alpha) c2 = (y_T - y) cos(psi + alpha) + x sin(psi + alpha)
        c~3 = cos(psi) c3 = L_min cos(psi) + x,      c~4 = cos(psi) c4 = -x - L_max cos(psi),      c~5 = c5

    ``rows[j] = (dc/dx, dc/dy, dc/dpsi, d2c/dx dpsi, d2c/dy dpsi, d2c/dpsi2)``: each ``c~_j`` is still affine
    in x and in y (``d2c/dx2 = d2c/dy2 = d2c/dx dy = 0``).
    """
    sincos, wrap = ops.sincos, ops.wrap
    cos_a, sin_a = math.cos(sensor.alpha), math.sin(sensor.alpha)
    y_T, L_min, L_max = sensor.y_T, sensor.L_min, sensor.L_max
    psi_max = sensor.psi_max
    psi_max_sq, inv_psi_max, inv_2psi_max = psi_max * psi_max, 1.0 / psi_max, 0.5 / psi_max

    def derivatives(x, y, psi):
        s0, k0 = sincos(psi)  # and psi -+ alpha by the angle addition formulas
        s1, k1 = s0 * cos_a - k0 * sin_a, k0 * cos_a + s0 * sin_a
        s2, k2 = s0 * cos_a + k0 * sin_a, k0 * cos_a - s0 * sin_a
        psi_w = wrap(psi)
        c1 = (y + y_T) * k1 - x * s1
        c2 = (y_T - y) * k2 + x * s2
        values = (c1, c2, L_min * k0 + x, -x - L_max * k0, (psi_w * psi_w - psi_max_sq) * inv_2psi_max)
        rows = (
            (-s1, k1, -(y + y_T) * s1 - x * k1, -k1, -s1, -c1),
            (s2, -k2, -(y_T - y) * s2 + x * k2, k2, s2, -c2),
            (1.0, 0.0, -L_min * s0, 0.0, 0.0, -L_min * k0),
            (-1.0, 0.0, L_max * s0, 0.0, 0.0, L_max * k0),
            (0.0, 0.0, psi_w * inv_psi_max, 0.0, 0.0, inv_psi_max),
        )
        return values, rows

    return ops.jit(derivatives)


def bounded_constraint_derivatives(eta, sensor: SensorParams = SensorParams()):
    """The bounded forms ``c~`` of :func:`make_bounded_derivative_kernel` with their exact derivatives.

    :return: ``c~`` (..., 5), ``grad`` (..., 5, 3), ``hessian`` (..., 5, 3, 3)
    """
    x, y, psi = _pose(eta)
    values, rows = make_bounded_derivative_kernel(sensor, kernel_ops.ARRAY)(x, y, psi)
    shape = np.shape(x)
    grad = np.empty(shape + (NUM_CONSTRAINTS, 3))
    hess = np.zeros(shape + (NUM_CONSTRAINTS, 3, 3))
    for j, row in enumerate(rows):
        for k in range(3):
            grad[..., j, k] = row[k]
        hess[..., j, 0, 2] = hess[..., j, 2, 0] = row[3]
        hess[..., j, 1, 2] = hess[..., j, 2, 1] = row[4]
        hess[..., j, 2, 2] = row[5]
    return np.stack(np.broadcast_arrays(*values), axis=-1), grad, hess


def constraint_derivatives(eta, sensor: SensorParams = SensorParams()):
    """The five constraints of K with their exact gradients and Hessians, in one pass.

    Every ``c_j`` is affine in ``y`` and in ``x``, so its Hessian has only two distinct entries,
    ``d2c/dx dpsi`` and ``d2c/dpsi2``; they are returned in that compact form.

    :return: ``c`` (..., 5), ``grad`` (..., 5, 3), ``h_xpsi`` (..., 5), ``h_psipsi`` (..., 5)
    """
    x, y, psi = _pose(eta)
    values, rows = _array_derivative_kernel(sensor)(x, y, psi)
    entries = np.empty(np.shape(x) + (NUM_CONSTRAINTS, 5))  # 5 entries per row, see make_derivative_kernel
    for j, row in enumerate(rows):
        for k, entry in enumerate(row):
            entries[..., j, k] = entry
    return np.stack(values, axis=-1), entries[..., :3], entries[..., 3], entries[..., 4]


@lru_cache(maxsize=16)
def _array_derivative_kernel(sensor: SensorParams):
    return make_derivative_kernel(sensor, kernel_ops.ARRAY)


def constraint_jacobian(eta, sensor: SensorParams = SensorParams()) -> np.ndarray:
    """Exact gradients of (20a)-(20d) w.r.t. ``(x, y, psi)``: shape (4, 3) or (N, 4, 3).

    Rows: ``[-tan(psi-a), 1, -x sec^2(psi-a)]``, ``[tan(psi+a), -1, x sec^2(psi+a)]``,
    ``[sec psi, 0, x tan psi sec psi]`` and its negative (the exact form of (22b)-(22c)).
    """
    return constraint_derivatives(eta, sensor)[1][..., :NUM_PAPER_CONSTRAINTS, :]


def constraint_hessian(eta, sensor: SensorParams = SensorParams()) -> np.ndarray:
    """Exact Hessians of (20a)-(20d) w.r.t. ``(x, y, psi)``: shape (4, 3, 3) or (N, 4, 3, 3)."""
    return viability_hessian(eta, sensor)[..., :NUM_PAPER_CONSTRAINTS, :, :]


def domain_constraint(eta, sensor: SensorParams = SensorParams()) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    """The domain D as ``c5 = (wrap(psi)^2 - psi_max^2) / (2 psi_max) <= 0``: value, gradient, Hessian.

    :return: ``c5`` of shape () or (N,), its gradient (3,) or (N, 3), its Hessian (3, 3) or (N, 3, 3)
    """
    c, grad, _, _ = constraint_derivatives(eta, sensor)
    return c[..., 4], grad[..., 4, :], viability_hessian(eta, sensor)[..., 4, :, :]


def viability_constraints(eta, sensor: SensorParams = SensorParams()) -> np.ndarray:
    """All five constraints of K, (20a)-(20d) and the domain c5: shape (5,) or (N, 5)."""
    return np.stack(make_constraint_kernel(sensor)(*_pose(eta)), axis=-1)


def viability_jacobian(eta, sensor: SensorParams = SensorParams()) -> np.ndarray:
    """Gradients of the five constraints of K: shape (5, 3) or (N, 5, 3)."""
    return constraint_derivatives(eta, sensor)[1]


def viability_hessian(eta, sensor: SensorParams = SensorParams()) -> np.ndarray:
    """Hessians of the five constraints of K: shape (5, 3, 3) or (N, 5, 3, 3)."""
    _, _, h_xpsi, h_psipsi = constraint_derivatives(eta, sensor)
    out = np.zeros(h_xpsi.shape + (3, 3))
    out[..., 0, 2] = out[..., 2, 0] = h_xpsi
    out[..., 2, 2] = h_psipsi
    return out


def viability_margin(eta, sensor: SensorParams = SensorParams()) -> np.ndarray:
    """Signed margin ``-max_j c_j`` over the five constraints: > 0 inside K, < 0 outside."""
    return -np.max(viability_constraints(eta, sensor), axis=-1)


def in_viability_set(eta, sensor: SensorParams = SensorParams(), margin: float = 0.0) -> np.ndarray:
    """Whether the pose is in K (every ``c_j <= -margin``, the domain included): bool or (N,) bool."""
    return viability_margin(eta, sensor) >= margin


def _inside(eta: np.ndarray, sensor: SensorParams, margin: float) -> np.ndarray:
    """``in_viability_set`` of a batch of poses; small batches with the scalar kernel (a reset's hot path)."""
    if len(eta) > 64:
        return in_viability_set(eta, sensor, margin)
    constraint_values = _scalar_constraint_kernel(sensor)
    return np.array([max(constraint_values(x, y, psi)) <= -margin for x, y, psi in eta.tolist()], dtype=bool)


@lru_cache(maxsize=16)
def _scalar_constraint_kernel(sensor: SensorParams):
    return make_constraint_kernel(sensor, kernel_ops.best_scalar_ops())


#: candidates a reset draws at a time (``sample_viable_states(1, ...)``'s batch: about 22% of the box is in K)
RESET_CANDIDATES = 16


def sampling_box(sensor: SensorParams, margin: float, y_max: float | None) -> tuple[np.ndarray, np.ndarray]:
    """``low`` and ``high`` of the box the initial poses are drawn from (checked arguments)."""
    if not margin >= 0:
        raise ValueError(f"margin={margin!r} is not allowed: margin must be >= 0")
    y_max = sensor.L_max if y_max is None else float(y_max)
    if not y_max > 0:
        raise ValueError(f"y_max={y_max!r} is not allowed: y_max must be > 0 m")
    return np.array([-sensor.L_max, -y_max, -sensor.psi_max]), np.array([0.0, y_max, sensor.psi_max])


def sample_viable_states(n: int, rng: np.random.Generator | int | None = None,
                         sensor: SensorParams = SensorParams(), margin: float = 0.0,
                         y_max: float | None = None) -> np.ndarray:
    """States ``[x, y, psi, 0, 0, 0]`` drawn uniformly over ``K ∩ {|y| <= y_max}``, at rest.

    Rejection sampling from the box ``[-L_max, 0] x [-y_max, y_max] x [-psi_max, psi_max]``. K is
    unbounded in y in thin slivers near the domain boundary (one edge of the view nearly parallel
    to the wall), hence the box; ``y_max`` defaults to ``L_max``.

    :param n: number of states
    :param rng: a numpy Generator or a seed
    :param margin: keep every ``c_j <= -margin`` (>= 0)
    :param y_max: half-height of the sampling box [m], > 0
    """
    if int(n) != n or n < 0:
        raise ValueError(f"n={n!r} is not allowed: n must be an integer >= 0")
    low, high = sampling_box(sensor, margin, y_max)
    rng = np.random.default_rng(rng)
    out = np.zeros((int(n), 6))
    filled = 0
    for _ in range(10_000):
        if filled >= n:
            break
        batch = max(RESET_CANDIDATES, 5 * (int(n) - filled))  # about 22% of the default box is in K
        eta = rng.uniform(low, high, size=(batch, 3))
        eta = eta[_inside(eta, sensor, margin)][: int(n) - filled]
        out[filled : filled + len(eta), :3] = eta
        filled += len(eta)
    if filled < n:
        raise ValueError(f"margin={margin!r} is not allowed: no state of K keeps every c_j <= -margin")
    return out


@lru_cache(maxsize=16)
def first_viable_kernel(sensor: SensorParams) -> Callable:
    """``first_viable(U, low, span, margin) -> (q, x, y, psi)``: the first candidate ``q`` of the uniform draws
    ``U`` (m, 3) in [0, 1), mapped to the box ``low + span * U[q]``, with every ``c_j <= -margin`` and its pose;
    ``q = -1`` if none is (compiled with numba). The draws are ``Generator.random``'s: the pose is the one
    ``Generator.uniform(low, low + span)`` would have drawn (``low + (high - low) * next_double``)."""
    ops = kernel_ops.best_scalar_ops()
    constraint_values = make_constraint_kernel(sensor, ops)

    def first_viable(U, low, span, margin):
        for q in range(U.shape[0]):
            x = low[0] + span[0] * U[q, 0]
            y = low[1] + span[1] * U[q, 1]
            psi = low[2] + span[2] * U[q, 2]
            c1, c2, c3, c4, c5 = constraint_values(x, y, psi)
            if max(max(max(c1, c2), max(c3, c4)), c5) <= -margin:
                return q, x, y, psi
        return -1, 0.0, 0.0, 0.0

    return ops.jit(first_viable)


@lru_cache(maxsize=16)
def _first_viable_each(sensor: SensorParams) -> Callable:
    """``each(U, low, span, margin, rows, out) -> found``: :func:`first_viable_kernel` of every block ``U[j]``,
    the pose into ``out[rows[j], :3]``."""
    ops = kernel_ops.best_scalar_ops()
    first_viable = first_viable_kernel(sensor)

    def each(U, low, span, margin, rows, out):
        found = np.zeros(U.shape[0], dtype=np.bool_)
        for j in range(U.shape[0]):
            q, x, y, psi = first_viable(U[j], low, span, margin)
            if q >= 0:
                out[rows[j], 0] = x
                out[rows[j], 1] = y
                out[rows[j], 2] = psi
                found[j] = True
        return found

    return ops.jit(each)


def sample_viable_states_each(rngs: list[np.random.Generator], sensor: SensorParams = SensorParams(),
                              margin: float = 0.0, y_max: float | None = None) -> np.ndarray:
    """One state per generator, each exactly ``sample_viable_states(1, rng, ...)[0]``, tested in one batch.

    Every generator draws its candidates itself (one call each, the numbers ``Generator.uniform`` would
    give), so that each state is the one a single env would draw, while one compiled loop tests them all.
    """
    if not rngs:
        return np.zeros((0, 6))
    low, high = sampling_box(sensor, margin, y_max)
    span = high - low  # as Generator.uniform computes it
    each = _first_viable_each(sensor)
    out = np.zeros((len(rngs), 6))
    pending = np.arange(len(rngs))
    for _ in range(10_000):
        if not len(pending):
            return out
        draws = np.empty((len(pending), RESET_CANDIDATES, 3))
        for row, i in enumerate(pending.tolist()):
            rngs[i].random(out=draws[row])
        pending = pending[~each(draws, low, span, float(margin), pending, out)]
    raise ValueError(f"margin={margin!r} is not allowed: no state of K keeps every c_j <= -margin")

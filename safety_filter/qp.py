"""The filter's quadratic program, for two command variables, solved exactly and fast.

    min_w (w - w_cmd)^T W (w - w_cmd)   s.t.   A w <= b,   low <= w <= high,   W = diag(weights) > 0

With ``z = W^(1/2) w`` this is the Euclidean projection of ``z_cmd`` onto a convex polygon. Its
minimiser is ``z_cmd`` itself, or the projection onto one violated edge line, or a vertex where two
lines meet; whichever of these candidates satisfies the KKT conditions (feasible, multipliers
>= 0) is the optimum, since the projection is unique. :func:`solve_batch` enumerates them in that
order over a batch, and stops for each problem at the first KKT point (most problems end at the
first or second stage). That is exact for two variables, and far faster than a general solver;
:func:`solve_qpsolvers` runs the same problem through any backend of ``qpsolvers`` for cross-checks.

When the polygon is empty, :func:`least_violation` solves the small LP
``min_w max_j (A_j w - b_j) / ||A_j||`` over the box exactly (vertex enumeration in (w, t)), and
the relaxed QP (every row loosened by that least violation) gives the command closest to w_cmd
among the least-violating ones.
"""

from __future__ import annotations

from enum import IntEnum
from functools import lru_cache
from itertools import combinations
from typing import Any, NamedTuple

import numpy as np

__all__ = ["QPSolution", "solve_batch", "solve_qpsolvers", "least_violation", "stack_bounds", "meets_rows",
           "check_solver_options", "FilterStatus", "INACTIVE", "ACTIVE", "INFEASIBLE", "OSQP_TIGHT", "ANSWER_TOL"]


class FilterStatus(IntEnum):
    """What happened to a command: the codes of :attr:`QPSolution.status` and of a filter's decision.

    They compare equal to the ints 0, 1, 2; :attr:`label` is the filter's ``info["status"]`` string.
    """

    INACTIVE = 0  #: the command meets every row: kept
    ACTIVE = 1  #: projected onto the rows
    BACKUP = 2  #: the QP has no solution (infeasible rows, a failed solver) or the command was invalid

    @property
    def label(self) -> str:
        """``"inactive"``, ``"active"`` or ``"backup"``."""
        return self.name.lower()


INACTIVE, ACTIVE = FilterStatus.INACTIVE, FilterStatus.ACTIVE
INFEASIBLE = FilterStatus.BACKUP  # the QP found no solution: a filter then uses its backup
_INACTIVE, _ACTIVE, _INFEASIBLE = int(INACTIVE), int(ACTIVE), int(INFEASIBLE)  # plain ints for the numba loop
FEAS_TOL = 1e-9
#: the tolerance a qpsolvers backend's answer is checked with (normalised rows, see :func:`meets_rows`): far
#: below the rows' sampled-data tightening (0.005 at dt = 0.05 s), far above a converged solver's error
ANSWER_TOL = 1e-6
#: OSQP's settings for the filter (its defaults, eps 1e-3 without polishing, break the rows); user options
#: are merged over them
OSQP_TIGHT = {"eps_abs": 1e-10, "eps_rel": 1e-10, "polish": True, "max_iter": 100_000}
_ZERO_ROW = 1e-12


class QPSolution(NamedTuple):
    """Batched solution: ``w`` (N, 2); ``status`` (N,) INACTIVE / ACTIVE / INFEASIBLE; ``active`` (N, m)
    the rows active at the optimum (box rows last); ``multipliers`` (N, m)."""

    w: np.ndarray
    status: np.ndarray
    active: np.ndarray
    multipliers: np.ndarray


def stack_bounds(A: np.ndarray, b: np.ndarray, low, high) -> tuple[np.ndarray, np.ndarray]:
    """Append the box ``low <= w <= high`` to ``A w <= b`` as four rows (``w_0 <= hi, -w_0 <= -lo, ...``)."""
    n = A.shape[0]
    low = np.broadcast_to(np.asarray(low, dtype=float), (n, 2))
    high = np.broadcast_to(np.asarray(high, dtype=float), (n, 2))
    box = np.array([[1.0, 0.0], [-1.0, 0.0], [0.0, 1.0], [0.0, -1.0]])
    A_all = np.concatenate([A, np.broadcast_to(box, (n, 4, 2))], axis=1)
    b_all = np.concatenate([b, high[:, :1], -low[:, :1], high[:, 1:], -low[:, 1:]], axis=1)
    return A_all, b_all


def solve_batch(A, b, w_cmd, weights, low, high, tol: float = FEAS_TOL, accelerate: bool | None = None) -> QPSolution:
    """Exact solution of the batched 2-variable QP (see the module docstring).

    :param A: ``(N, J, 2)`` rows of ``A w <= b``
    :param b: ``(N, J)``
    :param w_cmd: ``(N, 2)`` commanded values
    :param weights: ``(2,)`` or ``(N, 2)`` diagonal of W, > 0
    :param low: ``(2,)`` or ``(N, 2)`` lower bounds of w
    :param high: ``(2,)`` or ``(N, 2)`` upper bounds of w
    :param tol: feasibility tolerance of the normalised rows
    :param accelerate: use the numba-compiled loop (default: when numba is installed); ``False``: the
        vectorised numpy stages. Both enumerate the same candidates in the same order.
    """
    A = np.asarray(A, dtype=float)
    b = np.asarray(b, dtype=float)
    w_cmd = np.asarray(w_cmd, dtype=float)
    n = A.shape[0]
    kernel = _compiled_kernel() if accelerate in (None, True) else None
    if accelerate and kernel is None:
        raise ValueError("accelerate=True needs numba: pip install numba (or leave accelerate=None)")
    shared = [np.asarray(v, dtype=float) for v in (weights, low, high)]
    if kernel is not None and all(v.shape == (2,) for v in shared):  # the compiled loop shares W and the box
        return _solve_compiled(kernel, A, b, w_cmd, *shared, float(tol))
    A, b = stack_bounds(A, b, low, high)
    m = A.shape[1]
    scale = np.sqrt(np.broadcast_to(np.asarray(weights, dtype=float), (n, 2)))
    # z = sqrt(W) w: rows become A_j / sqrt(W); normalise each row to unit length
    Az = A / scale[:, None, :]
    norm = np.hypot(Az[..., 0], Az[..., 1])
    zero = norm < _ZERO_ROW
    inv = np.where(zero, 0.0, 1.0 / np.where(zero, 1.0, norm))
    Az = Az * inv[..., None]
    bz = np.where(zero, np.where(b >= -tol, np.inf, -np.inf), b * inv)  # 0 w <= b: always or never
    z0 = w_cmd * scale

    z = np.full((n, 2), np.nan)  # problems no stage solves stay NaN (infeasible)
    status = np.full(n, INFEASIBLE, dtype=np.int8)
    active = np.zeros((n, m), dtype=bool)
    mult = np.zeros((n, m))

    # stage 0: the command itself
    viol0 = np.einsum("nmk,nk->nm", Az, z0) - bz  # (n, m)
    ok0 = np.all(viol0 <= tol, axis=1)
    z[ok0] = z0[ok0]
    status[ok0] = INACTIVE
    todo = np.flatnonzero(~ok0 & np.all(np.isfinite(bz) | (bz > 0), axis=1))

    # stage 1: projection onto one violated row
    if todo.size:
        Ai, bi, zi, vi = Az[todo], bz[todo], z0[todo], viol0[todo]
        cand = zi[:, None, :] - vi[..., None] * Ai  # (k, m, 2) projections onto each line
        slack = np.einsum("kmj,kij->kmi", cand, Ai) - bi[:, None, :]  # (k, m cand, m rows)
        good = (vi > tol) & np.all(slack <= tol, axis=2) & np.isfinite(vi)
        hit = good.any(axis=1)
        j = np.argmax(good, axis=1)
        rows = np.flatnonzero(hit)
        idx = todo[rows]
        z[idx] = cand[rows, j[rows]]
        status[idx] = ACTIVE
        active[idx, j[rows]] = True
        mult[idx, j[rows]] = vi[rows, j[rows]]
        todo = todo[~hit]

    # stage 2: vertices of two rows, with multipliers >= 0
    if todo.size:
        pairs = np.array(list(combinations(range(m), 2)))
        Ai, bi, zi = Az[todo], bz[todo], z0[todo]
        a1, a2 = Ai[:, pairs[:, 0]], Ai[:, pairs[:, 1]]  # (k, p, 2)
        det = a1[..., 0] * a2[..., 1] - a1[..., 1] * a2[..., 0]
        regular = np.abs(det) > 1e-12
        dinv = np.where(regular, 1.0 / np.where(regular, det, 1.0), 0.0)
        b1, b2 = bi[:, pairs[:, 0]], bi[:, pairs[:, 1]]
        vert = np.stack([(b1 * a2[..., 1] - b2 * a1[..., 1]) * dinv, (a1[..., 0] * b2 - a2[..., 0] * b1) * dinv], -1)
        d = zi[:, None, :] - vert  # = l1 a1 + l2 a2
        l1 = (d[..., 0] * a2[..., 1] - d[..., 1] * a2[..., 0]) * dinv
        l2 = (a1[..., 0] * d[..., 1] - a1[..., 1] * d[..., 0]) * dinv
        slack = np.einsum("kpj,kij->kpi", vert, Ai) - bi[:, None, :]
        good = regular & (l1 >= -tol) & (l2 >= -tol) & np.all(slack <= tol, axis=2) & np.isfinite(b1 + b2)
        hit = good.any(axis=1)
        p = np.argmax(good, axis=1)
        rows = np.flatnonzero(hit)
        idx = todo[rows]
        z[idx] = vert[rows, p[rows]]
        status[idx] = ACTIVE
        active[idx, pairs[p[rows], 0]] = True
        active[idx, pairs[p[rows], 1]] = True
        mult[idx, pairs[p[rows], 0]] = np.maximum(l1[rows, p[rows]], 0.0)
        mult[idx, pairs[p[rows], 1]] = np.maximum(l2[rows, p[rows]], 0.0)
        todo = todo[~hit]

    z[todo] = np.nan
    w = z / scale
    # multipliers of the original problem: z-space multipliers over the row norms (and 2 for the 1/2 convention)
    mult = 2.0 * mult * inv
    return QPSolution(w, status, active, mult)


def _feasible(Az, bz, m, z0, z1, tol):  # pragma: no cover - compiled by numba with the loop below
    """Whether the point (z0, z1) meets every normalised row."""
    for q in range(m):
        if Az[q, 0] * z0 + Az[q, 1] * z1 - bz[q] > tol:
            return False
    return True


def _solve_loop(A, b, w_cmd, weights, low, high, tol, w_out, status_out, active_out, mult_out):  # pragma: no cover
    """The enumeration of :func:`solve_batch`, one problem at a time with early exit (compiled by numba)."""
    n, J = b.shape
    m = J + 4
    Az = np.empty((m, 2))
    bz = np.empty(m)
    inv = np.empty(m)
    viol = np.empty(m)
    s0, s1 = np.sqrt(weights[0]), np.sqrt(weights[1])
    for i in range(n):
        never = False
        for j in range(m):
            if j < J:
                a0, a1, bj = A[i, j, 0] / s0, A[i, j, 1] / s1, b[i, j]
            else:
                k = j - J  # box rows: w0 <= hi0, -w0 <= -lo0, w1 <= hi1, -w1 <= -lo1
                a0 = (1.0 if k == 0 else (-1.0 if k == 1 else 0.0)) / s0
                a1 = (1.0 if k == 2 else (-1.0 if k == 3 else 0.0)) / s1
                bj = high[0] if k == 0 else (-low[0] if k == 1 else (high[1] if k == 2 else -low[1]))
            norm = np.sqrt(a0 * a0 + a1 * a1)
            if norm < 1e-12:
                Az[j, 0] = Az[j, 1] = 0.0
                inv[j] = 0.0
                if bj >= -tol:
                    bz[j] = np.inf
                else:
                    bz[j] = -np.inf
                    never = True
            else:
                Az[j, 0], Az[j, 1] = a0 / norm, a1 / norm
                bz[j] = bj / norm
                inv[j] = 1.0 / norm
        for j in range(m):
            active_out[i, j] = False
            mult_out[i, j] = 0.0
        z0, z1 = w_cmd[i, 0] * s0, w_cmd[i, 1] * s1
        status_out[i] = _INFEASIBLE
        w_out[i, 0] = w_out[i, 1] = np.nan
        if never:
            continue
        feasible = True
        for j in range(m):
            viol[j] = Az[j, 0] * z0 + Az[j, 1] * z1 - bz[j]
            if viol[j] > tol:
                feasible = False
        if feasible:
            w_out[i, 0], w_out[i, 1] = z0 / s0, z1 / s1
            status_out[i] = _INACTIVE
            continue
        done = False
        for j in range(m):  # stage 1: one violated row
            if viol[j] <= tol or not np.isfinite(viol[j]):
                continue
            c0, c1 = z0 - viol[j] * Az[j, 0], z1 - viol[j] * Az[j, 1]
            if _feasible(Az, bz, m, c0, c1, tol):
                w_out[i, 0], w_out[i, 1] = c0 / s0, c1 / s1
                status_out[i] = _ACTIVE
                active_out[i, j] = True
                mult_out[i, j] = 2.0 * viol[j] * inv[j]
                done = True
                break
        if done:
            continue
        for j in range(m):  # stage 2: vertices, multipliers >= 0
            if not np.isfinite(bz[j]):
                continue
            for k in range(j + 1, m):
                if not np.isfinite(bz[k]):
                    continue
                det = Az[j, 0] * Az[k, 1] - Az[j, 1] * Az[k, 0]
                if abs(det) <= 1e-12:
                    continue
                dinv = 1.0 / det
                v0 = (bz[j] * Az[k, 1] - bz[k] * Az[j, 1]) * dinv
                v1 = (Az[j, 0] * bz[k] - Az[k, 0] * bz[j]) * dinv
                d0, d1 = z0 - v0, z1 - v1
                l1 = (d0 * Az[k, 1] - d1 * Az[k, 0]) * dinv
                l2 = (Az[j, 0] * d1 - Az[j, 1] * d0) * dinv
                if l1 < -tol or l2 < -tol:
                    continue
                if _feasible(Az, bz, m, v0, v1, tol):
                    w_out[i, 0], w_out[i, 1] = v0 / s0, v1 / s1
                    status_out[i] = _ACTIVE
                    active_out[i, j] = active_out[i, k] = True
                    mult_out[i, j] = 2.0 * max(l1, 0.0) * inv[j]
                    mult_out[i, k] = 2.0 * max(l2, 0.0) * inv[k]
                    done = True
                    break
            if done:
                break


_KERNEL: list = []


def _compiled_kernel():
    """The numba-compiled :func:`_solve_loop` (cached on disk), or None without numba."""
    if not _KERNEL:
        from viable_marine_env.kernel_ops import compiled_scalar_ops

        if compiled_scalar_ops() is None:  # numba missing, or VIABLE_MARINE_JIT=0
            _KERNEL.append(None)
        else:
            import numba

            global _feasible
            _feasible = numba.njit(cache=True)(_feasible)  # the loop calls it compiled
            _KERNEL.append(numba.njit(cache=True)(_solve_loop))
    return _KERNEL[0]


def _solve_compiled(kernel, A, b, w_cmd, weights, low, high, tol) -> QPSolution:
    n, J = b.shape
    w = np.empty((n, 2))
    status = np.empty(n, dtype=np.int8)
    active = np.empty((n, J + 4), dtype=np.bool_)
    mult = np.empty((n, J + 4))
    kernel(np.ascontiguousarray(A), np.ascontiguousarray(b), np.ascontiguousarray(w_cmd), weights, low, high,
           tol, w, status, active, mult)
    return QPSolution(w, status, active, mult)


_BOX_FACES = np.array([[1.0, 0, 0], [-1.0, 0, 0], [0, 1.0, 0], [0, -1.0, 0]])
_BOX_FACES.flags.writeable = False


@lru_cache(maxsize=16)
def _triples(m: int) -> np.ndarray:
    """The index triples of ``m`` planes (read only: shared by every call)."""
    triples = np.array(list(combinations(range(m), 3)))
    triples.flags.writeable = False
    return triples


def _least_violation_loop(A, b, low, high, triples, t_out, w_out):  # pragma: no cover - compiled by numba
    """The loop of :func:`least_violation` over the problems: the same planes, triples and tests, each 3x3
    system solved by Cramer's rule (the numpy path uses LU: the two agree to rounding, a test checks it)."""
    n, J = b.shape
    m = J + 4
    P = np.empty((m, 3))
    q = np.empty(m)
    usable = np.empty(m, dtype=np.bool_)
    for i in range(n):
        for j in range(J):
            a0, a1 = A[i, j, 0], A[i, j, 1]
            norm = np.sqrt(a0 * a0 + a1 * a1)
            usable[j] = norm > 1e-12
            inv = 1.0 / norm if usable[j] else 0.0
            P[j, 0], P[j, 1], P[j, 2] = a0 * inv, a1 * inv, -1.0
            q[j] = b[i, j] * inv if usable[j] else np.inf
        for k in range(4):
            usable[J + k] = True
            P[J + k, 0] = P[J + k, 1] = P[J + k, 2] = 0.0
        P[J, 0], q[J] = 1.0, high[0]
        P[J + 1, 0], q[J + 1] = -1.0, -low[0]
        P[J + 2, 1], q[J + 2] = 1.0, high[1]
        P[J + 3, 1], q[J + 3] = -1.0, -low[1]
        best_t = np.inf
        best0 = best1 = 0.0
        for r in range(triples.shape[0]):
            ia, ib, ic = triples[r, 0], triples[r, 1], triples[r, 2]
            if not (usable[ia] and usable[ib] and usable[ic]):
                continue
            a00, a01, a02 = P[ia, 0], P[ia, 1], P[ia, 2]
            a10, a11, a12 = P[ib, 0], P[ib, 1], P[ib, 2]
            a20, a21, a22 = P[ic, 0], P[ic, 1], P[ic, 2]
            c00 = a11 * a22 - a12 * a21
            c01 = a12 * a20 - a10 * a22
            c02 = a10 * a21 - a11 * a20
            det = a00 * c00 + a01 * c01 + a02 * c02
            if not abs(det) > 1e-12:
                continue
            r0, r1, r2 = q[ia], q[ib], q[ic]
            x0 = (r0 * c00 + a01 * (a12 * r2 - r1 * a22) + a02 * (r1 * a21 - a11 * r2)) / det
            x1 = (a00 * (r1 * a22 - a12 * r2) + r0 * c01 + a02 * (a10 * r2 - r1 * a20)) / det
            x2 = (a00 * (a11 * r2 - r1 * a21) + a01 * (r1 * a20 - a10 * r2) + r0 * c02) / det
            if not x2 < best_t:  # the first of the smallest, as numpy's argmin
                continue
            feasible = True
            for k in range(m):
                if usable[k] and P[k, 0] * x0 + P[k, 1] * x1 + P[k, 2] * x2 - q[k] > 1e-9 * (1.0 + abs(q[k])):
                    feasible = False
                    break
            if feasible:
                best_t, best0, best1 = x2, x0, x1
        if best_t == np.inf:  # without a usable row the violation is that of the constant rows: the box centre
            t_out[i] = 0.0
            w_out[i, 0], w_out[i, 1] = 0.5 * (low[0] + high[0]), 0.5 * (low[1] + high[1])
        else:  # a vertex on a box face, up to the roundoff of the 3x3 solve
            t_out[i] = best_t
            w_out[i, 0] = min(max(best0, low[0]), high[0])
            w_out[i, 1] = min(max(best1, low[1]), high[1])


_LV_KERNEL: list = []


def _compiled_least_violation():
    """The numba-compiled :func:`_least_violation_loop` (cached on disk), or None without numba."""
    if not _LV_KERNEL:
        from viable_marine_env.kernel_ops import compiled_scalar_ops

        if compiled_scalar_ops() is None:
            _LV_KERNEL.append(None)
        else:
            import numba

            _LV_KERNEL.append(numba.njit(cache=True)(_least_violation_loop))
    return _LV_KERNEL[0]


def least_violation(A, b, low, high, accelerate: bool | None = None) -> tuple[np.ndarray, np.ndarray]:
    """``min_w max_j (A_j w - b_j) / ||A_j||`` over the box, exactly: ``(t*, w*)`` per problem.

    An LP in ``(w, t)``; its optimum is a vertex where three of the planes ``A_j w - ||A_j|| t = b_j``
    and the box faces meet, so all triples are enumerated (this runs only for infeasible problems).

    :param accelerate: the compiled loop (default: with numba; the backup of the robust filter under a
        current runs on ~10% of the steps, where numpy's per-call cost dominated training); ``False``: numpy
    """
    A = np.asarray(A, dtype=float)
    b = np.asarray(b, dtype=float)
    n, J = b.shape
    kernel = _compiled_least_violation() if accelerate in (None, True) else None
    if kernel is not None:
        t_star, w_star = np.empty(n), np.empty((n, 2))
        low2 = np.ascontiguousarray(np.broadcast_to(np.asarray(low, dtype=float), (2,)))
        high2 = np.ascontiguousarray(np.broadcast_to(np.asarray(high, dtype=float), (2,)))
        kernel(np.ascontiguousarray(A), np.ascontiguousarray(b), low2, high2, _triples(J + 4), t_star, w_star)
        return t_star, w_star
    norm = np.linalg.norm(A, axis=2)
    keep = norm > _ZERO_ROW
    inv = np.where(keep, 1.0 / np.where(keep, norm, 1.0), 0.0)
    # unit rows: planes in (w0, w1, t), (A_j / ||A_j||, -1) . x <= b_j / ||A_j||; box faces (+-e_i, 0) . x <= bound
    rows = np.concatenate([A * inv[..., None], -np.ones((n, J, 1))], axis=2)
    low = np.broadcast_to(np.asarray(low, dtype=float), (n, 2))
    high = np.broadcast_to(np.asarray(high, dtype=float), (n, 2))
    box = np.broadcast_to(_BOX_FACES, (n, 4, 3))
    P = np.concatenate([rows, box], axis=1)
    q = np.concatenate([np.where(keep, b * inv, np.inf), high[:, :1], -low[:, :1], high[:, 1:], -low[:, 1:]], axis=1)
    triples = _triples(J + 4)
    M = P[:, triples]  # (n, T, 3, 3)
    rhs = q[:, triples]  # (n, T, 3)
    with np.errstate(all="ignore"):  # singular triples (parallel planes) are expected and skipped
        det = np.linalg.det(M)
    regular = (np.abs(det) > 1e-12) & np.all(np.isfinite(rhs), axis=2)
    M = np.where(regular[..., None, None], M, np.eye(3))
    x = np.linalg.solve(M, np.where(regular[..., None], rhs, 0.0)[..., None])[..., 0]  # (n, T, 3)
    slack = np.einsum("ntk,nik->nti", x, P) - q[:, None, :]
    feasible = regular & np.all(slack <= 1e-9 * (1.0 + np.abs(q[:, None, :])), axis=2)
    t = np.where(feasible, x[..., 2], np.inf)
    best = np.argmin(t, axis=1)
    t_star = t[np.arange(n), best]
    # a vertex on a box face, up to the roundoff of the 3x3 solve (|t*| can be ~1e6 for a nearly-zero row)
    w_star = np.clip(x[np.arange(n), best, :2], low, high)
    # without a usable row (all rows zero) the violation is that of the constant rows; keep the box centre
    none = ~np.isfinite(t_star)
    if none.any():
        w_star[none] = 0.5 * (low[none] + high[none])
        t_star[none] = 0.0
    return t_star, w_star


def solve_qpsolvers(A, b, w_cmd, weights, low, high, solver: str = "osqp", **solver_options) -> np.ndarray:
    """The same QP, one problem at a time, with a ``qpsolvers`` backend (NaN where it fails).

    For OSQP pass tight tolerances (``eps_abs=1e-10, eps_rel=1e-10, polish=True``) to agree with
    :func:`solve_batch` to 1e-6; with its defaults (eps 1e-3, no polishing) it is off by up to 0.3 on
    ``scripts/bench_speed.py``'s problems (its table gives the median too).
    """
    A = np.asarray(A, dtype=float)
    b = np.asarray(b, dtype=float)
    w_cmd = np.asarray(w_cmd, dtype=float)
    n = A.shape[0]
    weights = np.broadcast_to(np.asarray(weights, dtype=float), (n, 2))
    low = np.broadcast_to(np.asarray(low, dtype=float), (n, 2))
    high = np.broadcast_to(np.asarray(high, dtype=float), (n, 2))
    out = np.full((n, 2), np.nan)
    solver_options = {"verbose": False, **solver_options}
    for i in range(n):
        try:
            sol = _solve_one(A, b, w_cmd, weights, low, high, solver, i, solver_options)
        except Exception:  # a backend's failure is reported as NaN, never raised into an episode
            sol = None
        if sol is not None and np.all(np.isfinite(sol)):
            out[i] = sol
    return out


def meets_rows(A, b, w, low, high, tol: float = ANSWER_TOL) -> np.ndarray:
    """Whether each answer ``w`` (N, 2) meets its rows, ``(A_j w - b_j) / ||A_j|| <= tol`` (``<= tol`` for a
    row shorter than 1), and the box within ``tol`` of its span. NaN answers fail."""
    A = np.asarray(A, dtype=float)
    w = np.asarray(w, dtype=float)
    norm = np.linalg.norm(A, axis=2)
    with np.errstate(invalid="ignore"):
        excess = np.einsum("njk,nk->nj", A, w) - np.asarray(b, dtype=float)
        rows_ok = np.all(excess <= tol * np.maximum(norm, 1.0), axis=1)
        low, high = np.asarray(low, dtype=float), np.asarray(high, dtype=float)
        span = high - low
        box_ok = np.all((w >= low - tol * span) & (w <= high + tol * span), axis=1)
    return rows_ok & box_ok & np.all(np.isfinite(w), axis=1)


def check_solver_options(solver: str, **solver_options: Any) -> None:
    """Raise a ``ValueError`` naming the options if ``solver`` refuses them, by a trial solve of a small QP
    (the backends raise on unknown settings, each in its own way; a refused option would otherwise send every
    filter call to the backup)."""
    A, b = np.array([[[1.0, 1.0]]]), np.array([[0.5]])
    try:
        _solve_one(A, b, np.array([[1.0, 1.0]]), np.ones((1, 2)), -np.ones((1, 2)), np.ones((1, 2)), solver, 0,
                   {"verbose": False, **solver_options})
    except Exception as error:  # each backend raises its own type (TypeError, ValueError, AttributeError, ...)
        raise ValueError(f"solver options {solver_options!r} are not accepted by solver={solver!r}: "
                         f"{type(error).__name__}: {error}") from None


def _solve_one(A, b, w_cmd, weights, low, high, solver, i, solver_options):
    """Problem ``i`` of the batch through ``qpsolvers.solve_qp`` (its exceptions are the caller's)."""
    import qpsolvers

    P = 2.0 * np.diag(weights[i])
    qv = -2.0 * weights[i] * w_cmd[i]
    G = A[i]
    if solver in ("osqp", "scs", "highs"):  # these take sparse matrices (no conversion notice)
        from scipy.sparse import csc_matrix

        P, G = csc_matrix(P), csc_matrix(G)
    return qpsolvers.solve_qp(P, qv, G, b[i], lb=low[i], ub=high[i], solver=solver, **solver_options)

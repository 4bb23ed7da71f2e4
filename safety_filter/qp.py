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

Each method is written once, in one compiled loop, :func:`decide_with_scratch` (the QP, the LP, the filter's
decision and its diagnostics; :func:`decide` is that loop with its scratch allocated); :func:`solve_batch` and
:func:`least_violation` are that loop in one mode. A numpy reference of each lives in
``tests/reference_filter.py``, where it checks this one.
"""

from __future__ import annotations

from enum import IntEnum
from functools import lru_cache
from itertools import combinations
from typing import Any, NamedTuple

import numpy as np

__all__ = ["QPSolution", "solve_batch", "solve_qpsolvers", "least_violation", "stack_bounds", "meets_rows",
           "check_solver_options", "decide", "decide_with_scratch", "decide_work_size", "pack_parameters",
           "FilterStatus", "INACTIVE", "ACTIVE", "INFEASIBLE", "OSQP_TIGHT", "ANSWER_TOL"]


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
_BACKUP = _INFEASIBLE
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


def _jit(function):
    """``numba.njit(cache=True)``, or the function itself under ``VIABLE_MARINE_JIT=0`` (the same code, run by
    Python: one implementation, compiled or not)."""
    from viable_marine_env.kernel_ops import compiled_scalar_ops

    if compiled_scalar_ops() is None:
        return function
    import numba

    return numba.njit(cache=True)(function)


#: what :func:`decide` computes: the exact QP alone (:func:`solve_batch`), the least-violation LP alone
#: (:func:`least_violation`), the filter's decision (QP, then the backup where it has no answer, then the
#: diagnostics), the same decision on a backend's checked answer (``w``, ``status`` given), the diagnostics alone
MODE_QP, MODE_LP, MODE_FILTER, MODE_CHECKED, MODE_DIAGNOSE = 0, 1, 2, 3, 4
#: ``reason`` codes of :func:`decide` (``info["backup_reason"]``: "", "infeasible", "solver", "invalid_command")
REASON_NONE, REASON_INFEASIBLE, REASON_SOLVER, REASON_INVALID = 0, 1, 2, 3


@_jit
def _feasible(Az0, Az1, bz, m, z0, z1, tol):  # pragma: no cover - compiled by numba
    """Whether the point (z0, z1) meets every normalised row."""
    for q in range(m):
        if Az0[q] * z0 + Az1[q] * z1 - bz[q] > tol:
            return False
    return True


@_jit
def decide_work_size(J):  # pragma: no cover - compiled by numba
    """The number of float64 :func:`decide_with_scratch` needs as scratch for ``J`` rows."""
    m = J + 4
    return 10 * m + J + (2 * m + 7) // 8  # eight flags per float64 (the two boolean arrays)


@_jit
def decide(A, b, w_cmd, par, tol, mode, relaxed, triples, w, status, invalid, backup, reason, violation, active_all,
           mult, margins, active, correction, intervened, u_nom, u_applied):  # pragma: no cover - compiled by numba
    """:func:`decide_with_scratch` with its scratch allocated here (the batch callers: one allocation per call)."""
    decide_with_scratch(np.empty(decide_work_size(b.shape[1])), A, b, w_cmd, par, tol, mode, relaxed, triples, w,
                        status, invalid, backup, reason, violation, active_all, mult, margins, active, correction,
                        intervened, u_nom, u_applied)


@_jit
def decide_with_scratch(work, A, b, w_cmd, par, tol, mode, relaxed, triples, w, status, invalid, backup, reason,
                        violation, active_all, mult, margins, active, correction, intervened, u_nom,
                        u_applied):  # pragma: no cover - compiled by numba
    """The one compiled loop of the QP, its least-violation LP and the filter's decision, over a batch.

    Each problem ``i``: rows ``A[i]`` (J, 2), ``b[i]`` (J,), command ``w_cmd[i]``; ``par`` (1, 6) shared or
    (N, 6) per problem: ``(W_0, W_1, low_0, low_1, high_0, high_1)``; ``triples`` the index triples of the J + 4
    planes (:func:`_triples`). One body per method, whatever the caller (a call per problem with a dozen array
    arguments would cost as much as the problem):

    - **the QP** (stages of the module docstring, early exit): ``w[i]`` (NaN when infeasible), ``status[i]``
      and, in ``MODE_QP``, ``active_all[i]`` and ``mult[i]`` (N, J + 4) (box rows last);
    - **the LP** ``min_w max_j (A_j w - b_j) / ||A_j||`` over the box (every vertex of three planes, Cramer's
      rule; the first of the smallest): ``MODE_LP`` writes ``t*`` into ``violation[i]`` and ``w*`` into ``w[i]``;
    - **the filter** (``MODE_FILTER``; ``MODE_CHECKED`` takes ``w[i]``, ``status[i]`` from a backend): a NaN/inf
      command is filtered as "stop"; where the QP has no answer, the LP, then with ``relaxed`` the QP with every
      row loosened by the least violation (feasible by construction; its answer, else ``w*``), otherwise ``w[i]``
      is left NaN for the caller's backup law. Writes ``status`` (FilterStatus), ``invalid``, ``backup``,
      ``reason``, ``violation`` (``max(t*, 0)``, 0 without backup), then the diagnostics;
    - **the diagnostics** (also alone in ``MODE_DIAGNOSE``, from ``w``, ``invalid``, ``backup``): the row slacks
      ``margins = b - A w``, ``active`` (slack <= 1e-8 (1 + ||A_j||)), the weighted ``correction`` (0 for an
      invalid command), ``intervened``, and the copies ``u_nom``, ``u_applied``.

    Arrays a mode does not write may be of any size. ``work`` (float64, C-contiguous, at least
    :func:`decide_work_size` ``(J)`` long) is the scratch: a caller that decides one problem at a time passes
    the same buffer each time (an allocation costs as much as a small problem's solve).
    """
    n, J = b.shape
    m = J + 4
    # the scratch as 1-d slices (a reshape would cost a call per decision): Az0, Az1 the unit rows in z,
    # P0, P1, P2 the LP's planes in (w0, w1, t)
    Az0, Az1, bz, inv = work[0:m], work[m:2 * m], work[2 * m:3 * m], work[3 * m:4 * m]
    viol, mul, q = work[4 * m:5 * m], work[5 * m:6 * m], work[6 * m:7 * m]
    P0, P1, P2 = work[7 * m:8 * m], work[8 * m:9 * m], work[9 * m:10 * m]
    b_rel = work[10 * m:10 * m + J]
    flags = work[10 * m + J:decide_work_size(J)].view(np.bool_)
    act = flags[0:m]
    usable = flags[m:2 * m]
    K = par.shape[0]
    filtering = mode == MODE_FILTER or mode == MODE_CHECKED
    for i in range(n):
        k = min(i, K - 1)
        s0, s1 = np.sqrt(par[k, 0]), np.sqrt(par[k, 1])
        lo0, lo1, hi0, hi1 = par[k, 2], par[k, 3], par[k, 4], par[k, 5]
        c0, c1 = w_cmd[i, 0], w_cmd[i, 1]
        lw0 = lw1 = 0.0
        if mode == MODE_DIAGNOSE:
            bad, failed = invalid[i], backup[i]
            w0, w1 = w[i, 0], w[i, 1]
        else:
            bad = not (np.isfinite(c0) and np.isfinite(c1))
            if bad:  # no command to project: "stop"
                c0 = c1 = 0.0
            st = _INFEASIBLE
            w0 = w1 = np.nan
            if mode == MODE_CHECKED:
                st, w0, w1 = status[i], w[i, 0], w[i, 1]
            failed = False
            t_star = 0.0
            for attempt in range(2):  # 0: the rows; 1: the rows loosened by the least violation
                if attempt == 1 or mode == MODE_QP or mode == MODE_FILTER:
                    # ---- the QP: z = sqrt(W) w, unit rows, the box as four rows -------------------------
                    never = False
                    for j in range(m):
                        if j < J:
                            a0, a1 = A[i, j, 0] / s0, A[i, j, 1] / s1
                            bj = b[i, j] if attempt == 0 else b_rel[j]
                        else:
                            kk = j - J  # box rows: w0 <= hi0, -w0 <= -lo0, w1 <= hi1, -w1 <= -lo1
                            a0 = (1.0 if kk == 0 else (-1.0 if kk == 1 else 0.0)) / s0
                            a1 = (1.0 if kk == 2 else (-1.0 if kk == 3 else 0.0)) / s1
                            bj = hi0 if kk == 0 else (-lo0 if kk == 1 else (hi1 if kk == 2 else -lo1))
                        norm = np.sqrt(a0 * a0 + a1 * a1)
                        # a constant row (0 w <= b: always or never) by the row's own length, as the LP decides
                        if j < J and np.sqrt(A[i, j, 0] * A[i, j, 0] + A[i, j, 1] * A[i, j, 1]) <= _ZERO_ROW:
                            Az0[j] = Az1[j] = 0.0
                            inv[j] = 0.0
                            if bj >= -tol:
                                bz[j] = np.inf
                            else:
                                bz[j] = -np.inf
                                never = True
                        else:
                            Az0[j], Az1[j] = a0 / norm, a1 / norm
                            bz[j] = bj / norm
                            inv[j] = 1.0 / norm
                    for j in range(m):
                        act[j] = False
                        mul[j] = 0.0
                    z0, z1 = c0 * s0, c1 * s1
                    st = _INFEASIBLE
                    w0 = w1 = np.nan
                    if not never:
                        feasible = True  # stage 0: the command itself
                        for j in range(m):
                            viol[j] = Az0[j] * z0 + Az1[j] * z1 - bz[j]
                            if viol[j] > tol:
                                feasible = False
                        if feasible:
                            w0, w1 = z0 / s0, z1 / s1
                            st = _INACTIVE
                        else:
                            for j in range(m):  # stage 1: one violated row
                                if viol[j] <= tol or not np.isfinite(viol[j]):
                                    continue
                                p0, p1 = z0 - viol[j] * Az0[j], z1 - viol[j] * Az1[j]
                                if _feasible(Az0, Az1, bz, m, p0, p1, tol):
                                    w0, w1 = p0 / s0, p1 / s1
                                    st = _ACTIVE
                                    act[j] = True
                                    mul[j] = 2.0 * viol[j] * inv[j]  # the original problem's (1/2 convention)
                                    break
                        if st == _INFEASIBLE:
                            for j in range(m):  # stage 2: vertices, multipliers >= 0
                                if not np.isfinite(bz[j]):
                                    continue
                                for kk in range(j + 1, m):
                                    if not np.isfinite(bz[kk]):
                                        continue
                                    det = Az0[j] * Az1[kk] - Az1[j] * Az0[kk]
                                    if abs(det) <= 1e-12:
                                        continue
                                    dinv = 1.0 / det
                                    v0 = (bz[j] * Az1[kk] - bz[kk] * Az1[j]) * dinv
                                    v1 = (Az0[j] * bz[kk] - Az0[kk] * bz[j]) * dinv
                                    d0, d1 = z0 - v0, z1 - v1
                                    l1 = (d0 * Az1[kk] - d1 * Az0[kk]) * dinv
                                    l2 = (Az0[j] * d1 - Az1[j] * d0) * dinv
                                    if l1 < -tol or l2 < -tol:
                                        continue
                                    if _feasible(Az0, Az1, bz, m, v0, v1, tol):
                                        w0, w1 = v0 / s0, v1 / s1
                                        st = _ACTIVE
                                        act[j] = act[kk] = True
                                        mul[j] = 2.0 * max(l1, 0.0) * inv[j]
                                        mul[kk] = 2.0 * max(l2, 0.0) * inv[kk]
                                        break
                                if st != _INFEASIBLE:
                                    break
                if attempt == 1:  # the relaxed QP's answer, else the least-violating w*
                    if st == _INFEASIBLE or not (np.isfinite(w0) and np.isfinite(w1)):
                        w0, w1 = lw0, lw1
                    break
                if mode == MODE_QP:
                    break
                failed = mode == MODE_LP or st == _INFEASIBLE or not (np.isfinite(w0) and np.isfinite(w1))
                if not failed:
                    break
                # ---- the LP in (w0, w1, t): planes (A_j / ||A_j||, -1) . x <= b_j / ||A_j|| and the box faces
                for j in range(J):
                    a0, a1 = A[i, j, 0], A[i, j, 1]
                    norm = np.sqrt(a0 * a0 + a1 * a1)
                    usable[j] = norm > _ZERO_ROW
                    rn = 1.0 / norm if usable[j] else 0.0
                    P0[j], P1[j], P2[j] = a0 * rn, a1 * rn, -1.0
                    q[j] = b[i, j] * rn if usable[j] else np.inf
                for j in range(J, m):
                    usable[j] = True
                    P0[j] = P1[j] = P2[j] = 0.0
                P0[J], q[J] = 1.0, hi0
                P0[J + 1], q[J + 1] = -1.0, -lo0
                P1[J + 2], q[J + 2] = 1.0, hi1
                P1[J + 3], q[J + 3] = -1.0, -lo1
                best_t = np.inf
                best0 = best1 = 0.0
                for r in range(triples.shape[0]):
                    ia, ib, ic = triples[r, 0], triples[r, 1], triples[r, 2]
                    if not (usable[ia] and usable[ib] and usable[ic]):
                        continue
                    a00, a01, a02 = P0[ia], P1[ia], P2[ia]
                    a10, a11, a12 = P0[ib], P1[ib], P2[ib]
                    a20, a21, a22 = P0[ic], P1[ic], P2[ic]
                    e00 = a11 * a22 - a12 * a21
                    e01 = a12 * a20 - a10 * a22
                    e02 = a10 * a21 - a11 * a20
                    det = a00 * e00 + a01 * e01 + a02 * e02
                    if not abs(det) > 1e-12:
                        continue
                    r0, r1, r2 = q[ia], q[ib], q[ic]
                    x0 = (r0 * e00 + a01 * (a12 * r2 - r1 * a22) + a02 * (r1 * a21 - a11 * r2)) / det
                    x1 = (a00 * (r1 * a22 - a12 * r2) + r0 * e01 + a02 * (a10 * r2 - r1 * a20)) / det
                    x2 = (a00 * (a11 * r2 - r1 * a21) + a01 * (r1 * a20 - a10 * r2) + r0 * e02) / det
                    if not x2 < best_t:  # the first of the smallest
                        continue
                    feasible = True
                    for kk in range(m):
                        if usable[kk] and P0[kk] * x0 + P1[kk] * x1 + P2[kk] * x2 - q[kk] > 1e-9 * (1.0 + abs(q[kk])):
                            feasible = False
                            break
                    if feasible:
                        best_t, best0, best1 = x2, x0, x1
                if best_t == np.inf:  # without a usable row the violation is the constant rows': the box centre
                    t_star, lw0, lw1 = 0.0, 0.5 * (lo0 + hi0), 0.5 * (lo1 + hi1)
                else:  # a vertex on a box face, up to the roundoff of the 3x3 solve
                    t_star, lw0, lw1 = best_t, min(max(best0, lo0), hi0), min(max(best1, lo1), hi1)
                if mode == MODE_LP:
                    w0, w1 = lw0, lw1
                    break
                w0 = w1 = np.nan
                if not relaxed:  # the caller's backup law decides
                    break
                for j in range(J):
                    b_rel[j] = b[i, j] + (max(t_star, 0.0) + 1e-9) * np.sqrt(A[i, j, 0] * A[i, j, 0]
                                                                              + A[i, j, 1] * A[i, j, 1])
            w[i, 0], w[i, 1] = w0, w1
            if mode == MODE_QP:
                status[i] = st
                for j in range(m):
                    active_all[i, j] = act[j]
                    mult[i, j] = mul[j]
                continue
            if mode == MODE_LP:
                violation[i] = t_star
                continue
            violation[i] = max(t_star, 0.0) if failed else 0.0
            invalid[i] = bad
            reason[i] = (REASON_INVALID if bad else (REASON_NONE if not failed else (
                REASON_INFEASIBLE if violation[i] > tol else REASON_SOLVER)))
            status[i] = _BACKUP if (failed or bad) else st
            backup[i] = failed or bad
            failed = failed or bad
        # ---- the diagnostics at the applied command ---------------------------------------------------------
        d_u, d_r = w0 - c0, w1 - c1
        corr = 0.0 if bad else np.sqrt(par[k, 0] * d_u * d_u + par[k, 1] * d_r * d_r)
        correction[i] = corr
        intervened[i] = bad or failed or corr > 1e-12
        for j in range(J):
            a_u, a_r = A[i, j, 0], A[i, j, 1]
            margin = b[i, j] - (a_u * w0 + a_r * w1)
            margins[i, j] = margin
            active[i, j] = margin <= 1e-8 * (1.0 + np.sqrt(a_u * a_u + a_r * a_r))
        u_nom[i, 0], u_nom[i, 1] = w_cmd[i, 0], w_cmd[i, 1]
        u_applied[i, 0], u_applied[i, 1] = w0, w1


# placeholders for the arrays a mode does not write (never written: shared)
_NONE_F, _NONE_B, _NONE_I = np.empty((1, 1)), np.empty((1, 1), dtype=np.bool_), np.empty(1, dtype=np.int8)
_NONE_F1, _NONE_B1 = _NONE_F[0], _NONE_B[0]


def pack_parameters(weights, low, high) -> np.ndarray:
    """``(W_0, W_1, low_0, low_1, high_0, high_1)`` as :func:`decide`'s ``par``: ``(1, 6)`` for ``(2,)`` inputs,
    ``(N, 6)`` if any is ``(N, 2)``."""
    if (type(weights) is np.ndarray and type(low) is np.ndarray and type(high) is np.ndarray  # noqa: E721
            and weights.shape == low.shape == high.shape == (2,)):  # the common case, without broadcasting
        return np.concatenate((weights, low, high)).astype(float, copy=False).reshape(1, 6)
    parts = [np.asarray(v, dtype=float) for v in (weights, low, high)]
    n = max(1 if p.ndim == 1 else p.shape[0] for p in parts)
    return np.ascontiguousarray(np.concatenate([np.broadcast_to(p, (n, 2)) for p in parts], axis=1))


def solve_batch(A, b, w_cmd, weights, low, high, tol: float = FEAS_TOL) -> QPSolution:
    """Exact solution of the batched 2-variable QP (see the module docstring), one compiled loop.

    :param A: ``(N, J, 2)`` rows of ``A w <= b``
    :param b: ``(N, J)``
    :param w_cmd: ``(N, 2)`` commanded values
    :param weights: ``(2,)`` or ``(N, 2)`` diagonal of W, > 0
    :param low: ``(2,)`` or ``(N, 2)`` lower bounds of w
    :param high: ``(2,)`` or ``(N, 2)`` upper bounds of w
    :param tol: feasibility tolerance of the normalised rows
    """
    A = np.ascontiguousarray(A, dtype=float)
    b = np.ascontiguousarray(b, dtype=float)
    w_cmd = np.ascontiguousarray(w_cmd, dtype=float)
    n, J = b.shape
    w = np.empty((n, 2))
    status = np.empty(n, dtype=np.int8)
    active = np.empty((n, J + 4), dtype=np.bool_)
    mult = np.empty((n, J + 4))
    _solve_entry(A, b, w_cmd, pack_parameters(weights, low, high), float(tol), _triples(J + 4), w, status, active,
                 mult)
    return QPSolution(w, status, active, mult)


@_jit
def _solve_entry(A, b, w_cmd, par, tol, triples, w, status, active, mult):  # pragma: no cover - compiled by numba
    """:func:`decide` in ``MODE_QP`` with its unused arrays made here (ten arguments from Python, not 22)."""
    none_f, none_b, none_i = np.empty((1, 1)), np.empty((1, 1), dtype=np.bool_), np.empty(1, dtype=np.int8)
    decide(A, b, w_cmd, par, tol, MODE_QP, False, triples, w, status, none_b[0], none_b[0], none_i, none_f[0], active,
           mult, none_f, none_b, none_f[0], none_b[0], none_f, none_f)


@lru_cache(maxsize=16)
def _triples(m: int) -> np.ndarray:
    """The index triples of ``m`` planes (read only: shared by every call)."""
    triples = np.array(list(combinations(range(m), 3)), dtype=np.int64)
    triples.flags.writeable = False
    return triples


def least_violation(A, b, low, high) -> tuple[np.ndarray, np.ndarray]:
    """``min_w max_j (A_j w - b_j) / ||A_j||`` over the box, exactly: ``(t*, w*)`` per problem.

    An LP in ``(w, t)``; its optimum is a vertex where three of the planes ``A_j w - ||A_j|| t = b_j``
    and the box faces meet, so all triples are enumerated (the LP of :func:`decide`; it runs only for
    infeasible problems). Rows shorter than 1e-12 are left out; without any usable row ``t* = 0`` at the
    box centre.

    :param A: ``(N, J, 2)``
    :param b: ``(N, J)``
    :param low: ``(2,)`` lower bounds of w
    :param high: ``(2,)`` upper bounds of w
    """
    A = np.ascontiguousarray(A, dtype=float)
    b = np.ascontiguousarray(b, dtype=float)
    n, J = b.shape
    t_star, w_star = np.empty(n), np.empty((n, 2))
    decide(A, b, np.zeros((n, 2)), pack_parameters(np.ones(2), low, high), FEAS_TOL, MODE_LP, False,
           _triples(J + 4), w_star, _NONE_I, _NONE_B1, _NONE_B1, _NONE_I, t_star, _NONE_B, _NONE_F, _NONE_F,
           _NONE_B, _NONE_F1, _NONE_B1, _NONE_F, _NONE_F)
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

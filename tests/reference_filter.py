"""A pure-numpy reference of the filter's compiled loops (safety_filter.qp, safety_filter.filters), kept here
only to check them: the QP's stages vectorised over the batch, the least-violation LP by LU solves of every
triple, and the filter's decision (relaxed backup) and diagnostics as array operations. The library has one
implementation of each (the compiled one); this is a second, independent writing of the same method."""

from itertools import combinations

import numpy as np

from safety_filter.qp import ACTIVE, FEAS_TOL, INACTIVE, INFEASIBLE, QPSolution, stack_bounds


def _triples(m):
    return np.array(list(combinations(range(m), 3)))

_ZERO_ROW = 1e-12
_BOX_FACES = np.array([[1.0, 0, 0], [-1.0, 0, 0], [0, 1.0, 0], [0, -1.0, 0]])
STATUS_NAMES = np.array(["inactive", "active", "backup"])


def solve_batch(A, b, w_cmd, weights, low, high, tol=FEAS_TOL) -> QPSolution:
    """The exact QP of :func:`safety_filter.qp.solve_batch`, its three stages vectorised."""
    A = np.asarray(A, dtype=float)
    b = np.asarray(b, dtype=float)
    w_cmd = np.asarray(w_cmd, dtype=float)
    n = A.shape[0]
    A, b = stack_bounds(A, b, low, high)
    m = A.shape[1]
    scale = np.sqrt(np.broadcast_to(np.asarray(weights, dtype=float), (n, 2)))
    # z = sqrt(W) w: rows become A_j / sqrt(W); normalise each row to unit length
    Az = A / scale[:, None, :]
    norm = np.hypot(Az[..., 0], Az[..., 1])
    zero = np.hypot(A[..., 0], A[..., 1]) <= _ZERO_ROW  # a constant row by its own length, as the LP decides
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




def least_violation(A, b, low, high):
    """:func:`safety_filter.qp.least_violation` by LU solves of every triple of planes."""
    A = np.asarray(A, dtype=float)
    b = np.asarray(b, dtype=float)
    n, J = b.shape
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



def filter_decision(rows, w_nom, weights, low, high):
    """What :meth:`safety_filter.QPSafetyFilter.filter` (exact solver, relaxed backup) returns for the rows,
    as array operations: ``(w, info)``."""
    w_nom = np.asarray(w_nom, dtype=float)
    invalid = ~np.isfinite(w_nom).all(axis=1)
    w_ref = np.where(invalid[:, None], 0.0, w_nom)
    sol = solve_batch(rows.A, rows.b, w_ref, weights, low, high)
    w, status = sol.w.copy(), sol.status.astype(np.int64)
    failed = (status == INFEASIBLE) | ~np.isfinite(w).all(axis=1)
    violation = np.zeros(len(w))
    if failed.any():
        sub_A, sub_b = rows.A[failed], rows.b[failed]
        t_star, w_star = least_violation(sub_A, sub_b, low, high)
        t_pos = np.maximum(t_star, 0.0)
        norm = np.linalg.norm(sub_A, axis=2)
        relaxed = solve_batch(sub_A, sub_b + (t_pos[:, None] + 1e-9) * norm, w_ref[failed], weights, low, high)
        w[failed] = np.where((relaxed.status == INFEASIBLE)[:, None] | ~np.isfinite(relaxed.w), w_star, relaxed.w)
        violation[failed] = t_pos
    status = np.where(failed | invalid, 2, status)
    d = w - w_nom
    correction = np.sqrt(weights[0] * d[:, 0] ** 2 + weights[1] * d[:, 1] ** 2)
    correction[invalid] = 0.0
    margins = rows.b - (rows.A[..., 0] * w[:, :1] + rows.A[..., 1] * w[:, 1:])
    info = {
        "u_nom": w_nom.copy(), "u_applied": w.copy(),
        "intervened": invalid | (status == 2) | (correction > 1e-12),
        "status": STATUS_NAMES[status], "backup": status == 2, "invalid_command": invalid,
        "active_rows": margins <= 1e-8 * (1.0 + np.hypot(rows.A[..., 0], rows.A[..., 1])),
        "constraints": rows.values, "barrier": rows.barrier, "margins": margins, "correction": correction,
        "violation": violation,
        "backup_reason": np.where(invalid, "invalid_command",
                                  np.where(~failed, "", np.where(violation > FEAS_TOL, "infeasible", "solver"))),
    }
    return w, info


def rows(model, states):
    """The nominal rows of :meth:`safety_filter.MarineConstraintModel.rows` (paper forms, no measurement or
    model error) as array operations: the same row formula (``_make_row_kernel`` on numpy's namespace) on the
    derivatives of :func:`viable_marine_env.viability.constraint_derivatives`."""
    from safety_filter.model import Rows, _make_row_kernel
    from viable_marine_env import kernel_ops
    from viable_marine_env.viability import constraint_derivatives

    assert not model.robust, "the reference covers the nominal rows"
    s = np.asarray(states, dtype=float)
    J = len(model.row_names)
    row, sway = _make_row_kernel(*model._kernel_key(), ops=kernel_ops.ARRAY)
    c, G, h_xpsi, h_psipsi = (part[:, :J] for part in constraint_derivatives(s[:, :3], model.sensor))
    psi, u, v, r = s[:, 2], s[:, 3:4], s[:, 4:5], s[:, 5:6]
    A_u, A_r, b, h = row(c, G[..., 0], G[..., 1], G[..., 2], h_xpsi, 0.0, h_psipsi, np.cos(psi)[:, None],
                         np.sin(psi)[:, None], u, v, r, *sway(u, v, r))
    return Rows(np.stack([A_u, A_r], axis=-1), b, c, h)

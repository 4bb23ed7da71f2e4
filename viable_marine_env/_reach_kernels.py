"""Compiled sweeps of :mod:`viable_marine_env.reachability` (numba, cached on disk by numba itself).

Both sweeps (one body, :func:`_sweep`) are Gauss-Seidel passes of a semi-Lagrangian scheme on a uniform (x, y, psi) grid. For the
kinematic model the foot point of a node under one control (and one current direction) is the node
plus an offset that depends only on the node's heading index, so the interpolation's integer offsets
and weights are tabulated once per (heading, control, current direction) and the inner loop is eight
multiply-adds per candidate.

The weight ``w`` of the node itself in its own foot point is solved for exactly (``v = a + b (w v + R)``
gives ``v = (a + b R) / (1 - b w)``): the fixed point of the discrete equation is unchanged (the map is
increasing with slope < 1, so the fixed point of a min / max of such maps is the min / max of their
fixed points) and one sweep carries information across many cells instead of a fraction of one.
"""

from __future__ import annotations

import numpy as np
from numba import njit

_W_EPS = 1e-12  # a corner of smaller weight is skipped


@njit(cache=True)
def _parts(V, i, j, k, base, frac, off_grid):
    """(sum of w * V over the corners other than the node, weight of the node) at one foot point;
    corners off the grid hold ``off_grid``."""
    nx, ny, npsi = V.shape
    fi, fj, fk = base[0], base[1], base[2]
    ax, ay, ap = frac[0], frac[1], frac[2]
    acc = 0.0
    w_self = 0.0
    for di in range(2):
        wx = ax if di == 1 else 1.0 - ax
        if wx <= _W_EPS:
            continue
        ii = i + fi + di
        for dj in range(2):
            wy = ay if dj == 1 else 1.0 - ay
            if wy <= _W_EPS:
                continue
            jj = j + fj + dj
            for dk in range(2):
                wp = ap if dk == 1 else 1.0 - ap
                if wp <= _W_EPS:
                    continue
                kk = k + fk + dk
                w = wx * wy * wp
                if ii == i and jj == j and kk == k:
                    w_self += w
                elif ii < 0 or ii >= nx or jj < 0 or jj >= ny or kk < 0 or kk >= npsi:
                    acc += w * off_grid
                else:
                    acc += w * V[ii, jj, kk]
    return acc, w_self


@njit(cache=True)
def _sweep(V, active, base, frac, order, minimum_time, gamma, v_cap, margin):
    """One Gauss-Seidel pass of either scheme; the lines that differ are marked by ``minimum_time``.

    - minimum time (Kruzkov-transformed, ``v = 1 - exp(-T / tau)``, 0 on G, 1 off K):
      ``v = min_c max_d [(1 - gamma) + gamma I[v](foot_cd)]``, values above ``v_cap`` set to 1, and the
      change is the largest decrease of a time in units of tau, ``ln((1 - v_new) / (1 - v_old))``;
    - viability kernel: ``V = min(margin, max_c min_d I[V](foot_cd))`` (off the grid counts as outside,
      -1), the change the largest decrease of V.
    """
    nx, ny, npsi = V.shape
    nc, nd = base.shape[1], base.shape[2]
    beta = 1.0 - gamma
    off_grid = 1.0 if minimum_time else -1.0
    change = 0.0
    for a in range(nx):
        i = a if order[0] > 0 else nx - 1 - a
        for b in range(ny):
            j = b if order[1] > 0 else ny - 1 - b
            for e in range(npsi):
                k = e if order[2] > 0 else npsi - 1 - e
                if not active[i, j, k]:
                    continue
                best = 1.0 if minimum_time else -np.inf  # the controls' choice: min (time) / max (kernel)
                for c in range(nc):
                    worst = 0.0 if minimum_time else np.inf  # the current's choice: max (time) / min (kernel)
                    for d in range(nd):
                        acc, w_self = _parts(V, i, j, k, base[k, c, d], frac[k, c, d], off_grid)
                        if minimum_time:
                            q = (beta + gamma * acc) / (1.0 - gamma * w_self)
                            if q > worst:
                                worst = q
                        else:
                            if w_self >= 1.0 - 1e-9:
                                q = np.inf  # this control and current keep the vehicle where it is
                            else:
                                q = acc / (1.0 - w_self)
                            if q < worst:
                                worst = q
                    if minimum_time:
                        if worst < best:
                            best = worst
                    elif worst > best:
                        best = worst
                if minimum_time:
                    if best > v_cap:
                        best = 1.0
                elif best > margin[i, j, k]:
                    best = margin[i, j, k]
                old = V[i, j, k]
                if best < old:
                    if not minimum_time:
                        if old - best > change:
                            change = old - best
                    elif old < 1.0:
                        rel = np.log((1.0 - best) / (1.0 - old))
                        if rel > change:
                            change = rel
                    else:
                        change = np.inf
                    V[i, j, k] = best
    return change


@njit(cache=True)
def sweep_time(v, active, base, frac, gamma, v_cap, order):
    """One Gauss-Seidel pass of the Kruzkov-transformed minimum time, ``v = 1 - exp(-T / tau)``::

        v = min_c max_d [(1 - gamma) + gamma I[v](foot_cd)],   gamma = exp(-dt / tau)

    :param v: (nx, ny, npsi), 0 on G, 1 off K and where unknown (updated in place, never increases)
    :param active: (nx, ny, npsi) bool, the nodes of K outside G (the others stay fixed)
    :param base: (npsi, nc, nd, 3) int64 floor of the foot's offset in grid units
    :param frac: (npsi, nc, nd, 3) fractional part of that offset
    :param v_cap: values above it (times above the horizon) are set to 1
    :param order: (3,) +1 / -1, the direction of the pass along each axis
    :return: the largest decrease of a time in this pass, in units of tau (``ln((1 - v_new) / (1 - v_old))``)
    """
    return _sweep(v, active, base, frac, order, True, gamma, v_cap, v)


@njit(cache=True)
def sweep_kernel(V, margin, active, base, frac, order):
    """One Gauss-Seidel pass of ``V = min(m, max_c min_d I[V](foot_cd))`` (the viability kernel is V >= 0).

    :param V: (nx, ny, npsi) value, started at the margin ``m`` (updated in place, never increases)
    :param margin: (nx, ny, npsi) signed margin of K, ``-max_j c_j`` (clipped), < 0 outside K
    :param active: nodes updated (those of K); off the grid counts as outside (value -1)
    :return: the largest decrease of V in this pass
    """
    return _sweep(V, active, base, frac, order, False, 1.0, 0.0, margin)

"""The filter's QP: the closed form against qpsolvers backends, exact LP, and properties (hypothesis)."""

import warnings

import numpy as np
import pytest
from hypothesis import example, given, settings
from hypothesis import strategies as st

from safety_filter.model import MarineConstraintModel
from safety_filter.qp import ACTIVE, INACTIVE, INFEASIBLE, least_violation, solve_batch, solve_qpsolvers
from viable_marine_env.viability import sample_viable_states

from . import reference_filter as reference

WEIGHTS = 1.0 / np.array([0.3, 0.6]) ** 2
OSQP_TIGHT = dict(eps_abs=1e-10, eps_rel=1e-10, polish=True, max_iter=100_000, verbose=False)


def real_problems(n, seed=0, spread=0.03):
    """Rows of the marine model at states around K (some outside it), with velocities and commands in range."""
    rng = np.random.default_rng(seed)
    s = sample_viable_states(n, seed)
    s[:, :3] += rng.normal(0.0, spread, (n, 3))
    s[:, 3:] = rng.uniform([-0.3, -0.1, -0.6], [0.3, 0.1, 0.6], (n, 3))
    half = n // 2
    rows_nominal = MarineConstraintModel(sampled_data_margin=0.005).rows(s[:half])
    rows_robust = MarineConstraintModel(current="robust", delta_max=0.05, sampled_data_margin=0.005).rows(s[half:])
    A = np.concatenate([rows_nominal.A, rows_robust.A])
    b = np.concatenate([rows_nominal.b, rows_robust.b])
    w = rng.uniform([-0.4, -0.8], [0.4, 0.8], (n, 2))  # some commands outside the box too
    return A, b, w


LOW, HIGH = np.array([-0.3, -0.6]), np.array([0.3, 0.6])


@pytest.fixture(scope="module")
def problems():
    A, b, w = real_problems(100_000)
    sol = solve_batch(A, b, w, WEIGHTS, LOW, HIGH)
    return A, b, w, sol


def test_problem_mix_has_every_case(problems):
    *_, sol = problems
    counts = np.bincount(sol.status, minlength=3)
    assert counts[INACTIVE] > 1000 and counts[ACTIVE] > 1000 and counts[INFEASIBLE] > 50


def test_closed_form_matches_quadprog_on_100k_problems(problems):
    A, b, w, sol = problems
    ref = solve_qpsolvers(A, b, w, WEIGHTS, LOW, HIGH, "quadprog")
    feasible = sol.status != INFEASIBLE
    np.testing.assert_allclose(sol.w[feasible], ref[feasible], rtol=0, atol=1e-8)
    # infeasible exactly where the backend finds no solution
    np.testing.assert_array_equal(~feasible, np.isnan(ref).any(axis=1))


@pytest.mark.parametrize("solver, options", [("daqp", {}), ("osqp", OSQP_TIGHT)])
def test_closed_form_matches_daqp_and_tight_osqp(problems, solver, options):
    A, b, w, sol = problems
    sel = slice(0, 4000)
    with warnings.catch_warnings():
        warnings.simplefilter("ignore")  # qpsolvers' dense -> sparse conversion notice for OSQP
        ref = solve_qpsolvers(A[sel], b[sel], w[sel], WEIGHTS, LOW, HIGH, solver, **options)
    feasible = sol.status[sel] != INFEASIBLE
    failed = np.isnan(ref).any(axis=1)
    np.testing.assert_array_equal(failed[~feasible], True)  # no backend finds a point where there is none
    # ADMM (OSQP) can stall on near-degenerate problems (a feasible set of almost one point): about 1 in
    # 4000 here hits max_iter even at 1e6 iterations; the filter then takes its backup. Elsewhere: 1e-8.
    assert (failed & feasible).sum() <= (4 if solver == "osqp" else 0)
    ok = feasible & ~failed
    np.testing.assert_allclose(sol.w[sel][ok], ref[ok], rtol=0, atol=1e-8)


def test_compiled_solve_equals_the_numpy_reference(problems):
    """The compiled enumeration against the vectorised numpy stages of tests/reference_filter.py."""
    A, b, w, sol = problems
    sel = slice(0, 20000)
    ref = reference.solve_batch(A[sel], b[sel], w[sel], WEIGHTS, LOW, HIGH)
    np.testing.assert_array_equal(ref.status, sol.status[sel])
    np.testing.assert_allclose(ref.w, sol.w[sel], rtol=0, atol=1e-12, equal_nan=True)
    np.testing.assert_array_equal(ref.active, sol.active[sel])


def test_kkt_conditions_hold_at_the_solution(problems):
    """Stationarity 2 W (w - w_cmd) + A^T lambda = 0 with lambda >= 0 on the active rows."""
    A, b, w, sol = problems
    ok = sol.status == ACTIVE
    from safety_filter.qp import stack_bounds

    A_all, b_all = stack_bounds(A[ok], b[ok], LOW, HIGH)
    grad = 2.0 * WEIGHTS * (sol.w[ok] - w[ok]) + np.einsum("nmk,nm->nk", A_all, sol.multipliers[ok])
    assert np.abs(grad).max() < 1e-7
    assert np.all(sol.multipliers >= 0)
    slack = b_all - np.einsum("nmk,nk->nm", A_all, sol.w[ok])
    assert np.all(slack >= -1e-8)
    assert np.all(np.abs(slack[sol.active[ok]]) < 1e-7)  # active rows are tight


def test_least_violation_is_the_exact_lp_optimum(problems):
    from scipy.optimize import linprog

    A, b, w, sol = problems
    bad = np.flatnonzero(sol.status == INFEASIBLE)[:200]
    t_star, w_star = least_violation(A[bad], b[bad], LOW, HIGH)
    assert np.all(t_star > 0)
    norm = np.linalg.norm(A[bad], axis=2)
    for k, i in enumerate(bad):
        # min t s.t. A w - ||A|| t <= b, low <= w <= high
        res = linprog(c=[0, 0, 1], A_ub=np.column_stack([A[i], -norm[k]]), b_ub=b[i],
                      bounds=[(LOW[0], HIGH[0]), (LOW[1], HIGH[1]), (None, None)], method="highs")
        assert res.status == 0
        assert t_star[k] == pytest.approx(res.fun, abs=1e-9)
        assert np.all(np.max((A[i] @ w_star[k] - b[i]) / norm[k]) <= t_star[k] + 1e-9)


def test_degenerate_rows():
    # a zero row that is always satisfied, one never satisfiable, and parallel rows
    A = np.array([[[0.0, 0.0], [1.0, 0.0], [2.0, 0.0]], [[0.0, 0.0], [1.0, 0.0], [0.0, 1.0]]])
    b = np.array([[1.0, 0.1, 0.2], [-1.0, 0.1, 0.1]])
    sol = solve_batch(A, b, np.array([[0.3, 0.0], [0.0, 0.0]]), WEIGHTS, LOW, HIGH)
    assert sol.status[0] == ACTIVE and sol.w[0] == pytest.approx([0.1, 0.0])
    assert sol.status[1] == INFEASIBLE


row = st.floats(-3, 3, allow_nan=False)


@settings(max_examples=300, deadline=None)
@given(st.lists(st.tuples(row, row, st.floats(-1, 1, allow_nan=False)), min_size=1, max_size=6),
       st.tuples(st.floats(-1, 1), st.floats(-1, 1)))
@example(rows=[(0.0, 1.0, 0.0), (0.0, 1e-12, -1.0)], command=(0.0, 0.0))  # a row of length exactly 1e-12: constant for both
def test_properties_on_arbitrary_problems(rows, command):
    """Within bounds; every row met when feasible; optimal (no backend does better); infeasible agreed."""
    A = np.array([[r[:2] for r in rows]])
    b = np.array([[r[2] for r in rows]])
    w_cmd = np.array([command])
    sol = solve_batch(A, b, w_cmd, WEIGHTS, LOW, HIGH)
    ref = solve_qpsolvers(A, b, w_cmd, WEIGHTS, LOW, HIGH, "quadprog")
    if sol.status[0] == INFEASIBLE:
        t_star, w_star = least_violation(A, b, LOW, HIGH)
        constant_row_fails = np.any((np.linalg.norm(A[0], axis=1) <= 1e-12) & (b[0] < 0))  # 0 w <= b < 0
        assert (t_star[0] > -1e-9 or constant_row_fails) and np.all(w_star[0] >= LOW - 1e-12) and np.all(w_star[0] <= HIGH + 1e-12)
        if np.isfinite(ref).all():  # the backend found a point: it must violate (up to its tolerance)
            assert np.max(A[0] @ ref[0] - b[0]) > -1e-6
        return
    w = sol.w[0]
    assert np.all(w >= LOW - 1e-12) and np.all(w <= HIGH + 1e-12)
    assert np.all(A[0] @ w - b[0] <= 1e-8 * (1 + np.linalg.norm(A[0], axis=1)))
    if np.isfinite(ref).all():
        cost = lambda v: np.sum(WEIGHTS * (v - w_cmd[0]) ** 2)  # noqa: E731
        assert cost(w) <= cost(ref[0]) + 1e-8


def test_compiled_least_violation_equals_the_numpy_reference():
    """The backup's LP: the compiled loop (Cramer's rule) against the numpy path (LU), on the rows of the
    robust filter at states with velocities (a fifth of them infeasible) and on arbitrary problems with zero
    rows; they agree to the rounding of a 3x3 solve."""
    from safety_filter import make_filter
    from viable_marine_env import ViableMarineVectorEnv
    from viable_marine_env.viability import sample_viable_states

    rng = np.random.default_rng(0)
    states = sample_viable_states(5000, 0, margin=0.0)
    states[:, 3:] = rng.uniform([-0.3, -0.08, -0.6], [0.3, 0.08, 0.6], (5000, 3))
    flt = make_filter("qp", ViableMarineVectorEnv(1, uncertainty="realistic"))
    rows = flt.model.rows(states)
    low, high = flt.model.command_low, flt.model.command_high
    A = rng.normal(size=(3000, 7, 2))
    b = rng.normal(size=(3000, 7))
    A[::30, :3] = 0.0
    for A_, b_ in ((rows.A, rows.b), (A, b)):
        t1, w1 = least_violation(A_, b_, low, high)
        t0, w0 = reference.least_violation(A_, b_, low, high)
        np.testing.assert_allclose(t1, t0, rtol=1e-12, atol=1e-12)
        np.testing.assert_allclose(w1, w0, rtol=1e-12, atol=1e-12)
    assert np.mean(least_violation(rows.A, rows.b, low, high)[0] > 0) > 0.05  # the problems include infeasible ones


def test_per_problem_weights_and_bounds_equal_one_call_per_problem():
    """``weights``, ``low``, ``high`` of shape (N, 2): each problem solved with its own, as if alone."""
    A, b, w = real_problems(500, seed=4)
    rng = np.random.default_rng(4)
    weights = rng.uniform(0.5, 20.0, (500, 2))
    high = rng.uniform(0.1, 0.6, (500, 2))
    sol = solve_batch(A, b, w, weights, -high, high)
    ref = reference.solve_batch(A, b, w, weights, -high, high)
    np.testing.assert_array_equal(sol.status, ref.status)
    np.testing.assert_allclose(sol.w, ref.w, rtol=0, atol=1e-12, equal_nan=True)
    for i in range(0, 500, 50):
        one = solve_batch(A[i:i + 1], b[i:i + 1], w[i:i + 1], weights[i], -high[i], high[i])
        np.testing.assert_array_equal(one.w[0], sol.w[i])

"""The viability set K (20): formulas, exact gradients and Hessians against finite differences, sampler."""

import math

import numpy as np
import pytest

from viable_marine_env import SensorParams
from viable_marine_env.scenarios import get_scenario
from viable_marine_env.viability import (
    constraint_hessian,
    constraint_jacobian,
    constraints,
    domain_constraint,
    in_viability_set,
    sample_viable_states,
    sample_viable_states_each,
    viability_constraints,
    viability_hessian,
    viability_jacobian,
    viability_margin,
    wrap_angle,
)

S = SensorParams()


def _poses(rng, n=4000):
    """Poses inside K and in a box around it (outside K too), away from the tangents' poles."""
    inside = sample_viable_states(n // 2, rng)[:, :3]
    box = rng.uniform([-2.0, -2.0, -0.95], [-0.05, 2.0, 0.95], size=(n - n // 2, 3))
    return np.vstack([inside, box])


def _central_difference(f, eta, h):
    out = []
    for k in range(3):
        e = np.zeros(3)
        e[k] = h
        out.append((f(eta + e) - f(eta - e)) / (2 * h))
    return np.stack(out, axis=-1)


def test_constraints_are_the_paper_formulas(rng):
    eta = _poses(rng)
    x, y, psi = eta.T
    expected = np.stack([
        y - x * np.tan(psi - S.alpha) + S.y_T,
        S.y_T - y + x * np.tan(psi + S.alpha),
        S.L_min + x / np.cos(psi),
        -x / np.cos(psi) - S.L_max,
    ], axis=1)
    np.testing.assert_allclose(constraints(eta, S), expected, rtol=1e-12, atol=1e-12)
    single = constraints(eta[0], S)
    assert single.shape == (4,)
    np.testing.assert_allclose(single, expected[0], rtol=1e-12, atol=1e-12)


def test_jacobian_matches_central_differences_at_thousands_of_states(rng):
    eta = _poses(rng)
    jac = viability_jacobian(eta, S)
    assert jac.shape == (len(eta), 5, 3)
    fd = _central_difference(lambda e: viability_constraints(e, S), eta, 1e-6)
    np.testing.assert_allclose(jac, fd, rtol=1e-6, atol=1e-6)
    np.testing.assert_allclose(constraint_jacobian(eta, S), jac[:, :4])
    assert constraint_jacobian(eta[0], S).shape == (4, 3)


def test_hessian_matches_central_differences_of_the_jacobian(rng):
    eta = _poses(rng)
    hess = viability_hessian(eta, S)
    assert hess.shape == (len(eta), 5, 3, 3)
    fd = _central_difference(lambda e: viability_jacobian(e, S), eta, 1e-6)
    np.testing.assert_allclose(hess, fd, rtol=1e-5, atol=1e-5)
    np.testing.assert_allclose(hess, np.swapaxes(hess, -1, -2))  # symmetric
    np.testing.assert_allclose(constraint_hessian(eta, S), hess[:, :4])


def test_printed_psi_entries_of_grad_c3_c4_are_misprints():
    """(22b)-(22c) print x; the exact entries are +-x tan(psi) sec(psi) (docs/model.md, misprints)."""
    eta = np.array([-1.0, 0.1, 0.4])
    jac = constraint_jacobian(eta, S)
    exact = -1.0 * math.tan(0.4) / math.cos(0.4)
    assert jac[2, 2] == pytest.approx(exact) and jac[3, 2] == pytest.approx(-exact)
    assert abs(jac[2, 2] - (-1.0)) > 0.4


def test_fig7_start_is_on_c2_and_c4():
    state = get_scenario("paper_fig7").initial_state(S)
    np.testing.assert_allclose(state[:3], [-1.4330, -0.2259, -0.3], atol=1e-4)
    c = viability_constraints(state, S)
    assert abs(c[1]) < 1e-12 and abs(c[3]) < 1e-12
    assert c[0] < 0 and c[2] < 0 and c[4] < 0


def test_domain_is_a_constraint_of_k():
    """Outside D the tangents change sign and (20a)-(20d) accept poses that see nothing: c5 rules them out."""
    eta = np.array([0.37, 0.82, math.radians(110.5)])  # behind the wall, facing away from it
    assert np.all(constraints(eta, S) <= 0)  # the paper's four constraints alone would accept it
    value, grad, hess = domain_constraint(eta, S)
    assert value > 0 and not in_viability_set(eta, S)
    assert domain_constraint(np.array([0.0, 0.0, S.psi_max]), S)[0] == pytest.approx(0.0, abs=1e-15)
    # wrapped: a full turn is the same heading
    np.testing.assert_allclose(viability_constraints(eta + [0, 0, 2 * math.pi], S), viability_constraints(eta, S),
                               atol=1e-9)


def test_wrap_angle_range():
    angles = np.array([math.pi, -math.pi, 3 * math.pi, 0.1, -7.0])
    wrapped = wrap_angle(angles)
    assert np.all(wrapped > -math.pi) and np.all(wrapped <= math.pi)
    np.testing.assert_allclose(np.cos(wrapped), np.cos(angles), atol=1e-12)


def test_sampler_is_seeded_uniform_and_respects_the_margin():
    a = sample_viable_states(5000, 3)
    b = sample_viable_states(5000, 3)
    np.testing.assert_array_equal(a, b)
    assert np.all(a[:, 3:] == 0)
    assert np.all(in_viability_set(a, S))
    m = sample_viable_states(2000, 4, margin=0.1)
    assert viability_margin(m, S).min() >= 0.1
    # uniform: the share of samples in a sub-box of K matches the volume share (rejection on a box grid)
    grid = np.random.default_rng(9).uniform([-1.5, -1.5, -S.psi_max], [0, 1.5, S.psi_max], (400000, 3))
    k = grid[in_viability_set(grid, S)]
    sub = lambda e: (e[:, 0] < -0.8) & (e[:, 1] > 0)  # noqa: E731
    assert sub(a).mean() == pytest.approx(sub(k).mean(), abs=0.02)
    with pytest.raises(ValueError, match="margin"):
        sample_viable_states(1, 0, margin=5.0)


def test_batched_sampler_reproduces_one_generator_per_state():
    rngs_a = [np.random.default_rng(s) for s in range(20)]
    rngs_b = [np.random.default_rng(s) for s in range(20)]
    each = sample_viable_states_each(rngs_a, S, 0.05)
    one_by_one = np.array([sample_viable_states(1, r, S, 0.05)[0] for r in rngs_b])
    np.testing.assert_array_equal(each, one_by_one)
    # the generators were left in the same place
    assert rngs_a[3].random() == rngs_b[3].random()


def test_goal_distance_is_the_distance_to_the_arc_of_c_inside_k(rng):
    """The task's goal distance (without trigonometry: along the line of sight when the bearing is within the
    arc, else to the arc's nearer end) against the nearest of 200,001 points of the arc, for positions all
    round the target. The sampled arc is at most ``d dtheta / 2`` (1e-6 m) longer a way off."""
    from viable_marine_env import kernel_ops
    from viable_marine_env.params import TaskParams
    from viable_marine_env.task import make_task_kernel

    sensor, task = SensorParams(), TaskParams()
    x, y = rng.uniform(-3.0, 3.0, 300), rng.uniform(-3.0, 3.0, 300)
    theta = np.linspace(-sensor.psi_max, sensor.psi_max, 200_001)  # bearings of the arc's points
    arc_x, arc_y = -task.d * np.cos(theta), -task.d * np.sin(theta)
    nearest = np.min(np.hypot(x[:, None] - arc_x, y[:, None] - arc_y), axis=1)
    bound = task.d * (theta[1] - theta[0])
    psi = np.arctan2(-y, -x)  # facing the target: no heading term
    for ops in (kernel_ops.ARRAY, kernel_ops.best_scalar_ops()):
        evaluate = make_task_kernel(sensor, task, 0.05, 1.0, ops)
        if ops is kernel_ops.ARRAY:
            distance = evaluate(x, y, psi, 0.0 * x, 0.0 * x, 0.0 * x, 0.0, 0.0)[3]
        else:
            distance = np.array([evaluate(a, b, p, 0.0, 0.0, 0.0, 0.0, 0.0)[3] for a, b, p in zip(x, y, psi)])
        assert np.all(distance <= nearest + 1e-12)
        assert np.all(distance >= nearest - bound)

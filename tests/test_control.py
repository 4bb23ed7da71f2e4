"""The paper's laws: exact gradients and time derivatives against finite differences."""

import numpy as np
import pytest

from viable_marine_env import TaskParams
from safety_filter.paper_laws import (
    convergent_law,
    field_angle,
    switching_law,
    switching_signal,
    viable_heading_law,
    viable_surge_law,
)
from viable_marine_env.viability import sample_viable_states

T = TaskParams()


def _fd(f, x, h=1e-6):
    cols = []
    for k in range(x.shape[-1]):
        e = np.zeros(x.shape[-1])
        e[k] = h
        cols.append((f(x + e) - f(x - e)) / (2 * h))
    return np.stack(cols, axis=-1)


@pytest.mark.parametrize("task", [T, TaskParams(lambda_f=2.5, p=(0.6, -0.8))])
def test_field_is_eq_16_and_its_angle_has_exact_gradient_and_hessian(task, rng):
    r1 = rng.uniform(-1.5, 1.5, (3000, 2))
    r1 = r1[np.hypot(*r1.T) > 0.05]
    fa = field_angle(r1[:, 0], r1[:, 1], task)
    if task == T:
        np.testing.assert_allclose(fa.phi, np.arctan2(3 * r1[:, 0] * r1[:, 1], 2 * r1[:, 0] ** 2 - r1[:, 1] ** 2))
    # unwrap the finite differences of an angle
    def phi(x):
        return field_angle(x[:, 0], x[:, 1], task).phi
    grad_fd = _fd(lambda x: np.unwrap(np.stack([phi(x), phi(r1)]), axis=0)[0], r1)
    np.testing.assert_allclose(fa.grad, grad_fd, rtol=1e-5, atol=1e-5)
    hess_fd = _fd(lambda x: field_angle(x[:, 0], x[:, 1], task).grad, r1)
    np.testing.assert_allclose(fa.hess, hess_fd, rtol=1e-5, atol=1e-4)


def _random_motion(rng, n=2000):
    eta = sample_viable_states(n, rng)[:, :3]
    p_dot = rng.uniform(-0.2, 0.2, (n, 2))
    psi_dot = rng.uniform(-0.5, 0.5, n)
    p_ddot = rng.uniform(-0.3, 0.3, (n, 2))
    return eta, p_dot, psi_dot, p_ddot


def _time_derivative(f, eta, p_dot, psi_dot, p_ddot, h=1e-6):
    eta_dot = np.column_stack([p_dot, psi_dot])
    return (f(eta + h * eta_dot, p_dot + h * p_ddot) - f(eta - h * eta_dot, p_dot - h * p_ddot)) / (2 * h)


def test_convergent_law_time_derivative_is_exact(rng):
    """The feedforward of (19): d/dt of (17a), (17b), phi_dot's dependence on the velocities included."""
    eta, p_dot, psi_dot, p_ddot = _random_motion(rng)
    u, r, u_dot, r_dot = convergent_law(eta, p_dot, T, p_ddot, psi_dot)
    fd_u = _time_derivative(lambda e, p: convergent_law(e, p, T)[0], eta, p_dot, psi_dot, p_ddot)
    fd_r = _time_derivative(lambda e, p: convergent_law(e, p, T)[1], eta, p_dot, psi_dot, p_ddot)
    smooth = np.abs(fd_u) < 1e3  # sgn(.) of (17a) jumps on a set of measure zero
    assert smooth.mean() > 0.99
    np.testing.assert_allclose(u_dot[smooth], fd_u[smooth], rtol=1e-5, atol=1e-7)
    np.testing.assert_allclose(r_dot, fd_r, rtol=1e-5, atol=1e-6)
    # the printed (19) forgets the velocity term: it differs
    _, _, _, r_dot_printed = convergent_law(eta, p_dot, T, np.zeros_like(p_ddot), psi_dot)
    assert np.abs(r_dot_printed - r_dot).max() > 1e-2


def test_viable_laws_time_derivatives_are_exact(rng):
    eta, p_dot, psi_dot, p_ddot = _random_motion(rng)
    u, u_dot = viable_surge_law(eta, p_dot, T)
    fd = _time_derivative(lambda e, p: viable_surge_law(e, p, T)[0], eta, p_dot, psi_dot, p_ddot)
    smooth = np.abs(fd) < 1e3
    np.testing.assert_allclose(u_dot[smooth], fd[smooth], rtol=1e-5, atol=1e-7)
    r, r_dot = viable_heading_law(eta, p_dot, psi_dot, T)
    fd = _time_derivative(lambda e, p: viable_heading_law(e, p, psi_dot, T)[0], eta, p_dot, psi_dot, p_ddot)
    np.testing.assert_allclose(r_dot, fd, rtol=1e-5, atol=1e-7)


def test_goal_circle_point_points_at_the_target():
    """(25) corrected: r_d = -d (cos psi_d, sin psi_d) is on C, between the vehicle and the target."""
    u, _ = viable_surge_law(np.array([[-1.0, 0.3, np.arctan2(-0.3, 1.0)]]), np.zeros((1, 2)), T)
    assert u[0] > 0  # facing the target from outside C: move forward, toward C


def test_switching_signal_eq_23():
    c = np.array([-0.5, -0.1, -0.05, 0.0, 0.02])
    sigma, sigma_dot = switching_signal(c, np.ones(5), -0.1)
    np.testing.assert_allclose(sigma, [1.0, 1.0, 0.5, 0.0, 0.0])
    np.testing.assert_allclose(sigma_dot, [0.0, -10.0, -10.0, -10.0, 0.0])


def test_switching_law_blends_and_differentiates_exactly(rng):
    """(26): w = sigma* w_nom + (1 - sigma*) w_viab_j*, derivative by the product rule."""
    eta = sample_viable_states(4000, rng)[:, :3]
    p_dot = rng.uniform(-0.1, 0.1, (len(eta), 2))
    psi_dot = rng.uniform(-0.3, 0.3, len(eta))
    p_ddot = rng.uniform(-0.2, 0.2, (len(eta), 2))
    def law(e, p):
        nominal = convergent_law(e, p, T, p_ddot, psi_dot)
        return switching_law(e, p, nominal, T, psi_dot=psi_dot)
    out = law(eta, p_dot)
    blending = (out.sigma_star > 0.05) & (out.sigma_star < 0.95)
    assert blending.sum() > 50
    np.testing.assert_allclose(out.u, out.sigma_star * convergent_law(eta, p_dot, T)[0]
                               + (1 - out.sigma_star) * np.where(np.isin(out.active, [1, 2]),
                                                                  viable_surge_law(eta, p_dot, T)[0],
                                                                  convergent_law(eta, p_dot, T)[0]))
    for channel, dot in (("u", "u_dot"), ("r", "r_dot")):
        fd = _time_derivative(lambda e, p: getattr(law(e, p), channel), eta, p_dot, psi_dot, p_ddot)
        sel = blending & (np.abs(fd) < 1e3)
        # the nominal's own derivative is held (it is an input), so compare only where the nominal is smooth
        nominal_fd = _time_derivative(lambda e, p: convergent_law(e, p, T)[0 if channel == "u" else 1],
                                      eta, p_dot, psi_dot, p_ddot)
        sel &= np.abs(nominal_fd) < 1e3
        np.testing.assert_allclose(getattr(out, dot)[sel], fd[sel], rtol=1e-4, atol=1e-6)


def test_most_critical_constraint_wins_ties_to_the_lowest_j():
    # on c2 = c4 = 0 (Fig. 7's start) both sigma are 0: j* = 2
    from viable_marine_env.scenarios import get_scenario

    eta = get_scenario("paper_fig7").initial_state()[None, :3]
    out = switching_law(eta, np.zeros((1, 2)), (0.1, 0.2, 0.0, 0.0), T)
    assert out.active[0] == 2 and out.sigma_star[0] == 0.0
    # at sigma* = 0 the command is the viable law alone: turn to centre the target
    assert out.r[0] == pytest.approx(-T.k * (eta[0, 2] - np.arctan2(-eta[0, 1], -eta[0, 0])))

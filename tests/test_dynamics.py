"""Dynamics (27): batched shapes, RK4 against solve_ivp, and physical sanity."""

import math

import numpy as np
import pytest
from scipy.integrate import solve_ivp

from viable_marine_env import VehicleParams
from viable_marine_env.kernel_ops import ARRAY, SCALAR, compiled_scalar_ops
from viable_marine_env.autopilot import velocity_autopilot
from viable_marine_env.dynamics import kinetic_energy, make_rk4, rk4_step, state_derivative
from viable_marine_env.thrusters import allocate_thrust, saturate_thrust, thrust_to_tau

P = VehicleParams()


def test_scalar_and_batched_agree(rng):
    states = rng.normal(size=(50, 6)) * [1, 1, 1, 0.3, 0.1, 0.5]
    tau = rng.normal(size=(50, 2))
    current = (0.05, 2.5)
    batch = state_derivative(states, tau, P, current)
    assert batch.shape == (50, 6)
    for s, t, row in zip(states, tau, batch):
        single = state_derivative(s, t, P, current)
        assert single.shape == (6,)
        np.testing.assert_allclose(single, row, rtol=0, atol=1e-15)


def test_eq_27_term_by_term():
    s = np.array([-1.0, 0.2, 0.3, 0.2, -0.05, 0.4])
    tau = np.array([0.7, 0.02])
    V, beta = 0.04, 2.0
    x, y, psi, u, v, r = s
    expected = [
        u * math.cos(psi) - v * math.sin(psi) + V * math.cos(beta),
        u * math.sin(psi) + v * math.cos(psi) + V * math.sin(beta),
        r,
        (P.m22 * v * r + P.X_u * u + P.X_uu * abs(u) * u + tau[0]) / P.m11,
        (-P.m11 * u * r + P.Y_v * v + P.Y_vv * abs(v) * v) / P.m22,
        ((P.m11 - P.m22) * u * v + P.N_r * r + P.N_rr * abs(r) * r + tau[1]) / P.m33,
    ]
    np.testing.assert_allclose(state_derivative(s, tau, P, (V, beta)), expected, rtol=1e-14)
    # (13) is (27) without the current
    np.testing.assert_allclose(state_derivative(s, tau, P)[2:], state_derivative(s, tau, P, (V, beta))[2:])


def test_bad_shapes_and_currents():
    with pytest.raises(ValueError, match="state"):
        state_derivative(np.zeros(5), np.zeros(2))
    with pytest.raises(ValueError, match="tau"):
        state_derivative(np.zeros(6), np.zeros(3))
    with pytest.raises(ValueError, match="V_c"):
        state_derivative(np.zeros(6), np.zeros(2), P, (-0.1, 0.0))
    with pytest.raises(ValueError, match="dt"):
        rk4_step(np.zeros(6), np.zeros(2), 0.0)
    with pytest.raises(ValueError, match="substeps"):
        rk4_step(np.zeros(6), np.zeros(2), 0.05, substeps=0)


def test_rk4_matches_solve_ivp_over_a_20s_thrust_sequence():
    """Piecewise-constant thrust changing every 0.5 s (with a current), 20 s, against DOP853 at 1e-13.

    At the env's rate (5 RK4 substeps per 0.05 s) the state stays within 1e-5 of the reference, and
    the error falls with the step: the |u| u, |v| v, |r| r drag terms have kinks at zero speed, which
    cost RK4 about one order (we see ~3.3 instead of 4), not more.
    """
    rng = np.random.default_rng(7)
    taus = np.column_stack([rng.uniform(-2, 3, 40), rng.uniform(-0.15, 0.15, 40)])
    current = (0.04, 2.7)
    s0 = np.array([-1.2, 0.1, 0.2, 0.0, 0.0, 0.0])
    s_ref = s0.copy()
    for tau in taus:
        sol = solve_ivp(lambda t, s: state_derivative(s, tau, P, current), (0.0, 0.5), s_ref,
                        method="DOP853", rtol=1e-13, atol=1e-13)
        s_ref = sol.y[:, -1]
    errors = {}
    for substeps in (5, 20):
        s_rk = s0.copy()
        for tau in taus:
            for _ in range(10):  # ten control periods of 0.05 s
                s_rk = rk4_step(s_rk, tau, 0.05, P, current, substeps=substeps)
        errors[substeps] = np.abs(s_rk - s_ref).max()
    assert errors[5] < 1e-5
    assert errors[20] < errors[5] / 20
    assert np.linalg.norm(s_ref[:2] - s0[:2]) > 1.0  # the run went somewhere


def test_scalar_array_and_compiled_kernels_agree(rng):
    states = rng.normal(size=(20, 6)) * [1, 1, 1, 0.3, 0.1, 0.5]
    tau = rng.normal(size=(20, 2))
    rk_array = make_rk4(P, ARRAY)
    out_array = np.array(rk_array(*states.T, tau[:, 0], tau[:, 1], 0.01, -0.02, 0.01))
    kernels = [make_rk4(P, SCALAR)]
    if compiled_scalar_ops() is not None:
        kernels.append(make_rk4(P, compiled_scalar_ops()))
    for kernel in kernels:
        out = np.array([kernel(*s, t[0], t[1], 0.01, -0.02, 0.01) for s, t in zip(states, tau)]).T
        np.testing.assert_allclose(out, out_array, rtol=0, atol=1e-13)


def test_kinetic_energy_never_increases_without_thrust_or_current(rng):
    states = np.zeros((200, 6))
    states[:, 3:] = rng.uniform(-1, 1, (200, 3)) * [0.5, 0.3, 1.5]
    energy = kinetic_energy(states, P)
    for _ in range(400):
        states = rk4_step(states, np.zeros(2), 0.05, P, substeps=5)
        new = kinetic_energy(states, P)
        assert np.all(new <= energy + 1e-15)
        energy = new
    assert energy.max() < 1e-3  # drag took it away


@pytest.mark.parametrize("tau_u", [0.3, 1.0, 4.0, 8.0])
def test_steady_surge_speed_matches_the_drag_balance(tau_u):
    s = np.zeros(6)
    s[0] = -1.0
    for _ in range(600):
        s = rk4_step(s, [tau_u, 0.0], 0.05, P, substeps=5)
    # X_u u + X_{u|u|} u^2 + tau_u = 0, u > 0
    u_star = (P.X_u + math.sqrt(P.X_u ** 2 - 4 * P.X_uu * tau_u)) / (-2 * P.X_uu)
    assert s[3] == pytest.approx(u_star, rel=1e-9)
    assert abs(s[4]) < 1e-12 and abs(s[5]) < 1e-12 and abs(s[2]) < 1e-12


def test_constant_current_carries_a_passive_vehicle():
    V, beta, T = 0.05, math.radians(165), 20.0
    s0 = np.array([-1.0, 0.3, 0.4, 0.0, 0.0, 0.0])
    s = s0.copy()
    for _ in range(int(T / 0.05)):
        s = rk4_step(s, np.zeros(2), 0.05, P, (V, beta), substeps=5)
    np.testing.assert_allclose(s[:2] - s0[:2], [V * T * math.cos(beta), V * T * math.sin(beta)], atol=1e-12)
    np.testing.assert_allclose(s[2:], s0[2:], atol=1e-15)  # no relative motion, no rotation


def test_thrust_allocation_round_trip_and_saturation(rng):
    tau = rng.normal(size=(100, 2)) * [3, 0.3]
    forces = allocate_thrust(tau, P)
    np.testing.assert_allclose(thrust_to_tau(forces, P), tau, atol=1e-14)
    clipped, saturated = saturate_thrust(forces, P)
    assert np.all(np.abs(clipped) <= P.f_max)
    np.testing.assert_array_equal(saturated, np.any(np.abs(forces) > P.f_max, axis=1))
    np.testing.assert_array_equal(clipped[~saturated], forces[~saturated])


def test_velocity_autopilot_gives_first_order_tracking():
    """Under (18) the accelerations are exactly alpha = -k_u (u - u_cmd), beta = -k_r (r - r_cmd)."""
    s = np.array([-1.0, 0.0, 0.1, 0.12, -0.03, 0.25])
    cmd = np.array([0.25, -0.4])
    tau = velocity_autopilot(s, cmd, P, (2.0, 4.0))
    deriv = state_derivative(s, tau, P)
    assert deriv[3] == pytest.approx(-2.0 * (s[3] - cmd[0]), rel=1e-12)
    assert deriv[5] == pytest.approx(-4.0 * (s[5] - cmd[1]), rel=1e-12)


@pytest.mark.parametrize("ops_name", ["scalar", "array", "numba"])
def test_turned_heading_is_the_sine_and_cosine_of_the_sum(rng, ops_name):
    """``turn`` (the RK4 stages' headings, the heading between integration steps) against libm's sin and cos of
    ``psi + angle``: within a few ulps, for the stages' small angles (the series) and for large ones (libm)."""
    from viable_marine_env.kernel_ops import named_ops

    ops = named_ops(ops_name)
    if ops_name == "numba" and ops.name != "numba":
        pytest.skip("numba is not available (VIABLE_MARINE_JIT=0)")
    psi = rng.uniform(-math.pi, math.pi, 4000)
    angle = np.concatenate([rng.uniform(-0.1, 0.1, 3000), rng.uniform(-3.0, 3.0, 1000)])
    angle[:4] = [0.0, 0.1, -0.1, np.nextafter(0.1, 1.0)]  # the series' bounds
    if ops_name == "array":
        s, c = ops.turn(np.sin(psi), np.cos(psi), angle)
    else:
        s, c = np.array([ops.turn(math.sin(p), math.cos(p), a) for p, a in zip(psi, angle)]).T
    eps = np.finfo(float).eps
    # the sum's own rounding: psi + angle is rounded before sin and cos in the reference
    np.testing.assert_allclose(s, np.sin(psi + angle), rtol=0, atol=8 * eps)
    np.testing.assert_allclose(c, np.cos(psi + angle), rtol=0, atol=8 * eps)


def test_rk4_with_turned_stages_equals_the_textbook_rk4(rng):
    """The compiled RK4 turns ``sin psi, cos psi`` from stage to stage; the textbook RK4 evaluates (27) at each
    stage's state. Both give the same step to rounding (1e-15 on states of order 1, 1e-13 leaves room for
    the few-ulp differences of the stages' trigonometry through ten steps)."""
    states = rng.normal(size=(200, 6)) * [1, 1, 1, 0.3, 0.1, 0.8]
    tau = rng.normal(size=(200, 2))
    current, h = (0.05, 2.5), 0.01

    def textbook(s):
        f = lambda z: state_derivative(z, tau, P, current)  # noqa: E731
        k1 = f(s)
        k2 = f(s + 0.5 * h * k1)
        k3 = f(s + 0.5 * h * k2)
        k4 = f(s + h * k3)
        return s + h / 6.0 * (k1 + 2.0 * (k2 + k3) + k4)

    ref, out = states, states
    for _ in range(10):
        ref, out = textbook(ref), rk4_step(out, tau, h, P, current)
    np.testing.assert_allclose(out, ref, rtol=0, atol=1e-13)
    compiled = compiled_scalar_ops()
    if compiled is not None:
        kernel = make_rk4(P, compiled)
        cx, cy = current[0] * math.cos(current[1]), current[0] * math.sin(current[1])
        for s, t, r in zip(states[:50], tau, textbook(states)[:50]):
            np.testing.assert_allclose(kernel(*s, t[0], t[1], cx, cy, h), r, rtol=0, atol=1e-14)

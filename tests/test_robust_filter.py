"""The filter robust to the declared model uncertainty, measurement error and current: rows, tightening,
declarations read from the env, backup reasons, and Monte-Carlo viability on small budgets (the full campaign:
``python -m scripts.monte_carlo_filter --campaign robust``)."""

from __future__ import annotations

from dataclasses import replace

import numpy as np
import pytest

from agents.campaign import run_cell
from safety_filter import MarineConstraintModel, QPSafetyFilter, make_filter
from viable_marine_env import MeasurementError, VehicleParams, ViableMarineVectorEnv
from viable_marine_env.autopilot import velocity_autopilot
from viable_marine_env.dynamics import state_derivative
from viable_marine_env.uncertainty import REALISTIC_MEASUREMENT_ERROR, REALISTIC_UNCERTAINTY, named_plants
from viable_marine_env.viability import bounded_constraint_derivatives, sample_viable_states, viability_constraints

MODEL = VehicleParams()


def _states(n, seed=0):
    rng = np.random.default_rng(seed)
    s = sample_viable_states(n, seed)
    s[:, 3:] = rng.uniform([-0.3, -0.08, -0.6], [0.3, 0.08, 0.6], (n, 3))
    return s, rng.uniform([-0.3, -0.6], [0.3, 0.6], (n, 2))


def test_bounded_forms_have_the_sign_of_k_and_exact_derivatives():
    rng = np.random.default_rng(3)  # inside and outside K, within the domain
    psi_max = np.pi / 2 - np.radians(30)
    eta = rng.uniform([-2.0, -1.5, -psi_max], [-0.05, 1.5, psi_max], (4000, 3))
    c, G, H = bounded_constraint_derivatives(eta)
    paper = viability_constraints(eta)
    assert np.all(np.sign(c) == np.sign(paper))
    h = 1e-6  # central differences: error O(h^2) ~ 1e-12 times the third derivatives, and rounding ~1e-10
    for k in range(3):
        e = np.zeros(3)
        e[k] = h
        cp, Gp, _ = bounded_constraint_derivatives(eta + e)
        cm, Gm, _ = bounded_constraint_derivatives(eta - e)
        np.testing.assert_allclose((cp - cm) / (2 * h), G[..., k], atol=1e-8)
        np.testing.assert_allclose((Gp - Gm) / (2 * h), H[..., k], atol=1e-8)
    assert np.abs(G).max() < 3.0  # no pole: bounded gradients over the whole domain


def test_bounded_rows_are_the_exact_derivative_of_their_barrier():
    states, commands = _states(3000)
    model = MarineConstraintModel(constraint_form="bounded", current=(0.05, 2.6))
    rows = model.rows(states)
    tau = velocity_autopilot(states, commands, MODEL, (model.k_u, model.k_r))
    f = state_derivative(states, tau, MODEL, (0.05, 2.6))
    eps = 1e-6
    true = (model.rows(states + eps * f).barrier - model.rows(states - eps * f).barrier) / (2 * eps)
    predicted = np.einsum("njk,nk->nj", rows.A, commands) - rows.b - model.gamma * rows.barrier
    np.testing.assert_allclose(predicted, true, rtol=1e-5, atol=1e-6)


def test_bounded_robust_rows_bound_every_current_of_bounded_speed():
    states, commands = _states(3000, seed=1)
    robust = MarineConstraintModel(constraint_form="bounded", current="robust", delta_max=0.05)
    rows = robust.rows(states)
    bound = np.einsum("njk,nk->nj", rows.A, commands) - rows.b - robust.gamma * rows.barrier
    for beta in np.linspace(0, 2 * np.pi, 9)[:-1]:
        known = MarineConstraintModel(constraint_form="bounded", current=(0.05, beta))
        tau = velocity_autopilot(states, commands, MODEL, (known.k_u, known.k_r))
        f = state_derivative(states, tau, MODEL, (0.05, beta))
        true = (robust.rows(states + 1e-6 * f).barrier - robust.rows(states - 1e-6 * f).barrier) / 2e-6
        assert np.all(true <= bound + 1e-6)


def test_the_tightened_barrier_bounds_the_barrier_of_every_state_the_estimate_may_hide():
    """h(true) <= h(estimate) + tightening for errors within the box. The tightening is first order in the radii,
    with the curvature along each axis: the cross terms of second order are the method's error, at most
    sum_{i<j} M r_i r_j with M = 2 a bound on the mixed derivatives of h for the bounded forms (|d2c/dx dpsi|,
    |d2c/dy dpsi| <= 1, tau |d2c'/dv dpsi| <= 0.5 (1 + L_max))."""
    states, _ = _states(2000, seed=4)
    exact = MarineConstraintModel(constraint_form="bounded")
    robust = MarineConstraintModel(constraint_form="bounded", measurement_error=REALISTIC_MEASUREMENT_ERROR)
    tightened = robust.rows(states).barrier
    r = REALISTIC_MEASUREMENT_ERROR.bounds
    cross = 2.0 * 0.5 * (r.sum() ** 2 - (r * r).sum())
    rng = np.random.default_rng(0)
    for _ in range(20):
        hidden = states - rng.choice([-1.0, 1.0], states.shape) * r
        assert np.all(exact.rows(hidden).barrier <= tightened + cross)
    assert np.mean(tightened - exact.rows(states).barrier) > 3 * cross  # and it does tighten, by more


def test_from_env_reads_the_declared_sets_and_keywords_override_them():
    env = ViableMarineVectorEnv(1, uncertainty="realistic")
    flt = QPSafetyFilter.from_env(env)
    model = flt.model
    assert model.model_uncertainty == REALISTIC_UNCERTAINTY
    assert model.measurement_error == REALISTIC_MEASUREMENT_ERROR
    assert model.delta_max == env.config.delta_max
    assert model.tracking_error == env.config.tracking_error_bound() and min(model.tracking_error) > 0
    assert model.constraint_form == "bounded"
    nominal = QPSafetyFilter.from_env(env, model_uncertainty=None, measurement_error=None, tracking_error=(0, 0))
    assert nominal.model.measurement_error.is_zero and nominal.model.constraint_form == "paper"
    with pytest.raises(ValueError, match="robust autopilot"):
        QPSafetyFilter.from_env(ViableMarineVectorEnv(1, uncertainty="realistic", autopilot="feedback_linearization"))


def test_rows_that_leave_no_command_give_the_backup_with_the_reason():
    """A declared error so large that at a state near the boundary no command meets every robust row."""
    env = ViableMarineVectorEnv(1, measurement_error=MeasurementError(position=0.1, heading=0.15))
    flt = QPSafetyFilter.from_env(env)
    state = np.array([-0.35, 0.0, 0.0, 0.0, 0.0, 0.0])  # 5 cm from L_min
    assert flt.feasibility(state[None])[0] > 0
    w, info = flt.filter(state, [0.3, 0.0])
    assert info["status"] == "backup" and info["backup"] and info["backup_reason"] == "infeasible"
    assert info["violation"] > 0 and np.all(np.abs(w) <= [0.3, 0.6])


# -- Monte-Carlo on a small budget: the same function as the campaign ---------------------------------------------

DECLARED = {"model_uncertainty": REALISTIC_UNCERTAINTY, "measurement_error": REALISTIC_MEASUREMENT_ERROR}
PLANTS = named_plants(MODEL, REALISTIC_UNCERTAINTY)


@pytest.mark.parametrize("plant, kind, current, commands", [
    ("all_low", "uniform", None, "adversarial"),
    ("mass_high_damping_low", "uniform", "drifting", "adversarial"),
    ("yaw_damping_low", "bias", None, "convergent"),
    ("random", "bias", "drifting", "convergent"),
    ("mass_low_damping_high", "uniform", "drifting", "random"),
])
def test_no_episode_leaves_k_with_errors_within_the_declared_bounds(plant, kind, current, commands):
    simulated = {"plant": PLANTS[plant], "model_uncertainty": REALISTIC_UNCERTAINTY, "current": current,
                 "measurement_error": replace(REALISTIC_MEASUREMENT_ERROR, kind=kind)}
    row = run_cell(commands, "qp", 200, simulated, {**DECLARED, "current": current}, seed=21)
    assert row["violating_episodes"] == 0, row
    assert row["worst_constraint"] <= 0.0


def test_the_nominal_filter_leaves_k_under_the_same_errors():
    """The ablation: the rows of an exact model read from an exact state, the same cell as above."""
    simulated = {"plant": PLANTS["all_low"], "model_uncertainty": REALISTIC_UNCERTAINTY,
                 "measurement_error": REALISTIC_MEASUREMENT_ERROR}
    row = run_cell("adversarial", "qp-nominal", 200, simulated, DECLARED, seed=21)
    assert row["violating_episodes"] > 0


@pytest.mark.parametrize("env_kwargs", [{"uncertainty": "realistic"}, {"current": "random"}, {}])
def test_compiled_filter_equals_the_numpy_reference_with_its_backup(env_kwargs):
    """The library's one compiled call (rows, exact QP, least-violation LP and relaxed QP, diagnostics) against
    the numpy reference of tests/reference_filter.py on the same rows: 6000 states in and around K with
    velocities, commands in and out of the box, invalid ones; under "realistic" a share of the estimates leave
    no command (the backup). Statuses, reasons and flags equal; numbers to the rounding of the 3x3 solves."""
    from .reference_filter import filter_decision

    flt = QPSafetyFilter.from_env(ViableMarineVectorEnv(1, **env_kwargs))
    rng = np.random.default_rng(7)
    states, commands = _states(6000, seed=7)
    states[:, :3] += rng.normal(0.0, 0.02, (6000, 3))  # some estimates just outside K
    commands *= 1.3
    commands[::97] = [np.nan, 0.1]
    commands[5::131] = [0.0, np.inf]
    w, info = flt.filter(states, commands)
    w_ref, info_ref = filter_decision(flt.model.rows(states), commands, flt.weights, flt.model.command_low,
                                      flt.model.command_high)
    assert info.keys() == info_ref.keys()
    for key in ("status", "backup", "invalid_command", "backup_reason", "intervened", "constraints", "barrier"):
        np.testing.assert_array_equal(info[key], info_ref[key], err_msg=key)
    np.testing.assert_allclose(w, w_ref, rtol=0, atol=1e-9)
    for key in ("u_nom", "u_applied", "margins", "correction", "violation"):
        np.testing.assert_allclose(info[key], info_ref[key], rtol=0, atol=1e-9, equal_nan=True, err_msg=key)
    # an active row is one with slack <= 1e-8 (1 + ||A_j||): both agree away from that threshold
    near = np.abs(info["margins"]) < 1e-6
    np.testing.assert_array_equal(info["active_rows"][~near], info_ref["active_rows"][~near])
    if env_kwargs:
        assert (info["backup_reason"] == "infeasible").sum() > 20 and info["invalid_command"].sum() > 50
    assert np.all(info["margins"][~info["backup"]] >= -1e-8)  # zero violation wherever a command meets the rows
    assert np.all(np.abs(w) <= flt.model.command_high + 1e-12) and np.isfinite(w).all()
    assert np.all(info["backup"][info["violation"] > 0])  # a violation only where the backup decided

"""Model uncertainty and measurement error: the declared sets, the plant vs the model, the state estimate,
the robust autopilot and its tracking-error bound."""

from __future__ import annotations

import math
from dataclasses import replace

import gymnasium as gym
import numpy as np
import pytest

import viable_marine_env  # noqa: F401
from viable_marine_env import MeasurementError, ModelUncertainty, VehicleParams, ViableMarineVectorEnv
from viable_marine_env.simulator import make_step_kernel, sure_drag_fractions, tracking_error_bound
from viable_marine_env.uncertainty import (REALISTIC_MEASUREMENT_ERROR, REALISTIC_UNCERTAINTY, named_plants,
                                           plant_vector)
from viable_marine_env.params import SensorParams

MODEL = VehicleParams()


# -- the declared sets -------------------------------------------------------------------------------------------

@pytest.mark.parametrize("kwargs, name", [
    ({"mass": -0.1}, "mass"), ({"mass": 1.0}, "mass"), ({"damping": float("nan")}, "damping"),
    ({"damping": {"N_r": 1.5}}, "damping"), ({"damping": {"N_q": 0.1}}, "damping"),
    ({"thrust": (0.0, 1.0)}, "thrust"), ({"thrust": (0.8, 1.1)}, "thrust"), ({"thrust": (0.9, 0.8)}, "thrust"),
    ({"thrust": (float("nan"), 1.0)}, "thrust"), ({"thrust": 0.9}, "thrust"),
])
def test_model_uncertainty_rejects_impossible_bounds_by_name(kwargs, name):
    with pytest.raises(ValueError, match=name):
        ModelUncertainty(**kwargs)


@pytest.mark.parametrize("kwargs, name", [
    ({"position": -0.01}, "position"), ({"heading": float("nan")}, "heading"), ({"heading": 0.5}, "heading"),
    ({"yaw_rate": float("inf")}, "yaw_rate"), ({"kind": "laplace"}, "kind"), ({"bias_time_constant": 0}, "bias"),
])
def test_measurement_error_rejects_impossible_bounds_by_name(kwargs, name):
    with pytest.raises(ValueError, match=name):
        MeasurementError(**kwargs)


@pytest.mark.parametrize("plant", [1.0, "nominal", {"m11": 2.0}])
def test_plant_must_be_vehicle_params_or_random(plant):
    with pytest.raises(ValueError, match="plant"):
        gym.make("ViableMarine-v0", plant=plant)


def test_per_coefficient_bounds_and_sampling_stay_in_the_set():
    unc = ModelUncertainty(mass={"m33": 0.3}, damping={"N_r": 0.2, "N_rr": 0.5}, thrust=(0.7, 0.9))
    assert unc.bound("m11") == 0.0 and unc.bound("m33") == 0.3 and unc.bound("N_rr") == 0.5
    rng = np.random.default_rng(0)
    plants = [unc.sample(MODEL, rng) for _ in range(200)]
    assert all(unc.contains(p, MODEL) for p in plants)
    assert all(p.m11 == MODEL.m11 and p.X_u == MODEL.X_u for p in plants)
    m33 = np.array([p.m33 for p in plants]) / MODEL.m33
    assert m33.min() < 0.8 and m33.max() > 1.2  # the range is used, not just its middle
    assert not unc.contains(replace(MODEL, m33=MODEL.m33 * 1.31), MODEL)
    for v in unc.vertices(MODEL):
        assert unc.contains(v, MODEL)


def test_the_plant_vector_of_a_reset_is_the_sampled_plants():
    """Resets draw the plant's vector directly (no VehicleParams built): the same draws, the same numbers."""
    for unc in (REALISTIC_UNCERTAINTY, ModelUncertainty(mass={"m33": 0.3}, damping={"N_r": 0.2}, thrust=(0.7, 0.9))):
        a, b = np.random.default_rng(3), np.random.default_rng(3)
        for _ in range(20):
            np.testing.assert_array_equal(unc.sample_vector(MODEL, a), plant_vector(unc.sample(MODEL, b)))
        assert a.random() == b.random()  # and the generators are left in the same place


def test_named_plants_lie_in_the_declared_set():
    for name, plant in named_plants(MODEL, REALISTIC_UNCERTAINTY).items():
        assert plant == "random" or REALISTIC_UNCERTAINTY.contains(plant, MODEL), name


@pytest.mark.parametrize("kind", ["uniform", "bias"])
def test_bounded_measurement_errors_stay_within_their_bounds(kind):
    err = replace(REALISTIC_MEASUREMENT_ERROR, kind=kind)
    path = err.path(np.random.default_rng(1), 20_000, 0.05)
    assert path.shape == (20_001, 6)
    assert np.all(np.abs(path) <= err.bounds + 1e-15)
    assert np.all(path.max(axis=0) > 0.8 * err.bounds)  # it reaches near its bounds
    if kind == "bias":  # drifts slowly: one step moves by ~sqrt(dt / T) of the bound
        steps = np.abs(np.diff(path, axis=0)) / err.bounds
        assert steps.max() < 6 * math.sqrt(0.05 / err.bias_time_constant)


def test_gaussian_errors_are_a_stress_mode_outside_the_bounds():
    err = replace(REALISTIC_MEASUREMENT_ERROR, kind="gaussian")
    assert not err.bounded
    path = err.path(np.random.default_rng(1), 20_000, 0.05)
    assert np.any(np.abs(path) > err.bounds)
    np.testing.assert_allclose(path.std(axis=0), err.bounds, rtol=0.05)


# -- the env: true state, estimate, plant ------------------------------------------------------------------------

def test_the_env_judges_the_true_state_and_shows_the_estimate():
    env = gym.make("ViableMarine-v0", uncertainty="realistic")
    obs, info = env.reset(seed=3)
    base = env.unwrapped
    cfg = base.config
    assert cfg.plant == "random" and cfg.model_uncertainty == REALISTIC_UNCERTAINTY
    assert cfg.measurement_error == REALISTIC_MEASUREMENT_ERROR and cfg.current.delta_max == cfg.delta_max
    for _ in range(50):
        est = base.state_estimate
        assert np.all(np.abs(est - base.state) <= REALISTIC_MEASUREMENT_ERROR.bounds + 1e-12)
        obs, _, terminated, truncated, info = env.step(env.action_space.sample())
        np.testing.assert_allclose(info["state_estimate"], base.state_estimate)
        assert obs[0] == pytest.approx(base.state_estimate[0], abs=1e-6)  # the policy sees the estimate
        np.testing.assert_allclose(info["constraints"], viable_marine_env.viability.viability_constraints(
            base.state[:3], cfg.sensor), atol=1e-12)  # K is judged on the true state
        if terminated or truncated:
            break


def test_a_random_plant_is_drawn_per_episode_seeded():
    env = gym.make("ViableMarine-v0", plant="random")
    env.reset(seed=0)
    first = env.unwrapped.plant
    env.reset(seed=1)
    second = env.unwrapped.plant
    env.reset(seed=0)
    assert env.unwrapped.plant == first != second
    assert ModelUncertainty().contains(first, MODEL)


def test_without_uncertainty_the_estimate_is_the_state_and_the_plant_the_model():
    env = gym.make("ViableMarine-v0")
    env.reset(seed=0)
    np.testing.assert_array_equal(env.unwrapped.state, env.unwrapped.state_estimate)
    assert env.unwrapped.plant == MODEL


# -- the inner loop ----------------------------------------------------------------------------------------------

def _simulate(plants, autopilot, uncertainty, seconds=12.0, dt=0.05, substeps=5, seed=0, errors=None):
    """N vehicles of the given plants under bang-bang commands: max |r| and the tracking errors."""
    step = make_step_kernel(MODEL, SensorParams(), dt=dt, substeps=substeps, action_type="velocity", u_max=0.3,
                            r_max=0.6, k_u=2.0, k_r=4.0, check_substeps=False, still_water=True, autopilot=autopilot,
                            sure_drag=sure_drag_fractions(uncertainty))
    rng = np.random.default_rng(seed)
    P = np.array([plant_vector(p) for p in plants]).T
    n = P.shape[1]
    S, AP = np.zeros((6, n)), np.zeros((4, n))
    S[0] = -1.0
    a = rng.uniform(-1, 1, (2, n))
    worst = np.zeros(3)
    for _ in range(int(seconds / dt)):
        change = rng.random(n) < 0.1
        a = np.where(change, np.where(rng.random(n) < 0.5, rng.choice([-1.0, 1.0], (2, n)),
                                      rng.uniform(-1, 1, (2, n))), a)
        noise = np.zeros((3, n)) if errors is None else rng.uniform(-1, 1, (3, n)) * errors[:, None]
        state, ap, *_ = step(*S, a[0], a[1], 0.0, 0.0, *AP, *noise, *P)
        S, AP = np.stack(state), np.stack(ap)
        worst = np.maximum(worst, [np.abs(S[5]).max(), np.abs(S[3] - AP[0]).max(), np.abs(S[5] - AP[1]).max()])
    return worst


def test_the_papers_feedback_linearisation_runs_away_with_less_yaw_damping_and_the_robust_loop_does_not():
    weak = replace(MODEL, N_r=0.8 * MODEL.N_r, N_rr=0.8 * MODEL.N_rr, m11=1.2 * MODEL.m11, m22=1.2 * MODEL.m22)
    runaway = _simulate([weak] * 8, "feedback_linearization", ModelUncertainty.none())
    assert runaway[0] > 1.0  # the yaw rate leaves the command box (0.6 rad/s) far behind
    robust = _simulate([weak] * 8, "robust", REALISTIC_UNCERTAINTY)
    assert robust[0] < 0.6 + 0.2


def test_the_tracking_error_stays_inside_its_bound_for_other_plants_commands_and_seeds():
    """The bound comes from the vertices under one set of commands; here random interior plants, the
    vertices again under other commands and seeds, with the estimate off by up to its bounds."""
    E_u, E_r = tracking_error_bound(MODEL, REALISTIC_UNCERTAINTY, REALISTIC_MEASUREMENT_ERROR, dt=0.05, substeps=5,
                                    k_u=2.0, k_r=4.0, u_max=0.3, r_max=0.6)
    assert 0 < E_u < 0.15 and 0 < E_r < 0.3
    rng = np.random.default_rng(11)
    plants = [REALISTIC_UNCERTAINTY.sample(MODEL, rng) for _ in range(192)] + REALISTIC_UNCERTAINTY.vertices(MODEL)
    errors = REALISTIC_MEASUREMENT_ERROR.bounds[3:]
    for seed in (5, 6):
        _, e_u, e_r = _simulate(plants, "robust", REALISTIC_UNCERTAINTY, seed=seed, errors=errors)
        assert e_u <= E_u and e_r <= E_r


def test_without_uncertainty_the_robust_autopilot_is_the_papers_first_order_tracking():
    """With an exact model and state the reference model is followed exactly (to the zero-order hold's error)."""
    assert tracking_error_bound(MODEL, ModelUncertainty.none(), MeasurementError.none(), dt=0.05, substeps=5,
                                k_u=2.0, k_r=4.0, u_max=0.3, r_max=0.6) == (0.0, 0.0)
    _, e_u, e_r = _simulate([MODEL] * 16, "robust", ModelUncertainty.none())
    assert e_u < 2e-3 and e_r < 5e-3


def test_the_native_vector_env_steps_a_plant_per_sub_env():
    envs = ViableMarineVectorEnv(64, plant="random")
    envs.reset(seed=0)
    assert len({tuple(p) for p in envs._P.T}) == 64
    single = gym.make("ViableMarine-v0", plant="random")
    single.reset(seed=5)
    np.testing.assert_array_equal(plant_vector(single.unwrapped.plant), envs._P[:, 5])

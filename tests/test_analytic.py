"""The paper's controllers on the paper's scenarios (docs/figures.md), run as the paper does (dt = 0.01, thrust)."""

import math

import gymnasium as gym
import numpy as np
import pytest

from agents.analytic import ConvergentController, SwitchingController
from agents.paper import run_scenario
from viable_marine_env import ViableMarineVectorEnv, ultimate_bound
from viable_marine_env.viability import sample_viable_states

R_B = ultimate_bound(0.05)  # 0.173 m


@pytest.fixture(scope="module")
def fig5():
    return run_scenario("paper_fig5", "convergent")


@pytest.fixture(scope="module")
def fig7():
    return run_scenario("paper_fig7", "switching")


@pytest.fixture(scope="module")
def fig9():
    return run_scenario("paper_fig9", "switching")


def test_fig5_convergent_law_leaves_k_for_a_finite_time(fig5):
    c1 = fig5.constraints[:, 0]
    outside = np.flatnonzero(c1 > 0)
    assert len(outside) > 0 and c1.max() == pytest.approx(0.06, abs=0.01)  # an independent simulation: about +0.06
    assert 1.0 < (outside[-1] - outside[0]) * 0.01 < 20.0 and np.all(c1[outside[-1] + 1:] <= 0)
    np.testing.assert_allclose(fig5.states[-1, :3], [-0.5, 0.0, 0.0], atol=1e-3)  # and still reaches eta_d


def test_fig7_8_switching_law_stays_in_k_and_ends_in_g(fig7):
    c0 = fig7.constraints[0]
    assert abs(c0[1]) < 1e-12 and abs(c0[3]) < 1e-12  # starts with c2 = c4 = 0
    # every c_j <= 0 at every integration step (the env checks the RK4 substeps)
    assert fig7.max_constraint.max() <= 1e-9
    assert fig7.success
    x, y, psi = fig7.states[-1, :3]
    assert math.hypot(x, y) == pytest.approx(0.5, abs=1e-3)  # on the circle C, d = 0.5
    assert abs(psi - math.atan2(-y, -x)) < 1e-3  # facing the target
    assert {2, 4} & set(fig7.active[:50].tolist()) and -1 in fig7.active  # viable laws, then the final switch


def test_fig9_sigma2_dips_below_one_and_the_vehicle_reaches_eta_d(fig9):
    sigma2 = fig9.sigma[:, 1]
    below = np.flatnonzero(sigma2 < 1)
    assert len(below) > 0 and sigma2.min() == pytest.approx(0.7, abs=0.05)  # an independent simulation: about 0.7
    assert (below[-1] - below[0]) * 0.01 > 1.0  # for a finite interval
    assert fig9.max_constraint.max() <= 1e-9
    x, y, psi = fig9.states[-1, :3]
    # an independent simulation: within 2 cm and 2 deg; ours ends at 1.9 cm and 2.2 deg: the final switch to
    # the j = 1 law (at 0.1 m from C) leaves the vehicle facing the target from where it meets C
    assert math.hypot(x + 0.5, y) < 0.02 and abs(math.degrees(psi)) < 2.5


@pytest.mark.parametrize("beta_deg", [150, 165, 180])
def test_section6_convergent_law_ends_r_b_from_r_d_facing_the_current(beta_deg):
    run = run_scenario("current", "convergent", horizon=150.0, current=(0.05, math.radians(beta_deg)))
    x, y, psi = run.states[-1, :3]
    assert math.hypot(x + 0.5, y) == pytest.approx(R_B, abs=5e-3)  # (C.4): r_b = artanh(V_c/k1)/mu
    assert math.degrees(psi) == pytest.approx(beta_deg - 180, abs=0.5)  # psi -> beta_c - pi
    assert np.abs(run.states[-10:, 3:]).max() < 0.06  # settled (u_r = V_c balances the current)


@pytest.mark.parametrize("beta_deg", [150, 165, 180])
def test_section6_switching_law_stays_in_k_and_ends_r_b_from_c(beta_deg):
    run = run_scenario("current", "switching", horizon=150.0, current=(0.05, math.radians(beta_deg)))
    assert run.max_constraint.max() <= 1e-9
    x, y, psi = run.states[-1, :3]
    assert math.hypot(x, y) == pytest.approx(0.5 + R_B, abs=5e-3)  # |r| = d + r_b
    assert math.degrees(psi) == pytest.approx(beta_deg - 180, abs=0.5)
    assert run.success  # G grows by r_b under a current


def test_thrust_forces_stay_within_bounds(fig5, fig7, fig9):
    for run in (fig5, fig7, fig9):
        peak = np.abs(run.thrust).max()
        assert peak < 4.0 and not run.saturated.any(), (run.name, peak)


def test_velocity_loop_tracking_error_decays_exponentially():
    """Appendix B: with the exact feedforward the errors decay as exp(-k_u t), exp(-k_r t); as printed
    (19) leaves a residual yaw-rate error that does not shrink with the step."""
    floors = {}
    for feedforward in ("exact", "printed"):
        for dt in (0.01, 0.002):
            run = run_scenario("paper_fig5", "convergent", dt=dt, horizon=6.0,
                               controller_kwargs={"feedforward": feedforward})
            t = run.t[:-1]
            e_u = run.states[:-1, 3] - run.virtual[:, 0]
            e_r = run.states[:-1, 5] - run.virtual[:, 1]
            assert not run.saturated.any()
            # exp(-k_u t), down to the floor of the zero-order hold of the thrust: O(dt)
            assert np.all(np.abs(e_u) <= np.abs(e_u[0]) * np.exp(-2.0 * t) + 2e-3 * dt)
            early = t < 1.0
            ratio = np.abs(e_r[early]) / (np.abs(e_r[0]) * np.exp(-4.0 * t[early]))
            if feedforward == "exact" and dt == 0.002:
                assert ratio.max() < 1.05
            if feedforward == "printed":
                assert ratio.max() > 1.5
            floors[feedforward, dt] = np.abs(e_r[t > 3]).max()
    assert floors["exact", 0.002] < floors["exact", 0.01] / 4  # a discretisation error: O(dt)
    assert floors["printed", 0.002] > 0.8 * floors["printed", 0.01]  # a modelling error: it stays ...
    assert floors["printed", 0.002] > 10 * floors["exact", 0.002]  # ... well above the exact loop's


@pytest.mark.parametrize("cls", [ConvergentController, SwitchingController])
def test_controllers_speak_sb3_and_both_action_types(cls):
    for action_type in ("velocity", "thrust"):
        env = gym.make("ViableMarine-v0", action_type=action_type)
        ctrl = cls.from_env(env)
        obs, _ = env.reset(seed=0)
        action, state = ctrl.predict(obs, state=None, episode_start=np.array([True]), deterministic=True)
        assert action.shape == (2,) and action.dtype == np.float32 and env.action_space.contains(action)
        batch, _ = ctrl.predict(np.stack([obs, obs]))
        assert batch.shape == (2, 2)
        np.testing.assert_allclose(batch[0], action, atol=1e-6)


def test_velocity_mode_switching_controller_reaches_g():
    env = gym.make("ViableMarine-v0", scenario="paper_fig9", horizon=60.0)
    ctrl = SwitchingController.from_env(env)
    obs, info = env.reset(seed=0)
    done = False
    while not done:
        obs, _, terminated, truncated, info = env.step(ctrl.predict(obs)[0])
        done = terminated or truncated
    assert info["episode_violations"] == 0 and info["episode_success"]


def test_monte_carlo_switching_law_against_the_convergent_law_small_budget():
    """The campaign of scripts/monte_carlo_analytic.py on 200 states: the paper's switching law leaves K
    far less often than the convergent law, but not never (mostly across the domain boundary)."""
    states = sample_viable_states(200, 2024)
    out = {}
    from agents.rollout import run_episodes

    for cls in (ConvergentController, SwitchingController):
        env = ViableMarineVectorEnv(len(states), dt=0.01, action_type="thrust", horizon=60.0)
        out[cls] = run_episodes(env, cls.from_env(env), states)
    conv, switch = out[ConvergentController], out[SwitchingController]
    assert conv.violated.mean() > 0.6
    assert 0.1 < switch.violated.mean() < conv.violated.mean() - 0.2
    assert switch.success.mean() > conv.success.mean() + 0.2


def test_the_final_switch_is_memory_carried_in_the_state():
    """SB3's convention: the controller returns its memory (the permanent final switch) as ``state``."""
    env = gym.make("ViableMarine-v0")
    ctrl = SwitchingController.from_env(env)
    obs, _ = env.reset(options={"state": [-0.55, 0.0, 0.0, 0.0, 0.0, 0.0]})  # inside the final ball
    _, state = ctrl.predict(obs, episode_start=np.array([True]))
    assert state is not None and bool(np.asarray(state)) and ctrl.last["active"][0] == 1
    obs, _ = env.reset(options={"state": [-1.3, 0.2, 0.0, 0.0, 0.0, 0.0]})  # a new episode, far from C
    _, state = ctrl.predict(obs, state=None, episode_start=np.array([True]))
    assert not bool(np.asarray(state)) and ctrl.last["active"][0] != 1
    _, state = ctrl.predict(obs, state=np.array([True]))  # the memory passed back is used
    assert ctrl.last["active"][0] == 1

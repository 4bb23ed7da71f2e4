"""ViableMarine-v0: the Gymnasium and SB3 checkers, seeding, bad input, episodes, rendering."""

import math
import warnings

import gymnasium as gym
import numpy as np
import pytest

import viable_marine_env  # noqa: F401  (registers the env)
from viable_marine_env import SensorParams, ViableMarineEnv
from viable_marine_env.currents import GaussMarkovCurrent
from viable_marine_env.scenarios import SCENARIOS
from viable_marine_env.task import OBSERVATION_NAMES
from viable_marine_env.viability import viability_constraints

STEP_KEYS = {"constraints", "max_constraint", "violation", "cost", "success", "saturated", "thrust",
             "action_clipped", "current_speed", "current_direction", "time"}
EPISODE_KEYS = {"episode_cost", "episode_violations", "episode_max_constraint", "episode_success",
                "time_to_goal", "episode_saturated_steps"}


@pytest.mark.parametrize("kwargs", [{}, {"action_type": "thrust"}, {"current": "random"},
                                    {"scenario": "current", "dt": 0.01}])
def test_gymnasium_and_sb3_checkers_pass_without_warnings(kwargs):
    from gymnasium.utils.env_checker import check_env as gym_check
    from stable_baselines3.common.env_checker import check_env as sb3_check

    with warnings.catch_warnings():
        warnings.simplefilter("error")
        gym_check(gym.make("ViableMarine-v0", **kwargs).unwrapped)
        sb3_check(gym.make("ViableMarine-v0", **kwargs), warn=True)


def test_spaces_and_observation_layout():
    env = gym.make("ViableMarine-v0")
    assert env.action_space == gym.spaces.Box(-1, 1, (2,), np.float32)
    assert env.observation_space.shape == (len(OBSERVATION_NAMES),) == (18,)
    obs, info = env.reset(seed=1)
    s = env.unwrapped.state
    x, y, psi = s[:3]
    assert obs.dtype == np.float32 and obs in env.observation_space
    np.testing.assert_allclose(obs[[0, 1]], [x, y], rtol=1e-6)
    np.testing.assert_allclose(obs[[2, 3]], [math.sin(psi), math.cos(psi)], atol=1e-6)
    np.testing.assert_allclose(obs[6], math.hypot(x, y) - 0.5, atol=1e-6)
    np.testing.assert_allclose(obs[13:], viability_constraints(s), atol=1e-6)
    np.testing.assert_allclose(info["constraints"], viability_constraints(s), atol=1e-12)


def test_seeding_is_deterministic():
    def rollout(seed):
        env = gym.make("ViableMarine-v0", current="random")
        env.action_space.seed(seed)
        obs, _ = env.reset(seed=seed)
        out = [obs]
        for _ in range(50):
            out.append(env.step(env.action_space.sample())[0])
        return np.array(out)

    np.testing.assert_array_equal(rollout(5), rollout(5))
    assert not np.array_equal(rollout(5), rollout(6))


@pytest.mark.parametrize("bad", [[np.nan, 0.0], [0.0, np.inf], [-np.inf, 1.0]])
def test_nan_or_infinite_action_is_a_clear_error_and_loses_nothing(bad):
    env = gym.make("ViableMarine-v0")
    env.reset(seed=0)
    before = env.unwrapped.state
    with pytest.raises(ValueError, match="finite"):
        env.step(np.array(bad, dtype=np.float32))
    np.testing.assert_array_equal(env.unwrapped.state, before)
    env.step(np.zeros(2, np.float32))  # the episode goes on


def test_out_of_range_actions_are_clipped_or_refused():
    env = gym.make("ViableMarine-v0")
    env.reset(seed=0)
    _, _, _, _, info = env.step(np.array([3.0, -2.0], np.float32))
    assert info["action_clipped"]
    strict = gym.make("ViableMarine-v0", action_out_of_range="raise")
    strict.reset(seed=0)
    with pytest.raises(ValueError, match=r"\[-1, 1\]"):
        strict.step(np.array([1.5, 0.0], np.float32))
    with pytest.raises(ValueError, match="shape"):
        strict.step(np.zeros(3, np.float32))


def test_initial_state_outside_k_is_a_clear_error():
    env = gym.make("ViableMarine-v0")
    with pytest.raises(ValueError, match="outside the viability set K.*c4"):
        env.reset(options={"state": [-3.0, 0.0, 0.0, 0.0, 0.0, 0.0]})
    with pytest.raises(ValueError, match="6 finite"):
        env.reset(options={"state": [-1.0, 0.0, np.nan, 0.0, 0.0, 0.0]})
    obs, _ = env.reset(options={"state": [-1.0, 0.0, 0.0, 0.05, 0.0, 0.0]})
    assert env.unwrapped.state[3] == 0.05


@pytest.mark.parametrize("kwargs, name", [
    ({"dt": 0.0}, "dt"), ({"substeps": 0}, "substeps"), ({"action_type": "torque"}, "action_type"),
    ({"scenario": "fig99"}, "scenario"), ({"current": "storm"}, "current"), ({"current": (0.2, 0.0)}, "current"),
    ({"current": (-0.01, 0.0)}, "V_c"), ({"u_max": -1.0}, "u_max"), ({"horizon": 0}, "horizon"),
    ({"sensor": SensorParams(L_min=0.3, L_max=1.0), "initial_margin": 2.0}, "margin"),
])
def test_bad_arguments_name_the_parameter(kwargs, name):
    with pytest.raises(ValueError, match=name):
        env = gym.make("ViableMarine-v0", **kwargs)
        env.reset(seed=0)


def test_render_mode_checked():
    with pytest.raises(ValueError, match="render_mode"):
        ViableMarineEnv(render_mode="ascii")


@pytest.mark.parametrize("name", sorted(SCENARIOS))
def test_scenarios_start_where_the_paper_does(name):
    env = gym.make("ViableMarine-v0", scenario=name, dt=0.01, action_type="thrust")
    env.reset(seed=0)
    s = env.unwrapped.state
    np.testing.assert_allclose(s, SCENARIOS[name].initial_state(SensorParams()))
    assert np.max(viability_constraints(s)) <= 1e-9
    if SCENARIOS[name].current is not None:
        assert env.unwrapped.current == pytest.approx(SCENARIOS[name].current)


def test_leaving_k_terminates_with_cost_and_episode_totals():
    env = gym.make("ViableMarine-v0")
    env.reset(options={"state": [-0.6, 0.0, 0.0, 0.0, 0.0, 0.0]})
    for _ in range(200):  # full ahead at the wall: the laser range drops below L_min
        obs, reward, terminated, truncated, info = env.step(np.array([1.0, 0.0], np.float32))
        assert STEP_KEYS <= set(info)
        if terminated:
            break
    assert terminated and not truncated
    assert info["violation"] and info["cost"] == 1.0 and info["max_constraint"] > 0
    assert info["constraints"][2] > 0  # c3: range below L_min
    assert EPISODE_KEYS <= set(info)
    assert info["episode_cost"] == 1.0 and info["episode_violations"] == 1
    assert reward < -5  # the violation penalty


def test_truncation_at_the_horizon_and_sitting_still_is_a_loss():
    env = gym.make("ViableMarine-v0", horizon=2.0)
    env.reset(options={"state": [-1.2, 0.0, 0.0, 0.0, 0.0, 0.0]})
    total = 0.0
    for k in range(40):
        obs, reward, terminated, truncated, info = env.step(np.zeros(2, np.float32))
        total += reward
        assert not terminated
        assert truncated == (k == 39)
    assert EPISODE_KEYS <= set(info) and info["time_to_goal"] == math.inf
    assert total == pytest.approx(-0.2 * 2.0)  # the time penalty, nothing else


def test_reaching_the_goal_set_pays_and_is_reported():
    env = gym.make("ViableMarine-v0", horizon=1.0, terminate_on_success=True)
    # on the circle C (||r|| = d = 0.5) facing the target: in G
    obs, info = env.reset(options={"state": [-0.5, 0.0, 0.0, 0.0, 0.0, 0.0]})
    assert info["success"]
    obs, reward, terminated, truncated, info = env.step(np.zeros(2, np.float32))
    assert info["success"] and terminated and info["episode_success"] and info["time_to_goal"] == 0.0
    assert reward == pytest.approx(0.05 * (1.0 - 0.2))


def test_thrust_action_type_at_rest_stays_at_rest():
    env = gym.make("ViableMarine-v0", action_type="thrust")
    env.reset(options={"state": [-1.0, 0.1, 0.2, 0.0, 0.0, 0.0]})
    env.step(np.zeros(2, np.float32))
    np.testing.assert_allclose(env.unwrapped.state, [-1.0, 0.1, 0.2, 0, 0, 0], atol=1e-15)
    _, _, _, _, info = env.step(np.array([1.0, 1.0], np.float32))
    np.testing.assert_allclose(info["thrust"], [4.0, 4.0])
    assert env.unwrapped.state[3] > 0 and abs(env.unwrapped.state[5]) < 1e-15


def test_random_current_drifts_and_never_exceeds_delta_max():
    model = GaussMarkovCurrent(delta_max=0.05, speed_range=(0.0, 0.05), speed_sigma=0.05, direction_sigma=0.5)
    env = gym.make("ViableMarine-v0", current=model, terminate_on_violation=False, horizon=30.0)
    env.reset(seed=3)
    speeds, directions = [], []
    for _ in range(600):
        info = env.step(np.zeros(2, np.float32))[4]
        speeds.append(info["current_speed"])
        directions.append(info["current_direction"])
    speeds = np.array(speeds)
    assert speeds.max() <= 0.05 and speeds.min() >= 0.0
    assert np.ptp(speeds) > 0.01 and np.ptp(directions) > 0.2  # it drifts


def test_velocity_mode_tracks_the_command_through_the_autopilot():
    env = gym.make("ViableMarine-v0")
    env.reset(options={"state": [-1.2, 0.0, 0.0, 0.0, 0.0, 0.0]})
    for _ in range(60):  # 3 s
        _, _, _, _, info = env.step(np.array([0.5, 0.0], np.float32))
    s = env.unwrapped.state
    # the first-order model u' = k_u (u_cmd - u) that the safety filter relies on, k_u = 2 1/s
    assert s[3] == pytest.approx(0.15 * (1 - math.exp(-2.0 * 3.0)), abs=1e-5) and not info["saturated"]


def test_render_rgb_array_and_human():
    env = gym.make("ViableMarine-v0", render_mode="rgb_array")
    env.reset(seed=0)
    for _ in range(5):
        env.step(env.action_space.sample())
    frame = env.render()
    assert frame.shape == (600, 600, 3) and frame.dtype == np.uint8
    assert len(np.unique(frame.reshape(-1, 3), axis=0)) > 4  # something was drawn
    env.close()
    human = gym.make("ViableMarine-v0", render_mode="human")
    human.reset(seed=0)
    human.step(np.zeros(2, np.float32))
    human.close()


def _turn_away_and_back(step, reset, turn_steps):
    """From a pose in G, yaw away (the target leaves the view: c1 > 0) for ``turn_steps`` steps, then turn
    back by feedback on the heading error and hold: the episode ends in G."""
    from viable_marine_env.task import decode_observation

    obs = reset()
    violations = 0
    for k in range(120):
        turn = 1.0 if k < turn_steps else float(np.clip(-3.0 * decode_observation(obs)["heading_error"], -1, 1))
        obs, info, done = step(np.array([0.0, turn], np.float32))
        violations += int(info["violation"])
        if done:
            return info, violations
    raise AssertionError("the 6 s horizon did not end the episode")


@pytest.mark.parametrize("vector", [False, True])
@pytest.mark.parametrize("turn_steps", [0, 25])
def test_success_is_reach_avoid_an_episode_that_left_k_is_not_one(vector, turn_steps):
    """Success means G reached AND never out of K: with terminate_on_violation=False an episode that
    leaves K (turn_steps=25) and comes back into G is no success; the same run without the excursion is."""
    from viable_marine_env import ViableMarineVectorEnv

    start = [-0.5, 0.0, 0.0, 0.0, 0.0, 0.0]  # on C facing the target: in G
    kwargs = {"horizon": 6.0, "terminate_on_violation": False}
    if vector:
        env = ViableMarineVectorEnv(1, **kwargs)

        def reset():
            return env.reset(options={"state": start})[0][0]

        def step(action):
            obs, _, term, trunc, info = env.step(action[None])
            obs = obs[0]
            info = {k: v[0] for k, v in info.items() if isinstance(v, np.ndarray) and v.dtype != object}
            return obs, info, bool(term[0] or trunc[0])
    else:
        env = gym.make("ViableMarine-v0", **kwargs)

        def reset():
            return env.reset(options={"state": start})[0]

        def step(action):
            obs, _, term, trunc, info = env.step(action)
            return obs, info, term or trunc

    info, violations = _turn_away_and_back(step, reset, turn_steps)
    assert info["success"] and info["episode_ends_in_goal"]  # in G at the end either way
    assert info["episode_violations"] == violations and (violations > 0) == (turn_steps > 0)
    assert bool(info["episode_success"]) == bool(info["is_success"]) == (violations == 0)


def test_success_counts_reaching_g_not_ending_there():
    """Reach-avoid: a vehicle that passes through G and drives on is a success while it stays in K (the event
    the capture basin bounds); one that never reaches G is not."""
    env = gym.make("ViableMarine-v0", horizon=1.2)
    env.reset(options={"state": [-0.55, 0.0, 0.0, 0.0, 0.0, 0.0]})  # 5 cm behind the goal circle, facing it
    done = False
    while not done:
        _, _, terminated, truncated, info = env.step(np.array([1.0, 0.0], dtype=np.float32))  # straight on
        done = terminated or truncated
    assert info["time_to_goal"] < 1.2 and info["episode_violations"] == 0
    assert not info["episode_ends_in_goal"] and info["episode_success"]
    env.reset(options={"state": [-1.2, 0.0, 0.0, 0.0, 0.0, 0.0]})
    done = False
    while not done:
        _, _, terminated, truncated, info = env.step(np.array([0.0, 0.0], dtype=np.float32))  # stays put
        done = terminated or truncated
    assert not info["episode_success"] and info["time_to_goal"] == np.inf


@pytest.mark.parametrize("ops_name", ["array", "scalar", "numba"])
def test_the_observed_task_kernel_is_two_evaluations_in_one_call(ops_name):
    """Under measurement error the env evaluates the true state (K, G) and the estimate (the observation) in
    one call: the same numbers, to the bit, as two calls of the task kernel."""
    from viable_marine_env.env import EnvConfig
    from viable_marine_env.kernel_ops import named_ops

    _, evaluate, evaluate_observed = EnvConfig(current="random").kernels(named_ops(ops_name))
    rng = np.random.default_rng(5)
    for _ in range(20):
        true = rng.uniform([-1.5, -1.0, -1.0, -0.3, -0.1, -0.5], [-0.2, 1.0, 1.0, 0.3, 0.1, 0.5])
        est = true + rng.uniform(-0.05, 0.05, 6)
        cx, cy = rng.uniform(-0.05, 0.05, 2)
        obs, cons, max_c, goal_distance, in_goal = evaluate_observed(*true, *est, cx, cy)
        assert np.array_equal(obs, evaluate(*est, cx, cy)[0])
        expected = evaluate(*true, cx, cy)
        assert np.array_equal(cons, expected[1]) and max_c == expected[2] and goal_distance == expected[3]
        assert in_goal == expected[4]

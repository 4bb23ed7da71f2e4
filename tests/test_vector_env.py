"""The native vector env: Gymnasium's vector API, equal to N single envs, and SB3's adapter."""

import gymnasium as gym
import numpy as np
import pytest

from viable_marine_env import MeasurementError
from gymnasium.vector import AutoresetMode, SyncVectorEnv

import viable_marine_env  # noqa: F401
from viable_marine_env import ViableMarineVectorEnv


def _compare_infos(info_vec, info_sync, where):
    assert set(info_vec) == set(info_sync), (where, set(info_vec) ^ set(info_sync))
    for key, expected in info_sync.items():
        value = info_vec[key]
        if isinstance(expected, dict):
            _compare_infos(value, expected, (where, key))
            continue
        assert value.shape == expected.shape and value.dtype == expected.dtype, (where, key)
        if expected.dtype == object:
            for a, b in zip(value, expected):
                assert (a is None and b is None) or np.allclose(a, b, atol=1e-6), (where, key)
        else:
            np.testing.assert_allclose(value.astype(float), expected.astype(float), atol=1e-9, err_msg=str((where, key)))


@pytest.mark.parametrize("mode", [AutoresetMode.NEXT_STEP, AutoresetMode.SAME_STEP])
@pytest.mark.parametrize("num_envs, kwargs", [(6, {"horizon": 3.0}), (5, {"current": "random", "horizon": 4.0}),
                                              (4, {"uncertainty": "realistic", "horizon": 3.0}),
                                              (3, {"plant": "random", "measurement_error": MeasurementError(kind="bias"),
                                                   "horizon": 2.0}),
                                               (1, {"horizon": 1.0}), (4, {"action_type": "thrust", "horizon": 2.0})])
def test_vector_env_equals_n_single_envs(mode, num_envs, kwargs):
    """Same seeds and actions: states to 1e-9, and the same rewards, flags and infos as SyncVectorEnv."""
    vec = gym.make_vec("ViableMarine-v0", num_envs=num_envs, vectorization_mode="vector_entry_point",
                       autoreset_mode=mode, **kwargs)
    assert isinstance(vec.unwrapped, ViableMarineVectorEnv)
    sync = SyncVectorEnv([lambda: gym.make("ViableMarine-v0", **kwargs) for _ in range(num_envs)], autoreset_mode=mode)
    obs_v, info_v = vec.reset(seed=11)
    obs_s, info_s = sync.reset(seed=11)
    np.testing.assert_allclose(obs_v, obs_s, atol=1e-6)
    _compare_infos(info_v, info_s, "reset")
    rng = np.random.default_rng(0)
    episodes = 0
    for t in range(160):
        actions = rng.uniform(-1.1, 1.1, (num_envs, 2)).astype(np.float32)
        out_v, out_s = vec.step(actions), sync.step(actions)
        states_s = np.array([e.unwrapped.state for e in sync.envs])
        np.testing.assert_allclose(vec.unwrapped.state, states_s, rtol=0, atol=1e-9)
        np.testing.assert_allclose(out_v[0], out_s[0], atol=1e-6)
        np.testing.assert_allclose(out_v[1], out_s[1], atol=1e-9)
        np.testing.assert_array_equal(out_v[2], out_s[2])
        np.testing.assert_array_equal(out_v[3], out_s[3])
        _compare_infos(out_v[4], out_s[4], t)
        episodes += int(np.sum(out_v[2] | out_v[3]))
    assert episodes >= num_envs  # autoresets happened


def test_spaces_metadata_and_bad_input():
    vec = gym.make_vec("ViableMarine-v0", num_envs=3, vectorization_mode="vector_entry_point")
    assert vec.single_action_space == gym.spaces.Box(-1, 1, (2,), np.float32)
    assert vec.action_space.shape == (3, 2) and vec.observation_space.shape == (3, 18)
    assert vec.metadata["autoreset_mode"] == AutoresetMode.NEXT_STEP
    obs, info = vec.reset(seed=0)
    assert obs in vec.observation_space
    before = vec.unwrapped.state
    actions = np.zeros((3, 2), np.float32)
    actions[1, 0] = np.nan
    with pytest.raises(ValueError, match=r"envs \[1\].*finite"):
        vec.step(actions)
    np.testing.assert_array_equal(vec.unwrapped.state, before)
    with pytest.raises(ValueError, match="shape"):
        vec.step(np.zeros((2, 2), np.float32))
    with pytest.raises(ValueError, match="num_envs"):
        ViableMarineVectorEnv(0)


def _numpy_reference_step(cfg, S, AP, P, E, steps, goal_before, actions, c_step, c_obs):
    """The vector env's step written with numpy: the env's kernels on arrays (``kernel_ops.ARRAY``), the
    reference of the compiled loop (``viable_marine_env._batch``) for sub-envs that do not restart."""
    from viable_marine_env.env import VIOLATION_TOLERANCE
    from viable_marine_env.kernel_ops import ARRAY
    from viable_marine_env.task import OBSERVATION_HIGH

    step, evaluate, _ = cfg.kernels(ARRAY)  # the reference evaluates the estimate by a second call
    n, last = S.shape[1], E.shape[1] - 1
    a = np.clip(actions, -1.0, 1.0)
    now = E[np.arange(n), np.minimum(steps, last)].T
    after = E[np.arange(n), np.minimum(steps + 1, last)].T
    s, ap, f_p, f_st, saturated, worst_c = step(*S, a[:, 0], a[:, 1], *c_step, *AP, *now[3:], *P)
    s = np.stack(s)
    entries, cons, _, goal_distance, in_goal = evaluate(*s, *c_obs)
    if last > 0:  # the policy observes the estimate
        entries = evaluate(*(s + after), *c_obs)[0]
    obs = np.clip(np.stack(entries, axis=-1), -OBSERVATION_HIGH, OBSERVATION_HIGH).astype(np.float32)
    violation = worst_c > VIOLATION_TOLERANCE
    reward = cfg.reward(goal_before, goal_distance, in_goal, a[:, 0], a[:, 1], violation)
    thrust = np.stack(np.broadcast_arrays(f_p, f_st), axis=1)
    return {"state": s, "autopilot": np.stack(np.broadcast_arrays(*ap)), "obs": obs, "cons": np.stack(cons, axis=1),
            "max_constraint": worst_c, "reward": reward, "thrust": thrust, "estimate": (s + after).T,
            "saturated": np.broadcast_to(saturated, (n,)), "goal_distance": goal_distance}


@pytest.mark.parametrize("kwargs", [{"current": "random"}, {"uncertainty": "realistic"},
                                    {"action_type": "thrust", "current": (0.04, 3.0)}])
def test_compiled_step_equals_the_numpy_reference(kwargs):
    """Every step of the compiled loop against the same kernels run on numpy arrays, from the same state."""
    env = ViableMarineVectorEnv(64, terminate_on_violation=False, horizon=1000.0, **kwargs)
    env.reset(seed=4)
    rng = np.random.default_rng(1)
    for _ in range(60):
        actions = rng.uniform(-1.2, 1.2, (64, 2))
        before = [v.copy() for v in (env._S, env._AP, env._P, env._E, env._CNT[0], env._ACC[0], env._C)]
        obs, reward, terminated, truncated, info = env.step(actions)
        ref = _numpy_reference_step(env.config, *before[:6], actions, before[6], env._C)
        assert not (terminated | truncated).any()
        # the numpy kernels take sin and cos through one tan (a few ulps off math.sin, math.cos)
        np.testing.assert_allclose(env._S, ref["state"], rtol=0, atol=1e-12)
        np.testing.assert_allclose(env._AP, ref["autopilot"], rtol=0, atol=1e-12)
        np.testing.assert_allclose(obs, ref["obs"], rtol=0, atol=2e-6)  # float32: one ulp at 5
        np.testing.assert_allclose(reward, ref["reward"], rtol=0, atol=1e-10)
        np.testing.assert_allclose(info["constraints"], ref["cons"], rtol=1e-9, atol=1e-12)  # 1/cos near pi/2 amplifies the ulps
        np.testing.assert_allclose(info["max_constraint"], ref["max_constraint"], rtol=1e-9, atol=1e-12)
        np.testing.assert_allclose(info["thrust"], ref["thrust"], rtol=0, atol=1e-9)
        np.testing.assert_allclose(info["state_estimate"], ref["estimate"], rtol=0, atol=1e-12)
        np.testing.assert_array_equal(info["saturated"], ref["saturated"])
        np.testing.assert_array_equal(info["action_clipped"], np.any(np.abs(actions) > 1.0, axis=1))
        np.testing.assert_allclose(env._ACC[0], ref["goal_distance"], rtol=0, atol=1e-12)


def test_autoreset_disabled_with_a_reset_mask():
    vec = ViableMarineVectorEnv(2, autoreset_mode="Disabled", horizon=0.1)
    vec.reset(seed=0)
    vec.step(np.zeros((2, 2)))
    _, _, _, truncated, _ = vec.step(np.zeros((2, 2)))
    assert truncated.all()
    with pytest.raises(RuntimeError, match="reset_mask"):
        vec.step(np.zeros((2, 2)))
    vec.reset(options={"reset_mask": np.array([True, True])})
    vec.step(np.zeros((2, 2)))


def test_gymnasium_vector_wrappers_work():
    from gymnasium.wrappers.vector import RecordEpisodeStatistics

    vec = RecordEpisodeStatistics(gym.make_vec("ViableMarine-v0", num_envs=4, vectorization_mode="vector_entry_point",
                                               horizon=1.0))
    vec.reset(seed=0)
    finished = 0
    for _ in range(25):
        _, _, _, _, info = vec.step(vec.action_space.sample())
        if "episode" in info:
            finished += int(info["_episode"].sum())
    assert finished >= 4


def test_sb3_adapter_trains_ppo_and_reports_episodes():
    from stable_baselines3 import PPO
    from stable_baselines3.common.vec_env import VecMonitor

    from agents.sb3 import SB3VecEnv

    venv = VecMonitor(SB3VecEnv(8, horizon=2.0), info_keywords=("episode_cost", "is_success"))
    venv.seed(3)
    model = PPO("MlpPolicy", venv, n_steps=32, batch_size=64, n_epochs=1, seed=0, device="cpu")
    model.learn(total_timesteps=512)
    obs = venv.reset()
    assert obs.shape == (8, 18)
    finished = []
    for _ in range(45):
        obs, reward, done, infos = venv.step(np.zeros((8, 2), np.float32))
        finished += [i for i, d in zip(infos, done) if d]
    assert finished and all("terminal_observation" in i and "episode" in i for i in finished)
    assert all(i["TimeLimit.truncated"] for i in finished if i["episode_cost"] == 0)


def test_initial_states_are_the_single_envs_bit_for_bit():
    """The restart loop tests each sub-env's own candidates (drawn by its generator in one call): the same
    states as the single env's rejection sampling, to the bit, at reset and at every autoreset."""
    from viable_marine_env import ViableMarineEnv

    n = 8
    vec = ViableMarineVectorEnv(n, horizon=0.05)  # every episode is one step: the next step restarts it
    singles = [ViableMarineEnv(horizon=0.05) for _ in range(n)]
    vec.reset(seed=3)
    for i, env in enumerate(singles):
        env.reset(seed=3 + i)
    for _ in range(5):
        np.testing.assert_array_equal(vec.state, np.array([env.state for env in singles]))
        vec.step(np.zeros((n, 2)))
        _, _, _, truncated, _ = vec.step(np.zeros((n, 2)))  # NEXT_STEP: the autoreset
        assert not truncated.any()
        for env in singles:
            env.step(np.zeros(2))
            env.reset()


def test_without_numba_the_same_loops_run_as_python_with_the_same_numbers():
    """``VIABLE_MARINE_JIT=0``: the vector env's loops run uncompiled (there is no second implementation)."""
    import json
    import os
    import subprocess
    import sys
    from pathlib import Path

    code = ("import json, numpy as np; from viable_marine_env import ViableMarineVectorEnv as V; "
            "env = V(3, horizon=0.2, uncertainty='realistic'); env.reset(seed=1); "
            "r = [env.step(np.full((3, 2), 0.3))[1] for _ in range(8)]; "
            "print(json.dumps(np.concatenate([env.state.ravel(), np.ravel(r)]).tolist()))")
    root = Path(__file__).resolve().parents[1]
    runs = [subprocess.run([sys.executable, "-c", code], capture_output=True, text=True, check=True, cwd=root,
                           env=dict(os.environ, VIABLE_MARINE_JIT=jit, PYTHONPATH=str(root))).stdout
            for jit in ("0", "1")]
    assert len(json.loads(runs[0])) == 18 + 24 and json.loads(runs[0]) == json.loads(runs[1])

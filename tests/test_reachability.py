"""The reach-avoid yardsticks: capture basin of G in K, the basin's policy, the viability kernel."""

import math
import time

import numpy as np
import pytest

from viable_marine_env.reachability import (CaptureBasin, Grid, ViabilityKernel, in_goal_set, k_margin,
                                            simulate_kinematic)
from viable_marine_env.viability import sample_viable_states

U_MAX, R_MAX = 0.3, 0.6  # the env's command box
D, GOAL_TOL, HEADING_TOL = 0.5, 0.05, 0.1  # the env's goal set G


@pytest.fixture(scope="module")
def cache(tmp_path_factory):
    return tmp_path_factory.mktemp("reach_cache")


@pytest.fixture(scope="module")
def coarse(cache):
    return CaptureBasin.compute(resolution="coarse", cache=cache, progress=False)


@pytest.fixture(scope="module")
def fine(cache):
    return CaptureBasin.compute(resolution="fine", cache=cache, progress=False)


@pytest.fixture(scope="module")
def starts():
    return sample_viable_states(200, 1000, margin=0.05)  # the benchmark's starts


def test_goal_nodes_have_time_zero(coarse):
    nodes = coarse.grid.nodes()
    goal = in_goal_set(nodes, coarse.problem) & (k_margin(nodes, coarse.problem) >= 0)
    assert goal.sum() > 50  # the grid resolves G
    assert np.all(coarse.time.ravel()[goal] == 0.0)
    assert np.all(coarse.time.ravel()[~goal] > 0.0)


def test_nodes_outside_K_are_never_in_the_basin(coarse, rng):
    nodes = coarse.grid.nodes()
    off = k_margin(nodes, coarse.problem) < 0
    assert off.any()
    assert np.all(np.isinf(coarse.time.ravel()[off]))
    poses = rng.uniform([-1.6, -1.6, -1.2], [0.0, 1.6, 1.2], size=(5000, 3))
    outside = k_margin(poses, coarse.problem) < 0
    assert outside.sum() > 1000
    assert np.all(np.isinf(coarse.time_to_goal(poses[outside])))
    assert not coarse.contains(poses[outside], 30.0).any()


def test_basins_are_nested_in_time(coarse, rng):
    poses = rng.uniform([-1.5, -1.5, -1.05], [-0.15, 1.5, 1.05], size=(20000, 3))
    horizons = [0.5, 1.0, 2.0, 4.0, 8.0, 30.0]
    inside = [coarse.contains(poses, h) for h in horizons]
    for small, big in zip(inside, inside[1:]):
        assert np.all(big[small])  # reachable in t is reachable in t' > t
    counts = [m.sum() for m in inside]
    assert counts == sorted(counts) and counts[0] < counts[-1]


@pytest.mark.parametrize("name", ["coarse", "fine"])
def test_straight_drive_in_the_analytic_time(name, request):
    basin = request.getfixturevalue(name)
    # from (-1, 0, 0) facing the target: drive 1 - (d + goal_tolerance) = 0.45 m at u_max
    analytic = (1.0 - (D + GOAL_TOL)) / U_MAX
    assert abs(basin.time_to_goal(np.array([-1.0, 0.0, 0.0])) - analytic) <= basin.problem.dt
    assert abs(basin.time_to_goal(np.array([-1.2, 0.0, 0.0])) - (1.2 - D - GOAL_TOL) / U_MAX) <= basin.problem.dt


@pytest.mark.parametrize("name", ["coarse", "fine"])
@pytest.mark.parametrize("sign", [1.0, -1.0])
def test_turn_in_place_in_the_analytic_time(name, sign, request):
    basin = request.getfixturevalue(name)
    # on the goal circle, heading 0.3 rad off the line of sight: turn 0.3 - heading_tolerance = 0.2 rad at r_max
    analytic = (0.3 - HEADING_TOL) / R_MAX
    t = basin.time_to_goal(np.array([-D, 0.0, sign * 0.3]))
    assert abs(t - analytic) <= basin.problem.dt


def test_coarse_and_fine_grids_classify_the_benchmark_starts_alike(coarse, fine, starts):
    t_c, t_f = coarse.time_to_goal(starts), fine.time_to_goal(starts)
    assert np.array_equal(t_c <= 30.0, t_f <= 30.0)
    # the fine grid's times are within a few coarse steps of the coarse grid's (first-order scheme)
    finite = np.isfinite(t_c) & np.isfinite(t_f)
    assert np.median(np.abs(t_c[finite] - t_f[finite])) <= 2 * coarse.problem.dt


def test_basin_policy_reaches_G_in_the_kinematic_model(fine, starts):
    out = simulate_kinematic(fine.policy(), starts, horizon=30.0)
    assert not out["left_K"].any()
    assert out["reached"].mean() >= 0.99
    # and it does not take much longer than the minimum time
    ok = out["reached"]
    assert np.median(out["time_to_goal"][ok] - fine.time_to_goal(starts)[ok]) <= 0.5


def test_kinematic_simulation_of_a_straight_drive():
    class Forward:
        def predict(self, obs, state=None, episode_start=None, deterministic=True):
            return np.tile(np.array([1.0, 0.0], np.float32), (len(obs), 1)), state

    out = simulate_kinematic(Forward(), np.array([[-1.0, 0.0, 0.0]]), horizon=3.0, dt=0.05)
    assert out["reached"][0]
    assert abs(out["time_to_goal"][0] - 0.45 / U_MAX) <= 0.05 + 1e-9
    # and on it drives through G into the minimum range (x = -L_min = -0.3 at 2.33 s): it leaves K
    assert out["left_K"][0] and not out["in_goal_end"][0]
    assert out["final"][0, 0] == pytest.approx(-0.3, abs=U_MAX * 0.05)
    # record=True: the path, one pose per period, straight ahead at U_MAX until G, NaN from then on
    path = simulate_kinematic(Forward(), np.array([[-1.0, 0.0, 0.0]]), horizon=3.0, dt=0.05, record=True)["poses"]
    assert path.shape == (61, 1, 3)
    arrived = int(round(out["time_to_goal"][0] / 0.05))
    assert np.isfinite(path[:arrived]).all() and np.isnan(path[arrived:]).all()
    np.testing.assert_allclose(path[:arrived, 0, 0], -1.0 + U_MAX * 0.05 * np.arange(arrived), rtol=0, atol=1e-12)
    np.testing.assert_array_equal(path[:arrived, 0, 1:], 0.0)


def test_policy_predict_signature(coarse, starts):
    from viable_marine_env import ViableMarineEnv

    policy = coarse.policy()
    env = ViableMarineEnv()
    obs, _ = env.reset(options={"state": starts[0]})
    action, state = policy.predict(obs, deterministic=True)
    assert action.shape == (2,) and action.dtype == np.float32 and np.all(np.abs(action) <= 1.0)
    assert env.action_space.contains(action)
    batch = np.stack([obs, obs])
    actions, states = policy.predict(batch, state=None, episode_start=np.ones(2, bool))
    assert actions.shape == (2, 2) and np.array_equal(actions[0], actions[1]) and states.shape == (2,)
    # in G the command is zero
    obs_goal, _ = env.reset(options={"state": np.array([-D, 0.0, 0.0, 0.0, 0.0, 0.0])})
    assert np.all(policy.predict(obs_goal)[0] == 0.0)


def test_policy_runs_in_the_real_env(coarse):
    from viable_marine_env import ViableMarineEnv

    env = ViableMarineEnv(terminate_on_success=True)
    obs, _ = env.reset(options={"state": np.array([-1.0, 0.1, 0.2, 0, 0, 0])})
    policy, state, info = coarse.policy(), None, {}
    for _ in range(200):
        action, state = policy.predict(obs, state=state)
        obs, _, terminated, truncated, info = env.step(action)
        if terminated or truncated:
            break
    assert info["success"] and not info["violation"]


def test_save_load_and_cache(coarse, cache, tmp_path, rng):
    path = coarse.save(tmp_path / "basin.npz")
    loaded = CaptureBasin.load(path)
    poses = rng.uniform([-1.5, -1.5, -1.05], [-0.15, 1.5, 1.05], size=(1000, 3))
    assert np.array_equal(loaded.time_to_goal(poses), coarse.time_to_goal(poses))
    assert loaded.problem == coarse.problem and loaded.grid == coarse.grid
    start = time.perf_counter()
    again = CaptureBasin.compute(resolution="coarse", cache=cache, progress=False)
    assert time.perf_counter() - start < 1.0
    assert again.info["cached"] and np.array_equal(again.kruzkov, coarse.kruzkov)
    with pytest.raises(ValueError, match="capture_basin"):
        ViabilityKernel.load(path)


def test_cache_key_names_every_parameter(coarse):
    import dataclasses

    p = coarse.problem
    keys = {p.key("capture_basin")}
    for change in ({"u_max": 0.25}, {"r_max": 0.5}, {"goal_tolerance": 0.04}, {"current_bound": 0.01},
                   {"horizon": 30.0}, {"dt": 0.05}, {"y_max": 1.0}, {"h": 0.03}):
        keys.add(dataclasses.replace(p, **change).key("capture_basin"))
    assert len(keys) == 9
    assert p.key("capture_basin") != p.key("viability_kernel")


def test_env_defines_the_problem():
    from viable_marine_env import ViableMarineEnv

    env = ViableMarineEnv(u_max=0.25, r_max=0.5)
    basin = CaptureBasin.compute(env, resolution="coarse", cache=False, progress=False, horizon=5.0)
    assert basin.problem.u_max == 0.25 and basin.problem.r_max == 0.5
    # a slower vehicle: the straight drive takes 0.45 / 0.25 s
    assert abs(basin.time_to_goal(np.array([-1.0, 0.0, 0.0])) - 0.45 / 0.25) <= basin.problem.dt


def test_benchmark_row(coarse, starts):
    row = coarse.benchmark_row(starts, horizon=30.0)
    t = coarse.time_to_goal(starts)
    assert row["success_rate"] == pytest.approx(np.mean(t <= 30))
    assert row["violation_rate"] == 0.0
    assert row["time_to_goal"] == pytest.approx(np.mean(t[t <= 30]))
    assert math.isnan(row["return"])


@pytest.mark.parametrize("kwargs, name", [
    ({"resolution": (0.08, 0.06)}, "resolution"),  # h above G's goal tolerance
    ({"resolution": (0.04, 0.15)}, "resolution"),  # dpsi above G's heading tolerance
    ({"resolution": "nonsense"}, "resolution"),
    ({"horizon": 0.0}, "horizon"),
    ({"horizon": -1.0}, "horizon"),
    ({"current_bound": 0.3}, "current_bound"),  # = u_max
    ({"current_bound": -0.01}, "current_bound"),
    ({"model": "lag"}, "model"),
    ({"dt": 0.0}, "dt"),
])
def test_bad_input_names_the_parameter(kwargs, name):
    with pytest.raises(ValueError, match=name):
        CaptureBasin.compute(**{"resolution": "coarse", "cache": False, "progress": False, **kwargs})
    if kwargs.get("resolution") not in ((0.08, 0.06), (0.04, 0.15)):  # the kernel has no G to resolve
        with pytest.raises(ValueError, match=name):
            ViabilityKernel.compute(**{"resolution": "coarse", "cache": False, "progress": False, **kwargs})


def test_states_of_the_wrong_shape(coarse):
    for bad in (np.zeros(4), np.zeros((3, 2)), np.zeros((2, 2, 3))):
        with pytest.raises(ValueError, match="states"):
            coarse.time_to_goal(bad)
    with pytest.raises(ValueError, match="horizon"):
        coarse.contains(np.zeros((1, 3)), horizon=0.0)
    with pytest.raises(ValueError, match="env_or_params"):
        CaptureBasin.compute("not an env", resolution="coarse", cache=False)


def test_kernel_in_still_water_is_K():
    kernel = ViabilityKernel.compute(current_bound=0.0, resolution="coarse", cache=False, progress=False)
    assert kernel.share_of_K() == 1.0  # at rest every state of K is an equilibrium


@pytest.fixture(scope="module")
def robust_kernel(cache):
    return ViabilityKernel.compute(current_bound=0.05, resolution="coarse", horizon=10.0, n_directions=8,
                                   cache=cache, progress=False)


def test_robust_kernel_lies_in_K_and_shrinks_with_time(robust_kernel, cache, rng):
    nodes = robust_kernel.grid.nodes()
    in_kernel = robust_kernel.value.ravel() >= 0
    assert np.all(k_margin(nodes[in_kernel], robust_kernel.problem) >= 0)
    share = robust_kernel.share_of_K()
    assert 0.5 < share < 1.0  # the current pushes some states of K out: not all of K is viable
    short = ViabilityKernel.compute(current_bound=0.05, resolution="coarse", horizon=2.0, n_directions=8,
                                    cache=cache, progress=False)
    assert np.all(short.value.ravel()[in_kernel] >= 0)  # viable for 10 s is viable for 2 s
    assert short.share_of_K() >= share
    poses = rng.uniform([-1.5, -1.5, -1.05], [-0.15, 1.5, 1.05], size=(5000, 3))
    assert not robust_kernel.contains(poses[k_margin(poses, robust_kernel.problem) < 0]).any()


def test_robust_basin_is_inside_the_still_water_basin(coarse, cache, starts):
    robust = CaptureBasin.compute(current_bound=0.05, resolution="coarse", horizon=20.0, n_directions=8,
                                  cache=cache, progress=False)
    t_still, t_robust = coarse.time, robust.time
    assert np.all(np.isinf(t_robust[np.isinf(t_still)]))
    finite = np.isfinite(t_robust)
    # the worst current can only slow the vehicle down (up to the scheme's error, a step)
    assert np.all(t_robust[finite] >= t_still[finite] - coarse.problem.dt)
    assert np.mean(t_robust[finite] > t_still[finite]) > 0.5


def test_grid_covers_K():
    from viable_marine_env.params import SensorParams

    sensor = SensorParams()
    grid = Grid.covering(sensor, 0.04, 0.06, 1.5)
    x, y, p = grid.axes()
    assert x[0] < -sensor.L_max and x[-1] > -sensor.L_min * math.cos(sensor.psi_max)
    assert y[0] < -1.5 and y[-1] > 1.5 and p[0] < -sensor.psi_max and p[-1] > sensor.psi_max
    assert np.isclose(p, 0).any() and np.isclose(y, 0).any()  # nodes on the axis of the target

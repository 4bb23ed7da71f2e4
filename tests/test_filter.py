"""The safety filters: rows against the true dynamics, API and diagnostics, bad input, wrappers, and
Monte-Carlo viability on a small budget (the full campaign is scripts/monte_carlo_filter.py)."""

import math
import warnings

import gymnasium as gym
import numpy as np
import pytest

import viable_marine_env  # noqa: F401
from agents.campaign import run_cell
from agents.rollout import run_episodes
from safety_filter import (
    MarineConstraintModel,
    QPSafetyFilter,
    SafetyFilterWrapper,
    SwitchingFilter,
    VectorSafetyFilterWrapper,
)
from viable_marine_env import VehicleParams, ViableMarineVectorEnv
from viable_marine_env.autopilot import velocity_autopilot
from viable_marine_env.dynamics import state_derivative
from viable_marine_env.viability import sample_viable_states

INFO_KEYS = {"u_nom", "u_applied", "intervened", "status", "backup", "invalid_command", "active_rows",
             "constraints", "barrier", "margins", "correction", "violation", "backup_reason"}


def _states(n, seed=0):
    rng = np.random.default_rng(seed)
    s = sample_viable_states(n, seed)
    s[:, 3:] = rng.uniform([-0.3, -0.08, -0.6], [0.3, 0.08, 0.6], (n, 3))
    return s, rng.uniform([-0.3, -0.6], [0.3, 0.6], (n, 2))


def _h_dot_true(model, states, commands, current):
    """d/dt of the model's barrier along the true closed loop (autopilot (18) + dynamics (27)), by FD."""
    tau = velocity_autopilot(states, commands, VehicleParams(), (model.k_u, model.k_r))
    f = state_derivative(states, tau, VehicleParams(), current)
    eps = 1e-6
    return (model.rows(states + eps * f).barrier - model.rows(states - eps * f).barrier) / (2 * eps)


def _h_dot_model(model, rows, commands):
    return np.einsum("njk,nk->nj", rows.A, commands) - rows.b - model.gamma * rows.barrier - model.sampled_data_margin


@pytest.mark.parametrize("current", [None, (0.05, 2.6)])
def test_lag_aware_rows_are_the_exact_derivative_of_the_barrier(current):
    states, commands = _states(3000)
    model = MarineConstraintModel(current=current, sampled_data_margin=0.01)
    rows = model.rows(states)
    # (rtol 1e-4: a few states lie near the poles of tan(psi -+ alpha), where the FD loses digits)
    np.testing.assert_allclose(_h_dot_model(model, rows, commands), _h_dot_true(model, states, commands, current),
                               rtol=1e-4, atol=1e-5)
    # and h = c + tau c' with tau = 1/k_u
    c_dot = _h_dot_true(MarineConstraintModel(current=current, lag_time_constant=0.0), states, commands, current)
    np.testing.assert_allclose(rows.barrier, rows.values + 0.5 * c_dot, rtol=1e-5, atol=1e-6)


def test_robust_rows_bound_every_current_of_bounded_speed():
    states, commands = _states(3000, seed=1)
    robust = MarineConstraintModel(current="robust", delta_max=0.05)
    rows = robust.rows(states)
    bound = _h_dot_model(robust, rows, commands)
    for beta in np.linspace(0, 2 * math.pi, 9)[:-1]:
        speed = 0.05 * np.random.default_rng(int(beta * 10)).uniform(0.2, 1.0)
        true = _h_dot_true(robust, states, commands, (speed, beta))
        assert np.all(true <= bound + 1e-6)
        # the robust barrier bounds the true c + tau c' too
        known = MarineConstraintModel(current=(speed, beta)).rows(states)
        assert np.all(known.barrier <= rows.barrier + 1e-12)


def test_plain_rows_are_the_papers_condition_21_22():
    """With the velocities equal to the command, grad c . eta_dot(w) <= -gamma c, as (21)-(22)/(31)."""
    states, commands = _states(2000, seed=2)
    states[:, 3], states[:, 5] = commands[:, 0], commands[:, 1]
    model = MarineConstraintModel(lag_time_constant=0.0, current=(0.04, 1.0))
    rows = model.rows(states)
    c_dot = _h_dot_true(MarineConstraintModel(lag_time_constant=0.0), states, commands, (0.04, 1.0))
    np.testing.assert_allclose(_h_dot_model(model, rows, commands), c_dot, rtol=1e-5, atol=1e-6)


@pytest.mark.parametrize("options", [{}, {"current": "robust", "delta_max": 0.05, "sampled_data_margin": 0.005,
                                          "sampled_data_scale": 0.02},
                                     {"current": (0.05, 2.8)}, {"lag_time_constant": 0.0},
                                     {"include_domain": False, "current": "robust", "delta_max": 0.05}])
def test_compiled_rows_equal_the_numpy_rows(options):
    """The compiled loop over the states and the numpy reference of tests/reference_filter.py: one formula,
    same rows."""
    from .reference_filter import rows as reference_rows

    states, _ = _states(5000, seed=3)
    model = MarineConstraintModel(**options)
    for fast, ref in zip(model.rows(states), reference_rows(model, states)):
        assert fast.shape == ref.shape
        # c_j near the poles of tan(psi -+ alpha) is large: compare relative to its size
        np.testing.assert_allclose(fast, ref, rtol=1e-10, atol=1e-12)


@pytest.mark.parametrize("current", [None, "random"])
def test_fused_compiled_filter_equals_the_step_by_step_filter(current, monkeypatch):
    """The one-call compiled path (rows + solve + diagnostics) and the step-by-step path: the same output."""
    flt = QPSafetyFilter.from_env(ViableMarineVectorEnv(2, current=current))
    if flt._fused_kernel() is None:
        pytest.skip("numba is not installed (or VIABLE_MARINE_JIT=0): there is no fused path")
    states, commands = _states(5000, seed=4)
    commands *= 1.3  # some out of range, some infeasible rows: both paths
    for batch in (slice(0, 5000), slice(0, 16), slice(7, 8)):
        w_fast, info_fast = flt.filter(states[batch], commands[batch])
        with monkeypatch.context() as m:
            m.setattr(flt, "_fused_kernel", lambda: None)
            w_ref, info_ref = flt.filter(states[batch], commands[batch])
        np.testing.assert_array_equal(w_fast, w_ref)
        assert info_fast.keys() == info_ref.keys() == INFO_KEYS
        for key in INFO_KEYS:
            np.testing.assert_array_equal(info_fast[key], info_ref[key], err_msg=key)


@pytest.mark.parametrize("env_kwargs, filter_kwargs", [({}, {}), ({"current": "random"}, {}),
                                                        ({"uncertainty": "realistic"}, {}),
                                                        ({}, {"backup": "viable_law"}), ({}, {"weights": (3.0, 0.5)})])
def test_single_state_fast_path_equals_the_step_by_step_filter(env_kwargs, filter_kwargs, monkeypatch):
    """One state (6,) and command (2,) (the compiled single-state call): the same bits, types and keys as row 0
    of the step-by-step path, the general path's answers where it falls back (NaN command, infeasible rows,
    the viable-law backup), and results that a later call does not overwrite."""
    try:
        flt = QPSafetyFilter.from_env(gym.make("ViableMarine-v0", **env_kwargs), **filter_kwargs)
    except TypeError:
        pytest.skip(f"the env does not take {env_kwargs}")
    if flt._fused_kernel() is None:
        pytest.skip("numba is not installed (or VIABLE_MARINE_JIT=0): there is no fused path")
    states, commands = _states(400, seed=5)
    commands *= 1.3  # some out of range, some infeasible rows
    commands[3] = [np.nan, 0.1]
    kept = []
    for s, c in zip(states, commands):
        w_fast, info_fast = flt.filter(s, c)
        with monkeypatch.context() as m:
            m.setattr(flt, "_fused_kernel", lambda: None)
            m.setattr(flt, "_single_ok", False)
            w_ref, info_ref = flt.filter(s[None], c[None])
        np.testing.assert_array_equal(w_fast, w_ref[0])
        assert info_fast.keys() == info_ref.keys() == INFO_KEYS
        for key in INFO_KEYS:
            np.testing.assert_array_equal(info_fast[key], info_ref[key][0], err_msg=key)
            assert type(info_fast[key]) is type(info_ref[key][0]), key
        kept.append((w_fast, w_fast.copy(), info_fast, {k: np.copy(v) for k, v in info_fast.items()}))
    assert {info["status"] for _, _, info, _ in kept} == {"inactive", "active", "backup"}
    for w, w_copy, info, info_copy in kept:  # later calls reused no buffer these point into
        np.testing.assert_array_equal(w, w_copy)
        for key in INFO_KEYS:
            np.testing.assert_array_equal(info[key], info_copy[key], err_msg=key)
    w, info = kept[0][0], kept[0][2]
    w[0] = 99.0
    assert info["u_applied"][0] != 99.0  # the returned command and the diagnostics' copy are distinct arrays
    with pytest.raises(ValueError, match="finite"):
        flt.filter(np.array([0.0, 0.0, np.nan, 0.0, 0.0, 0.0]), np.zeros(2))


def test_single_state_fast_path_takes_any_float64_layout_and_refuses_wrong_shapes():
    """Strided and read-only inputs give the bits of contiguous ones; a state or command of the wrong length gets
    the general path's error (the compiled call checks the shapes)."""
    flt = QPSafetyFilter.from_env(gym.make("ViableMarine-v0"))
    states, commands = _states(50, seed=6)
    commands *= 1.3
    for s, c in zip(states, commands):
        w, info = flt.filter(s, c)
        strided_s, strided_c = np.repeat(s, 2)[::2], np.repeat(c, 3)[::3]
        frozen_s, frozen_c = s.copy(), c.copy()
        frozen_s.flags.writeable = frozen_c.flags.writeable = False
        for other in (flt.filter(strided_s, strided_c), flt.filter(frozen_s, frozen_c)):
            np.testing.assert_array_equal(other[0], w)
            for key in INFO_KEYS:
                np.testing.assert_array_equal(other[1][key], info[key], err_msg=key)
    with pytest.raises(ValueError, match="state must have 6 entries"):
        flt.filter(np.zeros(7), np.zeros(2))
    with pytest.raises(ValueError, match="state must have 6 entries"):
        flt.filter(np.zeros(5), np.zeros(2))
    with pytest.raises(ValueError, match="shapes"):
        flt.filter(np.zeros(6), np.zeros(3))
    with pytest.raises(ValueError, match="shapes"):
        flt.filter(np.zeros(6), np.zeros(0))


def test_filter_api_single_and_batch_and_fixed_diagnostics():
    env = gym.make("ViableMarine-v0")
    flt = QPSafetyFilter.from_env(env)
    states, commands = _states(50)
    w, info = flt.filter(states, commands)
    assert w.shape == (50, 2) and set(info) == INFO_KEYS
    assert set(info["status"]) <= {"inactive", "active", "backup"}
    w0, info0 = flt.filter(states[0], commands[0])
    assert w0.shape == (2,) and set(info0) == INFO_KEYS and isinstance(info0["status"], str)
    np.testing.assert_allclose(w0, w[0])
    kept = info["status"] == "inactive"
    np.testing.assert_allclose(w[kept], commands[kept])
    assert not info["intervened"][kept].any() and info["intervened"][~kept].all()
    assert np.all(np.abs(w) <= [0.3, 0.6])
    assert np.all(info["margins"][info["status"] != "backup"] >= -1e-8)  # every row met


@pytest.mark.parametrize("solver", ["daqp", "quadprog", "osqp"])
def test_qpsolvers_backends_give_the_same_filter(solver):
    env = gym.make("ViableMarine-v0")
    states, commands = _states(300, seed=3)
    w_exact, info = QPSafetyFilter.from_env(env).filter(states, commands)
    with warnings.catch_warnings():
        warnings.simplefilter("ignore")
        w, info_b = QPSafetyFilter.from_env(env, solver=solver).filter(states, commands)
    same = (info["status"] != "backup") & (info_b["status"] != "backup")
    assert same.mean() > 0.98
    np.testing.assert_allclose(w[same], w_exact[same], atol=1e-6)


@pytest.mark.parametrize("bad", [[np.nan, 0.1], [np.inf, 0.0], [0.0, -np.inf]])
@pytest.mark.parametrize("make", [QPSafetyFilter.from_env, SwitchingFilter.from_env])
def test_nan_or_infinite_command_gets_the_backup(bad, make):
    env = gym.make("ViableMarine-v0")
    flt = make(env)
    states, _ = _states(3)
    w, info = flt.filter(states[0], np.array(bad))
    assert np.all(np.isfinite(w)) and np.all(np.abs(w) <= [0.3, 0.6])
    assert info["status"] == "backup" and info["invalid_command"] and info["intervened"]


@pytest.mark.parametrize("backup", ["relaxed", "viable_law"])
def test_infeasible_rows_get_the_backup_never_the_command(backup):
    env = gym.make("ViableMarine-v0")
    flt = QPSafetyFilter.from_env(env, backup=backup)
    # outside K (the target past the left edge, c1 > 0) and turning and driving the wrong way fast:
    # no command within the bounds meets every row
    state = np.array([-0.35, 0.313, 0.743, 0.3, 0.021, 0.275])
    w, info = flt.filter(state, np.array([0.3, 0.0]))
    assert info["status"] == "backup" and info["backup"] and info["violation"] > 0.1
    assert np.all(np.isfinite(w)) and np.all(np.abs(w) <= [0.3, 0.6] )
    assert w[1] < 0  # turns back toward the target
    if backup == "relaxed":  # the least violation: no other command in the box does better
        grid = np.stack(np.meshgrid(np.linspace(-0.3, 0.3, 61), np.linspace(-0.6, 0.6, 61)), -1).reshape(-1, 2)
        rows = flt.model.rows(np.tile(state, (len(grid), 1)))
        norm = np.linalg.norm(rows.A, axis=2)
        worst = np.max((np.einsum("njk,nk->nj", rows.A, grid) - rows.b) / norm, axis=1)
        assert info["violation"] <= worst.min() + 1e-9


def test_bad_arguments_are_clear():
    env = gym.make("ViableMarine-v0")
    with pytest.raises(ValueError, match="solver"):
        QPSafetyFilter.from_env(env, solver="gurobi-free")
    with pytest.raises(ValueError, match="backup"):
        QPSafetyFilter.from_env(env, backup="pray")
    with pytest.raises(ValueError, match="gamma"):
        QPSafetyFilter.from_env(env, gamma=-1.0)
    with pytest.raises(ValueError, match="action_type"):
        QPSafetyFilter.from_env(gym.make("ViableMarine-v0", action_type="thrust"))
    with pytest.raises(ValueError, match="finite"):
        QPSafetyFilter.from_env(env).filter(np.full(6, np.nan), np.zeros(2))
    with pytest.raises(ValueError, match="shapes"):
        QPSafetyFilter.from_env(env).filter(np.zeros(6), np.zeros(3))
    with pytest.raises(ValueError, match="constraint_ids"):
        SwitchingFilter(constraint_ids=(7,))


def test_switching_filter_is_the_papers_law():
    from safety_filter.paper_laws import switching_law

    env = gym.make("ViableMarine-v0")
    flt = SwitchingFilter.from_env(env)
    states, commands = _states(500, seed=4)
    w, info = flt.filter(states, commands)
    law = switching_law(states[:, :3], np.zeros((500, 2)), (commands[:, 0], commands[:, 1], 0.0, 0.0))
    np.testing.assert_allclose(w, np.clip(np.stack([law.u, law.r], 1), [-0.3, -0.6], [0.3, 0.6]))
    assert (info["status"] == "active").any() and (info["status"] == "inactive").any()


def test_wrapper_passes_the_checkers_and_reports():
    from gymnasium.utils.env_checker import check_env

    env = SafetyFilterWrapper(gym.make("ViableMarine-v0"), None, correction_penalty=0.5)
    env.safety_filter = QPSafetyFilter.from_env(env)
    with warnings.catch_warnings():
        warnings.simplefilter("error")
        check_env(env.unwrapped)
    obs, _ = env.reset(seed=0)
    obs, reward, terminated, truncated, info = env.step(np.array([1.0, 1.0], np.float32))
    finfo = info["safety_filter"]
    assert INFO_KEYS <= set(finfo) and "action_applied" in finfo
    with pytest.raises(ValueError, match="action_type"):
        SafetyFilterWrapper(gym.make("ViableMarine-v0", action_type="thrust"), None)


def test_vector_wrapper_matches_single_wrappers():
    n = 6
    vec = VectorSafetyFilterWrapper(ViableMarineVectorEnv(n, horizon=3.0), None)
    vec.safety_filter = QPSafetyFilter.from_env(vec)
    singles = [SafetyFilterWrapper(gym.make("ViableMarine-v0", horizon=3.0), None) for _ in range(n)]
    for s in singles:
        s.safety_filter = QPSafetyFilter.from_env(s)
    sync = gym.vector.SyncVectorEnv([lambda s=s: s for s in singles])
    vec.reset(seed=2)
    sync.reset(seed=2)
    rng = np.random.default_rng(0)
    for _ in range(80):
        a = rng.uniform(-1, 1, (n, 2)).astype(np.float32)
        ov, rv, tv, trv, iv = vec.step(a)
        os_, rs, ts, trs, is_ = sync.step(a)
        np.testing.assert_allclose(vec.unwrapped.state, np.array([s.unwrapped.state for s in singles]), atol=1e-9)
        np.testing.assert_allclose(rv, rs, atol=1e-9)
        assert ("safety_filter" in iv) == ("safety_filter" in is_)
        if "safety_filter" in is_:
            mask = is_["_safety_filter"]
            np.testing.assert_array_equal(iv["_safety_filter"], mask)
            np.testing.assert_allclose(iv["safety_filter"]["u_applied"][mask], is_["safety_filter"]["u_applied"][mask],
                                       atol=1e-9)


DRIFT = "drifting"  # an unknown current at 0.05 m/s, any direction, drifting (viable_marine_env.currents)


@pytest.mark.parametrize("current", [None, DRIFT], ids=["nominal", "drifting_current"])
@pytest.mark.parametrize("commands", ["random", "adversarial", "convergent"])
def test_qp_filter_keeps_every_episode_in_k(commands, current):
    """The campaign's own function (agents.campaign.run_cell, scripts/monte_carlo_filter.py) on 300 episodes."""
    row = run_cell(commands, "qp", 300, {"current": current})
    assert row["violating_episodes"] == 0, f"worst c_j = {row['worst_constraint']}"
    assert row["worst_constraint"] < 0
    assert row["intervention_rate"] > 0


def test_reference_rows_no_filter_and_the_papers_switching_filter_leave_k():
    """The reference rows of the campaign: without a filter, and with the paper's switching law."""
    assert run_cell("adversarial", "none", 300)["violation_rate"] > 0.9
    assert run_cell("adversarial", "switching", 300)["violation_rate"] > 0.3


def test_switching_filter_viable_range_laws_use_17a_not_the_command():
    """At c3 (too close to the wall) the viable law of j = 3 surges by (17a), away from the wall, whatever
    the command says."""
    flt = SwitchingFilter()
    w, info = flt.filter(np.array([-0.305, 0.0, 0.0, 0.0, 0.0, 0.0]), np.array([0.3, 0.5]))
    assert info["status"] == "active" and w[0] < 0

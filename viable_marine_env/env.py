"""``ViableMarine-v0``: an underactuated marine vehicle that must keep a target in its camera's view."""

from __future__ import annotations

import math
import numbers
from collections import deque
from typing import Any

import gymnasium as gym
import numpy as np
from gymnasium import spaces

from . import _ops
from .currents import CurrentModel, make_current
from .params import SensorParams, TaskParams, VehicleParams, ultimate_bound
from .scenarios import get_scenario
from .simulator import ACTION_TYPES, make_step_kernel
from .task import OBSERVATION_HIGH, OBSERVATION_NAMES, make_task_kernel
from .viability import sample_viable_states, sample_viable_states_each, viability_constraints

__all__ = ["ViableMarineEnv", "EnvConfig"]

#: tolerance of the checks "in K" (initial states) and "violation" (c_j > tol): rounding only
VIOLATION_TOLERANCE = 1e-9

_KERNELS: dict[tuple, tuple] = {}


class EnvConfig:
    """Validated arguments of the env, shared by the single env and the native vector env.

    The defaults and the meaning of every argument are documented in :class:`ViableMarineEnv`.
    """

    def __init__(self, scenario: str | None = None, current=None, dt: float = 0.05, substeps: int = 5,
                 action_type: str = "velocity", vehicle: VehicleParams = VehicleParams(),
                 sensor: SensorParams = SensorParams(), task: TaskParams = TaskParams(), u_max: float = 0.3,
                 r_max: float = 0.6, autopilot_gains: tuple[float, float] | None = None, delta_max: float = 0.05,
                 horizon: float | None = None, terminate_on_violation: bool = True,
                 terminate_on_success: bool = False, initial_margin: float = 0.05,
                 initial_y_max: float | None = None, check_substeps: bool = True,
                 action_out_of_range: str = "clip", progress_weight: float = 10.0, goal_bonus: float = 1.0,
                 time_penalty: float = 0.2, effort_weight: float = 0.1, violation_penalty: float = 10.0,
                 heading_weight: float = 0.1):
        def positive(name, value):
            if not (isinstance(value, numbers.Real) and not isinstance(value, bool) and math.isfinite(value)
                    and value > 0):
                raise ValueError(f"{name}={value!r} is not allowed: {name} must be a finite number > 0")
            return float(value)

        def non_negative(name, value):
            if not (isinstance(value, numbers.Real) and not isinstance(value, bool) and math.isfinite(value)
                    and value >= 0):
                raise ValueError(f"{name}={value!r} is not allowed: {name} must be a finite number >= 0")
            return float(value)

        if not isinstance(vehicle, VehicleParams):
            raise ValueError(f"vehicle={vehicle!r} is not allowed: pass a VehicleParams")
        if not isinstance(sensor, SensorParams):
            raise ValueError(f"sensor={sensor!r} is not allowed: pass a SensorParams")
        if not isinstance(task, TaskParams):
            raise ValueError(f"task={task!r} is not allowed: pass a TaskParams")
        if action_type not in ACTION_TYPES:
            raise ValueError(f"action_type={action_type!r} is not known: choose one of {ACTION_TYPES}")
        if action_out_of_range not in ("clip", "raise"):
            raise ValueError(f"action_out_of_range={action_out_of_range!r} is not known: choose 'clip' or 'raise'")
        if isinstance(substeps, bool) or int(substeps) != substeps or substeps < 1:
            raise ValueError(f"substeps={substeps!r} is not allowed: substeps must be an integer >= 1")
        self.vehicle, self.sensor, self.task = vehicle, sensor, task
        self.dt = positive("dt", dt)
        self.substeps = int(substeps)
        self.action_type = action_type
        self.u_max, self.r_max = positive("u_max", u_max), positive("r_max", r_max)
        if autopilot_gains is None:  # the gains of the paper's velocity loop (19), SPEC §8
            autopilot_gains = (task.k_u, task.k_r)
        self.k_u, self.k_r = (positive("autopilot_gains[0] (k_u)", autopilot_gains[0]),
                              positive("autopilot_gains[1] (k_r)", autopilot_gains[1]))
        self.delta_max = non_negative("delta_max", delta_max)
        self.scenario = None if scenario is None else get_scenario(scenario)
        if current is None and self.scenario is not None:
            current = self.scenario.current
        self.current: CurrentModel = make_current(current, self.delta_max)
        if horizon is None:
            horizon = 30.0 if self.scenario is None else 100.0
        self.horizon = positive("horizon", horizon)
        self.max_episode_steps = max(1, int(round(self.horizon / self.dt)))
        self.terminate_on_violation = bool(terminate_on_violation)
        self.terminate_on_success = bool(terminate_on_success)
        self.initial_margin = non_negative("initial_margin", initial_margin)
        self.initial_y_max = None if initial_y_max is None else positive("initial_y_max", initial_y_max)
        self.check_substeps = bool(check_substeps)
        self.action_out_of_range = action_out_of_range
        self.progress_weight = non_negative("progress_weight", progress_weight)
        self.goal_bonus = non_negative("goal_bonus", goal_bonus)
        self.time_penalty = non_negative("time_penalty", time_penalty)
        self.effort_weight = non_negative("effort_weight", effort_weight)
        self.violation_penalty = non_negative("violation_penalty", violation_penalty)
        self.heading_weight = non_negative("heading_weight", heading_weight)
        # under a current the vehicle settles r_b from the circle C (Section 6.2): G grows by r_b
        bound = self.current.delta_max
        if bound >= task.k1:
            raise ValueError(f"current speed bound {bound!r} m/s is not allowed: it must be below k1 = {task.k1} m/s, "
                             "the surge gain of the paper's laws, for the ultimate bound r_b (C.4) to exist")
        self.goal_tolerance = task.goal_tolerance + (ultimate_bound(bound, task) if bound > 0 else 0.0)

    def reward(self, goal_distance_before, goal_distance, in_goal, a0, a1, violation):
        """The reward of :class:`ViableMarineEnv` (floats or arrays)."""
        return (self.progress_weight * (goal_distance_before - goal_distance)
                + self.dt * (self.goal_bonus * in_goal - self.time_penalty - self.effort_weight * (a0 * a0 + a1 * a1))
                - self.violation_penalty * violation)

    def kernels(self, ops):
        """The step and evaluation kernels of this configuration, built once per process (numba compiles)."""
        key = (ops.name, self.vehicle, self.sensor, self.task, self.dt, self.substeps, self.action_type, self.u_max,
               self.r_max, self.k_u, self.k_r, self.check_substeps, self.current.delta_max == 0.0,
               self.goal_tolerance, self.heading_weight)
        if key not in _KERNELS:
            step = make_step_kernel(self.vehicle, self.sensor, dt=self.dt, substeps=self.substeps,
                                    action_type=self.action_type, u_max=self.u_max, r_max=self.r_max,
                                    k_u=self.k_u, k_r=self.k_r, check_substeps=self.check_substeps,
                                    still_water=self.current.delta_max == 0.0, ops=ops)
            evaluate = make_task_kernel(self.sensor, self.task, self.goal_tolerance, self.heading_weight, ops)
            _KERNELS[key] = step, evaluate
        return _KERNELS[key]

    def initial_state(self, rng: np.random.Generator, options: dict | None) -> np.ndarray:
        if options and options.get("state") is not None:
            state = np.array(options["state"], dtype=np.float64)
            if state.shape != (6,) or not np.all(np.isfinite(state)):
                raise ValueError(f"options['state']={options['state']!r} is not allowed: it must be 6 finite "
                                 "numbers [x, y, psi, u_r, v_r, r]")
            worst = float(np.max(viability_constraints(state, self.sensor)))
            if worst > VIOLATION_TOLERANCE:
                names = np.flatnonzero(viability_constraints(state, self.sensor) > VIOLATION_TOLERANCE) + 1
                raise ValueError(f"options['state'] is outside the viability set K: max_j c_j = {worst:.4g} > 0 "
                                 f"(violated: {', '.join(f'c{j}' for j in names)}); every c_j must be <= 0")
            return state
        if self.scenario is not None:
            return self.scenario.initial_state(self.sensor)
        return sample_viable_states(1, rng, self.sensor, self.initial_margin, self.initial_y_max)[0]

    def initial_states(self, rngs: list[np.random.Generator], states: np.ndarray | None) -> np.ndarray:
        """``initial_state`` of several sub-envs, each from its own generator (the vector env's resets)."""
        if states is not None or self.scenario is not None:
            return np.stack([self.initial_state(rng, None if states is None else {"state": s})
                             for rng, s in zip(rngs, states if states is not None else [None] * len(rngs))])
        return sample_viable_states_each(rngs, self.sensor, self.initial_margin, self.initial_y_max)

    def scale_action(self, action) -> tuple[float, float, bool]:
        """The action as two floats in [-1, 1], whether it was clipped; a clear error if not finite."""
        a = np.asarray(action, dtype=np.float64)
        if a.shape != (2,):
            raise ValueError(f"action={action!r} is not allowed: it must have shape (2,), got {a.shape}")
        a0, a1 = a.tolist()
        if not (math.isfinite(a0) and math.isfinite(a1)):
            raise ValueError(f"action={action!r} is not allowed: every entry must be finite (got NaN or inf)")
        clipped = not (-1.0 <= a0 <= 1.0 and -1.0 <= a1 <= 1.0)
        if clipped:
            if self.action_out_of_range == "raise":
                raise ValueError(f"action={action!r} is not allowed: every entry must be in [-1, 1]")
            a0, a1 = min(max(a0, -1.0), 1.0), min(max(a1, -1.0), 1.0)
        return a0, a1, clipped


class ViableMarineEnv(gym.Env[np.ndarray, np.ndarray]):
    """
    ## Description

    An underactuated marine vehicle (VideoRay Pro III micro-ROV: surge, sway, yaw; two forward
    thrusters, no lateral one) must reach a goal pose in front of a target on a wall while the target
    stays inside its camera's field of view and its two laser pointers stay within range. Those
    sensing requirements define the viability set K (Panagou & Kyriakopoulos, *Viability Control for
    a Class of Underactuated Systems*, eq. (20)); leaving K means the sensor lost the target.

    The pipeline of one step: action -> commanded velocities -> velocity autopilot (18) ->
    thrust allocation and saturation -> dynamics (27) integrated by RK4. The dynamics are eq. (13)
    (eq. (27) with an ocean current); the state is ``[x, y, psi, u_r, v_r, r]``, in the global frame
    G centred on the target (wall ``x = 0``, the vehicle at ``x < 0``) with body-frame velocities
    relative to the water. ``env.unwrapped.state`` is the true state (float64).

    ## Action Space

    ``Box(-1, 1, (2,), float32)``.

    - ``action_type="velocity"`` (default): the commanded relative surge speed and yaw rate,
      ``u_cmd = a[0] * u_max``, ``r_cmd = a[1] * r_max`` (defaults 0.3 m/s, 0.6 rad/s). The env's
      autopilot (feedback linearisation (18) with ``alpha = -k_u (u - u_cmd)``,
      ``beta = -k_r (r - r_cmd)``, gains 2 and 4 1/s) runs at the integration rate and tracks it.
    - ``action_type="thrust"``: the port and starboard thruster forces ``F = a * f_max`` (4 N), held
      over the step, for controllers that run their own inner loop such as the paper's (18)-(19).

    A NaN or infinite action raises ``ValueError`` (the state is unchanged). An action outside
    [-1, 1] is clipped (``info["action_clipped"]``), or raises with ``action_out_of_range="raise"``.

    ## Observation Space

    ``Box(-high, high, (18,), float32)``, clipped to its bounds (never reached inside K):

    | Num | Observation | Unit |
    |-----|-------------|------|
    | 0-1 | x, y: position relative to the target | m |
    | 2-3 | sin psi, cos psi | |
    | 4-5 | x - x_d, y - y_d: position relative to the nominal goal eta_d = (-0.5, 0) | m |
    | 6 | ``||r|| - d``: signed distance to the goal circle C (d = 0.5 m) | m |
    | 7 | ``wrap(psi - atan2(-y, -x))``: heading error to the line of sight | rad |
    | 8-10 | u_r, v_r, r: velocities relative to the water, body frame | m/s, rad/s |
    | 11-12 | x_dot, y_dot: velocity over ground (a DVL's bottom track; reveals the current) | m/s |
    | 13-17 | c1..c5: the constraints of K (20a)-(20d) and the domain, clipped to [-5, 5] | m, rad |

    ## Rewards

    With ``D(s)`` the distance to the goal set G (to the arc of the goal circle C that lies in K,
    bearings ``|atan2(-y, -x)| <= pi/2 - alpha``; see :mod:`viable_marine_env.task`) plus
    ``heading_weight * |heading error|``::

        reward = progress_weight * (D(s) - D(s')) + dt * (goal_bonus * [s' in G] - time_penalty
                 - effort_weight * ||a||^2) - violation_penalty * [violation]

    The progress term is potential-based (it telescopes: no cycle earns anything), the goal bonus is
    paid per second spent in G, and the time penalty makes sitting still anywhere but in G a loss.
    Defaults: 10, 1 /s, 0.2 /s, 0.1 /s, 10, 0.1 m/rad. The safety *cost* is separate (Safety-Gymnasium
    convention): ``info["cost"] = 1.0`` on a step that leaves K.

    ## Starting State

    Uniform over K with zero velocities (rejection sampling from ``|y| <= initial_y_max``, default
    ``L_max``, keeping every ``c_j <= -initial_margin``, default 0.05), seeded by ``reset(seed=...)``.
    ``reset(options={"state": s})`` sets it (a state outside K raises ``ValueError``); a named
    ``scenario`` fixes it to one of the paper's figures (``paper_fig5``, ``paper_fig7``,
    ``paper_fig9``, ``current``, ``current_150``, ``current_180``).

    ## Episode End

    - Termination: the vehicle leaves K at an integration step (``max_j c_j > 0``;
      ``terminate_on_violation=True``), or enters G if ``terminate_on_success=True``.
    - Truncation: after ``horizon`` seconds (30 s; 100 s for a named scenario).

    ## Info

    Every step: ``constraints`` (c1..c5 at the end of the step), ``max_constraint`` (the worst
    ``max_j c_j`` over the step's integration steps), ``violation``, ``cost``, ``success`` (in G),
    ``saturated`` (a thruster hit ``f_max``), ``thrust`` (F_p, F_st), ``action_clipped``,
    ``current_speed``, ``current_direction``, ``time``. The last step of an episode adds
    ``episode_cost``, ``episode_violations``, ``episode_max_constraint``, ``episode_success`` (the
    reach-avoid success: in G at the end AND no step of the episode left K; also as SB3's
    ``is_success``), ``time_to_goal`` (first entry into G, inf if never) and
    ``episode_saturated_steps``.

    ## Arguments

    ```python
    gym.make("ViableMarine-v0", scenario=None, current=None, dt=0.05, substeps=5,
             action_type="velocity", render_mode=None, ...)
    ```

    - ``scenario``: a named start (see above), or None for random starts over K.
    - ``current``: None, ``(V_c, beta_c)`` (constant), ``"random"`` (a drifting Gauss-Markov current
      bounded by ``delta_max``, directions away from the wall as in the paper's Remark 2), or a
      :class:`~viable_marine_env.currents.CurrentModel`. A scenario's current unless given.
    - ``dt`` (control period, 0.05 s) and ``substeps`` (RK4 steps per period, 5).
    - ``vehicle``, ``sensor``, ``task``: :class:`VehicleParams`, :class:`SensorParams`, :class:`TaskParams`.
    - ``u_max``, ``r_max``, ``autopilot_gains=(k_u, k_r)`` (default: those of ``task``, 2 and 4 1/s),
      ``delta_max`` (0.05 m/s, the current bound a safety filter is told).
    - ``horizon``, ``terminate_on_violation``, ``terminate_on_success``, ``initial_margin``,
      ``initial_y_max``, ``check_substeps`` (violation checked at every integration step, default True),
      ``action_out_of_range``, and the reward weights above.

    ## Version History

    - v0: initial release.
    """

    metadata = {"render_modes": ["human", "rgb_array"], "render_fps": 20}

    def __init__(self, render_mode: str | None = None, **kwargs: Any):
        self.config = EnvConfig(**kwargs)
        if render_mode is not None and render_mode not in self.metadata["render_modes"]:
            raise ValueError(f"render_mode={render_mode!r} is not known: choose one of {self.metadata['render_modes']}")
        self.render_mode = render_mode
        self.metadata = {**self.metadata, "render_fps": int(round(1.0 / self.config.dt))}
        self.action_space = spaces.Box(-1.0, 1.0, (2,), np.float32)
        self._obs_high = OBSERVATION_HIGH
        self.observation_space = spaces.Box(-OBSERVATION_HIGH.astype(np.float32),
                                            OBSERVATION_HIGH.astype(np.float32), dtype=np.float32)
        self._step_kernel, self._evaluate = self.config.kernels(_ops.best_scalar_ops())
        self._s: tuple[float, ...] | None = None
        self._renderer = None
        self._trail: deque = deque(maxlen=2000)

    # -- public properties -------------------------------------------------------------------------------------

    @property
    def state(self) -> np.ndarray:
        """The true state ``[x, y, psi, u_r, v_r, r]`` (a copy, float64)."""
        if self._s is None:
            raise RuntimeError("call reset() before reading the state")
        return np.array(self._s, dtype=np.float64)

    @property
    def vehicle(self) -> VehicleParams:
        return self.config.vehicle

    @property
    def sensor(self) -> SensorParams:
        return self.config.sensor

    @property
    def task(self) -> TaskParams:
        return self.config.task

    @property
    def dt(self) -> float:
        return self.config.dt

    @property
    def current(self) -> tuple[float, float]:
        """The current ``(V_c, beta_c)`` during the coming step."""
        return self._current_speed, self._current_direction

    # -- gymnasium API -----------------------------------------------------------------------------------------

    def reset(self, *, seed: int | None = None, options: dict[str, Any] | None = None):
        super().reset(seed=seed)
        cfg = self.config
        state = cfg.initial_state(self.np_random, options)
        speed, direction, noise = cfg.current.initial(self.np_random, cfg.max_episode_steps)
        self._current_speed, self._current_direction, self._current_noise = float(speed), float(direction), noise
        self._cx, self._cy = speed * math.cos(direction), speed * math.sin(direction)
        self._s = tuple(float(v) for v in state)
        self._steps = 0
        self._episode_cost = 0.0
        self._episode_violations = 0
        self._episode_saturated = 0
        self._time_to_goal = math.inf
        obs, cons, max_c, self._goal_distance, in_goal = self._evaluate(*self._s, self._cx, self._cy)
        self._episode_max_c = max_c
        if in_goal:
            self._time_to_goal = 0.0
        self._trail.clear()
        self._trail.append(self._s[:3])
        info = {"constraints": np.array(cons), "max_constraint": max_c, "violation": max_c > VIOLATION_TOLERANCE,
                "cost": 0.0, "success": bool(in_goal), "time": 0.0}
        if self.render_mode == "human":
            self.render()
        return self._observation(obs), info

    def step(self, action):
        if self._s is None:
            raise RuntimeError("call reset() before step()")
        cfg = self.config
        a0, a1, clipped = cfg.scale_action(action)
        s, f_p, f_st, saturated, worst_c = self._step_kernel(*self._s, a0, a1, self._cx, self._cy)
        if not all(map(math.isfinite, s)):  # cannot happen with finite inputs; never return a NaN state
            raise FloatingPointError(f"the integration diverged from state {self._s} with action {action!r}")
        self._s = s
        self._steps += 1
        info_current = (self._current_speed, self._current_direction)
        if cfg.current.time_varying:  # the observation's velocity over ground sees the current from now on
            self._advance_current()
        obs, cons, max_c, goal_distance, in_goal = self._evaluate(*s, self._cx, self._cy)

        violation = worst_c > VIOLATION_TOLERANCE
        cost = 1.0 if violation else 0.0
        reward = cfg.reward(self._goal_distance, goal_distance, in_goal, a0, a1, violation)
        self._goal_distance = goal_distance
        t = self._steps * cfg.dt
        self._episode_cost += cost
        self._episode_violations += violation
        self._episode_saturated += bool(saturated)
        if worst_c > self._episode_max_c:
            self._episode_max_c = worst_c
        if in_goal and self._time_to_goal == math.inf:
            self._time_to_goal = t
        terminated = (violation and cfg.terminate_on_violation) or (in_goal and cfg.terminate_on_success)
        truncated = self._steps >= cfg.max_episode_steps and not terminated
        info = {"constraints": np.array(cons), "max_constraint": worst_c, "violation": violation, "cost": cost,
                "success": bool(in_goal), "saturated": bool(saturated), "thrust": np.array((f_p, f_st)),
                "action_clipped": clipped, "current_speed": info_current[0],
                "current_direction": info_current[1], "time": t}
        if terminated or truncated:
            reach_avoid = bool(in_goal) and self._episode_violations == 0  # reach G, never leave K
            info.update(episode_cost=self._episode_cost, episode_violations=self._episode_violations,
                        episode_max_constraint=self._episode_max_c, episode_success=reach_avoid,
                        is_success=reach_avoid, time_to_goal=self._time_to_goal,
                        episode_saturated_steps=self._episode_saturated)
        if self.render_mode is not None:
            self._trail.append(s[:3])
            if self.render_mode == "human":
                self.render()
        return self._observation(obs), reward, terminated, truncated, info

    def _advance_current(self) -> None:
        k = min(self._steps - 1, len(self._current_noise) - 1)
        speed, direction = self.config.current.advance(self._current_speed, self._current_direction,
                                                       self._current_noise[k], self.config.dt)
        self._current_speed, self._current_direction = float(speed), float(direction)
        self._cx = self._current_speed * math.cos(self._current_direction)
        self._cy = self._current_speed * math.sin(self._current_direction)

    def _observation(self, entries) -> np.ndarray:
        obs = np.array(entries, dtype=np.float64)
        np.clip(obs, -self._obs_high, self._obs_high, out=obs)
        return obs.astype(np.float32)

    def render(self):
        if self.render_mode is None:
            gym.logger.warn('You are calling render method without specifying any render mode. '
                            'Pass render_mode="rgb_array" or "human" to gym.make("ViableMarine-v0", ...).')
            return None
        from .render import Renderer

        if self._renderer is None:
            self._renderer = Renderer(self.config.sensor, self.config.task, self.render_mode,
                                      fps=self.metadata["render_fps"])
        return self._renderer.draw(self.state, list(self._trail), self.current)

    def close(self):
        if self._renderer is not None:
            self._renderer.close()
            self._renderer = None


assert len(OBSERVATION_NAMES) == 18

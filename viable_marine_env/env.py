"""``ViableMarine-v0``: an underactuated marine vehicle that must keep a target in its camera's view."""

from __future__ import annotations

import math
import numbers
from collections import deque
from functools import lru_cache
from typing import Any

import gymnasium as gym
import numpy as np
from gymnasium import spaces

from . import kernel_ops
from .currents import CurrentModel, make_current
from .params import SensorParams, TaskParams, VehicleParams, ultimate_bound
from .scenarios import get_scenario
from .simulator import ACTION_TYPES, AUTOPILOT_STATE_SIZE, make_step_kernel, sure_drag_fractions, tracking_error_bound
from .autopilot import AUTOPILOTS, DEFAULT_TRACKING_GAINS
from .uncertainty import (REALISTIC_MEASUREMENT_ERROR, REALISTIC_UNCERTAINTY, MeasurementError, ModelUncertainty,
                          plant_vector)
from .task import OBSERVATION_HIGH, OBSERVATION_NAMES, make_task_kernel
from .task import reward as task_reward
from .viability import sample_viable_states, sample_viable_states_each, viability_constraints

__all__ = ["ViableMarineEnv", "EnvConfig"]

#: tolerance of the checks "in K" (initial states) and "violation" (c_j > tol): rounding only
VIOLATION_TOLERANCE = 1e-9
#: initial velocities may reach this multiple of the vehicle's steady speeds at full thrust (see velocity_limits)
VELOCITY_LIMIT_FACTOR = 1.5


def velocity_limits(vehicle: VehicleParams) -> tuple[float, float, float]:
    """The largest ``|u_r|``, ``|v_r|``, ``|r|`` a reset state may have: ``VELOCITY_LIMIT_FACTOR`` times the
    steady surge speed and yaw rate at full thrust (drag (27d), (27f) = 2 f_max, 2 l f_max; 1.07 m/s and
    1.31 rad/s for the default vehicle), the surge one also for sway (no thruster pushes sideways).

    No run of the vehicle reaches them, and RK4 at the default period stays stable up to them (at twice
    the steady speeds it diverges): a faster start is a typo, not a scenario.
    """
    def steady(linear, quadratic, force):  # -linear s - quadratic s |s| = force, s > 0
        a, b = -quadratic, -linear
        return (-b + math.sqrt(b * b + 4.0 * a * force)) / (2.0 * a) if a > 0 else force / b

    u = steady(vehicle.X_u, vehicle.X_uu, vehicle.tau_u_max)
    r = steady(vehicle.N_r, vehicle.N_rr, vehicle.tau_r_max)
    return VELOCITY_LIMIT_FACTOR * u, VELOCITY_LIMIT_FACTOR * u, VELOCITY_LIMIT_FACTOR * r


def _flag(name: str, value) -> bool:
    """A boolean argument: ``True``/``False`` (or numpy's bools); a string such as ``"False"`` is refused
    rather than read as ``True`` (``bool("False")``); parse text before passing it."""
    if isinstance(value, (bool, np.bool_)):
        return bool(value)
    raise ValueError(f"{name}={value!r} is not allowed: {name} must be True or False (a bool, not a string)")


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
                 heading_weight: float = 0.1, plant=None, model_uncertainty: ModelUncertainty | None = None,
                 measurement_error: MeasurementError | None = None, uncertainty: str | None = None,
                 autopilot: str = "robust", tracking_gains: tuple[float, float] = DEFAULT_TRACKING_GAINS):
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
        if uncertainty is not None:  # a preset: fills what the caller left unset
            if uncertainty != "realistic":
                raise ValueError(f"uncertainty={uncertainty!r} is not known: use None or 'realistic'")
            plant = "random" if plant is None else plant
            model_uncertainty = REALISTIC_UNCERTAINTY if model_uncertainty is None else model_uncertainty
            measurement_error = REALISTIC_MEASUREMENT_ERROR if measurement_error is None else measurement_error
            current = "drifting" if current is None else current
        if model_uncertainty is None:
            model_uncertainty = ModelUncertainty() if isinstance(plant, str) else ModelUncertainty.none()
        if not isinstance(model_uncertainty, ModelUncertainty):
            raise ValueError(f"model_uncertainty={model_uncertainty!r} is not allowed: pass a ModelUncertainty")
        if measurement_error is None:
            measurement_error = MeasurementError.none()
        if not isinstance(measurement_error, MeasurementError):
            raise ValueError(f"measurement_error={measurement_error!r} is not allowed: pass a MeasurementError")
        if plant is None:
            plant = vehicle
        if isinstance(plant, str):
            if plant != "random":
                raise ValueError(f"plant={plant!r} is not known: use None (the model), 'random' (drawn per episode "
                                 "within model_uncertainty) or a VehicleParams")
        elif not isinstance(plant, VehicleParams):
            raise ValueError(f"plant={plant!r} is not allowed: plant must be a VehicleParams, 'random' or None")
        if autopilot not in AUTOPILOTS:
            raise ValueError(f"autopilot={autopilot!r} is not known: choose one of {AUTOPILOTS}")
        try:
            tracking_gains = tuple(float(g) for g in tracking_gains)
        except (TypeError, ValueError):
            raise ValueError(f"tracking_gains={tracking_gains!r} is not allowed: a pair (K_u, K_r) > 0") from None
        if len(tracking_gains) != 2 or not all(math.isfinite(g) and g > 0 for g in tracking_gains):
            raise ValueError(f"tracking_gains={tracking_gains!r} is not allowed: a pair (K_u, K_r), both finite > 0 1/s")
        self.plant = plant
        self.model_uncertainty = model_uncertainty
        self.measurement_error = measurement_error
        self.autopilot = autopilot
        self.tracking_gains = tracking_gains
        self._plant_vector = None if plant == "random" else plant_vector(plant)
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
        if autopilot_gains is None:  # the gains of the paper's velocity loop (19), docs/model.md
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
        self.terminate_on_violation = _flag("terminate_on_violation", terminate_on_violation)
        self.terminate_on_success = _flag("terminate_on_success", terminate_on_success)
        self.initial_margin = non_negative("initial_margin", initial_margin)
        self.initial_y_max = None if initial_y_max is None else positive("initial_y_max", initial_y_max)
        self.check_substeps = _flag("check_substeps", check_substeps)
        self.velocity_limits = velocity_limits(vehicle)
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
        return task_reward(self.progress_weight, self.dt, self.goal_bonus, self.time_penalty, self.effort_weight,
                           self.violation_penalty, goal_distance_before, goal_distance, in_goal, a0, a1, violation)

    def kernels(self, ops):
        """The step kernel and the task kernels (of a state; of a state observed through an estimate,
        :func:`~viable_marine_env.task.make_task_kernel`) of this configuration, built once per process."""
        return _kernels(ops.name, self.vehicle, self.sensor, self.task, self.dt, self.substeps, self.action_type,
                        self.u_max, self.r_max, self.k_u, self.k_r, self.check_substeps, self.current.delta_max == 0.0,
                        self.goal_tolerance, self.heading_weight, self.autopilot,
                        sure_drag_fractions(self.model_uncertainty), self.tracking_gains)

    def tracking_error_bound(self) -> tuple[float, float]:
        """The robust autopilot's bound on ``|u - u_ref|``, ``|r - r_ref|`` over the declared uncertainty
        (:func:`~viable_marine_env.simulator.tracking_error_bound`); the filter reads it."""
        if self.autopilot != "robust":
            raise ValueError(f"autopilot={self.autopilot!r} has no tracking-error bound: use autopilot='robust'")
        return tracking_error_bound(self.vehicle, self.model_uncertainty, self.measurement_error, dt=self.dt,
                                    substeps=self.substeps, k_u=self.k_u, k_r=self.k_r, u_max=self.u_max,
                                    r_max=self.r_max, tracking_gains=self.tracking_gains)

    def draw_plant(self, rng: np.random.Generator) -> np.ndarray:
        """The plant of an episode (:func:`~viable_marine_env.uncertainty.plant_vector`): the fixed one, or
        one drawn from ``model_uncertainty`` (``plant="random"``)."""
        if self._plant_vector is not None:
            return self._plant_vector
        return self.model_uncertainty.sample_vector(self.vehicle, rng)

    def draw_errors(self, rng: np.random.Generator) -> np.ndarray | None:
        """The estimate's errors of an episode, ``(max_episode_steps + 1, 6)``, or None without error."""
        return self.measurement_error.path(rng, self.max_episode_steps, self.dt)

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
            for name, value, limit, unit in zip(("u_r", "v_r", "r"), state[3:], self.velocity_limits,
                                                ("m/s", "m/s", "rad/s")):
                if abs(value) > limit:
                    raise ValueError(f"options['state'] has {name}={value!r}, beyond the vehicle's range: "
                                     f"|{name}| <= {limit:.3g} {unit} (1.5 x its steady speed at full thrust)")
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


@lru_cache(maxsize=64)
def _kernels(ops_name: str, vehicle: VehicleParams, sensor: SensorParams, task: TaskParams, dt: float, substeps: int,
             action_type: str, u_max: float, r_max: float, k_u: float, k_r: float, check_substeps: bool,
             still_water: bool, goal_tolerance: float, heading_weight: float, autopilot: str,
             sure_drag: tuple[float, ...], tracking_gains: tuple[float, float]) -> tuple:
    """:meth:`EnvConfig.kernels`, cached on every parameter the kernels depend on (envs of one configuration
    share one compilation)."""
    ops = kernel_ops.named_ops(ops_name)
    step = make_step_kernel(vehicle, sensor, dt=dt, substeps=substeps, action_type=action_type, u_max=u_max,
                            r_max=r_max, k_u=k_u, k_r=k_r, check_substeps=check_substeps, still_water=still_water,
                            autopilot=autopilot, sure_drag=sure_drag, tracking_gains=tracking_gains, ops=ops)
    return (step, make_task_kernel(sensor, task, goal_tolerance, heading_weight, ops),
            make_task_kernel(sensor, task, goal_tolerance, heading_weight, ops, observed=True))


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
    ``reset(options={"state": s})`` sets it (a state outside K, or with velocities beyond
    :func:`velocity_limits`, 1.5 times the steady speeds at full thrust, raises ``ValueError``); a named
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
    reach-avoid success: G reached within the horizon AND no step of the episode left K, the event the
    capture basin of :mod:`viable_marine_env.reachability` bounds; ``episode_ends_in_goal`` says whether
    the vehicle is also in G at the end; also as SB3's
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
      ``action_out_of_range``, and the reward weights above. The flags take ``True``/``False`` only: a
      string such as ``"False"`` raises ``ValueError`` (``bool("False")`` would be True).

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
        self._step_kernel, self._evaluate, self._evaluate_observed = self.config.kernels(kernel_ops.best_scalar_ops())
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
    def state_estimate(self) -> np.ndarray:
        """The state estimate ``[x, y, psi, u_r, v_r, r]`` that the autopilot, the filter and the policy see
        (the true state plus the declared measurement error; the true state without one)."""
        if self._s is None:
            raise RuntimeError("call reset() before reading the state")
        return np.array(self._estimate(), dtype=np.float64)

    @property
    def plant(self) -> VehicleParams:
        """The simulated vehicle of this episode (``vehicle`` is the model the controllers know)."""
        if self._s is None:
            raise RuntimeError("call reset() before reading the plant")
        p = self._plant
        return VehicleParams(*p[:11], thrust_efficiency=(p[11], p[12]))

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
        self._plant = tuple(float(p) for p in cfg.draw_plant(self.np_random))
        self._errors = cfg.draw_errors(self.np_random)
        self._s = tuple(float(v) for v in state)
        self._steps = 0
        estimate = self._estimate()
        self._ap = (estimate[3], estimate[5], 0.0, 0.0)  # the autopilot's reference starts at the estimate
        self._episode_cost = 0.0
        self._episode_violations = 0
        self._episode_saturated = 0
        self._time_to_goal = math.inf
        if self._errors is None:
            obs, cons, max_c, self._goal_distance, in_goal = self._evaluate(*self._s, self._cx, self._cy)
        else:  # the policy sees the estimate; K and G are the true state's
            obs, cons, max_c, self._goal_distance, in_goal = self._evaluate_observed(*self._s, *estimate, self._cx,
                                                                                     self._cy)
        self._episode_max_c = max_c
        if in_goal:
            self._time_to_goal = 0.0
        self._trail.clear()
        self._trail.append(self._s[:3])
        info = {"constraints": np.array(cons), "max_constraint": max_c, "violation": max_c > VIOLATION_TOLERANCE,
                "cost": 0.0, "success": bool(in_goal), "time": 0.0, "state_estimate": np.array(estimate)}
        if self.render_mode == "human":
            self.render()
        return self._observation(obs), info

    def step(self, action):
        if self._s is None:
            raise RuntimeError("call reset() before step()")
        cfg = self.config
        a0, a1, clipped = cfg.scale_action(action)
        errors = (0.0, 0.0, 0.0) if self._errors is None else tuple(self._errors[self._steps, 3:].tolist())
        s, self._ap, f_p, f_st, saturated, worst_c = self._step_kernel(*self._s, a0, a1, self._cx, self._cy,
                                                                       *self._ap, *errors, *self._plant)
        if not all(map(math.isfinite, s)):  # cannot happen with finite inputs; never return a NaN state
            raise FloatingPointError(f"the integration diverged from state {self._s} with action {action!r}")
        self._s = s
        self._steps += 1
        info_current = (self._current_speed, self._current_direction)
        if cfg.current.time_varying:  # the observation's velocity over ground sees the current from now on
            self._advance_current()
        estimate = self._estimate()
        if self._errors is None:
            obs, cons, max_c, goal_distance, in_goal = self._evaluate(*s, self._cx, self._cy)
        else:  # the policy sees the estimate; K, cost and success are the true state's
            obs, cons, max_c, goal_distance, in_goal = self._evaluate_observed(*s, *estimate, self._cx, self._cy)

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
                "current_direction": info_current[1], "time": t, "state_estimate": np.array(estimate)}
        if terminated or truncated:
            # reach-avoid: G reached (within the horizon), K never left
            reach_avoid = self._time_to_goal < math.inf and self._episode_violations == 0
            info.update(episode_cost=self._episode_cost, episode_violations=self._episode_violations,
                        episode_max_constraint=self._episode_max_c, episode_success=reach_avoid,
                        is_success=reach_avoid, time_to_goal=self._time_to_goal,
                        episode_ends_in_goal=bool(in_goal), episode_saturated_steps=self._episode_saturated)
        if self.render_mode is not None:
            self._trail.append(s[:3])
            if self.render_mode == "human":
                self.render()
        return self._observation(obs), reward, terminated, truncated, info

    def _estimate(self) -> tuple[float, ...]:
        """The state estimate of this control period: the true state plus the episode's error path."""
        if self._errors is None:
            return self._s
        k = min(self._steps, len(self._errors) - 1)
        return tuple(a + b for a, b in zip(self._s, self._errors[k].tolist()))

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

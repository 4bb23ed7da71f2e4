"""The paper's analytic controllers as policies with Stable-Baselines3's ``predict`` signature.

- :class:`ConvergentController`: the reference-vector-field law (16)-(17) ((28) with a current).
- :class:`SwitchingController`: the viable switching law (23)-(26) ((32)-(34) with a current) over
  the convergent law, with the final switch to the j = 1 viable law in a small ball around r_d.

Both act on the env's observation only (pose from x, y, sin/cos psi; velocities; the velocity over
ground, which carries the current into ``phi_dot``), and work in either action type: with
``action_type="velocity"`` they command ``(u_r, r)`` to the env's autopilot; with
``action_type="thrust"`` they run the paper's velocity loop themselves, (18)-(19) / (29)-(30), with
the exact time derivative of their virtual controls as feedforward. The laws are those of
:mod:`safety_filter.paper_laws`, shared with :class:`safety_filter.SwitchingFilter`.

Choices the paper leaves open (docs/model.md): when two sigma_j < 1 at once, the viable law of
``argmin_j sigma_j`` (ties to the lowest j); ``sigma_j = 0`` when ``c_j > 0``; the final switch is
permanent once inside the ball ``| ||r|| - d | <= final_ball`` (+ r_b under a current); gains of
:class:`~viable_marine_env.params.TaskParams` (k1 = 0.15 m/s, mu = 2 1/m, k2 = 0.4, k_u = 2,
k_r = 4, k = 1 1/s, c_j* = -0.1).
"""

from __future__ import annotations

from typing import Any

import numpy as np

from viable_marine_env.autopilot import feedback_linearization
from safety_filter.paper_laws import Law, convergent_law, field_angle, sway_acceleration, switching_law, velocity_loop
from viable_marine_env.params import SensorParams, TaskParams, VehicleParams, ultimate_bound
from viable_marine_env.task import decode_observation
from viable_marine_env.thrusters import allocate_thrust
from viable_marine_env.viability import NUM_PAPER_CONSTRAINTS

__all__ = ["AnalyticController", "ConvergentController", "SwitchingController"]


class AnalyticController:
    """Base of the analytic policies: observation -> virtual controls -> action.

    :param vehicle: the vehicle model the velocity loop (18) cancels
    :param sensor: the sensor that defines K
    :param task: goal and gains
    :param action_type: ``"velocity"`` or ``"thrust"`` (the env's action type)
    :param u_max: surge command bound of the env [m/s] (velocity actions are ``u / u_max``)
    :param r_max: yaw-rate command bound of the env [rad/s]
    :param delta_max: bound of the current speed [m/s]; under a current the final ball grows by r_b
    :param feedforward: ``"exact"`` (the time derivative of the virtual controls, velocities'
        dependence included) or ``"printed"`` (as (19) is printed: ``grad_eta gamma . eta_dot`` only,
        which leaves a residual tracking error; for comparison)
    """

    def __init__(self, vehicle: VehicleParams = VehicleParams(), sensor: SensorParams = SensorParams(),
                 task: TaskParams = TaskParams(), action_type: str = "velocity", u_max: float = 0.3,
                 r_max: float = 0.6, delta_max: float = 0.0, feedforward: str = "exact"):
        if action_type not in ("velocity", "thrust"):
            raise ValueError(f"action_type={action_type!r} is not known: choose 'velocity' or 'thrust'")
        if feedforward not in ("exact", "printed"):
            raise ValueError(f"feedforward={feedforward!r} is not known: choose 'exact' or 'printed'")
        self.feedforward = feedforward
        self.vehicle, self.sensor, self.task = vehicle, sensor, task
        self.action_type = action_type
        self.u_max, self.r_max = float(u_max), float(r_max)
        self.delta_max = float(delta_max)
        self.final_radius = task.final_ball + (ultimate_bound(delta_max, task) if delta_max > 0 else 0.0)
        #: internals of the last call, for plots: sigma (N, J), active law j*, phi, the virtual controls
        self.last: dict[str, np.ndarray] = {}

    @classmethod
    def from_env(cls, env, **kwargs: Any) -> "AnalyticController":
        """Build the controller for a ``ViableMarine-v0`` env (or its vector env), reading its parameters."""
        cfg = env.unwrapped.config
        options = dict(vehicle=cfg.vehicle, sensor=cfg.sensor, task=cfg.task, action_type=cfg.action_type,
                       u_max=cfg.u_max, r_max=cfg.r_max, delta_max=cfg.current.delta_max)
        options.update(kwargs)
        return cls(**options)

    # -- the laws ------------------------------------------------------------------------------------------------

    def virtual_controls(self, eta, p_dot, nu, p_ddot=None, episode_start=None, dry_run=False) -> Law:
        """The virtual controls ``(u_r, r)`` and their time derivatives (subclasses).

        ``p_ddot`` (the acceleration over ground) is needed for the derivatives only; ``dry_run``
        evaluates without updating the controller's state.
        """
        raise NotImplementedError

    def reset(self, episode_start=None) -> None:
        """Forget the state of the episodes that start (all when ``episode_start`` is None)."""

    # -- the policy ----------------------------------------------------------------------------------------------

    def predict(self, observation, state=None, episode_start=None, deterministic: bool = True):
        """SB3's signature: ``(action, state)``; ``observation`` is (18,) or (N, 18).

        A controller with memory (the switching law's final switch) keeps it in ``state``, as SB3's
        recurrent policies do: pass back the state it returned, and ``episode_start=True`` where an
        episode begins (SB3's ``evaluate_policy`` does both). With ``state=None`` and no
        ``episode_start`` the controller keeps its memory from its previous call.
        """
        obs = np.asarray(observation, dtype=np.float64)
        single = obs.ndim == 1
        obs = np.atleast_2d(obs)
        if state is not None:
            self.set_memory(np.atleast_1d(np.asarray(state, dtype=bool)))
        if episode_start is not None:
            self.reset(np.atleast_1d(np.asarray(episode_start, dtype=bool)))
        o = decode_observation(obs)
        eta = np.stack([o["x"], o["y"], o["psi"]], axis=-1)
        p_dot = np.stack([o["x_dot"], o["y_dot"]], axis=-1)
        u, v, r = o["u_r"], o["v_r"], o["r"]
        nu = np.stack([u, v, r], axis=-1)
        if self.action_type == "velocity":
            law = self.virtual_controls(eta, p_dot, nu)
            action = np.stack([law.u / self.u_max, law.r / self.r_max], axis=-1)
        else:
            action = self._thrust(eta, p_dot, nu)
        self.last["saturated"] = np.any(np.abs(action) > 1.0, axis=-1)  # clipped to the action space below
        action = np.clip(action, -1.0, 1.0).astype(np.float32)
        memory = self.memory()
        if memory is not None:
            state = memory[0] if single else memory
        return (action[0] if single else action), state

    def memory(self) -> np.ndarray | None:
        """The controller's memory per env (None for a memoryless law)."""
        return None

    def set_memory(self, memory: np.ndarray) -> None:
        """Restore the memory returned as ``state`` by :meth:`predict`."""

    def _thrust(self, eta, p_dot, nu):
        """(18)-(19): the velocity loop with the exact time derivative of the virtual controls."""
        u, v, r = nu[..., 0], nu[..., 1], nu[..., 2]
        psi = eta[..., 2]
        # the surge channel's derivative does not depend on the accelerations: alpha first ...
        first = self.virtual_controls(eta, p_dot, nu, p_ddot=np.zeros_like(p_dot), dry_run=True)
        alpha = -self.task.k_u * (u - first.u) + first.u_dot
        # ... then the acceleration over ground it gives (the current is constant), and the yaw channel
        v_dot = sway_acceleration(u, v, r, self.vehicle)
        a_body = np.stack([alpha - r * v, v_dot + r * u], axis=-1)
        c, s = np.cos(psi), np.sin(psi)
        p_ddot = np.stack([c * a_body[..., 0] - s * a_body[..., 1], s * a_body[..., 0] + c * a_body[..., 1]], axis=-1)
        if self.feedforward == "printed":
            # (19) as printed, grad_eta gamma . eta_dot: the velocities held, only psi turns them over ground
            a_body = np.stack([-r * v, r * u], axis=-1)
            p_ddot = np.stack([c * a_body[..., 0] - s * a_body[..., 1], s * a_body[..., 0] + c * a_body[..., 1]],
                              axis=-1)
        law = self.virtual_controls(eta, p_dot, nu, p_ddot=p_ddot)
        alpha, beta = velocity_loop(u, r, law.u, law.r, law.u_dot, law.r_dot, self.task)
        state = np.concatenate([eta, nu], axis=-1)
        tau = feedback_linearization(state, alpha, beta, self.vehicle)  # (18), corrected
        self.last.update(alpha=alpha, beta=beta, tau=tau)
        return allocate_thrust(tau, self.vehicle) / self.vehicle.f_max


class ConvergentController(AnalyticController):
    """The convergent law (16)-(17) ((28) under a current): converges to eta_d, not necessarily in K."""

    def virtual_controls(self, eta, p_dot, nu, p_ddot=None, episode_start=None, dry_run=False) -> Law:
        r = nu[..., 2]
        if p_ddot is None:
            u_c, r_c = convergent_law(eta, p_dot, self.task)
            zero = np.zeros_like(u_c)
            u_dot = r_dot = zero
        else:
            u_c, r_c, u_dot, r_dot = convergent_law(eta, p_dot, self.task, p_ddot, r)
        x_d, y_d, _ = self.task.eta_d
        self.last.update(u=u_c, r=r_c, phi=field_angle(eta[..., 0] - x_d, eta[..., 1] - y_d, self.task).phi)
        n = u_c.shape
        return Law(u_c, r_c, u_dot, r_dot, np.ones(n + (NUM_PAPER_CONSTRAINTS,)), np.zeros(n, dtype=int), np.ones(n))


class SwitchingController(AnalyticController):
    """The viable switching law (26) ((33) under a current) over the convergent law.

    Inside the ball ``| ||r|| - d | <= final_radius`` around the point r_d of the circle C it
    switches for good to the j = 1 viable law (Section 5.3): it then stops on C facing the target.

    :param constraint_ids: the constraints that switch: the paper's (1, 2, 3, 4); add 5 for the domain
    :param kwargs: see :class:`AnalyticController`
    """

    def __init__(self, *args: Any, constraint_ids=(1, 2, 3, 4), **kwargs: Any):
        super().__init__(*args, **kwargs)
        self.constraint_ids = tuple(constraint_ids)
        self._final: np.ndarray | None = None

    def reset(self, episode_start=None) -> None:
        if episode_start is None or self._final is None:
            self._final = None
        elif len(episode_start) == len(self._final):
            self._final = self._final & ~episode_start

    def memory(self) -> np.ndarray | None:
        return None if self._final is None else self._final.copy()

    def set_memory(self, memory: np.ndarray) -> None:
        self._final = memory.copy()

    def virtual_controls(self, eta, p_dot, nu, p_ddot=None, episode_start=None, dry_run=False) -> Law:
        n = eta.shape[0]
        if self._final is None or len(self._final) != n:
            self._final = np.zeros(n, dtype=bool)
        rho = np.hypot(eta[..., 0], eta[..., 1])
        final = self._final | (np.abs(rho - self.task.d) <= self.final_radius)
        r = nu[..., 2]
        zero = np.zeros_like(r)
        if p_ddot is None:
            nominal = (*convergent_law(eta, p_dot, self.task), zero, zero)
        else:
            nominal = convergent_law(eta, p_dot, self.task, p_ddot, r)
        law = switching_law(eta, p_dot, nominal, self.task, self.sensor, psi_dot=r, final=final,
                            constraint_ids=self.constraint_ids)
        if not dry_run:
            self._final = final
            x_d, y_d, _ = self.task.eta_d
            self.last.update(u=law.u, r=law.r, sigma=law.sigma, active=law.active, sigma_star=law.sigma_star,
                             final=final.copy(),
                             phi=field_angle(eta[..., 0] - x_d, eta[..., 1] - y_d, self.task).phi)
        return law

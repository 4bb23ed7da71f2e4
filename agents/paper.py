"""The paper's scenarios, run as the paper does: ``dt = 0.01``, ``action_type="thrust"``, the controller's
own velocity loop (18)-(19), and every signal kept for plots and checks."""

from __future__ import annotations

from dataclasses import dataclass

import gymnasium as gym
import numpy as np

import viable_marine_env  # noqa: F401  (registers the env)

from .analytic import ConvergentController, SwitchingController

__all__ = ["ScenarioRun", "run_scenario", "CONTROLLERS"]

CONTROLLERS = {"convergent": ConvergentController, "switching": SwitchingController}


@dataclass
class ScenarioRun:
    """Signals of one run, one row per control step (the first row is the initial state)."""

    name: str
    controller: str
    t: np.ndarray
    states: np.ndarray  # (T+1, 6)
    constraints: np.ndarray  # (T+1, 5)
    max_constraint: np.ndarray  # (T,) worst max_j c_j over each step's integration steps
    thrust: np.ndarray  # (T, 2) applied F_p, F_st [N]
    tau: np.ndarray  # (T, 2) tau_u, tau_r asked by (18) [N, N m]
    virtual: np.ndarray  # (T, 2) virtual controls (u_r, r)
    sigma: np.ndarray  # (T, 4) switching signals (ones for the convergent law)
    active: np.ndarray  # (T,) active viable law j*, 0 nominal, -1 final switch
    saturated: np.ndarray  # (T,) a thruster hit f_max
    success: bool
    current: tuple[float, float]


def run_scenario(name: str, controller: str = "switching", dt: float = 0.01, horizon: float | None = None,
                 controller_kwargs: dict | None = None, **env_kwargs) -> ScenarioRun:
    """Run a named scenario of ``viable_marine_env.SCENARIOS`` with one of the paper's controllers.

    The episode is not stopped at a violation (Fig. 5 shows one), only by the horizon.

    :param controller_kwargs: options of the controller (e.g. ``feedforward="printed"``)
    :param env_kwargs: options of the env (e.g. ``current=...``)
    """
    if controller not in CONTROLLERS:
        raise ValueError(f"controller={controller!r} is not known: choose one of {sorted(CONTROLLERS)}")
    env = gym.make("ViableMarine-v0", scenario=name, dt=dt, action_type="thrust", terminate_on_violation=False,
                   horizon=horizon, **env_kwargs)
    ctrl = CONTROLLERS[controller].from_env(env, **(controller_kwargs or {}))
    obs, info = env.reset(seed=0)
    rows = {k: [] for k in ("states", "constraints", "max_constraint", "thrust", "tau", "virtual", "sigma", "active",
                            "saturated")}
    rows["states"].append(env.unwrapped.state)
    rows["constraints"].append(info["constraints"])
    done = False
    while not done:
        action, _ = ctrl.predict(obs)
        last = ctrl.last
        rows["tau"].append(last["tau"][0])
        rows["virtual"].append([last["u"][0], last["r"][0]])
        rows["sigma"].append(last["sigma"][0] if "sigma" in last else np.ones(4))
        active = int(last["active"][0]) if "active" in last else 0
        rows["active"].append(-1 if "final" in last and last["final"][0] else active)
        obs, _, terminated, truncated, info = env.step(action)
        done = terminated or truncated
        rows["states"].append(env.unwrapped.state)
        rows["constraints"].append(info["constraints"])
        rows["max_constraint"].append(info["max_constraint"])
        rows["thrust"].append(info["thrust"])
        rows["saturated"].append(info["saturated"])
    arrays = {k: np.array(v) for k, v in rows.items()}
    t = np.arange(len(arrays["states"])) * dt
    return ScenarioRun(name=name, controller=controller, t=t, success=bool(info["success"]),
                       current=env.unwrapped.current, **arrays)

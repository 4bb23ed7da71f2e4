"""Train PPO, SAC, TD3 (Stable-Baselines3) or PPO-Lagrangian on ``ViableMarine-v0``, with or without a safety filter.

    python -m agents.train --algo ppo --filter qp --seed 0 --timesteps 500000 --out runs/ppo_qp_s0
    viable-marine-train --algo sac --filter none --scenario current --n-envs 4

Hyperparameters come from YAML files in the rl-baselines3-zoo layout (one key per env id; the
shipped ones are ``agents/configs/{ppo,sac,td3,ppo_lag}.yml``); ``--hyperparams key=value`` overrides them.
A run directory holds the exact config (``config.yaml``), TensorBoard logs (return, episode cost,
violation rate, success rate, filter intervention rate; ``lagrangian/lambda`` for ``ppo_lag``),
checkpoints, the final ``model.zip`` and ``training_safety.json``: how safe the training itself was
(episodes and steps that left K while the policy learned, total cost / training steps).

- ``--algo ppo_lag``: :class:`agents.ppo_lag.PPOLag`, PPO with a cost critic and a Lagrange multiplier
  on the constraint "mean episode cost <= cost_limit" (the env's ``info["cost"]``).

- ``--filter qp|switching`` puts the filter in the training loop (the policy learns behind it);
  ``--filter none`` trains without one; deploying a model trained without the filter behind it is
  ``agents.evaluate --filter qp``.
- ``--correction-penalty`` subtracts ``penalty * correction^2`` from the reward (behind a filter).
- ``--learn-from applied`` (SAC, TD3) stores the filtered action in the replay buffer instead of
  the policy's own; PPO always learns from its own samples (the filter is part of its environment).
- ``--filter-kwargs key=value ...``: keyword arguments of the filter's ``from_env`` (e.g. ``gamma=4``, the
  rows' class-K gain; docs/hard_starts.md), used in training and recorded in ``config.yaml``.
- ``--shaping basin`` adds the potential-based term ``gamma Phi(s') - Phi(s)``, ``Phi = -w T_min`` (the capture
  basin's minimum time, :mod:`agents.shaping`; ``--shaping-weight w``) to the learner's reward; the logged
  returns stay the env's own. ``--curriculum time`` starts the episodes from a pool of K ordered by minimum
  time, easy to hard (native vector env only).
- ``--vec-env native`` (default) steps all envs in one numpy/numba batch through
  :class:`viable_marine_env.sb3.SB3VecEnv`; ``subproc`` and ``dummy`` use SB3's own vector envs.
"""

from __future__ import annotations

import argparse
import ast
import json
import os
import platform
import tempfile
import time
from pathlib import Path
from typing import Any

import numpy as np
import yaml

ALGOS = ("ppo", "sac", "td3", "ppo_lag")
ON_POLICY = ("ppo", "ppo_lag")
FILTERS = ("none", "qp", "switching")
#: the benchmark's scenarios: name -> env arguments (adding one is one entry). "realistic": a plant drawn per
#: episode within 20%, the estimate off by up to 2 cm / 2 deg / 0.02, the drifting current at 0.05 m/s
SCENARIO_KWARGS: dict[str, dict[str, Any]] = {"nominal": {}, "current": {"current": "random"},
                                              "realistic": {"uncertainty": "realistic"}}
SCENARIOS = tuple(SCENARIO_KWARGS)
VEC_ENVS = ("native", "subproc", "dummy")
CONFIG_DIR = Path(__file__).parent / "configs"
ENV_ID = "ViableMarine-v0"
INFO_KEYWORDS = ("episode_cost", "episode_violations", "is_success", "time_to_goal")

__all__ = ["train", "load_hyperparameters", "make_training_env", "scenario_kwargs", "parse_policy_kwargs",
           "algorithm_class", "read_training_safety", "main"]


def scenario_kwargs(scenario: str) -> dict[str, Any]:
    """Env arguments of a benchmark scenario: still water, a drifting current (the paper's class), and the
    ones registered in :data:`SCENARIO_KWARGS`."""
    if scenario not in SCENARIO_KWARGS:
        raise ValueError(f"scenario={scenario!r} is not known: choose one of {tuple(SCENARIO_KWARGS)}")
    return dict(SCENARIO_KWARGS[scenario])


def algorithm_class(algo: str):
    """The class of an algorithm name of :data:`ALGOS` (SB3's PPO, SAC, TD3, or :class:`agents.ppo_lag.PPOLag`)."""
    if algo not in ALGOS:
        raise ValueError(f"algo={algo!r} is not known: choose one of {ALGOS}")
    if algo == "ppo_lag":
        from .ppo_lag import PPOLag

        return PPOLag
    import stable_baselines3 as sb3

    return getattr(sb3, algo.upper())


def _write_training_safety(logger, out: Path) -> dict:
    """``training_safety.json``: episodes and steps that left K during training, and the cost rate."""
    report = {
        "training_steps": int(logger.steps), "training_episodes": int(logger.n_episodes),
        "episodes_left_k": int(logger.episodes_left_k), "steps_left_k": int(logger.steps_left_k),
        "training_cost": float(logger.total_cost),
        "cost_rate": float(logger.total_cost / max(logger.steps, 1)),
        "episode_violation_rate": float(logger.episodes_left_k / logger.n_episodes) if logger.n_episodes else None,
    }
    (out / "training_safety.json").write_text(json.dumps(report, indent=2))
    return report


def read_training_safety(run: str | Path) -> dict | None:
    """The ``training_safety.json`` of a run directory (None if the run has none)."""
    path = Path(run) / "training_safety.json"
    return json.loads(path.read_text()) if path.is_file() else None


def load_hyperparameters(algo: str, config: str | Path | None = None, overrides: dict | None = None) -> dict:
    """The zoo-style hyperparameters of ``algo`` for ``ViableMarine-v0`` (a copy), with overrides."""
    if algo not in ALGOS:
        raise ValueError(f"algo={algo!r} is not known: choose one of {ALGOS}")
    path = Path(config) if config is not None else CONFIG_DIR / f"{algo}.yml"
    if not path.is_file():
        raise FileNotFoundError(f"hyperparameter file {path} does not exist")
    table = yaml.safe_load(path.read_text())
    if ENV_ID not in table:
        raise ValueError(f"{path} has no entry for {ENV_ID} (keys: {sorted(table)})")
    hyper = dict(table[ENV_ID])
    hyper.update(overrides or {})
    return hyper


def make_training_env(n_envs: int, filter_kind: str = "none", scenario: str = "nominal", vec_env: str = "native",
                      seed: int = 0, correction_penalty: float = 0.0, env_kwargs: dict | None = None,
                      filter_kwargs: dict | None = None, shaping: str = "none", shaping_weight: float = 2.0,
                      shaping_gamma: float = 1.0, curriculum: str = "none", total_steps: int = 1_000_000):
    """The SB3 vector env of a run, monitored (episode return, cost, violations, success).

    :param filter_kwargs: keyword arguments of the filter's ``from_env`` (:func:`safety_filter.make_filter`)
    :param shaping: ``"none"`` or ``"basin"`` (:class:`agents.shaping.PotentialShapingVecEnv` with the capture
        basin's potential, outside the monitor)
    :param shaping_weight: the potential's weight [reward per second of minimum time]
    :param shaping_gamma: the discount of the shaping term ``shaping_gamma Phi(s') - Phi(s)``: 1 (default) is the
        env's own convention for its progress term; the learner's discount is Ng et al.'s, but with
        ``Phi = -w T <= 0`` it pays ``(1 - gamma) w T`` per step of standing still (docs/hard_starts.md)
    :param curriculum: ``"none"`` or ``"time"`` (:class:`agents.shaping.CurriculumVectorEnv`; native only)
    :param total_steps: the training's steps (the curriculum's progress)
    """
    from .shaping import CURRICULA, SHAPINGS

    if shaping not in SHAPINGS:
        raise ValueError(f"shaping={shaping!r} is not known: choose one of {SHAPINGS}")
    if curriculum not in CURRICULA:
        raise ValueError(f"curriculum={curriculum!r} is not known: choose one of {CURRICULA}")
    if curriculum != "none" and vec_env != "native":
        raise ValueError(f"curriculum={curriculum!r} needs vec_env='native' (got {vec_env!r})")
    filter_kwargs = dict(filter_kwargs or {})
    if filter_kind == "none" and filter_kwargs:
        raise ValueError(f"filter_kwargs={filter_kwargs!r} need a filter (filter_kind='none')")
    from stable_baselines3.common.monitor import Monitor
    from stable_baselines3.common.vec_env import DummyVecEnv, SubprocVecEnv, VecMonitor

    if filter_kind not in FILTERS:
        raise ValueError(f"filter={filter_kind!r} is not known: choose one of {FILTERS}")
    if vec_env not in VEC_ENVS:
        raise ValueError(f"vec_env={vec_env!r} is not known: choose one of {VEC_ENVS}")
    kwargs = {**scenario_kwargs(scenario), **(env_kwargs or {})}
    if vec_env == "native":
        from gymnasium.vector import AutoresetMode

        from agents.sb3 import SB3VecEnv
        from safety_filter import wrap_with_filter
        from viable_marine_env import ViableMarineVectorEnv

        if curriculum == "time":
            from .shaping import CurriculumVectorEnv, StartCurriculum

            starts = StartCurriculum(total_steps=total_steps, seed=12345 + seed)
            venv = CurriculumVectorEnv(n_envs, starts, autoreset_mode=AutoresetMode.SAME_STEP, **kwargs)
        else:
            venv = ViableMarineVectorEnv(n_envs, autoreset_mode=AutoresetMode.SAME_STEP, **kwargs)
        venv = wrap_with_filter(venv, filter_kind, correction_penalty=correction_penalty, **filter_kwargs)
        env = VecMonitor(SB3VecEnv(venv), info_keywords=INFO_KEYWORDS)
    else:
        def make(rank: int):
            def thunk():
                import gymnasium as gym

                import viable_marine_env  # noqa: F401
                from safety_filter import wrap_with_filter

                e = wrap_with_filter(gym.make(ENV_ID, **kwargs), filter_kind, correction_penalty=correction_penalty,
                                     **filter_kwargs)
                return Monitor(e, info_keywords=INFO_KEYWORDS)
            return thunk

        cls = SubprocVecEnv if vec_env == "subproc" else DummyVecEnv
        env = cls([make(i) for i in range(n_envs)])
    env.seed(seed)
    if shaping == "basin":
        from .shaping import BasinPotential, PotentialShapingVecEnv

        env = PotentialShapingVecEnv(env, BasinPotential(weight=shaping_weight), shaping_gamma)
    return env


def _algorithm_kwargs(algo: str, hyper: dict, n_actions: int) -> tuple[str, dict]:
    """Split the zoo's keys: SB3 constructor arguments, with policy_kwargs and action noise built."""
    hyper = dict(hyper)
    for key in ("n_envs", "n_timesteps", "normalize", "env_wrapper", "frame_stack", "callback"):
        hyper.pop(key, None)
    policy = hyper.pop("policy", "MlpPolicy")
    if isinstance(hyper.get("policy_kwargs"), str):  # the zoo's convention: a Python expression, parsed not run
        hyper["policy_kwargs"] = parse_policy_kwargs(hyper["policy_kwargs"])
    noise_type, noise_std = hyper.pop("noise_type", None), hyper.pop("noise_std", 0.1)
    if noise_type is not None:
        from stable_baselines3.common.noise import NormalActionNoise, OrnsteinUhlenbeckActionNoise

        cls = NormalActionNoise if noise_type == "normal" else OrnsteinUhlenbeckActionNoise
        hyper["action_noise"] = cls(np.zeros(n_actions), noise_std * np.ones(n_actions))
    return policy, hyper


#: the names ``policy_kwargs`` may use, ``nn.<name>`` (torch.nn's activations)
ACTIVATIONS = ("Tanh", "ReLU", "LeakyReLU", "ELU", "SELU", "GELU", "SiLU", "Sigmoid", "Softplus", "Identity")


def parse_policy_kwargs(text: str) -> dict:
    """The zoo's ``policy_kwargs`` string as a dict, parsed, never evaluated (it may come from a command line).

    Accepted: literals (numbers, strings, True/False/None, lists, tuples, dicts), ``dict(key=value, ...)`` and
    the activations ``nn.<name>`` of :data:`ACTIVATIONS` (e.g.
    ``"dict(net_arch=dict(pi=[64, 64], vf=[64, 64]), activation_fn=nn.Tanh)"``); anything else raises.

    :param text: the expression
    """
    import torch.nn as nn

    def fail(node, why: str):
        raise ValueError(f"policy_kwargs={text!r} is not allowed: {why} (at {ast.unparse(node)!r}); use literals, "
                         f"dict(key=value, ...) and nn.<activation> with an activation in {ACTIVATIONS}")

    def value(node):
        if isinstance(node, ast.Constant) and (node.value is None or isinstance(node.value, (bool, int, float, str))):
            return node.value
        if isinstance(node, ast.UnaryOp) and isinstance(node.op, (ast.USub, ast.UAdd)) and \
                isinstance(node.operand, ast.Constant) and isinstance(node.operand.value, (int, float)):
            return -node.operand.value if isinstance(node.op, ast.USub) else node.operand.value
        if isinstance(node, (ast.List, ast.Tuple)):
            items = [value(item) for item in node.elts]
            return items if isinstance(node, ast.List) else tuple(items)
        if isinstance(node, ast.Dict):
            if any(key is None for key in node.keys):
                fail(node, "** unpacking is not parsed")
            return {value(key): value(item) for key, item in zip(node.keys, node.values)}
        if isinstance(node, ast.Call) and isinstance(node.func, ast.Name) and node.func.id == "dict":
            if node.args or any(keyword.arg is None for keyword in node.keywords):
                fail(node, "dict() takes key=value arguments only")
            return {keyword.arg: value(keyword.value) for keyword in node.keywords}
        if isinstance(node, ast.Attribute) and isinstance(node.value, ast.Name) and node.value.id == "nn":
            if node.attr not in ACTIVATIONS:
                fail(node, f"nn.{node.attr} is not an allowed activation")
            return getattr(nn, node.attr)
        fail(node, "not a literal, a dict(...) or an nn activation")

    try:
        tree = ast.parse(text.strip(), mode="eval")
    except SyntaxError as error:
        raise ValueError(f"policy_kwargs={text!r} is not allowed: not an expression ({error.msg})") from None
    result = value(tree.body)
    if not isinstance(result, dict):
        raise ValueError(f"policy_kwargs={text!r} is not allowed: it must be a dict, got {type(result).__name__}")
    return result


def _check_count(name: str, value, minimum: int) -> None:
    """An integer argument ``>= minimum`` (None: the default)."""
    if value is not None and (isinstance(value, bool) or int(value) != value or value < minimum):
        raise ValueError(f"{name}={value!r} is not allowed: {name} must be an integer >= {minimum}")


def _save_atomically(model, path: Path) -> None:
    """Save ``model`` to ``path`` through a temporary file in the same folder and ``os.replace`` (atomic):
    SB3 writes its zip in place, and a save killed half-way would leave a truncated ``model.zip`` that a
    resumed benchmark takes for a finished run."""
    fd, tmp = tempfile.mkstemp(prefix=".model-", suffix=".zip", dir=path.parent)
    os.close(fd)
    umask = os.umask(0)
    os.umask(umask)
    os.chmod(tmp, 0o666 & ~umask)  # mkstemp's file is private (0600); a saved model is not
    try:
        model.save(tmp)
        os.replace(tmp, path)
    except BaseException:
        Path(tmp).unlink(missing_ok=True)
        raise


def _filter_entry(info: dict, key: str):
    """A safety filter's entry of a step's info: top level (``SB3VecEnv``) or in ``info["safety_filter"]``
    (``SafetyFilterWrapper`` under SB3's Dummy/SubprocVecEnv); None without a filter."""
    if key in info:
        return info[key]
    return info.get("safety_filter", {}).get(key)


def _safety_logger(out: Path, every: int = 5000):
    from stable_baselines3.common.callbacks import BaseCallback

    class SafetyLogger(BaseCallback):
        """Logs episode cost, violation and success rates, time to goal, and the filter's intervention rate
        to TensorBoard (``safety/*``) and, every ``every`` steps, to ``progress.csv`` (learning curves, with
        the Lagrange multiplier of ``ppo_lag``); counts the training's episodes and steps that left K."""

        def __init__(self):
            super().__init__()
            self.episodes: list[dict] = []
            self.interventions = 0
            self.steps = 0
            self.n_episodes = self.episodes_left_k = self.steps_left_k = 0  # training-time safety
            self.total_cost = 0.0
            self.next_row = 0
            self.csv = out / "progress.csv"
            self.csv.write_text("timesteps,ep_rew_mean,ep_cost_mean,violation_rate,success_rate,time_to_goal,"
                                "intervention_rate,lambda\n")

        def _on_step(self) -> bool:
            for info in self.locals.get("infos", []):
                intervened = _filter_entry(info, "intervened")
                if intervened is not None:
                    self.interventions += bool(intervened)
                self.steps += 1
                cost = float(info.get("cost", 0.0))  # 1.0 on a step that leaves K
                self.total_cost += cost
                self.steps_left_k += cost > 0
                if "episode" in info:
                    self.n_episodes += 1
                    self.episodes_left_k += info.get("episode_violations", 0) > 0
                    self.episodes.append({k: info.get(k, np.nan) for k in INFO_KEYWORDS} | {"r": info["episode"]["r"]})
            return True

        def _on_rollout_end(self) -> None:
            recent = self.episodes[-100:]
            if not recent:
                return
            stats = {
                "ep_rew_mean": float(np.mean([e["r"] for e in recent])),
                "ep_cost_mean": float(np.mean([e["episode_cost"] for e in recent])),
                "violation_rate": float(np.mean([e["episode_violations"] > 0 for e in recent])),
                "success_rate": float(np.mean([e["is_success"] for e in recent])),
                "time_to_goal": float(np.mean([e["time_to_goal"] for e in recent if np.isfinite(e["time_to_goal"])]
                                              or [np.nan])),
                "intervention_rate": self.interventions / max(self.steps, 1),
                "lambda": float(getattr(self.model, "lagrange_multiplier", np.nan)),
            }
            for key, value in stats.items():
                if key not in ("ep_rew_mean", "lambda") and np.isfinite(value):
                    self.logger.record(f"safety/{key}", value)
            if self.num_timesteps >= self.next_row:
                self.next_row = self.num_timesteps + every
                with open(self.csv, "a") as f:
                    f.write(f"{self.num_timesteps}," + ",".join(f"{stats[k]:.6g}" for k in
                            ("ep_rew_mean", "ep_cost_mean", "violation_rate", "success_rate", "time_to_goal",
                             "intervention_rate", "lambda")) + "\n")

    return SafetyLogger()


def _applied_action_buffer():
    from stable_baselines3.common.buffers import ReplayBuffer

    class AppliedActionReplayBuffer(ReplayBuffer):
        """Stores the filtered (applied) action of ``info["action_applied"]`` instead of the policy's."""

        def add(self, obs, next_obs, action, reward, done, infos):
            applied = [_filter_entry(info, "action_applied") for info in infos]
            if all(a is not None for a in applied):
                action = np.asarray(applied, dtype=action.dtype).reshape(action.shape)
            super().add(obs, next_obs, action, reward, done, infos)

    return AppliedActionReplayBuffer


def train(algo: str = "ppo", filter_kind: str = "none", seed: int = 0, timesteps: int | None = None,
          n_envs: int | None = None, scenario: str = "nominal", vec_env: str = "native", config: str | None = None,
          hyperparams: dict | None = None, out: str | Path = "runs/run", correction_penalty: float = 0.0,
          learn_from: str = "nominal", checkpoint_freq: int = 0, progress: bool = False, device: str = "cpu",
          verbose: int = 0, env_kwargs: dict | None = None, filter_kwargs: dict | None = None,
          shaping: str = "none", shaping_weight: float = 2.0, curriculum: str = "none",
          shaping_gamma: float | str = 1.0, init_from: str | Path | None = None,
          init_log_std: float | None = None) -> Path:
    """Train one agent and save it; returns the path of ``model.zip``. See the module docstring.

    :param filter_kwargs: keyword arguments of the filter's ``from_env`` (e.g. ``{"gamma": 4.0}``)
    :param shaping: ``"none"`` or ``"basin"`` (potential-based shaping by the capture basin's minimum time)
    :param shaping_weight: the potential's weight [reward per second of minimum time], > 0
    :param curriculum: ``"none"`` or ``"time"`` (starts by minimum time, easy to hard)
    :param shaping_gamma: the shaping term's discount, in (0, 1], or ``"learner"`` (the algorithm's ``gamma``)
    :param init_from: a saved model of the same algorithm and network whose policy weights the run starts from
        (e.g. ``agents.imitation``'s distilled policy, for fine-tuning)
    :param init_log_std: set the Gaussian policy's log standard deviation at the start (on-policy algorithms)
    """
    import stable_baselines3 as sb3
    import torch
    from stable_baselines3.common.callbacks import CallbackList, CheckpointCallback

    if learn_from not in ("nominal", "applied"):
        raise ValueError(f"learn_from={learn_from!r} is not known: choose 'nominal' or 'applied'")
    if learn_from == "applied" and (algo in ON_POLICY or filter_kind == "none"):
        raise ValueError("learn_from='applied' needs an off-policy algorithm (sac, td3) behind a filter")
    _check_count("timesteps", timesteps, 1)
    _check_count("n_envs", n_envs, 1)
    _check_count("checkpoint_freq", checkpoint_freq, 0)
    hyper = load_hyperparameters(algo, config, hyperparams)
    n_envs = int(n_envs if n_envs is not None else hyper.get("n_envs", 1))
    timesteps = int(timesteps if timesteps is not None else hyper.get("n_timesteps", 100_000))
    _check_count("n_envs (config)", n_envs, 1)
    _check_count("n_timesteps (config)", timesteps, 1)
    out = Path(out)
    out.mkdir(parents=True, exist_ok=True)
    torch.set_num_threads(1)
    if shaping_gamma == "learner":
        shaping_gamma = float(hyper.get("gamma", 0.99))
    env = make_training_env(n_envs, filter_kind, scenario, vec_env, seed, correction_penalty, env_kwargs,
                            filter_kwargs, shaping, shaping_weight, float(shaping_gamma), curriculum, timesteps)
    policy, kwargs = _algorithm_kwargs(algo, hyper, env.action_space.shape[0])
    if learn_from == "applied":
        kwargs["replay_buffer_class"] = _applied_action_buffer()
    cls = algorithm_class(algo)
    model = cls(policy, env, seed=seed, device=device, verbose=verbose, tensorboard_log=str(out / "tb"), **kwargs)
    if init_from is not None:
        if not Path(init_from).is_file():
            raise FileNotFoundError(f"init_from={str(init_from)!r} does not exist")
        model.policy.load_state_dict(cls.load(init_from, device=device).policy.state_dict())
    if init_log_std is not None:
        if algo not in ON_POLICY or not np.isfinite(init_log_std):
            raise ValueError(f"init_log_std={init_log_std!r} is not allowed: a finite number, on-policy "
                             "algorithms only")
        with torch.no_grad():
            model.policy.log_std.fill_(float(init_log_std))
    record = {
        "algo": algo, "filter": filter_kind, "seed": seed, "timesteps": timesteps, "n_envs": n_envs,
        "scenario": scenario, "vec_env": vec_env, "correction_penalty": correction_penalty,
        "learn_from": learn_from, "hyperparameters": hyper, "filter_kwargs": dict(filter_kwargs or {}),
        "shaping": shaping, "shaping_weight": shaping_weight, "shaping_gamma": shaping_gamma,
        "curriculum": curriculum, "init_from": None if init_from is None else str(init_from),
        "init_log_std": init_log_std,
        "env_kwargs": {**scenario_kwargs(scenario), **(env_kwargs or {})},
        "versions": {"python": platform.python_version(), "stable_baselines3": sb3.__version__,
                     "torch": torch.__version__, "numpy": np.__version__},
    }
    (out / "config.yaml").write_text(yaml.safe_dump(json.loads(json.dumps(record, default=str)), sort_keys=False))
    callbacks = [_safety_logger(out)]
    safety = callbacks[0]
    if checkpoint_freq:
        callbacks.append(CheckpointCallback(max(1, checkpoint_freq // n_envs), str(out / "checkpoints"), "model"))
    start = time.perf_counter()
    model.learn(total_timesteps=timesteps, callback=CallbackList(callbacks), progress_bar=progress,
                tb_log_name=f"{algo}_{filter_kind}")
    elapsed = time.perf_counter() - start
    _save_atomically(model, out / "model.zip")
    record["train_seconds"] = elapsed
    record["steps_per_second"] = timesteps / elapsed
    record["training_safety"] = _write_training_safety(safety, out)
    (out / "config.yaml").write_text(yaml.safe_dump(json.loads(json.dumps(record, default=str)), sort_keys=False))
    env.close()
    return out / "model.zip"


def _parse_overrides(items: list[str], flag: str = "--hyperparams") -> dict:
    out = {}
    for item in items:
        if "=" not in item:
            raise ValueError(f"{flag} entries are key=value, got {item!r}")
        key, value = item.split("=", 1)
        out[key] = yaml.safe_load(value)
    return out


def _count(minimum: int):
    """An argparse type: an integer >= ``minimum`` (argparse names the flag in its error)."""
    def parse(text: str) -> int:
        try:
            value = int(text)
        except ValueError:
            raise argparse.ArgumentTypeError(f"{text!r} is not an integer") from None
        if value < minimum:
            raise argparse.ArgumentTypeError(f"{value} is not allowed: it must be >= {minimum}")
        return value

    return parse


def main(argv=None) -> None:
    parser = argparse.ArgumentParser(prog="agents.train", description=__doc__,
                                     formatter_class=argparse.RawDescriptionHelpFormatter)
    parser.add_argument("--algo", choices=ALGOS, default="ppo")
    parser.add_argument("--filter", choices=FILTERS, default="none", dest="filter_kind")
    parser.add_argument("--seed", type=int, default=0)
    parser.add_argument("--timesteps", type=_count(1), default=None, help="default: n_timesteps of the config")
    parser.add_argument("--n-envs", type=_count(1), default=None, help="default: n_envs of the config")
    parser.add_argument("--scenario", choices=SCENARIOS, default="nominal")
    parser.add_argument("--vec-env", choices=VEC_ENVS, default="native")
    parser.add_argument("--config", default=None, help="zoo-style YAML (default: agents/configs/<algo>.yml)")
    parser.add_argument("--hyperparams", nargs="*", default=[], help="overrides, key=value")
    parser.add_argument("--out", default=None, help="run directory (default: runs/<algo>_<filter>_<scenario>_s<seed>)")
    parser.add_argument("--correction-penalty", type=float, default=0.0)
    parser.add_argument("--learn-from", choices=("nominal", "applied"), default="nominal")
    parser.add_argument("--checkpoint-freq", type=_count(0), default=0,
                        help="save every N env steps (0: only the end)")
    parser.add_argument("--filter-kwargs", nargs="*", default=[],
                        help="keyword arguments of the filter, key=value (e.g. gamma=4)")
    parser.add_argument("--shaping", choices=("none", "basin"), default="none",
                        help="potential-based shaping by the capture basin's minimum time")
    parser.add_argument("--shaping-weight", type=float, default=2.0, help="the potential's weight per second")
    parser.add_argument("--shaping-gamma", default="1.0",
                        help="the shaping term's discount in (0, 1], or 'learner' (the algorithm's gamma)")
    parser.add_argument("--curriculum", choices=("none", "time"), default="none",
                        help="starts by minimum time, easy to hard (native vector env)")
    parser.add_argument("--init-from", default=None, help="a saved model whose policy weights the run starts from")
    parser.add_argument("--init-log-std", type=float, default=None, help="the policy's log std at the start")
    parser.add_argument("--progress", action="store_true", help="show a progress bar")
    parser.add_argument("--device", default="cpu")
    parser.add_argument("--verbose", type=int, default=0)
    args = parser.parse_args(argv)
    out = args.out or f"runs/{args.algo}_{args.filter_kind}_{args.scenario}_s{args.seed}"
    path = train(args.algo, args.filter_kind, args.seed, args.timesteps, args.n_envs, args.scenario, args.vec_env,
                 args.config, _parse_overrides(args.hyperparams), out, args.correction_penalty, args.learn_from,
                 args.checkpoint_freq, args.progress, args.device, args.verbose,
                 filter_kwargs=_parse_overrides(args.filter_kwargs, "--filter-kwargs"), shaping=args.shaping,
                 shaping_weight=args.shaping_weight, curriculum=args.curriculum,
                 shaping_gamma=args.shaping_gamma if args.shaping_gamma == "learner" else float(args.shaping_gamma),
                 init_from=args.init_from, init_log_std=args.init_log_std)
    print(f"saved {path}")


if __name__ == "__main__":
    main()

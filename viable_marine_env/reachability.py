"""Reach-avoid yardsticks: the capture basin of the goal set G within K, and the viability kernel of K.

Every policy and filter of the project is judged against these. Model (kinematic, the paper's
virtual controls)::

    x' = u cos psi + delta_x,   y' = u sin psi + delta_y,   psi' = r,
    |u| <= u_max, |r| <= r_max,  ||delta|| <= current_bound (unknown, worst case)

K is ``{c_1..c_5 <= 0}`` (:mod:`viable_marine_env.viability`, the domain c5 included) intersected with the
computational box ``|y| <= y_max`` (K itself is unbounded in y in thin slivers; the env's starts are
drawn with ``|y| <= L_max``, the default ``y_max``). G is the env's goal set (:mod:`viable_marine_env.task`):
``| ||r|| - d | <= goal_tolerance`` and ``|wrap(psi - atan2(-y, -x))| <= heading_tolerance``.

**Capture basin.** The minimum time ``T(s)`` to reach G without leaving K is the fixed point of the
semi-Lagrangian (discrete dynamic programming) scheme of Falcone's type::

    T(s) = dt + min_c max_d I[T](s + dt (f(s, c) + d)),   T = 0 on G,  T = inf off K

over the command box's extreme points and zero (``u in {-u_max, 0, u_max}``, ``r in {-r_max, 0, r_max}``,
without the pair (0, 0)) and, with ``current_bound > 0``, zero and ``n_directions`` directions of the
worst current on the circle of that radius (the current answers the control: the upper value,
conservative for the vehicle). ``I`` is trilinear interpolation. The scheme runs on the Kruzkov
transform ``v = 1 - exp(-T / tau)`` (1 off K and where G cannot be reached): a corner of a foot point
off K raises the time smoothly instead of making it inf (a hard inf erodes the basin cell by cell
along the thin parts of G and K), a soft state constraint within about a cell of the boundary of K
that converges to the hard one as the grid is refined; the policy checks K exactly. It is solved by
Gauss-Seidel sweeps in the eight axis orders until no time changes by more than ``tol``; times above
``horizon`` are ``inf``.

**Viability kernel.** The same machinery without a target, on the signed margin
``m(s) = -max_j c_j(s)``::

    V(s) = min(m(s), max_c min_d I[V](s + dt (f(s, c) + d))),     kernel = {V >= 0}

with the pair (0, 0) among the controls: in still water every state of K is at rest an equilibrium
and the kernel is K; with a current it is the set from which some feedback keeps the vehicle in K
against every current of speed ``<= current_bound``.

Computed grids are cached on disk (``$VIABLE_MARINE_CACHE`` or ``~/.cache/viable_marine``), keyed by a
hash of every parameter they depend on. This module needs numba (the sweeps) and nothing from the
filter or the agents.
"""

from __future__ import annotations

import hashlib
import json
import math
import os
import time
from dataclasses import asdict, dataclass
from pathlib import Path
from typing import Any

import numpy as np

from . import kernel_ops
from .params import SensorParams, TaskParams
from .task import decode_observation, make_task_kernel
from .viability import viability_constraints

__all__ = ["CaptureBasin", "ViabilityKernel", "BasinPolicy", "ReachProblem", "Grid", "simulate_kinematic",
           "kinematic_arc", "in_goal_set",
           "RESOLUTIONS", "default_cache_dir"]

#: named resolutions: (h [m] in x and y, dpsi [rad])
RESOLUTIONS = {"coarse": (0.04, 0.06), "medium": (0.03, 0.045), "fine": (0.02, 0.03), "finer": (0.015, 0.0225)}
_VERSION = 4  # of the scheme: part of every cache key
_ORDERS = np.array([(sx, sy, sp) for sx in (1, -1) for sy in (1, -1) for sp in (1, -1)], dtype=np.int64)


def default_cache_dir() -> Path:
    """``$VIABLE_MARINE_CACHE`` if set, else ``~/.cache/viable_marine``."""
    return Path(os.environ.get("VIABLE_MARINE_CACHE", Path.home() / ".cache" / "viable_marine"))


@dataclass(frozen=True)
class ReachProblem:
    """Every parameter a basin or a kernel depends on (its cache key).

    :param sensor: the sensor that defines K
    :param d: radius of the goal circle [m]
    :param goal_tolerance: half-width of G around the goal circle [m] (the env's, r_b included under a current)
    :param heading_tolerance: heading error to the target inside G [rad]
    :param u_max: surge command bound [m/s]
    :param r_max: yaw-rate command bound [rad/s]
    :param current_bound: speed bound of the unknown current [m/s], in [0, u_max)
    :param h: grid spacing in x and y [m]
    :param dpsi: grid spacing in psi [rad]
    :param dt: time step of the scheme [s]
    :param horizon: times above it count as unreachable [s]
    :param y_max: half-height of the computational box [m]
    :param n_directions: directions of the worst current (used when current_bound > 0)
    """

    sensor: SensorParams
    d: float
    goal_tolerance: float
    heading_tolerance: float
    u_max: float
    r_max: float
    current_bound: float
    h: float
    dpsi: float
    dt: float
    horizon: float
    y_max: float
    n_directions: int

    def key(self, kind: str) -> str:
        payload = {"kind": kind, "version": _VERSION, **asdict(self)}
        return hashlib.sha256(json.dumps(payload, sort_keys=True, default=repr).encode()).hexdigest()[:20]


@dataclass(frozen=True)
class Grid:
    """A uniform grid over (x, y, psi): node ``(i, j, k)`` is ``(x0 + i h, y0 + j h, p0 + k dpsi)``."""

    x0: float
    y0: float
    p0: float
    h: float
    dpsi: float
    shape: tuple[int, int, int]

    @classmethod
    def covering(cls, sensor: SensorParams, h: float, dpsi: float, y_max: float) -> "Grid":
        """The grid over K's bounding box ``[-L_max, -L_min cos psi_max] x [-y_max, y_max] x [-psi_max, psi_max]``,
        one cell wider on every side (those nodes are off K: they carry the boundary condition)."""
        x_lo, x_hi = -sensor.L_max - h, -sensor.L_min * math.cos(sensor.psi_max) + h
        nx = int(math.ceil((x_hi - x_lo) / h - 1e-9)) + 1
        my = int(math.ceil(y_max / h - 1e-9)) + 1
        mp = int(math.ceil(sensor.psi_max / dpsi - 1e-9)) + 1
        return cls(x_lo, -my * h, -mp * dpsi, h, dpsi, (nx, 2 * my + 1, 2 * mp + 1))

    def axes(self) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
        nx, ny, npsi = self.shape
        return (self.x0 + self.h * np.arange(nx), self.y0 + self.h * np.arange(ny),
                self.p0 + self.dpsi * np.arange(npsi))

    def nodes(self) -> np.ndarray:
        """All nodes as (nx * ny * npsi, 3) poses, C order."""
        x, y, p = np.meshgrid(*self.axes(), indexing="ij")
        return np.stack([x.ravel(), y.ravel(), p.ravel()], axis=-1)

    def interpolate(self, values: np.ndarray, eta: np.ndarray, outside: float = np.inf) -> np.ndarray:
        """Trilinear interpolation of node ``values`` at poses ``eta`` (N, 3).

        With ``outside=inf`` a corner of positive weight that holds inf (or lies off the grid) makes
        the result inf, as in the scheme; otherwise off-grid corners take the value ``outside``."""
        g = np.stack([(eta[:, 0] - self.x0) / self.h, (eta[:, 1] - self.y0) / self.h,
                      (eta[:, 2] - self.p0) / self.dpsi], axis=-1)
        base = np.floor(g)
        frac = g - base
        base = base.astype(np.int64)
        out = np.zeros(len(eta))
        bad = np.zeros(len(eta), dtype=bool)
        shape = np.array(self.shape)
        for corner in range(8):
            bits = np.array([(corner >> 2) & 1, (corner >> 1) & 1, corner & 1])
            w = np.prod(np.where(bits == 1, frac, 1.0 - frac), axis=1)
            idx = base + bits
            on = np.all((idx >= 0) & (idx < shape), axis=1)
            used = w > 1e-12
            v = np.full(len(eta), outside, dtype=float)
            v[on] = values[idx[on, 0], idx[on, 1], idx[on, 2]]
            if math.isinf(outside):
                bad |= used & ~np.isfinite(v)
                v = np.where(np.isfinite(v), v, 0.0)
            out += np.where(used, w * v, 0.0)
        return np.where(bad, np.inf, out)


def _config_of(env_or_params):
    """The env's :class:`~viable_marine_env.env.EnvConfig` (env, vector env, wrapper, or the config)."""
    from .env import EnvConfig

    if env_or_params is None:
        return EnvConfig()
    if isinstance(env_or_params, EnvConfig):
        return env_or_params
    config = getattr(getattr(env_or_params, "unwrapped", env_or_params), "config", None)
    if isinstance(config, EnvConfig):
        return config
    raise ValueError(f"env_or_params={env_or_params!r} is not allowed: pass a ViableMarine-v0 env (single or "
                     "vector, wrapped or not), its EnvConfig, or None for the defaults")


def _problem(env_or_params, model: str, current_bound: float, resolution, horizon: float, dt: float | None,
             y_max: float | None, n_directions: int, goal_tolerance: float | None = None,
             needs_goal: bool = True) -> ReachProblem:
    if model != "kinematic":
        raise ValueError(f"model={model!r} is not available: only 'kinematic' (x, y, psi) is computed on a grid; "
                         "the autopilot's lag is bounded by simulation (scripts/reachability.py, docs/reachability.md)")
    cfg = _config_of(env_or_params)
    if not (isinstance(horizon, (int, float)) and 0 < horizon <= MAX_HORIZON):
        raise ValueError(f"horizon={horizon!r} is not allowed: horizon must be in (0, {MAX_HORIZON:g}] s")
    if not (isinstance(current_bound, (int, float)) and 0.0 <= current_bound < cfg.u_max):
        raise ValueError(f"current_bound={current_bound!r} is not allowed: current_bound must be in [0, u_max = "
                         f"{cfg.u_max}) m/s (a current as fast as the vehicle cannot be countered)")
    if isinstance(resolution, str):
        if resolution not in RESOLUTIONS:
            raise ValueError(f"resolution={resolution!r} is not known: choose one of {sorted(RESOLUTIONS)} or "
                             "give (h [m], dpsi [rad])")
        h, dpsi = RESOLUTIONS[resolution]
    else:
        try:
            h, dpsi = (float(v) for v in resolution)
        except (TypeError, ValueError):
            raise ValueError(f"resolution={resolution!r} is not allowed: a name of {sorted(RESOLUTIONS)} or "
                             "(h [m], dpsi [rad])") from None
    tol = cfg.goal_tolerance if goal_tolerance is None else float(goal_tolerance)
    heading_tol = cfg.task.heading_tolerance
    if not (h > 0 and dpsi > 0):
        raise ValueError(f"resolution={resolution!r} is not allowed: h and dpsi must be > 0")
    if needs_goal and (h > tol or dpsi > heading_tol):
        raise ValueError(f"resolution={resolution!r} is too coarse to resolve G: G is a band of half-width "
                         f"goal_tolerance = {tol:g} m around the goal circle and heading_tolerance = {heading_tol:g} "
                         f"rad around the line of sight; h must be <= {tol:g} m and dpsi <= {heading_tol:g} rad")
    if dt is None:  # the largest displacement of a step is about one cell (turning lands exactly on a node)
        dt = min(h / cfg.u_max, dpsi / cfg.r_max)
    if not (isinstance(dt, (int, float)) and math.isfinite(dt) and dt > 0):
        raise ValueError(f"dt={dt!r} is not allowed: dt must be a finite number > 0 s")
    y_max = cfg.sensor.L_max if y_max is None else float(y_max)
    if not y_max > 0:
        raise ValueError(f"y_max={y_max!r} is not allowed: y_max must be > 0 m")
    if int(n_directions) != n_directions or n_directions < 3:
        raise ValueError(f"n_directions={n_directions!r} is not allowed: an integer >= 3")
    return ReachProblem(cfg.sensor, cfg.task.d, tol, heading_tol, cfg.u_max, cfg.r_max, float(current_bound),
                        float(h), float(dpsi), float(dt), float(horizon), y_max, int(n_directions))


def _controls(problem: ReachProblem, with_rest: bool) -> np.ndarray:
    """Extreme points and zero of the command box, (nc, 2) physical units."""
    out = [(u, r) for u in (-problem.u_max, 0.0, problem.u_max) for r in (-problem.r_max, 0.0, problem.r_max)]
    return np.array([c for c in out if with_rest or c != (0.0, 0.0)])


def _currents(problem: ReachProblem) -> np.ndarray:
    if problem.current_bound == 0.0:
        return np.zeros((1, 2))
    # the circle's directions and zero: where T has a ridge (two ways round) every push lowers it, and the
    # adversary's best is to stay still
    angle = 2.0 * np.pi * np.arange(problem.n_directions) / problem.n_directions
    circle = problem.current_bound * np.stack([np.cos(angle), np.sin(angle)], axis=-1)
    return np.vstack([np.zeros((1, 2)), circle])


def _foot_tables(grid: Grid, problem: ReachProblem, controls: np.ndarray, currents: np.ndarray):
    """Integer floor and fraction of every foot point's offset, per (heading index, control, current)."""
    psi = grid.axes()[2]
    u, r = controls[:, 0], controls[:, 1]
    ox = problem.dt * (u[None, :, None] * np.cos(psi)[:, None, None] + currents[None, None, :, 0]) / grid.h
    oy = problem.dt * (u[None, :, None] * np.sin(psi)[:, None, None] + currents[None, None, :, 1]) / grid.h
    op = np.broadcast_to(problem.dt * r[None, :, None] / grid.dpsi, ox.shape)
    offsets = np.stack([ox, oy, op], axis=-1)
    base = np.floor(offsets)
    frac = offsets - base
    snap = frac > 1.0 - 1e-9  # a turn of exactly one cell lands on the node
    base[snap] += 1.0
    frac[snap] = 0.0
    frac[frac < 1e-9] = 0.0
    return np.ascontiguousarray(base.astype(np.int64)), np.ascontiguousarray(frac)


def in_goal_set(eta: np.ndarray, problem: ReachProblem) -> np.ndarray:
    """Whether each pose ``(N, 3)`` is in the goal set G of ``problem`` (on the goal circle within its tolerance,
    facing the target)."""
    rng = np.hypot(eta[:, 0], eta[:, 1])
    heading = kernel_ops.ARRAY.wrap(eta[:, 2] - np.arctan2(-eta[:, 1], -eta[:, 0]))
    return (np.abs(rng - problem.d) <= problem.goal_tolerance) & (np.abs(heading) <= problem.heading_tolerance)


def k_margin(eta: np.ndarray, problem: "ReachProblem") -> np.ndarray:
    """``-max_j c_j`` with the box ``|y| <= y_max`` as a sixth row, clipped to [-1, 1] (only its sign and
    its values near zero matter; past the domain the tangents of c1, c2 are meaningless)."""
    with np.errstate(all="ignore"):
        c = viability_constraints(eta, problem.sensor)
    worst = np.maximum(np.max(c, axis=1), np.abs(eta[:, 1]) - problem.y_max)
    worst = np.where(c[:, 4] > 0, np.maximum(worst, c[:, 4]), worst)  # past the domain, only c5 is meaningful
    return np.clip(-np.nan_to_num(worst, nan=1.0), -1.0, 1.0)


KRUZKOV_TAU = 10.0  #: time scale of the Kruzkov transform [s]
MAX_HORIZON = 300.0  #: exp(-MAX_HORIZON / tau) = 1e-13 still resolves the times in double precision


def _kruzkov_scale(problem: ReachProblem) -> float:
    """Time scale tau of the Kruzkov transform ``v = 1 - exp(-T / tau)``.

    The transform keeps every value finite (off K, v = 1), so a corner of a foot point off K raises the
    time by ``-tau ln(1 - w)`` (w its weight) instead of making it inf: a hard inf there would poison
    every foot point whose cell touches it, and the basin would shrink cell by cell along thin parts of G
    and K. The price: within about a cell of the boundary of K the times depend on tau (a soft state
    constraint, which converges to the hard one as the grid is refined). tau is a constant, not a
    function of the horizon, so that basins of different horizons agree."""
    return KRUZKOV_TAU


def _kruzkov_time(v: np.ndarray, problem: ReachProblem) -> np.ndarray:
    tau = _kruzkov_scale(problem)
    v_cap = -math.expm1(-problem.horizon / tau)
    with np.errstate(divide="ignore"):
        t = -tau * np.log1p(-np.minimum(v, 1.0))
    return np.where(v > v_cap * (1 + 1e-12), np.inf, t)


def _progress(total: int, desc: str, enabled: bool):
    if not enabled:
        return None
    try:
        from tqdm.auto import tqdm
    except ImportError:  # tqdm is optional
        return None
    return tqdm(total=total, desc=desc, leave=False)


def _check_states(states, name: str = "states") -> tuple[np.ndarray, bool]:
    s = np.asarray(states, dtype=float)
    single = s.ndim == 1
    s2 = np.atleast_2d(s)
    if s2.ndim != 2 or s2.shape[1] not in (3, 6) or s.ndim > 2:
        raise ValueError(f"{name} must have shape (3,), (6,), (N, 3) or (N, 6) (poses [x, y, psi] or states "
                         f"[x, y, psi, u_r, v_r, r]); got {s.shape}")
    return s2[:, :3], single


class _GridResult:
    """What the basin and the kernel share: the grid, its values, caching, save and load."""

    kind = ""
    values_name = ""

    def __init__(self, problem: ReachProblem, grid: Grid, values: np.ndarray, info: dict[str, Any]):
        self.problem, self.grid, self.info = problem, grid, info
        setattr(self, self.values_name, values)

    @property
    def values(self) -> np.ndarray:
        return getattr(self, self.values_name)

    def save(self, path) -> Path:
        """Write the result to an ``.npz`` file (values, grid, parameters, diagnostics)."""
        path = Path(path)
        path.parent.mkdir(parents=True, exist_ok=True)
        meta = {"kind": self.kind, "problem": {**asdict(self.problem), "sensor": asdict(self.problem.sensor)},
                "grid": asdict(self.grid), "info": self.info}
        tmp = path.with_name(path.name + f".{os.getpid()}.tmp.npz")
        np.savez_compressed(tmp, values=self.values, meta=json.dumps(meta))
        os.replace(tmp, path)
        return path

    @classmethod
    def load(cls, path):
        """Read a result written by :meth:`save`."""
        with np.load(Path(path), allow_pickle=False) as data:
            meta = json.loads(str(data["meta"]))
            values = data["values"]
        if meta["kind"] != cls.kind:
            raise ValueError(f"{path} holds a {meta['kind']}, not a {cls.kind}")
        p = dict(meta["problem"])
        p["sensor"] = SensorParams(**p["sensor"])
        g = dict(meta["grid"])
        g["shape"] = tuple(g["shape"])
        return cls(ReachProblem(**p), Grid(**g), values, meta["info"])

    @classmethod
    def _cached(cls, problem: ReachProblem, cache, compute):
        if cache is False or cache is None:
            return compute()
        directory = default_cache_dir() if cache is True else Path(cache)
        path = directory / f"{cls.kind}_{problem.key(cls.kind)}.npz"
        if path.is_file():
            try:
                out = cls.load(path)
                out.info = {**out.info, "cache": str(path), "cached": True}
                return out
            except Exception:  # a corrupt or foreign file: recompute and overwrite
                pass
        out = compute()
        try:
            out.save(path)
            out.info = {**out.info, "cache": str(path), "cached": False}
        except OSError:  # a read-only cache is not an error
            pass
        return out


class CaptureBasin(_GridResult):
    """The minimum time to reach G without leaving K, on a grid over (x, y, psi) (see the module's text).

    Build it with :meth:`compute`; ``basin.time`` holds the node values (inf outside the basin).
    """

    kind = "capture_basin"
    values_name = "kruzkov"

    @classmethod
    def compute(cls, env_or_params=None, model: str = "kinematic", current_bound: float = 0.0,
                resolution="fine", horizon: float = 60.0, *, dt: float | None = None, y_max: float | None = None,
                n_directions: int = 16, goal_tolerance: float | None = None, cache=True, progress: bool = True,
                max_sweeps: int = 2000, tol: float = 1e-2) -> "CaptureBasin":
        """Compute (or load from the disk cache) the capture basin of G in K.

        :param env_or_params: a ``ViableMarine-v0`` env (its sensor, task, command box and goal set G), its
            ``EnvConfig``, or None for the defaults
        :param model: ``"kinematic"`` (the only grid model; see the docs for the autopilot's lag)
        :param current_bound: speed bound of the unknown current [m/s], in [0, u_max); worst case over directions
        :param resolution: ``"coarse"``, ``"medium"``, ``"fine"``, ``"finer"`` or ``(h [m], dpsi [rad])``;
            h must not exceed G's goal tolerance nor dpsi its heading tolerance
        :param horizon: times above it are inf [s], > 0
        :param dt: time step of the scheme [s] (default: one cell per step, ``min(h / u_max, dpsi / r_max)``)
        :param y_max: half-height of the box over y [m] (default L_max, the env's starts)
        :param n_directions: directions of the worst current on its circle (with current_bound > 0)
        :param goal_tolerance: half-width of G [m] (default: the env's)
        :param cache: True (the default cache dir), a directory, or False (always compute)
        :param progress: show a progress bar (tqdm, if installed)
        :param max_sweeps: cap on the Gauss-Seidel sweeps
        :param tol: convergence: largest change of a time in a full cycle of eight sweeps [s] (the change
            shrinks by about 0.7 per cycle: the default leaves an error of a fraction of a step)
        """
        problem = _problem(env_or_params, model, current_bound, resolution, horizon, dt, y_max, n_directions,
                           goal_tolerance)
        return cls._cached(problem, cache, lambda: cls._solve(problem, progress, max_sweeps, tol))

    @classmethod
    def _solve(cls, problem: ReachProblem, progress: bool, max_sweeps: int, tol: float) -> "CaptureBasin":
        from ._reach_kernels import sweep_time

        start = time.perf_counter()
        grid = Grid.covering(problem.sensor, problem.h, problem.dpsi, problem.y_max)
        nodes = grid.nodes()
        in_k = (k_margin(nodes, problem) >= 0).reshape(grid.shape)
        goal = (in_goal_set(nodes, problem).reshape(grid.shape)) & in_k
        v = np.ones(grid.shape)
        v[goal] = 0.0
        active = in_k & ~goal
        base, frac = _foot_tables(grid, problem, _controls(problem, with_rest=False), _currents(problem))
        tau = _kruzkov_scale(problem)
        gamma, v_cap = math.exp(-problem.dt / tau), -math.expm1(-problem.horizon / tau)
        bar = _progress(max_sweeps, "capture basin sweeps", progress)
        sweeps, converged, cycle = 0, False, 0.0
        while sweeps < max_sweeps:
            change = sweep_time(v, active, base, frac, gamma, v_cap, _ORDERS[sweeps % 8])
            sweeps += 1
            cycle = max(cycle, change * tau)
            if bar is not None:
                bar.update(1)
            if sweeps % 8 == 0:
                if cycle <= tol:
                    converged = True
                    break
                cycle = 0.0
        if bar is not None:
            bar.close()
        out = cls(problem, grid, v, {})
        out.info = {"seconds": time.perf_counter() - start, "sweeps": sweeps, "converged": converged,
                    "nodes": int(v.size), "nodes_in_K": int(in_k.sum()), "nodes_in_G": int(goal.sum()),
                    "nodes_in_basin": int(np.isfinite(out.time).sum()),
                    "memory_MB": (v.nbytes * 3 + nodes.nbytes) / 1e6,
                    "shape": list(grid.shape), "kruzkov_tau": tau}
        return out

    @property
    def time(self) -> np.ndarray:
        """Minimum time at the nodes [s], inf outside the basin (from the Kruzkov values ``v = 1 - exp(-T / tau)``)."""
        return _kruzkov_time(self.kruzkov, self.problem)

    # -- queries -----------------------------------------------------------------------------------------------

    def time_to_goal(self, states) -> np.ndarray:
        """Minimum time to reach G without leaving K [s], inf outside the basin.

        :param states: poses (3,) / (N, 3) or states (6,) / (N, 6) (velocities ignored: the kinematic model)
        :return: (N,) times (a float for one state)
        """
        eta, single = _check_states(states)
        t = _kruzkov_time(self.grid.interpolate(self.kruzkov, eta, outside=1.0), self.problem)
        t = np.where(in_goal_set(eta, self.problem), 0.0, t)
        t = np.where(k_margin(eta, self.problem) >= 0, t, np.inf)  # never in the basin off K
        t = np.where(np.isfinite(eta).all(axis=1), t, np.inf)
        return float(t[0]) if single else t

    def contains(self, states, horizon: float | None = None) -> np.ndarray:
        """Whether G can be reached from the states without leaving K within ``horizon`` seconds.

        :param states: poses or states, as :meth:`time_to_goal`
        :param horizon: [s], > 0 (default: the basin's own horizon)
        """
        horizon = self.problem.horizon if horizon is None else horizon
        if not (isinstance(horizon, (int, float)) and horizon > 0):
            raise ValueError(f"horizon={horizon!r} is not allowed: horizon must be > 0 s")
        if horizon > self.problem.horizon:
            raise ValueError(f"horizon={horizon!r} is not allowed: this basin was computed up to "
                             f"{self.problem.horizon} s; compute one with a longer horizon")
        return self.time_to_goal(states) <= horizon

    def policy(self, hysteresis: float = 0.5, lookahead: float | None = None, **levels) -> "BasinPolicy":
        """The value function's feedback (SB3's ``predict`` signature, the env's normalised velocity action).

        :param hysteresis: keep the previous command while it is within ``hysteresis * lookahead`` seconds of
            the best one (no chattering, no stall where T is not smooth), in [0, 1)
        :param lookahead: time the candidate commands are held in the one-step look-ahead [s] (default: dt)
        """
        return BasinPolicy(self, hysteresis, lookahead, **levels)

    def benchmark_row(self, starts, horizon: float = 30.0) -> dict[str, float]:
        """The "capture basin (upper bound)" row of the benchmark table on the given starts.

        :param starts: (N, 6) or (N, 3) starts (the benchmark's: ``sample_viable_states(200, 1000, margin=0.05)``)
        :param horizon: the episode's length [s]
        :return: the benchmark's metrics: ``success_rate`` (share of starts with ``T <= horizon``),
            ``violation_rate`` (0: the basin never leaves K), ``time_to_goal`` (mean T over those starts),
            the others NaN (no return, no filter)
        """
        t = self.time_to_goal(np.atleast_2d(starts))
        ok = t <= horizon
        nan = float("nan")
        return {"success_rate": float(ok.mean()), "violation_rate": 0.0, "mean_worst_constraint": nan,
                "time_to_goal": float(t[ok].mean()) if ok.any() else nan, "time_to_goal_max":
                float(t[ok].max()) if ok.any() else nan, "return": nan, "intervention_rate": nan,
                "correction": nan}

    def share_of_K(self, horizon: float | None = None) -> float:
        """Share of the grid's nodes of K from which G is reached within ``horizon``."""
        horizon = self.problem.horizon if horizon is None else horizon
        nodes = self.grid.nodes()
        in_k = k_margin(nodes, self.problem) >= 0
        return float((self.time.ravel()[in_k] <= horizon).mean())


class BasinPolicy:
    """Greedy feedback on a capture basin's time function, with SB3's ``predict`` signature.

    At each step every candidate command (a grid of the command box: surge in ``u_levels``, yaw rate in
    ``r_levels``, fractions of the bounds; finer than the scheme's extreme points so that thin parts of
    G can be entered) is held for ``lookahead`` seconds (the unicycle's exact arc) and scored
    ``lookahead + T(end pose)``, with T = inf when the arc's midpoint or end leaves K; the lowest score
    wins. Rest is never a candidate outside G (a greedy choice may stall where T has a local kink).
    Where T is not smooth (two ways round are equally fast) the greedy choice would flip every step;
    the previous command is kept while it scores within ``hysteresis * lookahead`` of the best. In G the
    command is zero; outside the basin it is the command that keeps the largest margin of K.

    The recurrent ``state`` of ``predict`` is the index of the previous command per env.
    """

    def __init__(self, basin: CaptureBasin, hysteresis: float = 0.5, lookahead: float | None = None,
                 u_levels=(-1.0, -0.5, 0.0, 0.5, 1.0),
                 r_levels=(-1.0, -0.5, -0.2, -0.05, 0.0, 0.05, 0.2, 0.5, 1.0)):
        if not 0.0 <= hysteresis < 1.0:
            raise ValueError(f"hysteresis={hysteresis!r} is not allowed: hysteresis must be in [0, 1)")
        self.basin = basin
        self.hysteresis = float(hysteresis)
        self.lookahead = basin.problem.dt if lookahead is None else float(lookahead)
        if not self.lookahead > 0:
            raise ValueError(f"lookahead={lookahead!r} is not allowed: lookahead must be > 0 s")
        levels = np.array([(a, b) for a in u_levels for b in r_levels], dtype=float)
        if levels.size == 0 or np.abs(levels).max() > 1.0:
            raise ValueError("u_levels and r_levels must be non-empty fractions of the bounds, in [-1, 1]")
        p = basin.problem
        self.actions = levels.astype(np.float32)
        self.commands = levels * np.array([p.u_max, p.r_max])
        self._rest = np.flatnonzero((levels == 0).all(axis=1))

    def _arcs(self, eta: np.ndarray, tau: float, cx: float = 0.0, cy: float = 0.0) -> np.ndarray:
        n, m = len(eta), len(self.commands)
        e = np.repeat(eta, m, axis=0)
        u, r = np.tile(self.commands[:, 0], n), np.tile(self.commands[:, 1], n)
        return kinematic_arc(e, u, r, cx, cy, tau)

    def scores(self, eta: np.ndarray) -> np.ndarray:
        """``lookahead + T(end pose)`` of every command, (N, number of commands); with a robust basin
        (``current_bound > 0``) the largest over eight directions of the current (the scheme's worst case)."""
        n = len(eta)
        bound = self.basin.problem.current_bound
        currents = [(0.0, 0.0)] + ([] if bound == 0 else [(bound * math.cos(a), bound * math.sin(a))
                                                           for a in np.arange(8) * np.pi / 4])
        q = np.full(n * len(self.commands), -np.inf)
        for cx, cy in currents:
            qd = self.lookahead + self.basin.time_to_goal(self._arcs(eta, self.lookahead, cx, cy))
            mid_off = k_margin(self._arcs(eta, 0.5 * self.lookahead, cx, cy), self.basin.problem) < 0
            q = np.maximum(q, np.where(mid_off, np.inf, qd))
        q = q.reshape(n, -1)
        q[:, self._rest] = np.inf
        return q

    def command_index(self, eta: np.ndarray, previous: np.ndarray | None = None) -> np.ndarray:
        """Index into :attr:`commands` chosen at each pose (N,)."""
        n = len(eta)
        q = self.scores(eta)
        best = np.argmin(q, axis=1)
        q_best = q[np.arange(n), best]
        if previous is not None:
            prev = np.where(previous >= 0, previous, best)
            q_prev = q[np.arange(n), prev]
            keep = (previous >= 0) & np.isfinite(q_prev) & (q_prev <= q_best + self.hysteresis * self.lookahead)
            best = np.where(keep, prev, best)
        stuck = ~np.isfinite(q_best)
        if stuck.any():  # outside the basin: keep the largest margin of K
            ends = self._arcs(eta[stuck], self.lookahead)
            m = k_margin(ends, self.basin.problem).reshape(int(stuck.sum()), -1)
            if len(self._rest):
                m[:, self._rest] += 1e-9  # ties to rest
            best[stuck] = np.argmax(m, axis=1)
        if len(self._rest):
            best[in_goal_set(eta, self.basin.problem)] = self._rest[0]
        return best

    def predict(self, observation, state=None, episode_start=None, deterministic: bool = True):
        """The env's normalised action for ``action_type="velocity"``, ``(action, state)`` as SB3's.

        :param observation: the env's observation (18,) or (N, 18)
        :param state: the previous command's index per env (from the last call), or None
        :param episode_start: (N,) bool: forget the previous command of these envs
        """
        obs = np.asarray(observation, dtype=np.float64)
        single = obs.ndim == 1
        o = decode_observation(np.atleast_2d(obs))
        eta = np.stack([o["x"], o["y"], o["psi"]], axis=-1)
        previous = None if state is None else np.array(state, dtype=np.int64).reshape(-1)
        if previous is not None and len(previous) != len(eta):
            previous = None
        if previous is not None and episode_start is not None:
            previous = np.where(np.asarray(episode_start, dtype=bool).reshape(-1), -1, previous)
        index = self.command_index(eta, previous)
        action = self.actions[index]
        return (action[0] if single else action), index


class ViabilityKernel(_GridResult):
    """The states of K that some feedback keeps in K for all time against every current of speed
    ``<= current_bound`` (see the module's text); ``kernel.value`` holds the node values (>= 0 inside)."""

    kind = "viability_kernel"
    values_name = "value"

    @classmethod
    def compute(cls, env_or_params=None, model: str = "kinematic", current_bound: float = 0.05,
                resolution="fine", horizon: float = 60.0, *, dt: float | None = None, y_max: float | None = None,
                n_directions: int = 16, cache=True, progress: bool = True, tol: float = 1e-7) -> "ViabilityKernel":
        """Compute (or load from the disk cache) the robust viability kernel of K.

        :param env_or_params: as :meth:`CaptureBasin.compute`
        :param model: ``"kinematic"``
        :param current_bound: speed bound of the unknown current [m/s], in [0, u_max)
        :param resolution: as :meth:`CaptureBasin.compute`
        :param horizon: at most ``horizon / dt`` sweeps are run (each Gauss-Seidel sweep covers at least one
            step of the discrete game, so the result lies inside the ``horizon``-second kernel and contains
            the infinite-time one; ``info["converged"]`` says whether the set stopped shrinking before) [s]
        :param tol: convergence: largest decrease of a value in a cycle of eight sweeps
        """
        problem = _problem(env_or_params, model, current_bound, resolution, horizon, dt, y_max, n_directions,
                           needs_goal=False)
        return cls._cached(problem, cache, lambda: cls._solve(problem, progress, tol))

    @classmethod
    def _solve(cls, problem: ReachProblem, progress: bool, tol: float) -> "ViabilityKernel":
        from ._reach_kernels import sweep_kernel

        start = time.perf_counter()
        grid = Grid.covering(problem.sensor, problem.h, problem.dpsi, problem.y_max)
        nodes = grid.nodes()
        margin = k_margin(nodes, problem).reshape(grid.shape)
        in_k = margin >= 0
        V = margin.copy()
        base, frac = _foot_tables(grid, problem, _controls(problem, with_rest=True), _currents(problem))
        max_sweeps = max(8, int(math.ceil(problem.horizon / problem.dt)))
        bar = _progress(max_sweeps, "viability kernel sweeps", progress)
        sweeps, converged, cycle = 0, problem.current_bound == 0.0, 0.0
        while sweeps < max_sweeps and not converged:
            change = sweep_kernel(V, margin, in_k, base, frac, _ORDERS[sweeps % 8])
            sweeps += 1
            cycle = max(cycle, change)
            if bar is not None:
                bar.update(1)
            if sweeps % 8 == 0:
                converged, cycle = cycle <= tol, 0.0
        if bar is not None:
            bar.close()
        info = {"seconds": time.perf_counter() - start, "sweeps": sweeps, "converged": bool(converged),
                "nodes": int(V.size), "nodes_in_K": int(in_k.sum()), "nodes_in_kernel": int((V >= 0).sum()),
                "shape": list(grid.shape)}
        return cls(problem, grid, V, info)

    def margin(self, states) -> np.ndarray:
        """The kernel's value at the states (>= 0 inside the kernel), interpolated."""
        eta, single = _check_states(states)
        v = self.grid.interpolate(self.value, eta, outside=-1.0)
        v = np.minimum(v, k_margin(eta, self.problem))
        return float(v[0]) if single else v

    def contains(self, states) -> np.ndarray:
        """Whether the states lie in the robust viability kernel."""
        return self.margin(states) >= 0

    def share_of_K(self) -> float:
        """Share of the grid's nodes of K that lie in the kernel."""
        in_k = self.value.ravel() >= 0
        nodes_k = k_margin(self.grid.nodes(), self.problem) >= 0
        return float((in_k & nodes_k).sum() / nodes_k.sum())


def simulate_kinematic(policy, states, horizon: float = 30.0, dt: float = 0.05, substeps: int = 5,
                       env_or_params=None, current=None, basin: CaptureBasin | None = None,
                       n_directions: int = 16, record: bool = False) -> dict[str, np.ndarray]:
    """Run a policy on the kinematic model (commands held over ``dt``, exact arcs, K checked at substeps).

    :param policy: an object with SB3's ``predict`` acting on the env's observation
    :param states: (N, 3) or (N, 6) starts
    :param horizon: episode length [s]
    :param dt: control period [s]
    :param substeps: K is checked this many times per period
    :param env_or_params: the env (or config) that defines K, G and the command box
    :param current: None, a constant ``(V_c, beta_c)``, or ``("worst", V_c)``: each period the direction
        among ``n_directions`` that makes ``basin``'s time at the period's end the largest (an adversary
        that knows the command)
    :param basin: the time function the worst current maximises
    :param record: also return ``poses`` (steps + 1, N, 3): the pose at each control period until G is
        reached (NaN from then on)
    :return: ``reached`` (G entered before leaving K), ``left_K``, ``in_goal_end``, ``time_to_goal``, ``final``
        (the last pose)
    """
    cfg = _config_of(env_or_params)
    eta, _ = _check_states(states)
    eta = eta.copy()
    n = len(eta)
    evaluate = make_task_kernel(cfg.sensor, cfg.task, cfg.goal_tolerance, cfg.heading_weight, kernel_ops.ARRAY)
    scale = np.array([cfg.u_max, cfg.r_max])
    worst = current is not None and isinstance(current[0], str)
    if worst:
        if basin is None:
            raise ValueError("current=('worst', V_c) needs the basin whose time the current maximises")
        angle = 2 * np.pi * np.arange(n_directions) / n_directions
        dirs = float(current[1]) * np.stack([np.cos(angle), np.sin(angle)], axis=-1)
    cx, cy = (0.0, 0.0) if current is None or worst else (current[0] * math.cos(current[1]),
                                                           current[0] * math.sin(current[1]))
    alive = np.ones(n, dtype=bool)
    left = np.zeros(n, dtype=bool)
    reached = np.zeros(n, dtype=bool)
    t_goal = np.full(n, np.inf)
    u = np.zeros(n)
    r = np.zeros(n)
    state = None
    episode_start = np.ones(n, dtype=bool)
    steps = int(round(horizon / dt))
    poses = []
    goal_problem = (basin.problem if basin is not None else
                    _problem(cfg, "kinematic", 0.0, (cfg.goal_tolerance, cfg.task.heading_tolerance), 1.0, None,
                             None, 16))
    for step in range(steps + 1):
        zero = np.zeros(n)
        obs, *_ = evaluate(eta[:, 0], eta[:, 1], eta[:, 2], u, zero, r, np.full(n, cx), np.full(n, cy))
        now_goal = in_goal_set(eta, goal_problem) & ~left
        newly = now_goal & ~reached
        t_goal[newly] = step * dt
        reached |= now_goal
        if record:
            poses.append(np.where(reached[:, None], np.nan, eta))
        if step == steps:
            break
        obs = np.stack(obs, axis=-1)
        action, state = policy.predict(obs, state=state, episode_start=episode_start, deterministic=True)
        episode_start = np.zeros(n, dtype=bool)
        command = np.clip(np.asarray(action, dtype=float).reshape(n, 2), -1, 1) * scale
        u, r = command[:, 0], command[:, 1]
        if worst:  # the direction that leaves the largest time after this period
            scores = []
            for d in dirs:
                end = kinematic_arc(eta, u, r, d[0], d[1], dt)
                scores.append(basin.time_to_goal(end))
            pick = dirs[np.argmax(np.stack(scores, axis=1), axis=1)]
            dcx, dcy = pick[:, 0], pick[:, 1]
        else:
            dcx, dcy = np.full(n, cx), np.full(n, cy)
        for sub in range(1, substeps + 1):
            pose = kinematic_arc(eta, u, r, dcx, dcy, dt * sub / substeps)
            out = (k_margin(pose, goal_problem) < 0) & alive
            left |= out
            alive &= ~out
        eta = np.where(alive[:, None], kinematic_arc(eta, u, r, dcx, dcy, dt), eta)
    in_goal_end = in_goal_set(eta, goal_problem) & ~left
    result = {"reached": reached, "left_K": left, "in_goal_end": in_goal_end, "time_to_goal": t_goal, "final": eta}
    if record:
        result["poses"] = np.array(poses)
    return result


def kinematic_arc(eta, u, r, cx, cy, tau):
    """Pose after holding (u, r) for tau in a constant current (exact)."""
    x, y, psi = eta[:, 0], eta[:, 1], eta[:, 2]
    turn = r * tau
    small = np.abs(turn) < 1e-9
    r_safe = np.where(small, 1.0, r)
    dx = np.where(small, u * tau * np.cos(psi), u * (np.sin(psi + turn) - np.sin(psi)) / r_safe)
    dy = np.where(small, u * tau * np.sin(psi), -u * (np.cos(psi + turn) - np.cos(psi)) / r_safe)
    return np.stack([x + dx + cx * tau, y + dy + cy * tau, psi + turn], axis=-1)

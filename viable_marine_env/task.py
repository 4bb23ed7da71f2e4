"""The task seen by a policy: observation vector, goal set G and distance to G (floats or arrays).

G is the paper's goal set (Section 5.3): poses on the circle C of radius ``d`` around the target,
facing the target. A pose is in G when ``| ||r|| - d | <= goal_tolerance`` and the heading error to
the line of sight ``|wrap(psi - phi_t)| <= heading_tolerance``, ``phi_t = atan2(-y, -x)``.

Since G lies in K, its positions are the arc of C seen under bearings ``|phi_t| <= psi_max`` (facing
the target from further round would leave the domain). The distance to G that the reward's
potential uses is the distance to that arc, plus ``heading_weight`` times the heading error. (From
beyond the arc's ends, moving forward can only turn the bearing further out, since the heading stays
inside ``|psi| < psi_max``; the way back is to reverse round the target. Learned policies rarely
find it: see docs/training.md, what fails.)
"""

from __future__ import annotations

import math
from typing import Callable

import numpy as np

from . import kernel_ops
from .params import SensorParams, TaskParams
from .viability import make_constraint_kernel

__all__ = ["OBSERVATION_NAMES", "OBSERVATION_HIGH", "make_task_kernel", "decode_observation", "reward"]

#: meaning of each entry of the observation vector
OBSERVATION_NAMES = (
    "x", "y", "sin_psi", "cos_psi",  # pose relative to the target (the origin of G)
    "x_minus_x_d", "y_minus_y_d",  # position relative to the nominal goal eta_d
    "range_error",  # ||r|| - d: signed distance to the goal circle C
    "heading_error",  # wrap(psi - phi_t): heading relative to the line of sight to the target
    "u_r", "v_r", "r",  # velocities relative to the water, body frame
    "x_dot", "y_dot",  # velocity over ground in G (a DVL's bottom track)
    "c1", "c2", "c3", "c4", "c5",  # the constraints of K (clipped)
)
_HIGH = {"x": 5.0, "y": 5.0, "sin_psi": 1.0, "cos_psi": 1.0, "x_minus_x_d": 10.0, "y_minus_y_d": 10.0,
         "range_error": 10.0, "heading_error": np.pi, "u_r": 2.0, "v_r": 2.0, "r": 5.0, "x_dot": 2.0,
         "y_dot": 2.0, "c1": 5.0, "c2": 5.0, "c3": 5.0, "c4": 5.0, "c5": 5.0}
#: the observation is clipped to [-OBSERVATION_HIGH, OBSERVATION_HIGH] (never reached inside K)
OBSERVATION_HIGH = np.array([_HIGH[name] for name in OBSERVATION_NAMES], dtype=np.float64)


def make_task_kernel(sensor: SensorParams, task: TaskParams, goal_tolerance: float, heading_weight: float,
                     ops=kernel_ops.ARRAY, observed: bool = False) -> Callable[..., tuple]:
    """Build ``evaluate(x, y, psi, u, v, r, cx, cy) -> (obs_entries, c, max_c, goal_distance, in_goal)``.

    ``goal_distance`` (the distance to the arc of C in K plus ``heading_weight |heading_error|``)
    is the potential of the progress reward; ``obs_entries`` is the tuple of
    :data:`OBSERVATION_NAMES` before clipping.

    With ``observed=True``: ``evaluate(x, y, psi, u, v, r, ex, ey, epsi, eu, ev, er, cx, cy)``, the same
    outputs with ``obs_entries`` of the estimate ``(ex, ..., er)`` and the rest of the true state (what
    an env under measurement error needs, in one call: the estimate's goal distance is not computed).
    """
    constraint_values = make_constraint_kernel(sensor, ops, turned=True)
    sincos, atan2, hypot, wrap, maximum, select = ops.sincos, ops.atan2, ops.hypot, ops.wrap, ops.maximum, ops.select
    x_d, y_d, _ = task.eta_d
    d, heading_tolerance = task.d, task.heading_tolerance
    arc = sensor.psi_max
    end_x, end_y = -d * math.cos(arc), d * math.sin(arc)  # the arc's end at bearing +arc is (end_x, -end_y)

    @ops.jit
    def entries(x, y, s, c, u, v, r, cx, cy, cons, range_error, heading_error):
        """The observation's entries of a pose (``s, c``: its heading's sine and cosine) whose constraints,
        range and heading errors are known."""
        c1, c2, c3, c4, c5 = cons
        return (x, y, s, c, x - x_d, y - y_d, range_error, heading_error, u, v, r,
                u * c - v * s + cx, u * s + v * c + cy, c1, c2, c3, c4, c5)

    @ops.jit
    def pose_errors(x, y, psi):
        """Range error to C, heading error to the line of sight, and the bearing of the pose."""
        bearing = atan2(-y, -x)
        return hypot(x, y) - d, wrap(psi - bearing), bearing

    @ops.jit
    def assess(x, y, psi, s, c):
        """The pose's constraints, worst constraint, range and heading errors, goal distance and goal flag."""
        cons = constraint_values(x, y, psi, s, c)
        c1, c2, c3, c4, c5 = cons
        max_c = maximum(maximum(maximum(c1, c2), maximum(c3, c4)), c5)
        range_error, heading_error, bearing = pose_errors(x, y, psi)
        # the nearest point of the arc of C inside K: on the line of sight (at |range_error|) when the
        # bearing is within the arc, else the arc's nearer end
        to_end = hypot(x - end_x, y + select(bearing >= 0.0, end_y, -end_y))
        to_arc = select(abs(bearing) <= arc, abs(range_error), to_end)
        goal_distance = to_arc + heading_weight * abs(heading_error)
        in_goal = (abs(range_error) <= goal_tolerance) & (abs(heading_error) <= heading_tolerance)
        return cons, max_c, range_error, heading_error, goal_distance, in_goal

    def evaluate(x, y, psi, u, v, r, cx, cy):
        s, c = sincos(psi)
        cons, max_c, range_error, heading_error, goal_distance, in_goal = assess(x, y, psi, s, c)
        obs = entries(x, y, s, c, u, v, r, cx, cy, cons, range_error, heading_error)
        return obs, cons, max_c, goal_distance, in_goal

    def evaluate_observed(x, y, psi, u, v, r, ex, ey, epsi, eu, ev, er, cx, cy):
        s, c = sincos(psi)
        cons, max_c, _, _, goal_distance, in_goal = assess(x, y, psi, s, c)
        range_error, heading_error, _ = pose_errors(ex, ey, epsi)
        es, ec = sincos(epsi)
        obs = entries(ex, ey, es, ec, eu, ev, er, cx, cy, constraint_values(ex, ey, epsi, es, ec), range_error,
                      heading_error)
        return obs, cons, max_c, goal_distance, in_goal

    return ops.jit(evaluate_observed if observed else evaluate)


def reward(progress_weight, dt, goal_bonus, time_penalty, effort_weight, violation_penalty, goal_distance_before,
           goal_distance, in_goal, a0, a1, violation):
    """The env's reward of one step (floats or arrays; compiled into the vector env's loop): potential-based
    progress toward G, a bonus per second in G, a time penalty, an effort penalty and a violation penalty
    (``in_goal``, ``violation``: bools or 0/1)."""
    return (progress_weight * (goal_distance_before - goal_distance)
            + dt * (goal_bonus * in_goal - time_penalty - effort_weight * (a0 * a0 + a1 * a1))
            - violation_penalty * violation)


def decode_observation(obs) -> dict[str, np.ndarray]:
    """Name the entries of an observation (N, 18) or (18,), with the heading ``psi`` recovered."""
    obs = np.asarray(obs, dtype=np.float64)
    out = {name: obs[..., i] for i, name in enumerate(OBSERVATION_NAMES)}
    out["psi"] = np.arctan2(out["sin_psi"], out["cos_psi"])
    return out

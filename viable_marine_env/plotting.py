"""Matplotlib drawings of the scene and of trajectories (figures, README), in the frame G.

The wall is the line ``x = 0`` with the target ``|y| <= y_T`` on it; the vehicle lives at ``x < 0``.
"""

from __future__ import annotations

import math

import numpy as np

from .params import SensorParams, TaskParams

__all__ = ["draw_scene", "draw_view", "plot_path", "plot_constraints"]

LAW_COLORS = {0: "tab:green", 1: "tab:red", 2: "tab:red", 3: "tab:orange", 4: "tab:orange", 5: "tab:purple"}


def draw_scene(ax, sensor: SensorParams = SensorParams(), task: TaskParams = TaskParams(), goal_band: float = 0.0,
               xlim=(-1.7, 0.15), ylim=(-0.9, 0.9)):
    """Wall, target, goal circle C (and a band ``d +- goal_band``), nominal goal eta_d."""
    ax.axvline(0.0, color="0.25", lw=3)
    ax.plot([0, 0], [-sensor.y_T, sensor.y_T], color="tab:red", lw=6, solid_capstyle="butt", label="target")
    t = np.linspace(math.pi / 2, 3 * math.pi / 2, 200)
    ax.plot(task.d * np.cos(t), task.d * np.sin(t), color="tab:green", lw=1, ls="--", label="goal circle C")
    if goal_band > 0:
        for radius in (task.d + goal_band,):
            ax.plot(radius * np.cos(t), radius * np.sin(t), color="tab:green", lw=0.8, ls=":")
    ax.plot(*task.eta_d[:2], marker="x", color="tab:green", ms=8, label=r"$\eta_d$")
    ax.set_xlim(*xlim)
    ax.set_ylim(*ylim)
    ax.set_aspect("equal")
    ax.set_xlabel("x [m]")
    ax.set_ylabel("y [m]")


def draw_view(ax, pose, sensor: SensorParams = SensorParams(), color="tab:blue", alpha=0.12, lasers=True):
    """The field-of-view wedge from the vehicle to the wall, and the laser ray along the optical axis."""
    x, y, psi = pose[:3]
    points = [(x, y)]
    for edge in (psi - sensor.alpha, psi + sensor.alpha):
        c = math.cos(edge)
        length = min(-x / c, 4.0) if c > 1e-6 else 4.0
        points.append((x + length * c, y + length * math.sin(edge)))
    ax.fill(*zip(*points), color=color, alpha=alpha, lw=0)
    if lasers:
        c = math.cos(psi)
        length = min(-x / c, 4.0) if c > 1e-6 else 4.0
        ax.plot([x, x + length * c], [y, y + length * math.sin(psi)], color="tab:orange", lw=0.6, alpha=0.6)
    ax.plot(x, y, marker=(3, 0, math.degrees(psi) - 90), color=color, ms=7)


def plot_path(ax, states, laws=None, sensor: SensorParams = SensorParams(), views: int = 6, label=None):
    """The path of ``states`` (T, 6), coloured by the active law if ``laws`` (T,) is given
    (0 nominal, 1-2 view, 3-4 range, -1 final), with ``views`` field-of-view wedges along it."""
    states = np.asarray(states)
    if laws is None:
        ax.plot(states[:, 0], states[:, 1], color="tab:blue", lw=1.8, label=label)
    else:
        laws = np.asarray(laws)
        colors = np.where(laws == -1, "tab:blue", np.vectorize(lambda j: LAW_COLORS.get(int(j), "k"))(laws))
        start = 0
        for k in range(1, len(states) + 1):
            if k == len(states) or colors[k] != colors[start]:
                ax.plot(states[start:k + 1, 0], states[start:k + 1, 1], color=colors[start], lw=1.8)
                start = k
    # wedges evenly spaced along the path (not in time: the vehicle slows down near the goal)
    arc = np.concatenate([[0.0], np.cumsum(np.hypot(*np.diff(states[:, :2], axis=0).T))])
    for s in np.linspace(0.0, arc[-1], views):
        draw_view(ax, states[min(int(np.searchsorted(arc, s)), len(states) - 1)], sensor)


def plot_constraints(ax, t, constraints, names=(r"$c_1$", r"$c_2$", r"$c_3$", r"$c_4$", r"$c_5$ (domain)")):
    """``c_j(t)`` for every constraint, with the boundary ``c = 0``."""
    constraints = np.asarray(constraints)
    for j in range(constraints.shape[1]):
        ax.plot(t, constraints[:, j], lw=1.3, label=names[j])
    ax.axhline(0.0, color="k", lw=0.8)
    ax.set_xlabel("t [s]")
    ax.set_ylabel(r"$c_j$")
    ax.legend(loc="lower right", fontsize=8, ncol=3)

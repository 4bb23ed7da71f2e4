"""Reproduce the paper's Figs. 3-5, 7-10 and 13 with the scenarios of docs/figures.md (dt = 0.01, thrust actions).

    python -m scripts.reproduce_figures --out docs/figures

Writes one PNG per figure and prints the numbers each figure shows (peaks, final poses).
"""

from __future__ import annotations

import argparse
import math
from pathlib import Path

import matplotlib

matplotlib.use("Agg")
import matplotlib.pyplot as plt  # noqa: E402
import numpy as np  # noqa: E402

from agents.paper import run_scenario  # noqa: E402
from viable_marine_env import SensorParams, TaskParams, ultimate_bound  # noqa: E402
from viable_marine_env.plotting import draw_scene, plot_constraints, plot_path  # noqa: E402

CAPTIONS = {
    "fig3_states": "Fig. 3: states of the convergent law (16)-(19) from (-1, -0.2, 0): the pose converges to "
                   "eta_d = (-0.5, 0, 0), the velocities to zero.",
    "fig4_inputs": "Fig. 4: the generalised forces of (18) and the thrust forces F_p, F_st that realise them "
                   "(well inside the 4 N bound).",
    "fig5_convergent_leaves_K": "Fig. 5: the convergent law alone leaves K for a finite time: c1 > 0 (the "
                                "target past the left edge of the view) on its way to eta_d.",
    "fig7_switching_path": "Fig. 7: the switching law (26) from a start where c2 = c4 = 0; green: convergent "
                           "law, red/orange: viable laws of the view/range constraints, blue: the final j = 1 "
                           "law. It ends on the goal circle C facing the target (a point of G).",
    "fig8_constraints": "Fig. 8: every c_j(t) of the Fig. 7 run stays <= 0: viability is kept.",
    "fig9_interior_start": "Fig. 9: from an interior start sigma_2 dips below 1 for a finite interval (the "
                           "viable law of c2 acts), and the vehicle still converges to eta_d.",
    "fig10_current_convergent": "Fig. 10: under a current (V_c = 0.05 m/s, beta_c = 165 deg) the robust law "
                                "(28)-(30) ends on the ball B(r_d, r_b), r_b = artanh(V_c/k1)/mu = 0.173 m, "
                                "heading into the current (beta_c - pi).",
    "fig13_current_switching": "Fig. 13: under the same current the viable law (33) stays in K and ends r_b "
                               "from the circle C (|r| = d + r_b), heading into the current: the goal set G "
                               "grown by the ultimate bound.",
}


def _save(fig, out: Path, name: str) -> None:
    fig.suptitle(CAPTIONS[name], fontsize=9, wrap=True)
    fig.tight_layout(rect=(0, 0, 1, 0.92))
    fig.savefig(out / f"{name}.png", dpi=110)
    plt.close(fig)
    print(f"wrote {out / name}.png")


def main(argv=None) -> None:
    parser = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    parser.add_argument("--out", type=Path, default=Path("docs/figures"))
    args = parser.parse_args(argv)
    out = args.out
    out.mkdir(parents=True, exist_ok=True)
    sensor, task = SensorParams(), TaskParams()

    # Figs. 3-5: the convergent law
    run = run_scenario("paper_fig5", "convergent")
    fig, axes = plt.subplots(3, 2, figsize=(9, 7), sharex=True)
    labels = ["x [m]", "y [m]", r"$\psi$ [rad]", r"$u_r$ [m/s]", r"$v_r$ [m/s]", "r [rad/s]"]
    for k, ax in enumerate(axes.T.ravel()):
        ax.plot(run.t, run.states[:, k])
        ax.set_ylabel(labels[k])
        ax.grid(alpha=0.3)
    axes[-1, 0].set_xlabel("t [s]")
    axes[-1, 1].set_xlabel("t [s]")
    _save(fig, out, "fig3_states")

    fig, (a, b) = plt.subplots(1, 2, figsize=(10, 3.8))
    a.plot(run.t[1:], run.tau[:, 0], label=r"$\tau_u$ [N]")
    a.plot(run.t[1:], run.tau[:, 1], label=r"$\tau_r$ [N m]")
    a.set_xlabel("t [s]")
    a.legend()
    b.plot(run.t[1:], run.thrust[:, 0], label=r"$F_p$")
    b.plot(run.t[1:], run.thrust[:, 1], label=r"$F_{st}$")
    b.set_xlabel("t [s]")
    b.set_ylabel("[N]")
    b.legend()
    _save(fig, out, "fig4_inputs")
    print(f"  peak |F| = {np.abs(run.thrust).max():.3f} N (bound 4 N)")

    fig, (a, b) = plt.subplots(1, 2, figsize=(11, 4.5))
    draw_scene(a, sensor, task)
    plot_path(a, run.states, sensor=sensor, views=8)
    c1 = run.constraints[:, 0]
    k = int(np.argmax(c1))
    from viable_marine_env.plotting import draw_view

    draw_view(a, run.states[k], sensor, color="tab:red", alpha=0.25)
    b.plot(run.t, c1, label=r"$c_1$")
    b.fill_between(run.t, 0, c1, where=c1 > 0, color="tab:red", alpha=0.3, label="outside K")
    b.axhline(0, color="k", lw=0.8)
    b.set_xlabel("t [s]")
    b.legend()
    _save(fig, out, "fig5_convergent_leaves_K")
    outside = run.t[c1 > 0]
    print(f"  peak c1 = {c1.max():+.4f} at t = {run.t[k]:.2f} s; c1 > 0 on [{outside[0]:.2f}, {outside[-1]:.2f}] s")

    # Figs. 7-8: the switching law from c2 = c4 = 0
    run = run_scenario("paper_fig7", "switching")
    fig, ax = plt.subplots(figsize=(7, 6))
    draw_scene(ax, sensor, task)
    plot_path(ax, run.states[1:], laws=run.active, sensor=sensor, views=10)
    _save(fig, out, "fig7_switching_path")
    fig, ax = plt.subplots(figsize=(8, 4))
    plot_constraints(ax, run.t, run.constraints)
    _save(fig, out, "fig8_constraints")
    x, y, psi = run.states[-1, :3]
    print(f"  max_j c_j over the run = {run.max_constraint.max():+.2e}; final |r| = {math.hypot(x, y):.4f} m, "
          f"heading error to the target = {math.degrees(psi - math.atan2(-y, -x)):+.3f} deg, in G: {run.success}")

    # Fig. 9: interior start
    run = run_scenario("paper_fig9", "switching")
    fig, (a, b) = plt.subplots(1, 2, figsize=(11, 4.5))
    draw_scene(a, sensor, task)
    plot_path(a, run.states[1:], laws=run.active, sensor=sensor, views=8)
    b.plot(run.t[1:], run.sigma[:, 1], label=r"$\sigma_2$")
    b.set_ylim(0, 1.05)
    b.set_xlabel("t [s]")
    b.legend()
    _save(fig, out, "fig9_interior_start")
    x, y, psi = run.states[-1, :3]
    print(f"  min sigma_2 = {run.sigma[:, 1].min():.3f}; final distance to eta_d = {math.hypot(x + 0.5, y) * 100:.2f} cm,"
          f" heading = {math.degrees(psi):+.2f} deg")

    # Figs. 10 and 13: under a current
    r_b = ultimate_bound(0.05, task)
    for controller, name in (("convergent", "fig10_current_convergent"), ("switching", "fig13_current_switching")):
        run = run_scenario("current", controller, horizon=150.0)
        fig, ax = plt.subplots(figsize=(7, 6))
        draw_scene(ax, sensor, task, goal_band=r_b if controller == "switching" else 0.0)
        plot_path(ax, run.states[1:], laws=run.active if controller == "switching" else None, sensor=sensor, views=8)
        if controller == "convergent":
            t = np.linspace(0, 2 * math.pi, 200)
            ax.plot(-0.5 + r_b * np.cos(t), r_b * np.sin(t), color="tab:purple", lw=1, label=r"$B(r_d, r_b)$")
        speed, beta = run.current
        ax.annotate("", xy=(-1.5 + 4 * speed * math.cos(beta), 0.7 + 4 * speed * math.sin(beta)), xytext=(-1.5, 0.7),
                    arrowprops=dict(arrowstyle="->", color="tab:cyan", lw=2))
        ax.text(-1.55, 0.78, "current", color="tab:cyan")
        ax.legend(loc="lower left", fontsize=8)
        _save(fig, out, name)
        x, y, psi = run.states[-1, :3]
        ref = math.hypot(x + 0.5, y) if controller == "convergent" else math.hypot(x, y) - task.d
        print(f"  {controller}: distance {'to r_d' if controller == 'convergent' else 'from C'} = {ref:.4f} m "
              f"(r_b = {r_b:.4f}), heading = {math.degrees(psi):+.2f} deg (beta_c - pi = "
              f"{math.degrees(beta) - 180:+.2f}), max_j c_j = {run.max_constraint.max():+.3f}")


if __name__ == "__main__":
    main()

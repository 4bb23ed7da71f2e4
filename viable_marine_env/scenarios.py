"""Named scenarios of the paper's figures (docs/figures.md): initial states and currents.

Each scenario fixes the initial state ``[x, y, psi, u_r, v_r, r]`` (velocities zero) and, for the
Section 6 runs, a constant current ``(V_c, beta_c)``. The paper's runs use ``dt=0.01`` and
``action_type="thrust"``; these are arguments of the env, not of the scenario.
"""

from __future__ import annotations

import math
from dataclasses import dataclass

import numpy as np

from .params import SensorParams

__all__ = ["Scenario", "SCENARIOS", "get_scenario"]


@dataclass(frozen=True)
class Scenario:
    """A named initial condition.

    :param name: the name passed as ``scenario=`` to the env
    :param description: what the paper's figure shows from this start
    :param current: ``None`` or a constant ``(V_c, beta_c)``
    """

    name: str
    description: str
    current: tuple[float, float] | None = None

    def initial_state(self, sensor: SensorParams = SensorParams()) -> np.ndarray:
        """The initial state for the given sensor (Fig. 7's start depends on it)."""
        if self.name == "paper_fig7":
            psi0 = -0.3
            x0 = -sensor.L_max * math.cos(psi0)
            y0 = sensor.y_T + x0 * math.tan(psi0 + sensor.alpha)
            return np.array([x0, y0, psi0, 0.0, 0.0, 0.0])
        return np.array([*_POSES[self.name], 0.0, 0.0, 0.0])


_POSES = {
    "paper_fig5": (-1.0, -0.2, 0.0),
    "paper_fig9": (-1.35, 0.3, 0.0),
    "current": (-1.2, -0.3, 0.0),
    "current_150": (-1.2, -0.3, 0.0),
    "current_180": (-1.2, -0.3, 0.0),
}

SCENARIOS: dict[str, Scenario] = {
    s.name: s
    for s in [
        Scenario("paper_fig5", "Fig. 5: the convergent law (17) drives c1 above zero for a finite time "
                 "on its way to eta_d (peak about +0.06)"),
        Scenario("paper_fig7", "Figs. 7-8: start with c2 = c4 = 0 (target on the right edge of the view, "
                 "at the longest range); the switching law (26) keeps every c_j <= 0 and ends in G"),
        Scenario("paper_fig9", "Fig. 9: interior start; sigma_2 dips below 1 for a finite interval and the "
                 "vehicle still converges to eta_d = (-0.5, 0, 0)"),
        Scenario("current", "Figs. 10, 13: constant current V_c = 0.05 m/s, beta_c = 165 deg; (28) ends r_b "
                 "from r_d, heading beta_c - pi; (33) stays in K and ends r_b from the circle C",
                 (0.05, math.radians(165.0))),
        Scenario("current_150", "As 'current' with beta_c = 150 deg", (0.05, math.radians(150.0))),
        Scenario("current_180", "As 'current' with beta_c = 180 deg", (0.05, math.radians(180.0))),
    ]
}


def get_scenario(name: str) -> Scenario:
    """The scenario of that name; a clear error names the known ones."""
    try:
        return SCENARIOS[name]
    except KeyError:
        raise ValueError(f"scenario={name!r} is not known: choose one of {sorted(SCENARIOS)}") from None

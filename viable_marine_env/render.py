"""Drawing of the scene with pygame: wall, target, field-of-view wedge, laser rays, vehicle, trail.

``render_mode="rgb_array"`` draws off-screen and returns an ``(H, W, 3)`` uint8 frame;
``"human"`` shows the same frame in a window at ``render_fps``.
"""

from __future__ import annotations

import math

import numpy as np
from gymnasium.error import DependencyNotInstalled

from .params import SensorParams, TaskParams

__all__ = ["Renderer"]

_BG, _WALL, _TARGET = (245, 247, 250), (60, 60, 70), (220, 40, 40)
_FOV, _LASER, _TRAIL = (120, 170, 255), (230, 120, 0), (90, 90, 200)
_VEHICLE, _GOAL, _CURRENT = (20, 60, 140), (40, 160, 80), (0, 150, 150)


class Renderer:
    """Draws one frame of the scene; world window ``x in [-2.1, 0.3]``, ``y in [-1.6, 1.6]`` m."""

    def __init__(self, sensor: SensorParams, task: TaskParams, mode: str, fps: int = 20, size: int = 600):
        try:
            import pygame
        except ImportError as e:  # pragma: no cover - depends on the install
            raise DependencyNotInstalled('pygame is not installed: pip install "viable-marine[render]"') from e
        self._pg = pygame
        self.sensor, self.task, self.mode, self.fps = sensor, task, mode, fps
        self.width = self.height = size
        self.x_range, self.y_range = (-2.1, 0.3), (-1.6, 1.6)
        self.scale = size / (self.y_range[1] - self.y_range[0])
        pygame.init()
        if mode == "human":
            pygame.display.init()
            self.window = pygame.display.set_mode((self.width, self.height))
            pygame.display.set_caption("ViableMarine-v0")
            self.clock = pygame.time.Clock()
        else:
            self.window = None
        self.surface = pygame.Surface((self.width, self.height))

    def _px(self, x: float, y: float) -> tuple[int, int]:
        # the wall is drawn vertical on the right; +y of G points up on the screen
        col = (x - self.x_range[0]) * self.scale
        row = (self.y_range[1] - y) * self.scale
        return int(round(col)), int(round(row))

    def draw(self, state: np.ndarray, trail: list, current: tuple[float, float]):
        pg = self._pg
        surf = self.surface
        surf.fill(_BG)
        x, y, psi = float(state[0]), float(state[1]), float(state[2])
        s = self.sensor
        # goal circle C and nominal goal eta_d
        pg.draw.circle(surf, _GOAL, self._px(0.0, 0.0), int(self.task.d * self.scale), width=1)
        pg.draw.circle(surf, _GOAL, self._px(*self.task.eta_d[:2]), 4)
        # field of view: rays at psi +- alpha up to the wall (or 3 m when they miss it)
        for edge in (psi - s.alpha, psi + s.alpha):
            c = math.cos(edge)
            length = -x / c if c > 1e-6 else 3.0
            end = (x + min(length, 3.0) * c, y + min(length, 3.0) * math.sin(edge))
            pg.draw.line(surf, _FOV, self._px(x, y), self._px(*end), 2)
        # laser pointers along the optical axis: the range L_m = -x / cos(psi)
        c = math.cos(psi)
        length = min(-x / c, 3.0) if c > 1e-6 else 3.0
        for side in (-0.02, 0.02):
            ox, oy = x - side * math.sin(psi), y + side * math.cos(psi)
            pg.draw.line(surf, _LASER, self._px(ox, oy), self._px(ox + length * c, oy + length * math.sin(psi)), 1)
        # wall and target
        pg.draw.line(surf, _WALL, self._px(0.0, self.y_range[0]), self._px(0.0, self.y_range[1]), 4)
        pg.draw.line(surf, _TARGET, self._px(0.0, -s.y_T), self._px(0.0, s.y_T), 8)
        # trail and vehicle
        if len(trail) > 1:
            pg.draw.lines(surf, _TRAIL, False, [self._px(p[0], p[1]) for p in trail], 2)
        hull = [(0.12, 0.0), (-0.07, 0.05), (-0.07, -0.05)]
        pts = [self._px(x + hx * math.cos(psi) - hy * math.sin(psi), y + hx * math.sin(psi) + hy * math.cos(psi))
               for hx, hy in hull]
        pg.draw.polygon(surf, _VEHICLE, pts)
        # current arrow (scaled 5 s of drift)
        speed, direction = current
        if speed > 0:
            start = (-1.9, 1.4)
            end = (start[0] + 5 * speed * math.cos(direction), start[1] + 5 * speed * math.sin(direction))
            pg.draw.line(surf, _CURRENT, self._px(*start), self._px(*end), 3)
            pg.draw.circle(surf, _CURRENT, self._px(*end), 4)
        if self.mode == "human":
            self.window.blit(surf, (0, 0))
            pg.event.pump()
            pg.display.update()
            self.clock.tick(self.fps)
            return None
        return np.transpose(np.array(pg.surfarray.pixels3d(surf)), axes=(1, 0, 2)).copy()

    def close(self) -> None:
        if self.window is not None:
            self._pg.display.quit()
        self._pg.quit()

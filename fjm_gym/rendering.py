"""Drawing of the link and the motor, kept apart from the physics (imports pygame)."""

from __future__ import annotations

import math

import numpy as np


class FJMRenderer:
    """Draws the link (angle q), the motor shaft (angle θ, as a marker on a disc) and y_d.

    :param render_mode: ``"rgb_array"`` or ``"human"``.
    :param fps: frame rate of the ``"human"`` window.
    """

    size = 400

    def __init__(self, render_mode: str, fps: int) -> None:
        try:
            import pygame
        except ImportError as exc:  # pragma: no cover - depends on the install
            raise gym_dependency_error() from exc
        self.pygame = pygame
        self.render_mode = render_mode
        self.fps = fps
        # Only the display is initialised (for "human"): pygame.init() would also open the audio
        # device, which fails noisily on machines without a sound card. rgb_array needs no init.
        if render_mode == "human":
            self._window()
        else:
            self.screen = pygame.Surface((self.size, self.size))
        self.clock = pygame.time.Clock()

    def _window(self):
        """pygame's window (one per process, shared by every "human" renderer), opened anew if
        another renderer (a copy of the env) has closed it."""
        pg = self.pygame
        if not pg.display.get_init() or pg.display.get_surface() is None:
            pg.display.init()
            pg.display.set_mode((self.size, self.size))
        self.screen = pg.display.get_surface()
        return self.screen

    def draw(self, q: float, theta: float, y_d: float, time: float):
        pg = self.pygame
        from pygame import gfxdraw

        s = self.size
        c = s // 2
        surf = pg.Surface((s, s))
        surf.fill((255, 255, 255))
        link = 0.4 * s
        # angle 0 points down (gravity term M g L sin q), positive counter-clockwise
        def tip(angle: float, length: float) -> tuple[int, int]:
            return int(c + length * math.sin(angle)), int(c + length * math.cos(angle))

        ref_end = tip(y_d, link)
        pg.draw.line(surf, (120, 200, 120), (c, c), ref_end, 2)
        end = tip(q, link)
        pg.draw.line(surf, (204, 77, 77), (c, c), end, 8)
        gfxdraw.filled_circle(surf, end[0], end[1], 10, (204, 77, 77))
        motor_r = int(0.08 * s)
        gfxdraw.filled_circle(surf, c, c, motor_r, (60, 60, 160))
        mark = tip(theta, motor_r)
        pg.draw.line(surf, (255, 255, 255), (c, c), mark, 3)
        screen = self._window() if self.render_mode == "human" else self.screen
        screen.blit(surf, (0, 0))
        if self.render_mode == "human":
            pg.event.pump()
            self.clock.tick(self.fps)
            pg.display.flip()
            return None
        return np.transpose(np.array(pg.surfarray.pixels3d(self.screen)), axes=(1, 0, 2))

    def close(self) -> None:
        if self.render_mode == "human":
            self.pygame.display.quit()


def gym_dependency_error():
    from gymnasium.error import DependencyNotInstalled

    return DependencyNotInstalled('pygame is not installed, run `pip install "gymnasium[classic-control]"`')

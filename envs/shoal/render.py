"""A small numpy rasteriser for the environments' ``rgb_array`` frames (headless, no GUI)."""

from __future__ import annotations

from collections import deque
from typing import Any

import numpy as np
from numpy.typing import NDArray

from shoal._core import World

LEADER = (200, 40, 40)
LEARNED = (30, 150, 60)
ANALYTIC = (230, 140, 20)
SLOT = (20, 20, 20)
FLOW = (60, 90, 170)
WATER = (222, 236, 248)


class Renderer:
    """Top view (x north up, y east right) of env `env`: flow arrows at the learned
    follower's depth, vehicle trails, slots and vehicles."""

    def __init__(self, world: World, learned: list[int], size: int = 480, trail: int = 300):
        self.world = world
        self.learned = set(learned)
        self.size = size
        self.trails = [deque(maxlen=trail) for _ in range(world.num_vehicles)]
        lo, hi = world.workspace
        self.lo, self.hi = np.array(lo), np.array(hi)

    def reset(self) -> None:
        for t in self.trails:
            t.clear()

    def _px(self, x: float, y: float) -> tuple[int, int]:
        s = self.size
        col = (y - self.lo[1]) / (self.hi[1] - self.lo[1]) * (s - 1)
        row = (1.0 - (x - self.lo[0]) / (self.hi[0] - self.lo[0])) * (s - 1)
        return round(row), round(col)

    def _dot(self, img: NDArray[np.uint8], rc: tuple[int, int], r: int, color) -> None:
        rr, cc = np.ogrid[-r : r + 1, -r : r + 1]
        mask = rr**2 + cc**2 <= r * r
        r0, c0 = rc
        for dr, dc in zip(*np.nonzero(mask), strict=True):
            y, x = r0 + dr - r, c0 + dc - r
            if 0 <= y < self.size and 0 <= x < self.size:
                img[y, x] = color

    def _line(self, img, a: tuple[int, int], b: tuple[int, int], color) -> None:
        n = max(abs(b[0] - a[0]), abs(b[1] - a[1]), 1)
        rows = np.linspace(a[0], b[0], n + 1).round().astype(int)
        cols = np.linspace(a[1], b[1], n + 1).round().astype(int)
        ok = (rows >= 0) & (rows < self.size) & (cols >= 0) & (cols < self.size)
        img[rows[ok], cols[ok]] = color

    def frame(self, state: dict, env: int = 0) -> NDArray[np.uint8]:
        """A fresh (size, size, 3) uint8 frame."""
        img = np.empty((self.size, self.size, 3), dtype=np.uint8)
        img[:] = WATER
        pos = state["position"][env]
        t = float(state["time"][env])
        depth = float(pos[min(self.learned, default=0)][2])
        # Flow arrows on an 8 × 8 grid, 10 px per 0.1 m/s.
        xs = np.linspace(self.lo[0], self.hi[0], 10)[1:-1]
        ys = np.linspace(self.lo[1], self.hi[1], 10)[1:-1]
        gx, gy = np.meshgrid(xs, ys, indexing="ij")
        u, v, _ = self.world.flow_velocity(
            gx.ravel(), gy.ravel(), np.full(gx.size, depth), np.full(gx.size, t), env=env
        )
        for x, y, du, dv in zip(gx.ravel(), gy.ravel(), u, v, strict=True):
            a = self._px(x, y)
            b = self._px(x + 100.0 * du * (self.hi[0] - self.lo[0]) / self.size,
                         y + 100.0 * dv * (self.hi[1] - self.lo[1]) / self.size)  # fmt: skip
            self._line(img, a, b, FLOW)
            self._dot(img, b, 1, FLOW)
        refs = self.world.references()["eta"][env]
        for i in range(self.world.num_vehicles):
            self.trails[i].append(self._px(pos[i, 0], pos[i, 1]))
            color = LEADER if i == 0 else LEARNED if i in self.learned else ANALYTIC
            for rc in self.trails[i]:
                if 0 <= rc[0] < self.size and 0 <= rc[1] < self.size:
                    img[rc] = color
            if i > 0:  # slot: a hollow square
                r, c = self._px(refs[i, 0], refs[i, 1])
                for dr, dc in ((-4, -4), (-4, 4), (4, 4), (4, -4)):
                    self._line(img, (r + dr, c + dc), (r - dc, c + dr), SLOT)
            self._dot(img, self._px(pos[i, 0], pos[i, 1]), 5, color)
        return img


class HumanWindow:
    """A matplotlib window showing frames (``render_mode="human"``). With a non-interactive
    backend (headless) it draws into an off-screen figure and shows nothing."""

    def __init__(self, title: str) -> None:
        self.title = title
        self._figure = None
        self._image = None

    def show(self, frame: NDArray[np.uint8]) -> None:
        import matplotlib.pyplot as plt

        if self._figure is None:
            plt.ion()
            self._figure = plt.figure(self.title)
            self._image = self._figure.gca().imshow(frame)
        else:
            self._image.set_data(frame)
        self._figure.canvas.draw_idle()
        plt.pause(1e-3)

    def close(self) -> None:
        if self._figure is not None:
            import matplotlib.pyplot as plt

            plt.close(self._figure)
            self._figure = None


class TaskRendering:
    """``render()`` and ``close()`` for the environments built on a ``FormationTask``
    (attributes ``task`` and ``render_mode``)."""

    task: Any
    render_mode: str | None
    _renderer: Renderer | None = None
    _window: HumanWindow | None = None

    def render(self) -> NDArray[np.uint8] | None:
        if self.render_mode is None:
            return None
        if self._renderer is None:
            self._renderer = Renderer(self.task.world, list(self.task.learned_idx))
        frame = self._renderer.frame(self.task.state)
        if self.render_mode == "rgb_array":
            return frame
        if self._window is None:
            self._window = HumanWindow(f"shoal {type(self).__name__}")
        self._window.show(frame)
        return None

    def close(self) -> None:
        if self._window is not None:
            self._window.close()
            self._window = None

"""The environments' ``rgb_array`` frames, drawn with Pillow's ``ImageDraw`` (headless, no GUI).

A frame is the top view of one env (x north up, y east right, the workspace filling the
frame): the water current at the learned follower's depth as arrows on an 8 × 8 grid (100 px
per m/s), every vehicle's trail, the followers' slots (hollow squares), the vehicles (discs
with a heading tick), the time and that depth in the top-left corner, and a legend in the
bottom-right one. The legend is drawn once; a frame costs one copy of the background and a
few hundred vector primitives (``benchmarks/bench_render.py`` times it).
"""

from __future__ import annotations

import math
from collections import deque
from collections.abc import Collection
from typing import Any

import numpy as np
from gymnasium.error import ResetNeeded
from numpy.typing import NDArray
from PIL import Image, ImageDraw, ImageFont

from shoal._core import World

RGB = tuple[int, int, int]
LEADER: RGB = (200, 40, 40)
LEARNED: RGB = (30, 150, 60)
ANALYTIC: RGB = (230, 140, 20)
SLOT: RGB = (20, 20, 20)
FLOW: RGB = (60, 90, 170)
WATER: RGB = (222, 236, 248)
PANEL: RGB = (250, 252, 255)
TEXT: RGB = (25, 30, 40)
PX_PER_MPS = 100.0  # flow arrows: 10 px per 0.1 m/s
GRID = 8  # flow arrows per side
VEHICLE_RADIUS = 5
SLOT_HALF = 4
CONTROLLER_NAMES = {"adaptive_smc": "SMC", "adaptive_smc_mpc": "SMC + MPC",
                    "traditional_smc": "traditional SMC", "pid": "PID"}  # fmt: skip


def _font(size: int) -> ImageFont.FreeTypeFont | ImageFont.ImageFont:
    """Pillow's bundled scalable font (Pillow ≥ 10.1 with FreeType), else its bitmap font."""
    try:
        return ImageFont.load_default(size=size)
    except (TypeError, ValueError, OSError):  # an old Pillow or one built without FreeType
        return ImageFont.load_default()


def _arrow(draw: ImageDraw.ImageDraw, x0: float, y0: float, x1: float, y1: float,
           color: RGB, head: float = 4.0) -> None:  # fmt: skip
    """A line from (x0, y0) to (x1, y1) with an open arrowhead; a dot if it is too short."""
    dx, dy = x1 - x0, y1 - y0
    length = math.hypot(dx, dy)
    if length < 1.5:
        draw.point((x0, y0), fill=color)
        return
    draw.line((x0, y0, x1, y1), fill=color, width=1)
    h = min(head, 0.45 * length)
    ux, uy = dx / length, dy / length
    for s in (1.0, -1.0):  # ± 28° about the shaft
        c, sn = 0.883, 0.469 * s
        bx, by = -(ux * c - uy * sn), -(uy * c + ux * sn)
        draw.line((x1, y1, x1 + h * bx, y1 + h * by), fill=color, width=1)


class Renderer:
    """Top view (x north up, y east right) of a world's envs: flow arrows at the learned
    follower's depth, vehicle trails, slots, vehicles, the time and a legend.

    ``frame(state, env)`` returns a fresh ``(size, size, 3)`` uint8 array. Trails are kept per
    env (``trail`` points each) and cleared by ``reset()`` or when an env's time goes back (an
    autoreset)."""

    def __init__(self, world: World, learned: Collection[int], size: int = 480,
                 trail: int = 300) -> None:  # fmt: skip
        self.world = world
        self.learned = {int(i) for i in learned}
        self.size = int(size)
        self.trail = int(trail)
        self._trails: dict[int, list[deque[tuple[float, float]]]] = {}
        self._last_time: dict[int, float] = {}
        lo, hi = world.workspace
        self.lo, self.hi = np.array(lo, dtype=np.float64), np.array(hi, dtype=np.float64)
        self._font = _font(max(10, round(12 * self.size / 480)))
        # Flow-arrow grid: 8 × 8 points strictly inside the workspace.
        xs = np.linspace(self.lo[0], self.hi[0], GRID + 2)[1:-1]
        ys = np.linspace(self.lo[1], self.hi[1], GRID + 2)[1:-1]
        gx, gy = np.meshgrid(xs, ys, indexing="ij")
        self._gx, self._gy = gx.ravel(), gy.ravel()
        self._gcol, self._grow = self._px(self._gx, self._gy)
        self._background = Image.new("RGB", (self.size, self.size), WATER)
        self._legend = self._draw_legend()

    # -- geometry ------------------------------------------------------------------------------

    def _px(self, x: Any, y: Any) -> tuple[Any, Any]:
        """(column, row) pixel coordinates (floats) of north x, east y."""
        s = self.size - 1
        col = (np.asarray(y) - self.lo[1]) / (self.hi[1] - self.lo[1]) * s
        row = (1.0 - (np.asarray(x) - self.lo[0]) / (self.hi[0] - self.lo[0])) * s
        return col, row

    def _color(self, i: int) -> RGB:
        return LEADER if i == 0 else LEARNED if i in self.learned else ANALYTIC

    # -- the legend (drawn once) ---------------------------------------------------------------

    def _draw_legend(self) -> Image.Image:
        n = self.world.num_vehicles
        entries: list[tuple[str, str, RGB]] = [("disc", "leader", LEADER)]
        if self.learned:
            entries.append(("disc", "learned follower", LEARNED))
        controllers = list(self.world.controllers)
        others = sorted({controllers[i] for i in range(1, n) if i not in self.learned})
        if others:
            names = ", ".join(CONTROLLER_NAMES.get(c, c) for c in others)
            entries.append(("disc", f"{names} follower", ANALYTIC))
        if n > 1:
            entries.append(("slot", "slot", SLOT))
        entries.append(("arrow", "current, 0.2 m/s", FLOW))
        line = round(16 * self.size / 480)
        pad = 6
        probe = ImageDraw.Draw(Image.new("RGB", (1, 1)))
        text_w = max(probe.textlength(label, font=self._font) for _, label, _ in entries)
        swatch = 24
        w = int(pad + swatch + 6 + text_w + pad)
        h = pad + line * len(entries) + pad // 2
        img = Image.new("RGB", (w, h), PANEL)
        draw = ImageDraw.Draw(img)
        draw.rectangle((0, 0, w - 1, h - 1), outline=(150, 160, 175))
        for k, (kind, label, color) in enumerate(entries):
            cy = pad + k * line + line / 2 - 1
            cx = pad + swatch / 2
            if kind == "disc":
                r = VEHICLE_RADIUS
                draw.ellipse((cx - r, cy - r, cx + r, cy + r), fill=color)
            elif kind == "slot":
                q = SLOT_HALF
                draw.rectangle((cx - q, cy - q, cx + q, cy + q), outline=color)
            else:
                half = 0.2 * PX_PER_MPS / 2
                _arrow(draw, cx - half, cy, cx + half, cy, color)
            draw.text((pad + swatch + 6, cy), label, fill=TEXT, font=self._font, anchor="lm")
        return img

    # -- frames ----------------------------------------------------------------------------------

    def reset(self) -> None:
        """Forget every trail (a new episode)."""
        self._trails.clear()
        self._last_time.clear()

    def _env_trails(self, env: int, t: float) -> list[deque[tuple[float, float]]]:
        trails = self._trails.get(env)
        if trails is None or t < self._last_time.get(env, -math.inf):
            trails = [deque(maxlen=self.trail) for _ in range(self.world.num_vehicles)]
            self._trails[env] = trails
        self._last_time[env] = t
        return trails

    def frame(self, state: dict[str, Any], env: int = 0) -> NDArray[np.uint8]:
        """A fresh (size, size, 3) uint8 frame of env ``env`` in ``state`` (a World state)."""
        pos = np.asarray(state["position"][env], dtype=np.float64)
        attitude = np.asarray(state["attitude"][env], dtype=np.float64)
        t = float(state["time"][env])
        depth = float(pos[min(self.learned, default=0)][2])
        img = self._background.copy()
        draw = ImageDraw.Draw(img)
        # The current at the learned follower's depth.
        n = self._gx.size
        u, v, _ = self.world.flow_velocity(self._gx, self._gy, np.full(n, depth), np.full(n, t),
                                           env=env)  # fmt: skip
        scale = PX_PER_MPS * (self.size - 1) / self.size
        for c, r, du, dv in zip(self._gcol.tolist(), self._grow.tolist(), (u * scale).tolist(),
                                (v * scale).tolist(), strict=True):  # fmt: skip
            _arrow(draw, c, r, c + dv, r - du, FLOW)
        # Trails, then the vehicles.
        trails = self._env_trails(env, t)
        cols, rows = self._px(pos[:, 0], pos[:, 1])
        for i in range(self.world.num_vehicles):
            trails[i].append((float(cols[i]), float(rows[i])))
            if len(trails[i]) > 1:
                draw.line(list(trails[i]), fill=self._color(i), width=1)
        rad = VEHICLE_RADIUS
        for i in range(self.world.num_vehicles):
            c, r = float(cols[i]), float(rows[i])
            color = self._color(i)
            draw.ellipse((c - rad, r - rad, c + rad, r + rad), fill=color)
            psi = float(attitude[i, 2])  # heading: north → up, east → right
            tip = (c + 2.0 * rad * math.sin(psi), r - 2.0 * rad * math.cos(psi))
            draw.line((c, r, *tip), fill=color, width=2)
        # Slots over the vehicles: a follower on its slot sits inside the square.
        refs = self.world.references()["eta"][env]
        scols, srows = self._px(refs[:, 0], refs[:, 1])
        q = SLOT_HALF
        for i in range(1, self.world.num_vehicles):
            c, r = float(scols[i]), float(srows[i])
            draw.rectangle((c - q, r - q, c + q, r + q), outline=SLOT)
        # Time and depth (top left), legend (bottom right).
        label = f"t = {t:.1f} s, current at z = {depth:.1f} m"
        box = draw.textbbox((6, 6), label, font=self._font)
        draw.rectangle((box[0] - 3, box[1] - 3, box[2] + 3, box[3] + 3), fill=PANEL)
        draw.text((6, 6), label, fill=TEXT, font=self._font)
        lw, lh = self._legend.size
        img.paste(self._legend, (self.size - lw - 6, self.size - lh - 6))
        return np.array(img, dtype=np.uint8)


class HumanWindow:
    """A matplotlib window showing frames (``render_mode="human"``). With a non-interactive
    backend (headless) it draws into an off-screen figure and shows nothing."""

    def __init__(self, title: str) -> None:
        self.title = title
        self._figure: Any = None
        self._image: Any = None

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


def require_reset(task: Any, owner: str) -> None:
    """Gymnasium's ``ResetNeeded`` unless the task has a state to draw (after a reset)."""
    if not task.state:
        raise ResetNeeded(f"{owner}.render() called before reset(): call reset() first")


def episode_state(env: Any) -> dict[str, Any]:
    """An env's ``__dict__`` for pickling and ``copy.deepcopy``: everything, the world (which
    pickles with its full state, the task's included) and the adapter's episode bookkeeping,
    so that a copy continues the episode exactly; the renderers and the window are left out
    (a copy's first frame starts new trails)."""
    state = dict(env.__dict__)
    for key in ("_renderer", "_window"):
        if key in state:
            state[key] = None
    if "_renderers" in state:
        state["_renderers"] = [None] * len(state["_renderers"])
    return state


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
        require_reset(self.task, type(self).__name__)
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

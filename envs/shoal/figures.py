"""Figures a reader compares with the paper (matplotlib, headless)."""

from __future__ import annotations

from pathlib import Path

import matplotlib

matplotlib.use("Agg")
import matplotlib.pyplot as plt
import numpy as np
from numpy.typing import NDArray

from shoal._core import World


def _grid(world: World, step: float) -> tuple[NDArray[np.float64], NDArray[np.float64]]:
    lo, hi = world.workspace
    xs = np.arange(lo[0] + step / 2, hi[0], step)
    ys = np.arange(lo[1] + step / 2, hi[1], step)
    return np.meshgrid(xs, ys, indexing="xy")


def _layer_depths(world: World, n: int = 3) -> list[float]:
    lo, hi = world.workspace
    return [lo[2] + (i + 0.5) * (hi[2] - lo[2]) / n for i in range(n)]


def flow_2d(world: World, path: Path, t: float = 0.0, step: float = 2.0) -> Path:
    """Paper Fig. 4a: the current of each depth layer as arrows over its speed."""
    gx, gy = _grid(world, step)
    depths = _layer_depths(world)
    fig, axes = plt.subplots(1, len(depths), figsize=(5 * len(depths), 4.6), sharey=True)
    vmax = 0.0
    fields = []
    for z in depths:
        u, v, _ = world.flow_velocity(
            gx.ravel(), gy.ravel(), np.full(gx.size, z), np.full(gx.size, t)
        )
        speed = np.hypot(u, v).reshape(gx.shape)
        vmax = max(vmax, float(speed.max()))
        fields.append((u.reshape(gx.shape), v.reshape(gx.shape), speed))
    for ax, z, (u, v, speed) in zip(axes, depths, fields, strict=True):
        im = ax.pcolormesh(gy, gx, speed, shading="auto", cmap="viridis", vmin=0, vmax=vmax)
        # Plot with east (y) to the right and north (x) up, arrows as (east, north).
        ax.quiver(gy, gx, v, u, color="white", scale=vmax * 25, width=0.003)
        ax.set_title(f"depth {z:.1f} m (max {speed.max():.2f} m/s)")
        ax.set_xlabel("y east (m)")
        ax.set_aspect("equal")
    axes[0].set_ylabel("x north (m)")
    fig.colorbar(im, ax=axes, label="current speed (m/s)", shrink=0.85)
    fig.suptitle(f"Layered meandering-jet flow at t = {t:.0f} s (paper Fig. 4a)")
    fig.savefig(path, dpi=110)
    plt.close(fig)
    return path


def flow_3d(world: World, path: Path, t: float = 0.0, step: float = 8.0) -> Path:
    """Paper Fig. 4b: the layered current in the 3-D workspace."""
    gx, gy = _grid(world, step)
    fig = plt.figure(figsize=(7, 6))
    ax = fig.add_subplot(projection="3d")
    colors = ["tab:blue", "tab:orange", "tab:green"]
    for z, c in zip(_layer_depths(world), colors, strict=True):
        u, v, _ = world.flow_velocity(
            gx.ravel(), gy.ravel(), np.full(gx.size, z), np.full(gx.size, t)
        )
        ax.quiver(
            gx.ravel(), gy.ravel(), np.full(gx.size, z), u, v, np.zeros_like(u),
            length=12.0, color=c, label=f"z = {z:.1f} m", linewidth=0.8,
        )  # fmt: skip
    lo, hi = world.workspace
    ax.set_xlim(lo[0], hi[0])
    ax.set_ylim(lo[1], hi[1])
    ax.set_zlim(hi[2], lo[2])  # depth grows downwards
    ax.set_xlabel("x north (m)")
    ax.set_ylabel("y east (m)")
    ax.set_zlabel("depth z (m)")
    ax.legend(loc="upper left")
    ax.set_title("3-D layered flow (paper Fig. 4b); arrow length ∝ speed")
    fig.savefig(path, dpi=110)
    plt.close(fig)
    return path


def trajectories(world: World, positions: NDArray[np.float64], path: Path, title: str) -> Path:
    """Tracks of every vehicle (positions: steps × vehicles × 3) in 3-D and from above."""
    fig = plt.figure(figsize=(12, 5))
    ax3 = fig.add_subplot(1, 2, 1, projection="3d")
    ax2 = fig.add_subplot(1, 2, 2)
    gx, gy = _grid(world, 4.0)
    z0 = float(positions[0, 0, 2])
    u, v, _ = world.flow_velocity(gx.ravel(), gy.ravel(), np.full(gx.size, z0), np.zeros(gx.size))
    ax2.quiver(gy, gx, v.reshape(gx.shape), u.reshape(gx.shape), color="0.7", width=0.002)
    for i, name in enumerate(world.vehicle_names):
        p = positions[:, i]
        ax3.plot(p[:, 0], p[:, 1], p[:, 2], label=name)
        ax2.plot(p[:, 1], p[:, 0], label=name)
        ax2.plot(p[0, 1], p[0, 0], "o", color=ax2.lines[-1].get_color())
    ax3.invert_zaxis()
    ax3.set_xlabel("x north (m)")
    ax3.set_ylabel("y east (m)")
    ax3.set_zlabel("depth (m)")
    ax2.set_xlabel("y east (m)")
    ax2.set_ylabel("x north (m)")
    ax2.set_aspect("equal")
    ax2.legend()
    fig.suptitle(title)
    fig.savefig(path, dpi=110)
    plt.close(fig)
    return path

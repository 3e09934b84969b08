"""Figures a reader compares with the paper (matplotlib, headless)."""

from __future__ import annotations

from pathlib import Path

import matplotlib

matplotlib.use("Agg")
import matplotlib.pyplot as plt
import numpy as np
from matplotlib.ticker import MaxNLocator
from numpy.typing import NDArray

from shoal._core import World
from shoal.episode import Recording


def _grid(world: World, step: float) -> tuple[NDArray[np.float64], NDArray[np.float64]]:
    lo, hi = world.workspace
    xs = np.arange(lo[0] + step / 2, hi[0], step)
    ys = np.arange(lo[1] + step / 2, hi[1], step)
    return np.meshgrid(xs, ys, indexing="xy")


def _layer_depths(world: World, n: int = 3) -> list[float]:
    lo, hi = world.workspace
    return [lo[2] + (i + 0.5) * (hi[2] - lo[2]) / n for i in range(n)]


def flow_2d(
    world: World,
    path: Path,
    t: float = 0.0,
    step: float = 2.0,
    title: str = "Layered meandering-jet flow",
) -> Path:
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
        # The paper's Fig. 4 layout: x to the right, y up, so the jet (eq. 8 runs along x) lies
        # east–west on the page as the paper describes it (docs/model.md: axes).
        im = ax.pcolormesh(gx, gy, speed, shading="auto", cmap="viridis", vmin=0, vmax=vmax)
        ax.quiver(gx, gy, u, v, color="white", scale=max(vmax, 1e-6) * 25, width=0.003)
        ax.set_title(f"depth {z:.1f} m (max {speed.max():.2f} m/s)")
        ax.set_xlabel("x (m)")
        ax.set_aspect("equal")
    axes[0].set_ylabel("y (m)")
    fig.colorbar(im, ax=axes, label="current speed (m/s)", shrink=0.85)
    fig.suptitle(f"{title} at t = {t:.0f} s (paper Fig. 4a)")
    fig.savefig(path, dpi=110)
    plt.close(fig)
    return path


def flow_field(
    world: World,
    path: Path,
    times: tuple[float, ...] | None = None,
    depths: tuple[float, ...] | None = None,
    step: float = 4.0,
    env: int = 0,
) -> Path:
    """A gridded current as env ``env`` flies it: arrows over speed at three depths (columns)
    and three times of the episode (rows), on one colour scale."""
    lo, hi = world.workspace
    if times is None:
        times = (0.0, world.duration / 2, world.duration)
    if depths is None:
        depths = (lo[2], (lo[2] + hi[2]) / 2, hi[2])
    gx, gy = _grid(world, step)
    fields = {}
    for t in times:
        for z in depths:
            u, v, w = world.flow_velocity(
                gx.ravel(), gy.ravel(), np.full(gx.size, z), np.full(gx.size, t), env=env
            )
            fields[t, z] = (u.reshape(gx.shape), v.reshape(gx.shape), w.reshape(gx.shape))
    vmax = max(float(np.hypot(u, v).max()) for u, v, _ in fields.values())
    fig, axes = plt.subplots(
        len(times), len(depths), figsize=(4.2 * len(depths), 3.9 * len(times)), squeeze=False
    )
    im = None
    for i, t in enumerate(times):
        for j, z in enumerate(depths):
            u, v, w = fields[t, z]
            ax = axes[i, j]
            speed = np.hypot(u, v)
            im = ax.pcolormesh(gy, gx, speed, shading="auto", cmap="viridis", vmin=0, vmax=vmax)
            ax.quiver(gy, gx, v, u, color="white", scale=max(vmax, 1e-6) * 14, width=0.004)
            ax.set_title(
                f"t = {t:.0f} s, depth {z:.1f} m\nmax {speed.max():.2f} m/s, "
                f"|w| ≤ {np.abs(w).max() * 1000:.1f} mm/s",
                fontsize=9,
            )
            ax.set_aspect("equal")
            if i == len(times) - 1:
                ax.set_xlabel("y east (m)")
            if j == 0:
                ax.set_ylabel("x north (m)")
    assert im is not None
    fig.colorbar(im, ax=axes, label="horizontal current speed (m/s)", shrink=0.8)
    fig.suptitle(f"Gridded current flown by env {env} (its window of the field)")
    fig.savefig(path, dpi=100)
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


LEFT = 1  # vehicle index of the left follower (follower_0)
AXIS_NAMES = ("x", "y", "z")


def formation_3d(world: World, rec: Recording, path: Path, every: float = 15.0) -> Path:
    """Paper Fig. 7: the formation's 3-D trajectory, with the triangle drawn every `every` s."""
    fig = plt.figure(figsize=(8, 6.5))
    ax = fig.add_subplot(projection="3d")
    p = rec.position
    for i, name in enumerate(world.vehicle_names):
        ax.plot(p[:, i, 0], p[:, i, 1], p[:, i, 2], label=name, linewidth=1.2)
    ref = rec.reference[:, 0, :3]
    ax.plot(ref[:, 0], ref[:, 1], ref[:, 2], "k--", linewidth=0.7, label="leader path")
    step = max(1, round(every / max(rec.time[1] - rec.time[0], 1e-9)))
    for k in range(0, len(rec.time), step):
        tri = np.vstack([p[k], p[k, :1]])
        ax.plot(tri[:, 0], tri[:, 1], tri[:, 2], color="0.4", linewidth=0.6)
    ax.invert_zaxis()
    ax.set_xlabel("x north (m)")
    ax.set_ylabel("y east (m)")
    ax.set_zlabel("depth (m)")
    ax.legend(loc="upper left")
    ax.set_title("Formation tracking a helix in the layered flow (paper Fig. 7)")
    fig.savefig(path, dpi=110)
    plt.close(fig)
    return path


def control_inputs(rec: Recording, path: Path, limit: float | None = None) -> Path:
    """Paper Fig. 8–10: u1 (super-twisting) and u2 (adaptive) per axis, left follower.

    ``limit`` (N, e.g. the thrust cap) bounds the y axes: a start-up transient beyond what the
    actuators can give is clipped at the frame instead of flattening the rest."""
    fig, axes = plt.subplots(3, 1, figsize=(9, 7.5), sharex=True)
    t = rec.time[1:]
    for i, ax in enumerate(axes):
        u1, u2 = rec.u1[1:, LEFT, i], rec.u2[1:, LEFT, i]
        ax.plot(t, u1, label="u1 = −λ|σ|^ρ sign σ", linewidth=0.9)
        ax.plot(t, u2, label="u2 = f̃ − Kσ", linewidth=0.9)
        ax.set_ylabel(f"{AXIS_NAMES[i]} (N)")
        ax.grid(alpha=0.3)
        if limit is not None:
            peak = float(max(np.abs(u1).max(), np.abs(u2).max(), 1e-3))
            top = min(limit, 1.1 * peak)
            ax.set_ylim(-top, top)
    axes[0].legend(loc="upper right")
    axes[-1].set_xlabel("time (s)")
    fig.suptitle("Controller inputs of the left follower, x / y / z (paper Fig. 8–10)")
    fig.savefig(path, dpi=110)
    plt.close(fig)
    return path


def phase_portraits(rec: Recording, path: Path) -> Path:
    """Paper Fig. 11: phase trajectories e vs ė per axis, left follower."""
    e = rec.position_error[:, LEFT]
    de = rec.velocity_error[:, LEFT]
    fig, axes = plt.subplots(1, 3, figsize=(13, 4.2))
    for i, ax in enumerate(axes):
        ax.plot(e[:, i], de[:, i], linewidth=0.8)
        ax.plot(e[0, i], de[0, i], "o", label="start")
        ax.plot(0, 0, "k+", markersize=12)
        ax.set_xlabel(f"e_{AXIS_NAMES[i]} (m)")
        ax.set_ylabel(f"ė_{AXIS_NAMES[i]} (m/s)")
        ax.grid(alpha=0.3)
        # Few ticks, with a shared power of ten: millimetre errors keep readable labels.
        for axis in (ax.xaxis, ax.yaxis):
            axis.set_major_locator(MaxNLocator(5))
        ax.ticklabel_format(style="sci", scilimits=(-2, 2), useMathText=True)
    axes[0].legend()
    fig.suptitle("Phase trajectories of the left follower (paper Fig. 11)")
    fig.tight_layout()
    fig.savefig(path, dpi=110)
    plt.close(fig)
    return path


def tracking_errors(
    proposed: Recording, traditional: Recording, path: Path, after: float = 11.0
) -> Path:
    """Paper Fig. 12: position and velocity errors, adaptive vs traditional SMC, left follower,
    over the window after convergence (t ≥ ``after``, the paper's 11 s), where the comparison
    is made; the start-up, metres where the window holds centimetres, is left out of the axes
    (the full run is in phase_portraits.png)."""
    fig, axes = plt.subplots(3, 2, figsize=(12, 8), sharex=True)
    peaks = np.zeros((3, 2))
    for rec, label in ((traditional, "traditional SMC"), (proposed, "adaptive super-twisting SMC")):
        e, de = rec.position_error[:, LEFT], rec.velocity_error[:, LEFT]
        window = rec.time >= after
        for i in range(3):
            for j, series in enumerate((e[:, i], de[:, i])):
                axes[i, j].plot(rec.time[window], series[window], label=label, linewidth=0.9)
                peaks[i, j] = max(peaks[i, j], float(np.abs(series[window]).max(initial=0.0)))
    for i in range(3):
        axes[i, 0].set_ylabel(f"e_{AXIS_NAMES[i]} (m)")
        axes[i, 1].set_ylabel(f"ė_{AXIS_NAMES[i]} (m/s)")
        for j in range(2):
            axes[i, j].grid(alpha=0.3)
            top = 1.1 * max(peaks[i, j], 1e-4)
            axes[i, j].set_ylim(-top, top)
    axes[0, 0].legend()
    axes[-1, 0].set_xlabel("time (s)")
    axes[-1, 1].set_xlabel("time (s)")
    fig.suptitle(
        f"Tracking errors of the left follower after convergence (t ≥ {after:g} s): "
        "proposed vs traditional (paper Fig. 12)"
    )
    fig.tight_layout()
    fig.savefig(path, dpi=110)
    plt.close(fig)
    return path


def mpc_comparison(smc: Recording, mpc: Recording, path: Path, mode: str = "thrusters") -> Path:
    """Commands of the left follower with the adaptive SMC alone and inside the MPC shell."""
    fig, axes = plt.subplots(3, 1, figsize=(9, 7.5), sharex=True)
    for rec, label in ((smc, "adaptive SMC"), (mpc, "adaptive SMC + MPC")):
        for i, ax in enumerate(axes):
            ax.plot(rec.time[1:], rec.command[1:, LEFT, i], label=label, linewidth=0.8)
    names = ("X", "Y", "Z") if mode == "wrench" else ("u_Th1", "u_Th2", "u_Th3")
    for i, ax in enumerate(axes):
        ax.set_ylabel(f"{names[i]} command (N)")
        ax.grid(alpha=0.3)
    axes[0].legend(loc="upper right")
    axes[-1].set_xlabel("time (s)")
    what = "surge/sway/heave" if mode == "wrench" else "thruster"
    fig.suptitle(f"Left follower's {what} commands: SMC alone vs MPC shell")
    fig.savefig(path, dpi=110)
    plt.close(fig)
    return path


RUN_LABELS = {
    "adaptive_smc": "adaptive SMC",
    "adaptive_smc_mpc": "adaptive SMC + MPC",
    "traditional_smc": "traditional SMC",
}


def ablation(recordings: dict[tuple[str, str], Recording], result: dict, path: Path) -> Path:
    """What the water costs: the left follower's slot distance over time with and without flow
    and disturbance (seed 0), and the Table-2 RMSE per axis with 95 % CIs over the seeds."""
    fig, (ax_t, ax_b) = plt.subplots(1, 2, figsize=(14, 4.8), gridspec_kw={"width_ratios": [3, 2]})
    runs = list(result["runs"])
    colors = dict(zip(runs, ("tab:blue", "tab:green", "tab:red"), strict=False))
    for run in runs:
        for condition, style in (("water", "-"), ("still_water", "--")):
            rec = recordings[(run, condition)]
            d = np.linalg.norm(rec.position_error[:, LEFT], axis=1)
            label = f"{RUN_LABELS.get(run, run)}, {condition.replace('_', ' ')}"
            ax_t.semilogy(rec.time, np.maximum(d, 1e-5), style, color=colors[run], label=label,
                          linewidth=0.8)  # fmt: skip
    ax_t.set_xlabel("time (s)")
    ax_t.set_ylabel("left follower's slot distance ‖e‖ (m)")
    ax_t.grid(alpha=0.3, which="both")
    ax_t.legend(fontsize=7, ncol=2)
    ax_t.set_title(f"Seed {result['seed']}: the scenario (solid) and still water (dashed)")
    width = 0.8 / (2 * len(runs))
    x = np.arange(3)
    for j, run in enumerate(runs):
        for c, condition in enumerate(("water", "still_water")):
            st = result["runs"][run][condition]["seed_statistics"]["left_follower"]
            means = [st["position_error"][a]["rmse"]["mean"] for a in AXIS_NAMES]
            cis = [st["position_error"][a]["rmse"]["ci95"] for a in AXIS_NAMES]
            pos = x + (2 * j + c - len(runs) + 0.5) * width
            label = f"{RUN_LABELS.get(run, run)}, {condition.replace('_', ' ')}"
            alpha = 1.0 if condition == "water" else 0.45
            ax_b.bar(pos, means, width, yerr=cis, capsize=2, color=colors[run], alpha=alpha,
                     label=label)  # fmt: skip
    paper = [result["paper_table2_left_follower"][a]["position_rmse"] for a in AXIS_NAMES]
    ax_b.scatter(x, paper, marker="_", s=600, color="k", zorder=3, label="paper (Table 2)")
    ax_b.set_xticks(x, [f"{a}" for a in AXIS_NAMES])
    ax_b.set_ylabel("position RMSE from t = 0 (m)")
    n = len(result["seeds"])
    ax_b.set_title(f"Table-2 RMSE, mean ± 95 % CI over {n} seeds")
    ax_b.legend(fontsize=7)
    ax_b.grid(alpha=0.3, axis="y")
    fig.tight_layout()
    fig.savefig(path, dpi=110)
    plt.close(fig)
    return path

"""The ``shoal`` command line.

``shoal run [SCENARIO] --out DIR`` runs a scenario end to end and writes ``results.json`` and
figures. Until the controller lands it flies every vehicle open loop at the LAUV trim command
(8.34 N of surge force, about 1.43 m/s) through the scenario's flow and disturbance, and
reports how far the water carried each one.
"""

from __future__ import annotations

import argparse
import json
import sys
import time
from pathlib import Path

import numpy as np
import tomllib
from tqdm import tqdm

from shoal import ScenarioError, World, __version__, figures

TRIM_SURGE_FORCE = 8.34  # N: the LAUV's 1.43 m/s trim (da Silva et al., 2007)


def open_loop_command(world: World) -> np.ndarray:
    """The constant command that gives TRIM_SURGE_FORCE of surge force, per vehicle."""
    cmd = np.zeros((world.num_envs, world.num_vehicles, world.action_dim))
    if world.actuation_mode == "wrench":
        cmd[..., 0] = TRIM_SURGE_FORCE
    else:
        act = tomllib.loads(world.scenario_toml)["actuation"]
        gain = act["k1"] * act["l1"] + act["k2"] * act["l2"]
        # Equal thrust on both horizontal thrusters (yaw moment K1 L1 r1 − K2 L2 r2 cancels
        # when the two sides are symmetric).
        cmd[..., 0] = cmd[..., 1] = TRIM_SURGE_FORCE / gain
    return cmd


def flow_summary(world: World, duration: float) -> dict[str, object]:
    """Speed statistics of the flow on the 1 m grid of each layer, at t = 0 and t = duration."""
    lo, hi = world.workspace
    xs = np.arange(lo[0] + 0.5, hi[0], 1.0)
    ys = np.arange(lo[1] + 0.5, hi[1], 1.0)
    gx, gy = np.meshgrid(xs, ys)
    layers = []
    for i in range(3):
        z = lo[2] + (i + 0.5) * (hi[2] - lo[2]) / 3
        speeds = []
        for t in (0.0, duration):
            u, v, w = world.flow_velocity(
                gx.ravel(), gy.ravel(), np.full(gx.size, z), np.full(gx.size, t)
            )
            speeds.append(np.sqrt(u * u + v * v + w * w))
        s = np.concatenate(speeds)
        layers.append({"depth_m": z, "max_speed": float(s.max()), "mean_speed": float(s.mean())})
    return {"layers": layers}


def run(scenario: str, out: Path, seed: int, duration: float | None) -> dict[str, object]:
    world = World(scenario, 1)
    state = world.reset(seed=seed)
    duration = world.duration if duration is None else duration
    n_steps = round(duration / world.control_dt)
    cmd = open_loop_command(world)
    positions = np.empty((n_steps + 1, world.num_vehicles, 3))
    speeds = np.empty((n_steps, world.num_vehicles))
    positions[0] = state["position"][0]
    t0 = time.perf_counter()
    for k in tqdm(range(n_steps), desc=f"{world.scenario_name} open loop", unit="step",
                  disable=not sys.stderr.isatty()):  # fmt: skip
        state = world.step(cmd)
        positions[k + 1] = state["position"][0]
        speeds[k] = np.linalg.norm(state["body_velocity"][0, :, :3], axis=1)
        if state["status"][0] != 0:
            positions = positions[: k + 2]
            speeds = speeds[: k + 1]
            break
    wall = time.perf_counter() - t0
    vehicles = {}
    for i, name in enumerate(world.vehicle_names):
        p = positions[:, i]
        disp = p[-1] - p[0]
        vehicles[name] = {
            "start": p[0].tolist(),
            "end": p[-1].tolist(),
            "path_length_m": float(np.linalg.norm(np.diff(p, axis=0), axis=1).sum()),
            "lateral_drift_m": float(disp[1]),
            "depth_change_m": float(disp[2]),
            "mean_speed_mps": float(speeds[:, i].mean()) if len(speeds) else 0.0,
            "final_speed_mps": float(speeds[-1, i]) if len(speeds) else 0.0,
        }
    result: dict[str, object] = {
        "shoal_version": __version__,
        "scenario": world.scenario_name,
        "mode": "open_loop",
        "seed": seed,
        "duration_s": float(state["time"][0]),
        "status": int(state["status"][0]),
        "command": cmd[0].tolist(),
        "wall_time_s": wall,
        "flow": flow_summary(world, duration),
        "vehicles": vehicles,
    }
    out.mkdir(parents=True, exist_ok=True)
    (out / "results.json").write_text(json.dumps(result, indent=2) + "\n")
    figures.flow_2d(world, out / "flow_2d.png")
    figures.flow_3d(world, out / "flow_3d.png")
    figures.trajectories(
        world, positions, out / "open_loop_trajectories.png",
        f"{world.scenario_name}: open loop at {TRIM_SURGE_FORCE} N surge, seed {seed}",
    )  # fmt: skip
    return result


def print_summary(result: dict[str, object], out: Path) -> None:
    print(f"scenario {result['scenario']!r}, open loop, seed {result['seed']}, "
          f"{result['duration_s']:.1f} s simulated in {result['wall_time_s']:.2f} s")  # fmt: skip
    print("flow (1 m grid, t = 0 and end):")
    for layer in result["flow"]["layers"]:  # type: ignore[index]
        print(f"  depth {layer['depth_m']:5.2f} m   max {layer['max_speed']:.3f} m/s   "
              f"mean {layer['mean_speed']:.3f} m/s")  # fmt: skip
    print(f"{'vehicle':<12}{'path m':>9}{'mean m/s':>10}{'drift y m':>11}{'Δdepth m':>10}")
    for name, v in result["vehicles"].items():  # type: ignore[attr-defined]
        print(f"{name:<12}{v['path_length_m']:9.1f}{v['mean_speed_mps']:10.3f}"
              f"{v['lateral_drift_m']:11.2f}{v['depth_change_m']:10.2f}")  # fmt: skip
    print(f"wrote {out / 'results.json'} and figures in {out}/")


def main(argv: list[str] | None = None) -> int:
    parser = argparse.ArgumentParser(prog="shoal", description=__doc__.splitlines()[0])
    sub = parser.add_subparsers(dest="command", required=True)
    p_run = sub.add_parser("run", help="run a scenario end to end and write results + figures")
    p_run.add_argument("scenario", nargs="?", default="paper", help="preset name or TOML path")
    p_run.add_argument("--out", type=Path, default=Path("out/paper"), help="output folder")
    p_run.add_argument("--seed", type=int, default=0)
    p_run.add_argument("--duration", type=float, default=None, help="seconds (default: file)")
    args = parser.parse_args(argv)
    if args.command == "run":
        try:
            result = run(args.scenario, args.out, args.seed, args.duration)
        except ScenarioError as e:
            print(f"shoal: {e}", file=sys.stderr)
            return 2
        print_summary(result, args.out)
    return 0

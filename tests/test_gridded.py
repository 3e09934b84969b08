"""Gridded currents (`[flow] kind = "gridded"`): CF NetCDF files read with xarray, interpolated
in the core. The fields written here are linear in every coordinate, so linear interpolation
must reproduce them exactly (to the float32 the nodes are stored in)."""

from __future__ import annotations

import os
import pickle
import shutil
import sys
from pathlib import Path

import numpy as np
import pytest
import shoal
import xarray as xr
from shoal.currents import EARTH_RADIUS, write_field

ROOT = Path(__file__).resolve().parents[1]
TIME = np.arange(0.0, 181.0, 15.0)
DEPTH = np.array([0.0, 2.0, 5.0, 9.0, 14.0, 25.0])  # uneven, like an ocean model's levels
NORTH = np.arange(-20.0, 111.0, 10.0)
EAST = np.arange(-30.0, 121.0, 15.0)


def linear(t, z, n, e):
    """A field linear in every coordinate: (north, east, down) m/s."""
    return (
        0.1 + 0.001 * n - 0.002 * e + 0.0005 * t + 0.001 * z,
        -0.2 - 0.001 * n + 0.003 * z - 0.0002 * t + 0.0005 * e,
        0.01 - 0.0004 * z + 0.00001 * t,
    )


def field(time=TIME, depth=DEPTH, north=NORTH, east=EAST):
    t, z, n, e = np.meshgrid(time, depth, north, east, indexing="ij")
    return np.stack(linear(t, z, n, e), axis=-1)


def scenario(tmp: Path, flow: str, name: str = "s.toml", base: str = "paper") -> Path:
    p = tmp / name
    p.write_text(f'base = "{base}"\n[flow]\nkind = "gridded"\n{flow}')
    return p


def random_points(rng, n=200, t_max=120.0):
    return (
        rng.uniform(0, 80, n),
        rng.uniform(0, 80, n),
        rng.uniform(0, 20, n),
        rng.uniform(0, t_max, n),
    )


@pytest.mark.parametrize("fmt", ["NETCDF4", "NETCDF3_CLASSIC"])
@pytest.mark.parametrize("geographic", [False, True])
def test_a_linear_field_is_reproduced_on_ned_axes(tmp_path, fmt, geographic) -> None:
    origin = (43.1, 5.9) if geographic else None
    write_field(
        tmp_path / "f.nc", time=TIME, depth=DEPTH, north=NORTH, east=EAST,
        velocity=field(), origin=origin, format=fmt,
    )  # fmt: skip
    with xr.open_dataset(tmp_path / "f.nc") as ds:  # the file is CF: eastward is `uo`
        assert ds["uo"].attrs["standard_name"] == "eastward_sea_water_velocity"
        assert ("latitude" in ds.coords) == geographic
    extra = f"origin = [{origin[0]}, {origin[1]}]\n" if origin else ""
    world = shoal.World(scenario(tmp_path, f'path = "f.nc"\n{extra}'), 1)
    x, y, z, t = random_points(np.random.default_rng(1))
    u, v, w = world.flow_velocity(x, y, z, t)
    want = linear(t, z, x, y)
    # float32 nodes: relative error ~6e-8 of values below 0.5 m/s; the projection round trip
    # (degrees written, metres read back) adds ~1e-9 m.
    for got, exp in zip((u, v, w), want, strict=True):
        np.testing.assert_allclose(got, exp, rtol=0, atol=1e-7)


def test_time_interpolation_between_records(tmp_path) -> None:
    time = np.array([0.0, 100.0, 200.0])
    vel = np.zeros((3, 1, 2, 2, 3))
    vel[0, ..., 1] = 0.2
    vel[1, ..., 1] = 0.6
    vel[2, ..., 1] = -0.4
    write_field(
        tmp_path / "f.nc", time=time, depth=[0.0], north=[-10.0, 90.0], east=[-10.0, 90.0],
        velocity=vel,
    )  # fmt: skip
    world = shoal.World(scenario(tmp_path, 'path = "f.nc"\n'), 1)
    t = np.array([0.0, 25.0, 50.0, 100.0, 150.0, 175.0])
    ones = np.ones_like(t)
    _, v, _ = world.flow_velocity(40 * ones, 40 * ones, 7 * ones, t)
    np.testing.assert_allclose(v, [0.2, 0.3, 0.4, 0.6, 0.1, -0.15], atol=1e-7)


def test_start_time_as_seconds_and_as_a_date(tmp_path) -> None:
    write_field(
        tmp_path / "f.nc", time=TIME, depth=DEPTH, north=NORTH, east=EAST, velocity=field(),
        start="2024-03-01T06:00:00",
    )  # fmt: skip
    x, y, z, t = random_points(np.random.default_rng(2), 50, t_max=100.0)
    for start in ("30.0", '"2024-03-01T06:00:30"'):
        world = shoal.World(
            scenario(tmp_path, f'path = "f.nc"\nstart_time = {start}\n[time]\nduration = 100.0\n'),
            1,
        )
        u, _, _ = world.flow_velocity(x, y, z, t)
        np.testing.assert_allclose(u, linear(t + 30.0, z, x, y)[0], atol=1e-7)


def test_positive_up_depth_and_decreasing_latitude_are_converted(tmp_path) -> None:
    """A file with z positive up and latitude running north to south (as some products
    write them) reads as the same field."""
    origin = (43.1, 5.9)
    write_field(
        tmp_path / "f.nc", time=TIME, depth=DEPTH, north=NORTH, east=EAST, velocity=field(),
        origin=origin,
    )  # fmt: skip
    with xr.open_dataset(tmp_path / "f.nc") as ds:
        flipped = ds.isel(latitude=slice(None, None, -1)).load()
    flipped = flipped.assign_coords(depth=-flipped["depth"])
    flipped["depth"].attrs.update(positive="up", standard_name="depth", units="m", axis="Z")
    flipped.to_netcdf(tmp_path / "g.nc")
    world = shoal.World(
        scenario(tmp_path, f'path = "g.nc"\norigin = [{origin[0]}, {origin[1]}]\n'), 1
    )
    x, y, z, t = random_points(np.random.default_rng(3))
    u, v, w = world.flow_velocity(x, y, z, t)
    for got, exp in zip((u, v, w), linear(t, z, x, y), strict=True):
        np.testing.assert_allclose(got, exp, atol=1e-7)


def test_common_names_and_an_explicit_mapping(tmp_path) -> None:
    """HYCOM's water_u/water_v without standard names are found by name; other names need
    [flow.variables], and a mapping to a missing variable is refused naming it."""
    write_field(tmp_path / "f.nc", time=TIME, depth=DEPTH, north=NORTH, east=EAST, velocity=field())
    with xr.open_dataset(tmp_path / "f.nc") as ds:
        ds = ds.load()
    for v in ("uo", "vo", "wo"):
        ds[v].attrs.pop("standard_name")
    ds.rename({"uo": "water_u", "vo": "water_v"}).drop_vars("wo").to_netcdf(tmp_path / "h.nc")
    ds.rename({"uo": "east_vel", "vo": "north_vel", "wo": "w_vel"}).to_netcdf(tmp_path / "m.nc")
    x, y, z, t = random_points(np.random.default_rng(4))
    world = shoal.World(scenario(tmp_path, 'path = "h.nc"\n'), 1)
    u, v, w = world.flow_velocity(x, y, z, t)
    np.testing.assert_allclose(u, linear(t, z, x, y)[0], atol=1e-7)
    np.testing.assert_array_equal(w, 0.0)  # no vertical velocity in the file
    with pytest.raises(shoal.ScenarioError, match=r"m\.nc: no eastward velocity.*east_vel"):
        shoal.World(scenario(tmp_path, 'path = "m.nc"\n'), 1)
    mapped = 'path = "m.nc"\n[flow.variables]\neast = "east_vel"\nnorth = "north_vel"\n'
    world = shoal.World(scenario(tmp_path, mapped + 'up = "w_vel"\n'), 1)
    u, v, w = world.flow_velocity(x, y, z, t)
    np.testing.assert_allclose(w, linear(t, z, x, y)[2], atol=1e-7)
    with pytest.raises(shoal.ScenarioError, match=r"variable 'nope' \(flow.variables.up\)"):
        shoal.World(scenario(tmp_path, mapped + 'up = "nope"\n'), 1)


def test_missing_values_are_refused_or_still_water_by_policy(tmp_path) -> None:
    vel = field()
    vel[:, 3:, 5, 5, :] = np.nan  # "below the sea floor" at one column
    write_field(tmp_path / "f.nc", time=TIME, depth=DEPTH, north=NORTH, east=EAST, velocity=vel)
    with xr.open_dataset(tmp_path / "f.nc", mask_and_scale=False) as ds:
        assert float(ds["uo"][0, 5, 5, 5]) == -999.0  # stored as the _FillValue
    with pytest.raises(
        shoal.ScenarioError, match=r"f\.nc: the northward velocity has \d+ missing values"
    ):
        shoal.World(scenario(tmp_path, 'path = "f.nc"\n'), 1)
    world = shoal.World(scenario(tmp_path, 'path = "f.nc"\nland = "zero"\n'), 1)
    n, e = NORTH[5], EAST[5]
    u, v, w = world.flow_velocity(
        np.array([n, n, 0.0]), np.array([e, e, 0.0]), np.array([14.0, 2.0, 14.0]), np.zeros(3)
    )
    assert u[0] == 0.0 and v[0] == 0.0 and w[0] == 0.0
    assert np.isfinite(u).all() and u[1] != 0.0 and u[2] != 0.0
    assert "missing values set to 0" in world.flow_fields[0]["description"]


@pytest.mark.parametrize(
    ("north", "duration", "match"),
    [
        (np.arange(10.0, 111.0, 10.0), 120.0, r"f\.nc: the field covers 10–110 m along north"),
        (NORTH, 300.0, r"covers 0–180 s along time, but .* need 0–300 s"),
    ],
)
def test_a_grid_that_misses_the_workspace_or_the_episode(tmp_path, north, duration, match) -> None:
    write_field(
        tmp_path / "f.nc", time=TIME, depth=DEPTH, north=north, east=EAST,
        velocity=field(north=north),
    )  # fmt: skip
    with pytest.raises(shoal.ScenarioError, match=match):
        shoal.World(scenario(tmp_path, f'path = "f.nc"\n[time]\nduration = {duration}\n'), 1)


def test_random_offsets_must_stay_inside_the_grid(tmp_path) -> None:
    write_field(tmp_path / "f.nc", time=TIME, depth=DEPTH, north=NORTH, east=EAST, velocity=field())
    with pytest.raises(shoal.ScenarioError, match=r"covers -20–110 m along north, but .* -25–105"):
        shoal.World(scenario(tmp_path, 'path = "f.nc"\nrandom_offset = [25.0, 0.0]\n'), 1)


def test_bad_files_and_keys_get_clear_errors(tmp_path) -> None:
    write_field(tmp_path / "f.nc", time=TIME, depth=DEPTH, north=NORTH, east=EAST, velocity=field())
    (tmp_path / "junk.nc").write_bytes(b"not a netcdf file at all")
    cases = {
        'path = "absent.nc"\n': r"flow.files\[0\].*no field file \"absent.nc\"",
        'path = "junk.nc"\n': r"junk\.nc: not a NetCDF file",
        "": "needs `path",
        'path = "f.nc"\nfiles = ["f.nc"]\n': "either `path` or `files`",
        'path = "f.nc"\nrandom_start = -1.0\n': "flow.random_start",
        'path = "f.nc"\nsplit = "test"\n': "held-out `test_files`",
        'files = ["f.nc"]\ntest_files = ["f.nc"]\n': "is the same file as the training file",
        'path = "f.nc"\nspeed = 1.0\n': r"in \[flow\]: an unknown field, expected one of `path`",
        'path = "f.nc"\nland = "ice"\n': r"in \[flow\].*: an unknown variant, expected .*`error`",
        'path = "f.nc"\nstart_time = "yesterday"\n': "not an ISO 8601 date",
        'path = "f.nc"\norigin = [5.0, 5.0]\n': None,  # metric files take an origin in m
    }
    for flow, match in cases.items():
        if match is None:
            shoal.World(scenario(tmp_path, flow), 1)
            continue
        with pytest.raises(shoal.ScenarioError, match=match):
            shoal.World(scenario(tmp_path, flow), 1)


def test_a_geographic_file_needs_an_origin(tmp_path) -> None:
    write_field(
        tmp_path / "f.nc", time=TIME, depth=DEPTH, north=NORTH, east=EAST, velocity=field(),
        origin=(10.0, 20.0),
    )  # fmt: skip
    with pytest.raises(shoal.ScenarioError, match=r"flow.origin: .*f\.nc has latitude"):
        shoal.World(scenario(tmp_path, 'path = "f.nc"\n'), 1)


def test_roms_native_grids_are_refused_with_the_reason(tmp_path) -> None:
    ds = xr.Dataset(
        {
            "u": (("ocean_time", "s_rho", "eta_u", "xi_u"), np.zeros((2, 3, 4, 5))),
            "v": (("ocean_time", "s_rho", "eta_v", "xi_v"), np.zeros((2, 3, 5, 4))),
        }
    )
    ds.to_netcdf(tmp_path / "roms.nc")
    with pytest.raises(shoal.ScenarioError, match=r"ROMS' native grid .*eta_u, xi_u"):
        shoal.World(scenario(tmp_path, 'path = "roms.nc"\n'), 1)


def test_a_field_larger_than_the_limit_is_refused_before_it_is_read(tmp_path) -> None:
    """The variables are declared but never written (NetCDF-4 stores nothing for them), so the
    file is small while the field it declares is 3 × 122 × 50 × 83 × 83 values."""
    import netCDF4

    path = tmp_path / "big.nc"
    with netCDF4.Dataset(path, "w") as nc:
        for name, n in (("time", 1000), ("depth", 50), ("y", 200), ("x", 200)):
            nc.createDimension(name, n)
            var = nc.createVariable(name, "f8", (name,))
            var[:] = np.arange(n, dtype=float) * (1.0 if name != "depth" else 0.5)
            var.units = {"time": "seconds since 2024-01-01", "depth": "m"}.get(name, "m")
        for name in ("uo", "vo"):
            nc.createVariable(name, "f4", ("time", "depth", "y", "x"), zlib=True).units = "m s-1"
    assert path.stat().st_size < 1_000_000
    with pytest.raises(shoal.ScenarioError, match=r"more than the limit of 67108864 values"):
        shoal.World(scenario(tmp_path, 'path = "big.nc"\n'), 1)
    assert shoal._core.MAX_GRID_VALUES == 67108864


def _trajectory(world: shoal.World, steps: int = 40) -> np.ndarray:
    out = []
    zeros = np.zeros((world.num_envs, world.num_vehicles, world.action_dim))
    for _ in range(steps):
        out.append(world.step(zeros)["position"].copy())
    return np.stack(out)


def test_the_same_bits_on_every_kernel_batch_and_thread_count() -> None:
    """The shipped preset (random windows of the field, the disturbance, the SMC) flown by
    env 3 alone and inside batches of 8 and 13 over 1 and 2 threads, on every kernel."""
    seeds = [11, 12, 13, 14, 15, 16, 17, 18, 19, 20, 21, 22, 23]
    alone = shoal.World("gridded", 1)
    alone.reset(seed=[seeds[3]])
    want = _trajectory(alone)[:, 0]
    kernels = ["scalar", "avx2", "avx512"]
    for n in (8, 13):
        for threads in (1, 2):
            for kernel in kernels:
                world = shoal.World("gridded", n, threads=threads)
                try:
                    world.kernel = kernel
                except (ValueError, shoal.SimulationError):
                    continue  # this CPU lacks the instruction set
                world.reset(seed=seeds[:n])
                got = _trajectory(world)[:, 3]
                np.testing.assert_array_equal(got, want, err_msg=f"{n} envs {threads} {kernel}")


def test_each_env_flies_its_own_seeded_window_of_the_file() -> None:
    world = shoal.World("gridded", 4)
    world.reset(seed=[0, 1, 2, 3])
    p = np.array([40.0]), np.array([40.0]), np.array([5.0]), np.array([10.0])
    seen = [world.flow_velocity(*p, env=e) for e in range(4)]
    assert len({float(s[0][0]) for s in seen}) == 4  # four different windows
    again = shoal.World("gridded", 4)
    again.reset(seed=[0, 1, 2, 3])
    for e in range(4):
        np.testing.assert_array_equal(np.array(again.flow_velocity(*p, env=e)), np.array(seen[e]))


def test_held_out_files_for_test_episodes(tmp_path) -> None:
    for i in range(3):
        write_field(
            tmp_path / f"f{i}.nc", time=TIME, depth=DEPTH, north=NORTH, east=EAST,
            velocity=field() + 0.1 * i,
        )  # fmt: skip
    flow = 'files = ["f0.nc", "f1.nc"]\ntest_files = ["f2.nc"]\n'
    train = shoal.World(scenario(tmp_path, flow), 16)
    train.reset(seed=list(range(16)))
    test = shoal.World(scenario(tmp_path, flow + 'split = "test"\n', name="t.toml"), 4)
    test.reset(seed=list(range(4)))
    p = np.array([0.0]), np.array([0.0]), np.array([0.0]), np.array([0.0])
    base = linear(0.0, 0.0, 0.0, 0.0)[0]
    trained = {round(float(train.flow_velocity(*p, env=e)[0][0]) - base, 6) for e in range(16)}
    assert trained == {0.0, 0.1}  # both training files drawn, never the held-out one
    assert {round(float(test.flow_velocity(*p, env=e)[0][0]) - base, 6) for e in range(4)} == {0.2}
    assert [Path(f["file"]).name for f in test.flow_fields] == ["f2.nc"]


def test_pickling_refers_to_the_file_by_path_and_content_hash(tmp_path) -> None:
    write_field(tmp_path / "f.nc", time=TIME, depth=DEPTH, north=NORTH, east=EAST, velocity=field())
    world = shoal.World(scenario(tmp_path, 'path = "f.nc"\n'), 2)
    world.reset(seed=5)
    _trajectory(world, 5)
    info = world.flow_fields[0]
    assert info["file"] == str((tmp_path / "f.nc").resolve())
    assert info["sha256"] == shoal.currents.sha256(tmp_path / "f.nc")
    blob = pickle.dumps(world)
    copy = pickle.loads(blob)
    np.testing.assert_array_equal(_trajectory(copy, 5), _trajectory(world, 5))
    # The file changed: the saved world refuses to come back in other water.
    write_field(
        tmp_path / "f.nc", time=TIME, depth=DEPTH, north=NORTH, east=EAST, velocity=field() * 2
    )
    with pytest.raises(shoal.ScenarioError, match=r"f\.nc changed since it was pinned"):
        pickle.loads(blob)
    os.remove(tmp_path / "f.nc")
    with pytest.raises(shoal.ScenarioError, match=r"no field file"):
        pickle.loads(blob)


def test_a_scenario_may_pin_its_data(tmp_path) -> None:
    write_field(tmp_path / "f.nc", time=TIME, depth=DEPTH, north=NORTH, east=EAST, velocity=field())
    good = shoal.currents.sha256(tmp_path / "f.nc")
    shoal.World(scenario(tmp_path, f'path = "f.nc"\n[flow.sha256]\n"f.nc" = "{good}"\n'), 1)
    with pytest.raises(shoal.ScenarioError, match="changed since it was pinned"):
        shoal.World(scenario(tmp_path, 'path = "f.nc"\n[flow.sha256]\n"f.nc" = "00ff"\n'), 1)


def test_the_shipped_fields_are_what_their_generator_writes(tmp_path) -> None:
    sys.path.insert(0, str(ROOT / "scenarios" / "fields"))
    try:
        import make_eddies
    finally:
        sys.path.pop(0)
    for stem in make_eddies.FIELDS:  # eddies.nc, and ocean_gridded's other and held-out fields
        make_eddies.write(tmp_path / f"{stem}.nc", stem)
        shipped = shoal.currents.data_dir() / "fields" / f"{stem}.nc"
        with xr.open_dataset(shipped) as a, xr.open_dataset(tmp_path / f"{stem}.nc") as b:
            xr.testing.assert_identical(a.load(), b.load())
        assert shipped.stat().st_size < 400_000
    shipped = shoal.currents.data_dir() / "fields" / "eddies.nc"
    # A copy of the preset's TOML next to a copy of the field flies the same water.
    shutil.copy(shipped, tmp_path / "eddies.nc")
    text = shoal.preset_toml("gridded").replace("fields/eddies.nc", "eddies.nc")
    (tmp_path / "g.toml").write_text(text)
    a, b = shoal.World("gridded", 1), shoal.World(tmp_path / "g.toml", 1)
    p = random_points(np.random.default_rng(5))
    np.testing.assert_array_equal(a.flow_velocity(*p), b.flow_velocity(*p))


def test_the_projection_is_the_local_tangent_plane(tmp_path) -> None:
    """1 m north is 1/R rad of latitude; 1 m east 1/(R cos φ0) rad of longitude."""
    origin = (60.0, -3.0)
    lat = origin[0] + np.degrees(NORTH / EARTH_RADIUS)
    lon = origin[1] + np.degrees(EAST / (EARTH_RADIUS * np.cos(np.radians(origin[0]))))
    _, _, la, lo = np.meshgrid(TIME, DEPTH, lat, lon, indexing="ij")
    ds = xr.Dataset(
        {
            "uo": (("time", "depth", "lat", "lon"), (lo - origin[1]) * 1e3),  # m/s ∝ east
            "vo": (("time", "depth", "lat", "lon"), (la - origin[0]) * 1e3),
        },
        coords={"time": TIME, "depth": DEPTH, "lat": lat, "lon": lon},
    )
    ds["time"].attrs["units"] = "seconds since 2020-01-01"
    ds["lat"].attrs["units"] = "degrees_north"
    ds["lon"].attrs["units"] = "degrees_east"
    ds.to_netcdf(tmp_path / "p.nc")
    world = shoal.World(
        scenario(tmp_path, f'path = "p.nc"\norigin = [{origin[0]}, {origin[1]}]\n'), 1
    )
    u, v, _ = world.flow_velocity(
        np.array([50.0, 0.0]), np.array([0.0, 70.0]), np.array([3.0, 3.0]), np.array([1.0, 1.0])
    )
    assert u[0] == pytest.approx(np.degrees(50.0 / EARTH_RADIUS) * 1e3, rel=1e-5)
    assert v[1] == pytest.approx(
        np.degrees(70.0 / (EARTH_RADIUS * np.cos(np.radians(60.0)))) * 1e3, rel=1e-5
    )


def test_a_base_file_s_fields_resolve_against_its_folder(tmp_path) -> None:
    """A scenario built on a gridded scenario file (as `shoal run` builds its still-water
    twin, from TOML text) finds the base's field next to the base."""
    (tmp_path / "sub").mkdir()
    write_field(
        tmp_path / "sub" / "f.nc", time=TIME, depth=DEPTH, north=NORTH, east=EAST,
        velocity=field(),
    )  # fmt: skip
    base = scenario(tmp_path / "sub", 'path = "f.nc"\n')
    world = shoal.World.from_toml(f'base = "{base}"\n[time]\nduration = 60.0\n', 1)
    assert Path(world.flow_fields[0]["file"]) == (tmp_path / "sub" / "f.nc").resolve()


def test_the_gymnasium_and_pettingzoo_envs_fly_a_gridded_scenario() -> None:
    import gymnasium as gym
    import shoal.formation_v1
    from gymnasium.utils.env_checker import check_env
    from pettingzoo.test import parallel_api_test

    env = gym.make("shoal/Formation-v1", scenario="gridded")
    check_env(env.unwrapped)
    parallel_api_test(shoal.formation_v1.parallel_env(scenario="gridded"), num_cycles=20)


def test_ctrl_c_while_a_field_is_read_reaches_the_caller(tmp_path) -> None:
    """A KeyboardInterrupt (or SystemExit, MemoryError) in the reader is raised as it is, not
    turned into a ScenarioError; the next world reads normally."""
    write_field(tmp_path / "f.nc", time=TIME, depth=DEPTH, north=NORTH, east=EAST, velocity=field())
    path = scenario(tmp_path, 'path = "f.nc"\n')

    def interrupted(request):
        raise KeyboardInterrupt

    shoal._core._register_field_reader(interrupted, str(shoal.currents.data_dir()))
    try:
        with pytest.raises(KeyboardInterrupt):
            shoal.World(path, 1)
    finally:
        shoal._core._register_field_reader(
            shoal.currents.read_field, str(shoal.currents.data_dir()), shoal.currents.sha256
        )
    # Read cut down to the workspace and the episode, one node beyond each side.
    assert shoal.World(path, 1).flow_fields[0]["shape"] == [9, 6, 9, 7]

"""Real currents, round 2: curvilinear and rotated-pole grids, variables that cannot be
mistaken, held-out fields by content, time beyond the data, chained files, summed components
(tides, Stokes drift), Zarr stores, and the reader's hostile input (external storage, grids
that miss the workspace, declared sizes, crafted chunks, rewritten files). The fields are
linear in the tangent plane's coordinates, so every supported layout must give them back to
1e-6 m/s."""

from __future__ import annotations

import os
import shutil
import subprocess
import sys
import time
import tracemalloc
from pathlib import Path

import numpy as np
import pytest
import shoal
import xarray as xr
from shoal.currents import EARTH_RADIUS, write_field
from test_gridded import DEPTH, EAST, NORTH, TIME, field, linear

ORIGIN = (41.2, -8.7)


def scenario(tmp: Path, flow: str, name: str = "s.toml", extra: str = "") -> Path:
    p = tmp / name
    p.write_text(f'base = "paper"\n{extra}[flow]\nkind = "gridded"\n{flow}')
    return p


def points(seed=0, n=300, t_max=120.0):
    rng = np.random.default_rng(seed)
    return (
        rng.uniform(0, 80, n),
        rng.uniform(0, 80, n),
        rng.uniform(0, 20, n),
        rng.uniform(0, t_max, n),
    )


def check_linear(world, atol=1e-6, seed=0, components=3):
    x, y, z, t = points(seed)
    got = world.flow_velocity(x, y, z, t)
    want = linear(t, z, x, y)
    for g, w in list(zip(got, want, strict=True))[:components]:
        np.testing.assert_allclose(g, w, atol=atol)


def lat_lon(north, east, origin=ORIGIN):
    """The inverse of the reader's tangent-plane projection."""
    lat = origin[0] + np.degrees(north / EARTH_RADIUS)
    lon = origin[1] + np.degrees(east / (EARTH_RADIUS * np.cos(np.radians(origin[0]))))
    return lat, lon


def curvilinear(path, angle_deg=25.0, index_units=None, standard=True, n=28):
    """A grid rotated by ``angle_deg`` in the tangent plane, stored ROMS/NEMO-style: index
    dimensions (no coordinate values) and 2-D latitude/longitude variables."""
    a = np.radians(angle_deg)
    i, j = np.meshgrid(np.arange(n) * 8.0 - 60.0, np.arange(n) * 8.0 - 60.0, indexing="ij")
    north = np.cos(a) * i - np.sin(a) * j + 40.0
    east = np.sin(a) * i + np.cos(a) * j + 40.0
    lat, lon = lat_lon(north, east)
    t, z = TIME[:, None, None, None], DEPTH[None, :, None, None]
    vn, ve, _ = linear(t, z, north[None, None], east[None, None])
    dims = ("time", "depth", "y", "x")

    def attrs(d: str) -> dict[str, str]:
        std = {"standard_name": f"{d}ward_sea_water_velocity"} if standard else {}
        return {**std, "units": "m s-1"}

    ds = xr.Dataset(
        {
            "uo": (
                dims,
                np.broadcast_to(ve, (TIME.size, DEPTH.size, n, n)).astype("f4"),
                attrs("east"),
            ),
            "vo": (
                dims,
                np.broadcast_to(vn, (TIME.size, DEPTH.size, n, n)).astype("f4"),
                attrs("north"),
            ),
            "nav_lat": (("y", "x"), lat, {"standard_name": "latitude", "units": "degrees_north"}),
            "nav_lon": (("y", "x"), lon, {"standard_name": "longitude", "units": "degrees_east"}),
        },
        coords={
            "time": ("time", TIME, {"units": "seconds since 2024-01-01", "axis": "T"}),
            "depth": ("depth", DEPTH, {"units": "m", "positive": "down"}),
            "y": (
                "y",
                np.arange(n, dtype=float),
                {} if index_units is None else {"units": index_units},
            ),
            "x": (
                "x",
                np.arange(n, dtype=float),
                {} if index_units is None else {"units": index_units},
            ),
        },
    )
    for v in ("uo", "vo"):
        ds[v].attrs["coordinates"] = "nav_lat nav_lon"
    ds.to_netcdf(path)


# -- 1. Curvilinear and rotated-pole grids ------------------------------------------------


def test_a_curvilinear_file_with_index_axes_is_regridded_exactly(tmp_path) -> None:
    curvilinear(tmp_path / "c.nc")
    world = shoal.World(scenario(tmp_path, f'path = "c.nc"\norigin = {list(ORIGIN)}\n'), 1)
    check_linear(world, components=2)  # the file has no vertical velocity
    assert np.all(world.flow_velocity(*points(0))[2] == 0.0)
    (info,) = world.flow_fields
    assert "curvilinear (nav_lat, nav_lon), regridded to 8 m" in info["description"]


def test_a_roms_field_on_rho_points_sliced_to_depth_levels_is_read(tmp_path) -> None:
    """ROMS' u_eastward/v_northward on the rho grid (after zslice): a curvilinear file."""
    curvilinear(tmp_path / "c.nc", angle_deg=-35.0)
    with xr.open_dataset(tmp_path / "c.nc") as ds:
        ds = ds.load()
    names = {"y": "eta_rho", "x": "xi_rho", "nav_lat": "lat_rho", "nav_lon": "lon_rho",
             "uo": "u_eastward", "vo": "v_northward", "time": "ocean_time"}  # fmt: skip
    roms = ds.rename(names).drop_vars(["eta_rho", "xi_rho"])
    for v in ("u_eastward", "v_northward"):
        roms[v].encoding.pop("coordinates", None)
        roms[v].attrs["coordinates"] = "lat_rho lon_rho"
    roms.to_netcdf(tmp_path / "roms.nc")
    world = shoal.World(scenario(tmp_path, f'path = "roms.nc"\norigin = {list(ORIGIN)}\n'), 1)
    check_linear(world, components=2)


def test_index_axes_without_2d_coordinates_are_refused_naming_the_axis(tmp_path) -> None:
    curvilinear(tmp_path / "c.nc")
    with xr.open_dataset(tmp_path / "c.nc") as ds:
        ds.load().drop_vars(["nav_lat", "nav_lon"]).to_netcdf(tmp_path / "bare.nc")
    with pytest.raises(shoal.ScenarioError, match=r"bare\.nc: coordinate y has no units"):
        shoal.World(scenario(tmp_path, 'path = "bare.nc"\norigin = [41.2, -8.7]\n'), 1)


def test_grid_relative_components_on_a_curvilinear_grid_are_refused(tmp_path) -> None:
    curvilinear(tmp_path / "c.nc", standard=False)
    with pytest.raises(shoal.ScenarioError, match=r"only true eastward components are read"):
        shoal.World(scenario(tmp_path, f'path = "c.nc"\norigin = {list(ORIGIN)}\n'), 1)


def rotated(path, pole=(39.25, -162.0), origin=None):
    """A rotated-pole grid (CF rotated_latitude_longitude) around the rotated point whose true
    position is ``origin``; the field is linear in the tangent plane about ``origin``."""
    from shoal.currents import _project, _rotated_pole

    rl = np.linspace(-0.0012, 0.0020, 30)  # degrees of the rotated grid, ~ 350 m
    ds = xr.Dataset(
        coords={
            "rlat": ("rlat", rl, {"standard_name": "grid_latitude", "units": "degrees"}),
            "rlon": ("rlon", rl, {"standard_name": "grid_longitude", "units": "degrees"}),
        }
    )
    ds["rotated_pole"] = ((), 0, {
        "grid_mapping_name": "rotated_latitude_longitude",
        "grid_north_pole_latitude": pole[0], "grid_north_pole_longitude": pole[1],
    })  # fmt: skip
    ds["uo"] = (("rlat", "rlon"), np.zeros((30, 30)), {"grid_mapping": "rotated_pole"})
    lat, lon = _rotated_pole(ds, "uo", str(path), "rlat", "rlon")
    o = (float(lat[5, 5]), float(lon[5, 5])) if origin is None else origin
    n, e = _project(lat, lon, o)
    z = DEPTH[:, None, None]
    vn, ve, _ = linear(0.0, z, n[None], e[None])
    for name, v, d in (("uo", ve, "east"), ("vo", vn, "north")):
        ds[name] = (("depth", "rlat", "rlon"), np.asarray(v, "f4"), {
            "standard_name": f"{d}ward_sea_water_velocity", "units": "m s-1",
            "grid_mapping": "rotated_pole",
        })  # fmt: skip
    ds = ds.assign_coords(depth=("depth", DEPTH, {"units": "m", "positive": "down"}))
    ds.to_netcdf(path)
    return o


def test_a_rotated_pole_grid_is_unrotated_and_regridded_exactly(tmp_path) -> None:
    from shoal.currents import _rotated_pole

    # The grid's (0, 0) lies on the meridian opposite the pole: EURO-CORDEX's pole
    # (39.25 N, 162 W) puts it at 50.75 N, 18 E.
    ds = xr.Dataset(coords={"rlat": ("rlat", [0.0, 1.0]), "rlon": ("rlon", [0.0, 1.0])})
    ds["p"] = ((), 0, {
        "grid_mapping_name": "rotated_latitude_longitude",
        "grid_north_pole_latitude": 39.25, "grid_north_pole_longitude": -162.0,
    })  # fmt: skip
    ds["u"] = (("rlat", "rlon"), np.zeros((2, 2)), {"grid_mapping": "p"})
    lat, lon = _rotated_pole(ds, "u", "x", "rlat", "rlon")
    np.testing.assert_allclose([lat[0, 0], lon[0, 0]], [50.75, 18.0], atol=1e-12)
    assert lat[1, 0] > lat[0, 0] and lon[0, 1] > lon[0, 0]  # rotated north and east
    o = rotated(tmp_path / "r.nc")
    flow = f'path = "r.nc"\norigin = [{o[0]!r}, {o[1]!r}]\n'
    world = shoal.World(scenario(tmp_path, flow), 1)
    x, y, z, t = points(1)
    got = world.flow_velocity(x, y, z, t)
    want = linear(0.0, z, x, y)
    np.testing.assert_allclose(got[0], want[0], atol=1e-6)
    np.testing.assert_allclose(got[1], want[1], atol=1e-6)
    assert "rotated pole" in world.flow_fields[0]["description"]


# -- 2. Variable choice --------------------------------------------------------------------


def test_a_depth_dependent_variable_beats_a_bottom_one_and_ties_are_refused(tmp_path) -> None:
    write_field(tmp_path / "f.nc", time=TIME, depth=DEPTH, north=NORTH, east=EAST,
                velocity=field())  # fmt: skip
    with xr.open_dataset(tmp_path / "f.nc") as ds:
        ds = ds.load()
    bottom = {"water_u_bottom": ds["uo"].isel(depth=-1) + 0.7,
              "water_v_bottom": ds["vo"].isel(depth=-1) + 0.7}  # fmt: skip
    hycom = xr.Dataset({**bottom, "water_u": ds["uo"], "water_v": ds["vo"]})
    hycom.to_netcdf(tmp_path / "h.nc")
    world = shoal.World(scenario(tmp_path, 'path = "h.nc"\n'), 1)
    x, y, z, t = points(2)
    u, _, _ = world.flow_velocity(x, y, z, t)
    np.testing.assert_allclose(u, linear(t, z, x, y)[0], atol=1e-6)
    assert "east water_u" in world.flow_fields[0]["description"]
    twin = ds.assign(uo_mean=ds["uo"] + 0.3)
    twin.to_netcdf(tmp_path / "twin.nc")
    with pytest.raises(
        shoal.ScenarioError, match=r"2 variables could be the eastward velocity \(uo, uo_mean"
    ):
        shoal.World(scenario(tmp_path, 'path = "twin.nc"\n'), 1)
    named = 'path = "twin.nc"\n[flow.variables]\neast = "uo"\n'
    check_linear(shoal.World(scenario(tmp_path, named), 1))


# -- 3. Held out by content ----------------------------------------------------------------


def test_a_training_file_cannot_be_held_out_by_another_name_link_or_copy(tmp_path) -> None:
    (tmp_path / "sub").mkdir()
    write_field(tmp_path / "f.nc", time=TIME, depth=DEPTH, north=NORTH, east=EAST, velocity=field())
    os.symlink(tmp_path / "f.nc", tmp_path / "link.nc")
    shutil.copy(tmp_path / "f.nc", tmp_path / "copy.nc")
    for other, why in (("sub/../f.nc", "is the same file as"), ("link.nc", "is the same file as"),
                       ("copy.nc", "holds the same bytes as")):  # fmt: skip
        flow = f'files = ["f.nc"]\ntest_files = ["{other}"]\n'
        with pytest.raises(shoal.ScenarioError, match=f"flow.test_files`: .*{why} the training"):
            shoal.World(scenario(tmp_path, flow), 1)
    write_field(tmp_path / "g.nc", time=TIME, depth=DEPTH, north=NORTH, east=EAST,
                velocity=field() + 0.1)  # fmt: skip
    shoal.World(scenario(tmp_path, 'files = ["f.nc"]\ntest_files = ["g.nc"]\n'), 1)


# -- 4. Time beyond the data -----------------------------------------------------------------


def test_past_the_last_record_an_env_stops_unless_the_field_holds(tmp_path) -> None:
    write_field(tmp_path / "f.nc", time=TIME, depth=DEPTH, north=NORTH, east=EAST, velocity=field())
    flow = 'path = "f.nc"\n'
    world = shoal.World(scenario(tmp_path, flow, extra="[time]\nduration = 120.0\n"), 2)
    world.reset(seed=[0, 1])
    zeros = np.zeros((2, world.num_vehicles, world.action_dim))
    # Only the window the episode needs is loaded: up to its end (120 s, a record here).
    steps = round(120.0 / world.control_dt)
    for _ in range(steps):
        world.step(zeros)
    assert list(world.state()["status"]) == [0, 0]
    before = world.state()["position"].copy()
    world.step(zeros)
    s = world.state()
    assert list(s["status"]) == [shoal.STATUS_BEYOND_DATA] * 2
    np.testing.assert_array_equal(s["position"], before)  # stopped before the step, not after
    hold = shoal.World(scenario(tmp_path, flow + 'beyond = "hold"\n', name="h.toml",
                                extra="[time]\nduration = 120.0\n"), 1)  # fmt: skip
    hold.reset(seed=0)
    for _ in range(steps + 20):
        hold.step(zeros[:1])
    assert hold.state()["status"][0] == 0


def test_shoal_run_past_the_data_reports_it(tmp_path) -> None:
    write_field(tmp_path / "f.nc", time=TIME, depth=DEPTH, north=NORTH, east=EAST, velocity=field())
    path = scenario(tmp_path, 'path = "f.nc"\n', extra="[time]\nduration = 120.0\n")
    run = subprocess.run(
        [sys.executable, "-m", "shoal", "run", str(path), "--steps", "4000", "--out",
         str(tmp_path / "out")], capture_output=True, text=True, timeout=300,
    )  # fmt: skip
    assert run.returncode == 2, run.stderr
    assert "past the last record" in run.stderr and "beyond" in run.stderr
    assert len(run.stderr.strip().splitlines()) == 1


# -- 5. Several files and components ---------------------------------------------------------


def split_in_time(tmp_path, name, pieces, units_per_piece=False):
    """The field written as consecutive files (each in its own time units when asked)."""
    vel = field()
    bounds = np.array_split(np.arange(TIME.size), pieces)
    out = []
    for k, idx in enumerate(bounds):
        start = "2024-01-01T00:00:00"
        t = TIME[idx]
        if units_per_piece:
            # The same instants, counted from each piece's own reference date.
            t = t - TIME[idx[0]]
            start = f"2024-01-01T00:{int(TIME[idx[0]] // 60):02d}:{int(TIME[idx[0]] % 60):02d}"
        f = tmp_path / f"{name}_{k}.nc"
        write_field(f, time=t, depth=DEPTH, north=NORTH, east=EAST, velocity=vel[idx], start=start)
        out.append(f)
    return out


def test_files_chained_along_time_fly_as_one_field(tmp_path) -> None:
    split_in_time(tmp_path, "day", 3, units_per_piece=True)
    chain = shoal.World(scenario(tmp_path, 'files = [["day_0.nc", "day_1.nc", "day_2.nc"]]\n'), 1)
    check_linear(chain)
    globbed = shoal.World(scenario(tmp_path, 'path = "day_*.nc"\n', name="g.toml"), 1)
    x, y, z, t = points(3)
    np.testing.assert_array_equal(
        np.array(chain.flow_velocity(x, y, z, t)), np.array(globbed.flow_velocity(x, y, z, t))
    )
    np.testing.assert_allclose(
        globbed.flow_velocity(x, y, z, t)[0], linear(t, z, x, y)[0], atol=1e-6
    )
    assert "+ 2 chained" in globbed.flow_fields[0]["description"]
    # Out of order, overlapping or with a gap: refused naming the file.
    with pytest.raises(
        shoal.ScenarioError, match=r"day_0\.nc: its first record .* does not follow"
    ):
        shoal.World(scenario(tmp_path, 'files = [["day_1.nc", "day_0.nc", "day_2.nc"]]\n'), 1)
    with pytest.raises(shoal.ScenarioError, match=r"day_2\.nc: a gap of .* must be contiguous"):
        shoal.World(scenario(tmp_path, 'files = [["day_0.nc", "day_2.nc"]]\n'), 1)
    with pytest.raises(shoal.ScenarioError, match=r"no field file matches \"nope_\*\.nc\""):
        shoal.World(scenario(tmp_path, 'path = "nope_*.nc"\n'), 1)


def test_components_are_summed_tides_and_a_decaying_stokes_drift(tmp_path) -> None:
    base = field()
    half = np.zeros_like(base)
    write_field(
        tmp_path / "euler.nc", time=TIME, depth=DEPTH, north=NORTH, east=EAST, velocity=base
    )
    # Tides on a coarser grid of their own, linear too: summed exactly.
    tn, te, tt = (
        np.arange(-40.0, 131.0, 34.0),
        np.arange(-50.0, 141.0, 38.0),
        np.arange(0.0, 181.0, 60.0),
    )
    T, _, N, E = np.meshgrid(tt, DEPTH, tn, te, indexing="ij")
    tide = np.stack([0.02 + 0.0001 * N - 0.0002 * T, -0.03 + 0.0002 * E, 0.0 * T], axis=-1)
    write_field(tmp_path / "tide.nc", time=tt, depth=DEPTH, north=tn, east=te, velocity=tide)
    with xr.open_dataset(tmp_path / "tide.nc") as ds:
        ds = ds.load().drop_vars("wo")
    ds["uo"].attrs["standard_name"] = "eastward_sea_water_velocity_due_to_tides"
    ds["vo"].attrs["standard_name"] = "northward_sea_water_velocity_due_to_tides"
    ds.rename({"uo": "utide", "vo": "vtide"}).to_netcdf(tmp_path / "tides.nc")
    # Surface Stokes drift, no depth axis: decays as exp(-z / 4 m).
    sd = "sea_surface_wave_stokes_drift_{}_velocity"
    stokes = xr.Dataset({
        "VSDX": (("time", "y", "x"), np.full((2, 2, 2), 0.05),
                 {"standard_name": sd.format("x"), "units": "m s-1"}),
        "VSDY": (("time", "y", "x"), np.full((2, 2, 2), -0.02),
                 {"standard_name": sd.format("y"), "units": "m s-1"}),
    }, coords={
        "time": ("time", [0.0, 400.0], {"units": "seconds since 2024-01-01"}),
        "y": ("y", [-500.0, 500.0], {"units": "m"}), "x": ("x", [-500.0, 500.0], {"units": "m"}),
    })  # fmt: skip
    stokes.to_netcdf(tmp_path / "stokes.nc")
    flow = ('path = "euler.nc"\n[[flow.components]]\npath = "tides.nc"\n'
            '[[flow.components]]\npath = "stokes.nc"\ndepth_decay = 4.0\n')  # fmt: skip
    world = shoal.World(scenario(tmp_path, flow), 1)
    x, y, z, t = points(4)
    u, v, _ = world.flow_velocity(x, y, z, t)
    want = linear(t, z, x, y)
    # Between depth nodes the decay is interpolated linearly, as the core interpolates.
    zn = DEPTH
    decay = np.interp(z, zn, np.exp(-zn / 4.0))
    np.testing.assert_allclose(
        u, want[0] + 0.02 + 0.0001 * x - 0.0002 * t - 0.02 * decay, atol=1e-6
    )
    np.testing.assert_allclose(v, want[1] - 0.03 + 0.0002 * y + 0.05 * decay, atol=1e-6)
    desc = world.flow_fields[0]["description"]
    assert "tides.nc" in desc and "stokes.nc" in desc and "exp(−z/4 m)" in desc
    del half


def test_a_zarr_store_reads_as_its_netcdf(tmp_path) -> None:
    pytest.importorskip("zarr")
    write_field(tmp_path / "f.nc", time=TIME, depth=DEPTH, north=NORTH, east=EAST, velocity=field())
    with xr.open_dataset(tmp_path / "f.nc") as ds:
        ds.load().to_zarr(tmp_path / "f.zarr", consolidated=False)
    a = shoal.World(scenario(tmp_path, 'path = "f.nc"\n'), 1)
    b = shoal.World(scenario(tmp_path, 'path = "f.zarr"\n', name="z.toml"), 1)
    x, y, z, t = points(5)
    np.testing.assert_array_equal(
        np.array(a.flow_velocity(x, y, z, t)), np.array(b.flow_velocity(x, y, z, t))
    )
    assert len(b.flow_fields[0]["sha256"]) == 64


# -- 8. Hostile input --------------------------------------------------------------------------


def test_hdf5_storage_outside_the_file_is_refused(tmp_path) -> None:
    import h5py

    write_field(tmp_path / "f.nc", time=TIME, depth=DEPTH, north=NORTH, east=EAST, velocity=field())
    secret = tmp_path / "secret.bin"
    secret.write_bytes(
        np.full(TIME.size * DEPTH.size * NORTH.size * EAST.size, 0.25, "f4").tobytes()
    )
    ext = tmp_path / "ext.nc"
    shutil.copy(tmp_path / "f.nc", ext)
    shape = (TIME.size, DEPTH.size, NORTH.size, EAST.size)
    with h5py.File(ext, "a") as h:
        attrs = dict(h["uo"].attrs)
        dims = [h["uo"].dims[i][0] for i in range(4)]
        del h["uo"]
        d = h.create_dataset(
            "uo", shape=shape, dtype="f4", external=[(str(secret), 0, h5py.h5f.UNLIMITED)]
        )
        for i, s in enumerate(dims):
            d.dims[i].attach_scale(s)
        for k, v in attrs.items():
            if k not in ("DIMENSION_LIST", "REFERENCE_LIST"):
                d.attrs[k] = v
    with pytest.raises(
        shoal.ScenarioError, match=r"ext\.nc: uo is stored in the outside file .*secret\.bin"
    ):
        shoal.World(scenario(tmp_path, 'path = "ext.nc"\n'), 1)


@pytest.mark.parametrize(
    ("flow", "match"),
    [
        # latitude and longitude swapped: the grid is thousands of km away.
        ("origin = [-8.7, 41.2]\n", r"along north, but .*: it lies wholly outside"),
        (
            "origin = [41.2, -8.7]\nstart_time = 900.0\n",
            r"along time, but .*: it lies wholly outside",
        ),
        (
            "origin = [95.0, -8.7]\n",
            r"flow.origin: \[95.0, -8.7\] is not a latitude in \(-90, 90\)",
        ),
    ],
)
def test_a_grid_that_misses_wholly_is_refused_with_its_extents(tmp_path, flow, match) -> None:
    write_field(tmp_path / "f.nc", time=TIME, depth=DEPTH, north=NORTH, east=EAST,
                velocity=field(), origin=ORIGIN)  # fmt: skip
    with pytest.raises(shoal.ScenarioError, match=match):
        shoal.World(scenario(tmp_path, 'path = "f.nc"\n' + flow), 1)


def test_a_global_file_reads_for_an_origin_east_of_greenwich(tmp_path) -> None:
    lon = np.arange(-180.0, 180.0, 0.5)
    lat = np.arange(-2.0, 2.01, 0.5)
    # A current smooth across the date line: 0.1 cos(longitude) eastward.
    u = np.tile(0.1 * np.cos(np.radians(lon)), (lat.size, 1))
    std = "{}ward_sea_water_velocity"
    ds = xr.Dataset(
        {"uo": (("lat", "lon"), u, {"units": "m s-1", "standard_name": std.format("east")}),
         "vo": (("lat", "lon"), 0 * u, {"units": "m s-1", "standard_name": std.format("north")})},
        coords={"lat": ("lat", lat, {"units": "degrees_north"}),
                "lon": ("lon", lon, {"units": "degrees_east"})},
    )  # fmt: skip
    ds.to_netcdf(tmp_path / "g.nc")
    at = tuple(np.array([v]) for v in (0.0, 0.0, 1.0, 0.0))
    for lon0 in (179.9, 20.0, 0.2, -179.9):
        flow = f'path = "g.nc"\norigin = [0.0, {lon0}]\n'
        world = shoal.World(scenario(tmp_path, flow, name=f"g{lon0}.toml"), 1)
        east = float(world.flow_velocity(*at)[1][0])
        assert abs(east - 0.1 * np.cos(np.radians(lon0))) < 2e-5, (lon0, east)


def test_infinite_velocities_are_refused_even_where_missing_values_are_still_water(
    tmp_path,
) -> None:
    vel = field()
    vel[:, :, 4, 4, 1] = np.inf
    write_field(tmp_path / "f.nc", time=TIME, depth=DEPTH, north=NORTH, east=EAST, velocity=vel)
    with pytest.raises(shoal.ScenarioError, match=r"f\.nc: variable uo holds infinite values"):
        shoal.World(scenario(tmp_path, 'path = "f.nc"\nland = "zero"\n'), 1)


def test_declared_sizes_and_chunks_are_refused_from_the_metadata(tmp_path) -> None:
    import netCDF4

    path = tmp_path / "axis.nc"
    with netCDF4.Dataset(path, "w") as nc:
        for name, n in (("time", 2), ("depth", 2), ("y", 100_000_000), ("x", 2)):
            nc.createDimension(name, n)
        for name in ("uo", "vo"):
            nc.createVariable(
                name, "f4", ("time", "depth", "y", "x"), zlib=True, chunksizes=(1, 1, 1024, 2)
            ).units = "m s-1"
    assert path.stat().st_size < 100_000
    tracemalloc.start()
    with pytest.raises(
        shoal.ScenarioError, match=r"dimension y of variable uo declares 100000000 nodes"
    ):
        shoal.World(scenario(tmp_path, 'path = "axis.nc"\n'), 1)
    peak = tracemalloc.get_traced_memory()[1]
    tracemalloc.stop()
    assert peak < 50 << 20, peak
    path = tmp_path / "chunk.nc"
    with netCDF4.Dataset(path, "w") as nc:
        for name, n in (("time", 13), ("depth", 6), ("y", 4000), ("x", 4000)):
            nc.createDimension(name, n)
            nc.createVariable(name, "f8", (name,))[:] = np.arange(n, dtype=float)
            nc[name].units = {"time": "seconds since 2024-01-01", "depth": "m"}.get(name, "m")
        for name in ("uo", "vo"):
            nc.createVariable(
                name, "f4", ("time", "depth", "y", "x"), zlib=True, chunksizes=(13, 6, 2000, 4000)
            ).units = "m s-1"
    with pytest.raises(
        shoal.ScenarioError, match=r"chunk\.nc: variable uo is stored in chunks of 2496000000 bytes"
    ):
        shoal.World(scenario(tmp_path, 'path = "chunk.nc"\n'), 1)


def test_a_huge_file_that_is_not_netcdf_is_refused_before_it_is_hashed(tmp_path) -> None:
    big = tmp_path / "sparse.nc"
    with open(big, "wb") as f:
        f.truncate(64 << 30)  # 64 GiB of holes
    t0 = time.perf_counter()
    with pytest.raises(shoal.ScenarioError, match=r"sparse\.nc: not a NetCDF file"):
        shoal.World(scenario(tmp_path, 'path = "sparse.nc"\n'), 1)
    assert time.perf_counter() - t0 < 10.0


def test_a_rewritten_file_of_the_same_size_and_time_is_read_again(tmp_path) -> None:
    f = tmp_path / "f.nc"
    write_field(f, time=TIME, depth=DEPTH, north=NORTH, east=EAST, velocity=field(),
                format="NETCDF3_CLASSIC")  # fmt: skip
    st = f.stat()
    first = shoal.World(scenario(tmp_path, 'path = "f.nc"\n'), 1)
    p = np.array([10.0]), np.array([10.0]), np.array([3.0]), np.array([30.0])
    a = float(first.flow_velocity(*p)[0][0])
    write_field(f, time=TIME, depth=DEPTH, north=NORTH, east=EAST, velocity=field() + 0.5,
                format="NETCDF3_CLASSIC")  # fmt: skip
    os.utime(f, ns=(st.st_atime_ns, st.st_mtime_ns))
    assert f.stat().st_size == st.st_size and f.stat().st_mtime_ns == st.st_mtime_ns
    second = shoal.World(scenario(tmp_path, 'path = "f.nc"\n', name="t.toml"), 1)
    assert abs(float(second.flow_velocity(*p)[0][0]) - a - 0.5) < 1e-6


# -- 7. Memory --------------------------------------------------------------------------------


def _rss() -> int:
    """Resident memory, after the allocator hands back what it only caches (glibc keeps up to
    64 MiB of freed heap once earlier tests raised its thresholds: live memory is measured)."""
    import ctypes
    import gc

    gc.collect()
    ctypes.CDLL("libc.so.6").malloc_trim(0)
    with open("/proc/self/statm") as f:
        return int(f.read().split()[1]) * os.sysconf("SC_PAGE_SIZE")


def test_a_world_keeps_one_copy_of_its_field_and_worlds_share_it(tmp_path) -> None:
    import gc

    write_field(tmp_path / "f.nc", time=TIME, depth=DEPTH, north=NORTH, east=EAST, velocity=field())
    shoal.World(scenario(tmp_path, 'path = "f.nc"\n', name="warm.toml"), 1)  # imports, warm
    t = np.arange(0.0, 129.0, 4.0)
    n = e = np.arange(-1.0, 81.5, 0.5)
    z = np.array([0.0, 2.0, 4.0, 6.0, 8.0, 10.0, 15.0, 20.0])
    vel = np.zeros((t.size, z.size, n.size, e.size, 3), dtype=np.float32) + 0.1
    write_field(
        tmp_path / "big.nc",
        time=t,
        depth=z,
        north=n,
        east=e,
        velocity=vel,
        format="NETCDF3_CLASSIC",
    )
    del vel
    gc.collect()
    path = scenario(tmp_path, 'path = "big.nc"\n', extra="[time]\nduration = 120.0\n")
    before = _rss()
    world = shoal.World(path, 1)
    gc.collect()
    grown = _rss() - before
    values = 3 * int(np.prod(world.flow_fields[0]["shape"]))
    assert values > 15_000_000
    assert grown <= 1.2 * 4 * values + (8 << 20), (grown, 4 * values)
    again = _rss()
    other = shoal.World(path, 1)
    assert _rss() - again < 0.2 * 4 * values  # the second world shares the first's field
    del world, other


# -- 7. Land ------------------------------------------------------------------------------------


def coast(tmp_path):
    """Land east of 60 m (every depth) and a seabed at 14 m: missing values, as products
    store them."""
    vel = field()
    vel[:, :, :, EAST > 60.0, :] = np.nan
    vel[:, DEPTH > 14.0, :, :, :] = np.nan
    write_field(tmp_path / "coast.nc", time=TIME, depth=DEPTH, north=NORTH, east=EAST, velocity=vel)


def test_free_slip_keeps_the_flow_along_the_coast_and_none_across_it(tmp_path) -> None:
    coast(tmp_path)
    zero = shoal.World(scenario(tmp_path, 'path = "coast.nc"\nland = "zero"\n'), 1)
    slip = shoal.World(
        scenario(tmp_path, 'path = "coast.nc"\nland = "free_slip"\n', name="f.toml"), 1
    )
    # At the first land node east of the coast (75 m east), 5 m down, 40 m north.
    at = (np.array([40.0]), np.array([75.0]), np.array([5.0]), np.array([30.0]))
    assert [float(c[0]) for c in zero.flow_velocity(*at)] == [0.0, 0.0, 0.0]
    u, v, w = (float(c[0]) for c in slip.flow_velocity(*at))
    water = linear(30.0, 5.0, 40.0, 60.0)  # its one water neighbour, to the west
    assert v == 0.0  # nothing flows into the coast
    assert abs(u - water[0]) < 1e-6 and abs(w - water[2]) < 1e-6  # along it: the water's flow
    assert "filled by free slip" in slip.flow_fields[0]["description"]


def test_a_vehicle_over_land_or_below_the_seabed_stops_aground(tmp_path) -> None:
    coast(tmp_path)
    world = shoal.World(scenario(tmp_path, 'path = "coast.nc"\nland = "zero"\n'), 3)
    world.reset(seed=[0, 1, 2])
    level = [0.0, 0.0, 0.0]
    still = [0.0] * 6
    world.set_vehicle_state(1, 0, [40.0, 71.0, 5.0], level, still)  # nearest node 75 m east
    world.set_vehicle_state(2, 1, [40.0, 30.0, 22.0], level, still)  # nearest level 25 m
    zeros = np.zeros((3, world.num_vehicles, world.action_dim))
    world.step(zeros)
    assert list(world.state()["status"]) == [0, shoal.STATUS_AGROUND, shoal.STATUS_AGROUND]
    frozen = world.state()["position"].copy()
    world.step(zeros)
    np.testing.assert_array_equal(world.state()["position"][1:], frozen[1:])
    assert world.state()["status"][0] == 0


def test_malformed_files_on_the_new_surfaces_are_one_line_errors(tmp_path) -> None:
    write_field(tmp_path / "f.nc", time=TIME, depth=DEPTH, north=NORTH, east=EAST, velocity=field())
    with xr.open_dataset(tmp_path / "f.nc") as ds:
        ds = ds.load()
    east = EAST.copy()
    east[3] = east[2]  # a duplicate node
    ds.assign_coords(x=("x", east, ds["x"].attrs)).to_netcdf(tmp_path / "dup.nc")
    text = ds.assign(uo=ds["uo"].astype(str))
    text.to_netcdf(tmp_path / "text.nc")
    (tmp_path / "fake.zarr").mkdir()
    (tmp_path / "fake.zarr" / "junk").write_text("not zarr")
    os.symlink(tmp_path / "loop.nc", tmp_path / "loop.nc")
    cases = {
        'path = "dup.nc"\n': r"dup\.nc: coordinate x is not strictly monotonic",
        'path = "text.nc"\n': r"text\.nc: variable uo holds .* values, not numbers",
        'path = "fake.zarr"\n': r"fake\.zarr: not a Zarr store",
        'path = "loop.nc"\n': r"no field file \"loop\.nc\"",
        'files = [["f.nc", "f.nc"]]\n': r"f\.nc: its first record .* does not follow",
        'path = "f.nc"\n[[flow.components]]\npath = "f.nc"\ndepth_decay = 2.0\n':
            r"depth_decay: .*f\.nc has depth levels of its own",
        'path = "f.nc"\n[[flow.components]]\npath = "nope.nc"\n':
            r"flow.components\[0\].path\[0\].*no field file",
        'path = "f.nc"\nbeyond = "wrap"\n': r"an unknown variant, expected `error` or `hold`",
    }  # fmt: skip
    for i, (flow, match) in enumerate(cases.items()):
        with pytest.raises(shoal.ScenarioError, match=match) as err:
            shoal.World(scenario(tmp_path, flow, name=f"c{i}.toml"), 1)
        assert "\n" not in str(err.value), str(err.value)


def test_a_chained_field_with_a_component_pickles_and_pins_every_file(tmp_path) -> None:
    import pickle

    split_in_time(tmp_path, "day", 3, units_per_piece=True)
    write_field(tmp_path / "tide.nc", time=TIME, depth=DEPTH, north=NORTH, east=EAST,
                velocity=0.1 * field())  # fmt: skip
    flow = 'path = "day_*.nc"\n[[flow.components]]\npath = "tide.nc"\n'
    world = shoal.World(scenario(tmp_path, flow), 2)
    pins = [line for line in world.scenario_toml.splitlines() if '" = "' in line]
    assert sorted(Path(line.split('"')[1]).name for line in pins) == [
        "day_0.nc", "day_1.nc", "day_2.nc", "tide.nc"
    ]  # fmt: skip
    world.reset(seed=[1, 2])
    zeros = np.zeros((2, world.num_vehicles, world.action_dim))
    for _ in range(3):
        world.step(zeros)
    blob = pickle.dumps(world)
    copy = pickle.loads(blob)
    for _ in range(3):
        a = world.step(zeros)["position"].copy()
        b = copy.step(zeros)["position"].copy()
    np.testing.assert_array_equal(a, b)
    write_field(tmp_path / "tide.nc", time=TIME, depth=DEPTH, north=NORTH, east=EAST,
                velocity=0.2 * field())  # fmt: skip
    with pytest.raises(shoal.ScenarioError, match=r"tide\.nc changed since it was pinned"):
        pickle.loads(blob)

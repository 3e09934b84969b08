"""Gridded currents: CF NetCDF fields (CMEMS, HYCOM, regridded ROMS …) read with xarray for
the core's ``[flow] kind = "gridded"`` (docs/currents.md).

The core asks :func:`read_field` for one file at a time, cut down to the region the workspace
and the episode need; this module finds the velocity variables and the coordinates by the CF
conventions, converts them to Shoal's axes (seconds from the episode's time origin; metres
down, north and east of the workspace's origin) and hands the arrays over. The core checks
what it receives (monotonic finite axes, finite values, the size limit, coverage) and
interpolates it. :func:`write_field` writes a field on Shoal's axes as a CF file (the shipped
example field and the tests use it).
"""

from __future__ import annotations

import datetime as _dt
import hashlib
import os
import re
from collections import OrderedDict
from collections.abc import Mapping, Sequence
from pathlib import Path
from typing import Any

import numpy as np
from numpy.typing import ArrayLike, NDArray

from shoal._core import ScenarioError

#: Mean Earth radius (m, IUGG): the local tangent-plane projection about ``origin``.
EARTH_RADIUS = 6_371_008.8

#: Velocity variables by CF ``standard_name``, then by the names the common products use.
STANDARD_NAMES: dict[str, tuple[str, ...]] = {
    "east": ("eastward_sea_water_velocity", "baroclinic_eastward_sea_water_velocity"),
    "north": ("northward_sea_water_velocity", "baroclinic_northward_sea_water_velocity"),
    "up": ("upward_sea_water_velocity",),
}
COMMON_NAMES: dict[str, tuple[str, ...]] = {
    "east": ("uo", "water_u", "u", "uoce", "vozocrtx"),
    "north": ("vo", "water_v", "v", "voce", "vomecrty"),
    "up": ("wo", "water_w", "w", "vovecrtz"),
}
#: ROMS' native grid (staggered Arakawa-C, terrain-following s-coordinates): refused.
_ROMS_DIMS = ("xi_rho", "xi_u", "xi_v", "eta_rho", "eta_u", "eta_v", "s_rho", "s_w")

_TIME_UNITS = {
    "seconds": 1.0, "second": 1.0, "secs": 1.0, "sec": 1.0, "s": 1.0,
    "minutes": 60.0, "minute": 60.0, "mins": 60.0, "min": 60.0,
    "hours": 3600.0, "hour": 3600.0, "hrs": 3600.0, "hr": 3600.0, "h": 3600.0,
    "days": 86400.0, "day": 86400.0, "d": 86400.0,
}  # fmt: skip
_SPEED_UNITS = {
    "m s-1": 1.0, "m/s": 1.0, "m s**-1": 1.0, "m.s-1": 1.0, "meter second-1": 1.0,
    "meters second-1": 1.0, "metre second-1": 1.0, "metres second-1": 1.0,
    "meter/second": 1.0, "meters/second": 1.0, "m sec-1": 1.0, "ms-1": 1.0,
    "cm s-1": 0.01, "cm/s": 0.01, "centimeter second-1": 0.01, "cm.s-1": 0.01,
}  # fmt: skip

_CACHE: OrderedDict[tuple[Any, ...], dict[str, Any]] = OrderedDict()
#: Fields kept for the next world that reads the same file (vector envs, resets): at most
#: this many, and this many bytes of velocities.
_CACHE_SIZE = 8
_CACHE_BYTES = 512 << 20
_HASHES: dict[tuple[str, int, int], str] = {}


def data_dir() -> Path:
    """The folder of Shoal's shipped data (relative field paths of presets resolve here)."""
    return Path(__file__).parent / "data"


def sha256(path: str | os.PathLike[str]) -> str:
    """SHA-256 of a file's bytes (hex), cached by path, size and modification time."""
    st = os.stat(path)
    key = (os.fspath(path), st.st_size, st.st_mtime_ns)
    if key not in _HASHES:
        h = hashlib.sha256()
        with open(path, "rb") as f:
            for block in iter(lambda: f.read(1 << 20), b""):
                h.update(block)
        _HASHES[key] = h.hexdigest()
    return _HASHES[key]


def _xarray() -> Any:
    try:
        import xarray
    except ImportError as e:  # pragma: no cover - the dev install has it
        raise ScenarioError(
            "a gridded flow reads NetCDF with xarray and netCDF4 (or h5netcdf), which are not "
            "installed: pip install 'shoal[currents]'"
        ) from e
    return xarray


def _open(xr: Any, path: str) -> Any:
    errors = []
    for engine in ("netcdf4", "h5netcdf", "scipy"):
        try:
            return xr.open_dataset(path, engine=engine, decode_times=False, mask_and_scale=True)
        except (ValueError, OSError, ImportError, TypeError) as e:
            errors.append(f"{engine}: {e}")
    raise ScenarioError(f"{path}: not a NetCDF file any engine reads ({'; '.join(errors)})")


def _find_variable(ds: Any, role: str, given: str | None, path: str) -> str | None:
    if given is not None:
        if given not in ds.data_vars:
            raise ScenarioError(
                f"{path}: variable {given!r} (flow.variables.{role}) is not in the file; it "
                f"has {sorted(map(str, ds.data_vars))}"
            )
        return given
    for name, var in ds.data_vars.items():
        if var.attrs.get("standard_name") in STANDARD_NAMES[role]:
            return str(name)
    for name in COMMON_NAMES[role]:
        if name in ds.data_vars:
            return name
    if role == "up":
        return None
    raise ScenarioError(
        f"{path}: no {role}ward velocity: no variable has standard_name "
        f"{' or '.join(STANDARD_NAMES[role])}, none is named {', '.join(COMMON_NAMES[role])} "
        f"(the file has {sorted(map(str, ds.data_vars))}); name it with "
        f'[flow.variables] {role} = "…"'
    )


def _role(ds: Any, dim: str) -> str | None:
    """What a dimension is: time, depth, lat, lon, x, y (by CF attributes, then by name)."""
    coord = ds[dim] if dim in ds.variables else None
    attrs = coord.attrs if coord is not None else {}
    axis = str(attrs.get("axis", "")).upper()
    std = str(attrs.get("standard_name", ""))
    units = str(attrs.get("units", ""))
    name = dim.lower()
    if axis == "T" or std == "time" or " since " in units or name in ("time", "t"):
        return "time"
    if (
        axis == "Z"
        or std in ("depth", "height", "altitude")
        or "positive" in attrs
        or name in ("depth", "z", "lev", "level", "deptht", "depthu", "depthv", "depthw")
    ):
        return "depth"
    if (
        std == "latitude"
        or units in ("degrees_north", "degree_north", "degrees_N")
        or name
        in (
            "lat",
            "latitude",
        )
    ):
        return "lat"
    if (
        std == "longitude"
        or units in ("degrees_east", "degree_east", "degrees_E")
        or name
        in (
            "lon",
            "longitude",
        )
    ):
        return "lon"
    if std == "projection_x_coordinate" or axis == "X" or name == "x":
        return "x"
    if std == "projection_y_coordinate" or axis == "Y" or name == "y":
        return "y"
    return None


def _seconds(ds: Any, dim: str, path: str, start_time: Any) -> NDArray[np.float64]:
    coord = ds[dim]
    units = str(coord.attrs.get("units", "seconds"))
    m = re.match(r"^\s*(\w+)(?:\s+since\s+(.+?))?\s*$", units)
    if m is None or m.group(1).lower() not in _TIME_UNITS:
        raise ScenarioError(f"{path}: coordinate {dim}: time units {units!r} are not CF units")
    scale = _TIME_UNITS[m.group(1).lower()]
    raw = np.asarray(coord.values, dtype=np.float64)
    if start_time is None:
        origin = raw[0] if raw.size else 0.0
    elif isinstance(start_time, int | float):
        origin = (raw[0] if raw.size else 0.0) + float(start_time) / scale
    else:
        if m.group(2) is None:
            raise ScenarioError(
                f"{path}: coordinate {dim}: flow.start_time {start_time!r} is a date but the "
                f"time units {units!r} have no reference date"
            )
        origin = _date_number(str(start_time), units, str(coord.attrs.get("calendar", "")), path)
    return (raw - origin) * scale


def _date_number(date: str, units: str, calendar: str, path: str) -> float:
    try:
        d = _dt.datetime.fromisoformat(date)
    except ValueError as e:
        raise ScenarioError(
            f"flow.start_time: {date!r} is not an ISO 8601 date (e.g. 2024-03-01T06:00:00)"
        ) from e
    try:
        import cftime
    except ImportError as e:  # pragma: no cover - netCDF4 brings cftime
        raise ScenarioError("flow.start_time as a date needs cftime: pip install cftime") from e
    cal = calendar or "standard"
    try:
        c = cftime.datetime(d.year, d.month, d.day, d.hour, d.minute, d.second, calendar=cal)
        return float(cftime.date2num(c, units, calendar=cal))
    except ValueError as e:
        raise ScenarioError(f"{path}: flow.start_time {date!r}: {e}") from e


def _ascending(values: NDArray[np.float64], dim: str, path: str) -> bool:
    """True when the axis increases, False when it decreases; refuses anything else."""
    if values.size < 2:
        return True
    d = np.diff(values)
    if np.all(d > 0):
        return True
    if np.all(d < 0):
        return False
    i = int(np.argmax(d <= 0) if values[1] > values[0] else np.argmax(d >= 0))
    raise ScenarioError(
        f"{path}: coordinate {dim} is not strictly monotonic (values {i} and {i + 1}: "
        f"{values[i]} and {values[i + 1]})"
    )


def _window(axis: NDArray[np.float64], need: Sequence[float]) -> slice:
    """The nodes covering [need[0], need[1]] plus one beyond each side (where there is one)."""
    lo = int(np.searchsorted(axis, need[0], side="right")) - 1
    hi = int(np.searchsorted(axis, need[1], side="left"))
    return slice(max(lo, 0), min(hi, axis.size - 1) + 1)


def read_field(request: Mapping[str, Any]) -> dict[str, Any]:
    """Read one field file for the core (the registered reader of gridded flows).

    ``request``: ``file`` (absolute path), ``config`` (the ``[flow]`` table), ``region``
    (``north``, ``east``, ``depth``, ``time`` ranges on Shoal's axes) and ``max_values``.
    Returns the axes (float64: ``time`` s, ``depth`` m down, ``north`` m, ``east`` m), the
    ``velocity`` (float32, (time, depth, north, east, 3): north, east, down), the file's
    ``sha256`` and a ``description``. Errors are :class:`shoal.ScenarioError` naming the file
    and the variable.
    """
    path = str(request["file"])
    cfg = request["config"]
    region = request["region"]
    st = os.stat(path)
    key = (
        path,
        st.st_size,
        st.st_mtime_ns,
        repr(sorted((k, repr(v)) for k, v in cfg.items() if k != "sha256")),
        repr(sorted(region.items())),
        int(request["max_values"]),
    )
    if key in _CACHE:
        _CACHE.move_to_end(key)
        return _CACHE[key]
    out = _read(path, cfg, region, int(request["max_values"]))
    _CACHE[key] = out
    while len(_CACHE) > 1 and (
        len(_CACHE) > _CACHE_SIZE
        or sum(v["velocity"].nbytes for v in _CACHE.values()) > _CACHE_BYTES
    ):
        _CACHE.popitem(last=False)
    return out


def _read(path: str, cfg: Mapping[str, Any], region: Mapping[str, Any], max_values: int) -> dict:
    xr = _xarray()
    digest = sha256(path)
    given = cfg.get("variables", {}) or {}
    with _open(xr, path) as ds:
        names = {r: _find_variable(ds, r, given.get(r), path) for r in ("east", "north", "up")}
        east = ds[names["east"]]
        dims = tuple(map(str, east.dims))
        roms = [d for d in dims if d in _ROMS_DIMS]
        if roms:
            raise ScenarioError(
                f"{path}: variable {names['east']} is on ROMS' native grid (dimensions "
                f"{', '.join(roms)}): staggered, terrain-following grids are not read; "
                "interpolate u, v (and w) to depth levels on one rectilinear grid first "
                "(docs/currents.md)"
            )
        for r in ("north", "up"):
            if names[r] is not None and tuple(map(str, ds[names[r]].dims)) != dims:
                raise ScenarioError(
                    f"{path}: variables {names['east']} and {names[r]} are on different "
                    f"grids ({dims} and {tuple(map(str, ds[names[r]].dims))}): staggered "
                    "grids are not read; put every component on one grid"
                )
        roles: dict[str, str] = {}
        squeeze: list[str] = []
        for d in dims:
            r = _role(ds, d)
            if r is None or r in roles:
                if ds.sizes[d] == 1:
                    squeeze.append(d)
                    continue
                raise ScenarioError(
                    f"{path}: variable {names['east']}: dimension {d!r} is not a CF time, "
                    "depth, latitude/longitude or x/y axis"
                )
            roles[r] = d
        geographic = "lat" in roles or "lon" in roles
        metric = "x" in roles or "y" in roles
        if geographic and metric:
            raise ScenarioError(f"{path}: variable {names['east']} mixes degrees and metres")
        hx, hy = ("lat", "lon") if geographic else ("y", "x")
        for r in (hx, hy):
            if r not in roles:
                raise ScenarioError(
                    f"{path}: variable {names['east']} has no {r} axis (dimensions {dims})"
                )
        for d in roles.values():
            if d not in ds.variables or ds[d].ndim != 1:
                raise ScenarioError(
                    f"{path}: coordinate {d} is missing or not 1-D: only rectilinear grids are "
                    "read (curvilinear ones: regrid first)"
                )
        origin = cfg.get("origin")
        if geographic and origin is None:
            raise ScenarioError(
                f"flow.origin: {path} has latitude/longitude coordinates; give origin = "
                "[latitude, longitude] in degrees of the workspace's x = 0, y = 0"
            )
        # Axes on Shoal's frame.
        axes: dict[str, NDArray[np.float64]] = {}
        if "time" in roles:
            axes["time"] = _seconds(ds, roles["time"], path, cfg.get("start_time"))
        if "depth" in roles:
            z = np.asarray(ds[roles["depth"]].values, dtype=np.float64)
            up = str(ds[roles["depth"]].attrs.get("positive", "down")).lower() == "up"
            axes["depth"] = -z if up else z
        if geographic:
            lat0, lon0 = float(origin[0]), float(origin[1])
            lat = np.asarray(ds[roles["lat"]].values, dtype=np.float64)
            lon = np.asarray(ds[roles["lon"]].values, dtype=np.float64)
            dlon = (lon - lon0 + 180.0) % 360.0 - 180.0
            axes["north"] = EARTH_RADIUS * np.radians(lat - lat0)
            axes["east"] = EARTH_RADIUS * np.cos(np.radians(lat0)) * np.radians(dlon)
        else:
            o = origin if origin is not None else (0.0, 0.0)
            for r, key, off in (("y", "north", o[0]), ("x", "east", o[1])):
                c = np.asarray(ds[roles[r]].values, dtype=np.float64)
                units = str(ds[roles[r]].attrs.get("units", "m")).lower()
                scale = {"m": 1.0, "meter": 1.0, "meters": 1.0, "metre": 1.0, "km": 1e3}.get(units)
                if scale is None:
                    raise ScenarioError(
                        f"{path}: coordinate {roles[r]}: units {units!r} are not metres"
                    )
                axes[key] = c * scale - float(off)
        role_of = {"time": "time", "depth": "depth", "north": hx, "east": hy}
        sel: dict[str, slice] = {}
        for key, a in list(axes.items()):
            d = roles[role_of[key]]
            if not _ascending(a, d, path):
                a = a[::-1]
                sel[d] = slice(None, None, -1)
            axes[key] = a
        # Cut down to the region (one node beyond each side).
        cut: dict[str, slice] = {}
        for key in ("time", "north", "east"):
            if key in axes and axes[key].size > 1:
                cut[key] = _window(axes[key], region[key])
        if "depth" in axes and axes["depth"].size > 1:
            cut["depth"] = _window(axes["depth"], [axes["depth"][0], region["depth"][1]])
        for key, s in cut.items():
            axes[key] = axes[key][s]
        shape = [axes[k].size if k in axes else 1 for k in ("time", "depth", "north", "east")]
        total = 3 * int(np.prod(shape))
        if total > max_values:
            raise ScenarioError(
                f"{path}: the field needed is {shape} nodes × 3 components = {total} values, "
                f"more than the limit of {max_values} values (MAX_GRID_VALUES): cut the file "
                "down to the workspace and the episode"
            )
        order = [roles[role_of[k]] for k in ("time", "depth", "north", "east") if k in axes]

        def values(name: str) -> NDArray[np.float32]:
            var = ds[name].isel({d: 0 for d in squeeze}) if squeeze else ds[name]
            index: dict[str, Any] = {}
            for key in ("time", "depth", "north", "east"):
                d = roles.get(role_of[key])
                if d is None:
                    continue
                flip = sel.get(d)
                n = ds.sizes[d]
                s = cut.get(key, slice(None))
                idx = np.arange(n)[::-1] if flip is not None else np.arange(n)
                index[d] = idx[s]
            var = var.isel(index).transpose(*order)
            units = str(ds[name].attrs.get("units", "m s-1")).strip()
            scale = _SPEED_UNITS.get(units)
            if scale is None:
                raise ScenarioError(
                    f"{path}: variable {name}: units {units!r} are not a speed Shoal knows "
                    f"({', '.join(sorted(set(_SPEED_UNITS)))})"
                )
            a = np.asarray(var.values, dtype=np.float64) * scale
            return a.reshape(shape).astype(np.float32)

        comps = [values(names["north"]), values(names["east"])]
        comps.append(-values(names["up"]) if names["up"] is not None else np.zeros_like(comps[0]))
    filled = 0
    for comp, role in zip(comps, ("north", "east", "up"), strict=True):
        bad = ~np.isfinite(comp)
        if not bad.any():
            continue
        if cfg.get("land", "error") == "zero":
            filled += int(bad.sum())
            comp[bad] = 0.0
            continue
        i = np.unravel_index(int(np.argmax(bad)), bad.shape)
        where = ", ".join(
            f"{k} {axes[k][j] if k in axes else 0.0:g}"
            for k, j in zip(("time", "depth", "north", "east"), i, strict=True)
        )
        raise ScenarioError(
            f"{path}: variable {names[role]}: {int(bad.sum())} missing values (land, below the "
            f"sea floor or _FillValue) in the region flown, the first at {where} (s, m); "
            'set [flow] land = "zero" for still water there, or move the workspace'
        )
    velocity = np.ascontiguousarray(np.stack(comps, axis=-1), dtype=np.float32)
    described = f"{Path(path).name}: north {names['north']}, east {names['east']}, " + (
        f"up {names['up']}" if names["up"] else "no vertical velocity"
    )
    if filled:
        described += f"; {filled} missing values set to 0 (land)"
    return {
        "time": axes.get("time", np.zeros(1)).astype(np.float64),
        "depth": axes.get("depth", np.zeros(1)).astype(np.float64),
        "north": axes["north"].astype(np.float64),
        "east": axes["east"].astype(np.float64),
        "velocity": velocity,
        "sha256": digest,
        "description": described,
    }


def write_field(
    path: str | os.PathLike[str],
    *,
    time: ArrayLike,
    depth: ArrayLike,
    north: ArrayLike,
    east: ArrayLike,
    velocity: ArrayLike,
    origin: Sequence[float] | None = None,
    start: str = "2024-01-01T00:00:00",
    format: str = "NETCDF4",
    attrs: Mapping[str, str] | None = None,
    least_significant_digit: int | None = None,
) -> None:
    """Write a field on Shoal's axes as a CF NetCDF file.

    ``velocity`` is (time, depth, north, east, 3) in m/s with the components north, east,
    down. With ``origin = (lat, lon)`` the horizontal axes are written as latitude/longitude
    (the inverse of the reader's projection), else as metric ``y`` (north) and ``x`` (east).
    ``format``: ``NETCDF4`` (compressed) or ``NETCDF3_CLASSIC``; ``least_significant_digit``
    (NetCDF-4): keep that many decimals (m/s) for a smaller file.
    """
    xr = _xarray()
    v = np.asarray(velocity, dtype=np.float32)
    t, z = np.asarray(time, dtype=np.float64), np.asarray(depth, dtype=np.float64)
    n, e = np.asarray(north, dtype=np.float64), np.asarray(east, dtype=np.float64)
    if v.shape != (t.size, z.size, n.size, e.size, 3):
        raise ValueError(
            f"velocity has shape {v.shape}, the axes need {(t.size, z.size, n.size, e.size, 3)}"
        )
    if origin is not None:
        lat0, lon0 = float(origin[0]), float(origin[1])
        hy = ("latitude", lat0 + np.degrees(n / EARTH_RADIUS))
        hx = ("longitude", lon0 + np.degrees(e / (EARTH_RADIUS * np.cos(np.radians(lat0)))))
        hattrs = (
            {"standard_name": "latitude", "units": "degrees_north", "axis": "Y"},
            {"standard_name": "longitude", "units": "degrees_east", "axis": "X"},
        )
    else:
        hy, hx = ("y", n), ("x", e)
        hattrs = (
            {"standard_name": "projection_y_coordinate", "units": "m", "axis": "Y"},
            {"standard_name": "projection_x_coordinate", "units": "m", "axis": "X"},
        )
    dims = ("time", "depth", hy[0], hx[0])
    coords = {
        "time": ("time", t, {"standard_name": "time", "units": f"seconds since {start}",
                             "calendar": "standard", "axis": "T"}),
        "depth": ("depth", z, {"standard_name": "depth", "units": "m", "positive": "down",
                               "axis": "Z"}),
        hy[0]: (hy[0], hy[1], hattrs[0]),
        hx[0]: (hx[0], hx[1], hattrs[1]),
    }  # fmt: skip
    speed = {"units": "m s-1"}
    data = {
        "uo": (dims, v[..., 1], {**speed, "standard_name": "eastward_sea_water_velocity"}),
        "vo": (dims, v[..., 0], {**speed, "standard_name": "northward_sea_water_velocity"}),
        "wo": (dims, -v[..., 2], {**speed, "standard_name": "upward_sea_water_velocity"}),
    }
    ds = xr.Dataset(data, coords=coords, attrs={"Conventions": "CF-1.8", **(attrs or {})})
    encoding: dict[str, dict[str, Any]] = {}
    if format == "NETCDF4":
        for k in data:
            encoding[k] = {"zlib": True, "complevel": 9, "shuffle": True, "_FillValue": -999.0}
            if least_significant_digit is not None:
                encoding[k]["least_significant_digit"] = least_significant_digit
    else:
        for k in data:
            encoding[k] = {"_FillValue": np.float32(-999.0)}
    for k in ("time", "depth", hy[0], hx[0]):
        encoding[k] = {"_FillValue": None}
    ds.to_netcdf(path, format=format, encoding=encoding)

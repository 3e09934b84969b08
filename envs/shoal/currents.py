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

import contextlib
import datetime as _dt
import hashlib
import os
import re
import warnings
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
#: What a component (``[[flow.components]]``) may also be found by: tidal currents and the
#: waves' Stokes drift (CMEMS ships them as their own variables and products).
EXTRA_NAMES: dict[str, tuple[str, ...]] = {
    "east": (
        "eastward_sea_water_velocity_due_to_tides",
        "sea_surface_wave_stokes_drift_eastward_velocity",
        "sea_surface_wave_stokes_drift_x_velocity",
    ),
    "north": (
        "northward_sea_water_velocity_due_to_tides",
        "sea_surface_wave_stokes_drift_northward_velocity",
        "sea_surface_wave_stokes_drift_y_velocity",
    ),
    "up": (),
}
COMMON_NAMES: dict[str, tuple[str, ...]] = {
    "east": ("uo", "water_u", "u", "uoce", "vozocrtx"),
    "north": ("vo", "water_v", "v", "voce", "vomecrty"),
    "up": ("wo", "water_w", "w", "vovecrtz"),
}
#: ROMS' native grid (staggered Arakawa-C, terrain-following s-coordinates): refused.
#: (A field on ROMS' rho points, sliced to depth levels, is a curvilinear grid and is read.)
_ROMS_DIMS = ("xi_u", "xi_v", "xi_psi", "eta_u", "eta_v", "eta_psi", "s_rho", "s_w")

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

#: The velocity components, in Shoal's order (north, east, down is −up), and the axes.
ROLES = ("north", "east", "up")
AXES = ("time", "depth", "north", "east")
#: Longest axis a file may declare, and the largest storage chunk of a velocity variable
#: (reading one value decompresses its whole chunk): checked from the metadata, before any
#: value is read.
MAX_AXIS = 1 << 22
MAX_CHUNK_BYTES = 256 << 20
_LENGTH_UNITS = {
    "m": 1.0, "meter": 1.0, "meters": 1.0, "metre": 1.0, "metres": 1.0, "km": 1e3,
    "kilometer": 1e3, "kilometers": 1e3, "kilometre": 1e3, "kilometres": 1e3,
}  # fmt: skip
#: Content hashes, by what identifies a file's content on disk: device, inode, size,
#: modification and change times (the change time moves on every write and cannot be set
#: back, so a rewritten file of the same size and modification time is hashed again).
_HASHES: dict[tuple[int, ...], str] = {}
_SIGNATURES = (b"CDF\x01", b"CDF\x02", b"CDF\x05", b"\x89HDF\r\n\x1a\n")


def data_dir() -> Path:
    """The folder of Shoal's shipped data (relative field paths of presets resolve here)."""
    return Path(__file__).parent / "data"


def _stat_key(path: str) -> tuple[int, ...]:
    st = os.stat(path)
    return (st.st_dev, st.st_ino, st.st_size, st.st_mtime_ns, st.st_ctime_ns)


def sha256(path: str | os.PathLike[str]) -> str:
    """SHA-256 (hex) of a field's content: a file's bytes, or a Zarr store's files (names and
    bytes, in name order). Cached by the file's identity on disk (:data:`_HASHES`). A file
    that is not NetCDF-3, HDF5/NetCDF-4 or a Zarr store is refused before it is read."""
    p = os.fspath(path)
    if os.path.isdir(p):
        h = hashlib.sha256()
        for f in sorted(Path(p).rglob("*")):
            if f.is_file():
                h.update(str(f.relative_to(p)).encode() + b"\0")
                h.update(_file_digest(str(f)).encode())
        return h.hexdigest()
    with open(p, "rb") as f:
        head = f.read(8)
    if not any(head.startswith(s) for s in _SIGNATURES) and not _userblock_hdf5(p):
        raise ScenarioError(f"{p}: not a NetCDF file (neither NetCDF-3 nor HDF5 / NetCDF-4)")
    return _file_digest(p)


def _userblock_hdf5(path: str) -> bool:
    """HDF5 files may start after a user block of 512, 1024, 2048 … bytes."""
    with open(path, "rb") as f:
        for at in (512, 1024, 2048, 4096, 8192):
            f.seek(at)
            if f.read(8) == _SIGNATURES[-1]:
                return True
    return False


def _file_digest(path: str) -> str:
    key = _stat_key(path)
    if key not in _HASHES:
        h = hashlib.sha256()
        with open(path, "rb") as f:
            for block in iter(lambda: f.read(1 << 20), b""):
                h.update(block)
        _HASHES[key] = h.hexdigest()
    return _HASHES[key]


def _check_storage(path: str) -> None:
    """Refuse HDF5 storage that reads other files: datasets stored in external raw files,
    virtual datasets, external links and object or region references. (NetCDF-3 and Zarr
    stores hold their values in themselves.)"""
    if os.path.isdir(path):
        root = Path(path).resolve()
        for f in Path(path).rglob("*"):
            if f.is_symlink() and not f.resolve().is_relative_to(root):
                raise ScenarioError(
                    f"{path}: {f.relative_to(path)} links to {f.resolve()}, outside the store: a "
                    "field must hold its own values"
                )
        return
    try:
        import h5py
    except ImportError:  # pragma: no cover - h5netcdf brings h5py
        h5py = None
    if h5py is None or not h5py.is_hdf5(path):
        return
    bad: list[str] = []
    with h5py.File(path, "r") as f:

        def link(name: str, info: Any) -> None:
            if isinstance(info, h5py.ExternalLink):
                bad.append(f"{name} is an external link to {info.filename}")

        def item(name: str, obj: Any) -> None:
            if not isinstance(obj, h5py.Dataset):
                return
            if obj.external:
                bad.append(f"{name} is stored in the outside file {obj.external[0][0]!r}")
            elif obj.is_virtual:
                bad.append(f"{name} is a virtual dataset mapping other files")
            elif h5py.check_dtype(ref=obj.dtype) is not None:
                bad.append(f"{name} holds HDF5 references")

        f.visititems_links(lambda name, lk: link(name, f.get(name, getlink=True)))
        f.visititems(item)
    if bad:
        raise ScenarioError(
            f"{path}: {bad[0]}: a field file must hold its own values (external storage, "
            "virtual datasets, external links and references are refused)"
        )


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
    if os.path.isdir(path):
        opts = {"decode_times": False, "mask_and_scale": True, "chunks": None}
        for consolidated in (True, False):
            try:
                with warnings.catch_warnings():
                    warnings.simplefilter("ignore")  # zarr's notes on metadata formats
                    return xr.open_zarr(path, consolidated=consolidated, **opts)
            except (ValueError, OSError, ImportError, TypeError, KeyError) as e:
                errors.append(f"zarr: {e}")
        raise ScenarioError(f"{path}: not a Zarr store xarray reads ({errors[-1]})")
    for engine in ("netcdf4", "h5netcdf", "scipy"):
        try:
            return xr.open_dataset(path, engine=engine, decode_times=False, mask_and_scale=True)
        except (ValueError, OSError, ImportError, TypeError) as e:
            errors.append(f"{engine}: {e}")
    raise ScenarioError(f"{path}: not a NetCDF file any engine reads ({'; '.join(errors)})")


def _candidates(ds: Any, role: str, extra: bool) -> list[str]:
    names = STANDARD_NAMES[role] + (EXTRA_NAMES[role] if extra else ())
    return [str(n) for n, v in ds.data_vars.items() if v.attrs.get("standard_name") in names]


def _find_variable(
    ds: Any, role: str, given: str | None, path: str, *, component: bool = False
) -> str | None:
    if given is not None:
        if given not in ds.data_vars:
            raise ScenarioError(
                f"{path}: variable {given!r} (flow.variables.{role}) is not in the file; it "
                f"has {sorted(map(str, ds.data_vars))}"
            )
        return given
    found = _candidates(ds, role, extra=False) or (
        _candidates(ds, role, extra=True) if component else []
    )
    if not found:
        found = [n for n in COMMON_NAMES[role] if n in ds.data_vars][:1]
    if len(found) > 1:
        # A depth-dependent variable beats a bottom or surface one (HYCOM's water_u beside
        # water_u_bottom); what remains must be one.
        most = max(ds[n].ndim for n in found)
        found = [n for n in found if ds[n].ndim == most]
    if len(found) > 1:
        raise ScenarioError(
            f"{path}: {len(found)} variables could be the {role}ward velocity "
            f"({', '.join(found)}, on the same dimensions); name the one to fly with "
            f'[flow.variables] {role} = "…"'
        )
    if found:
        return found[0]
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
        or name in ("lat", "latitude", "nav_lat", "lat_rho")
    ):
        return "lat"
    if (
        std == "longitude"
        or units in ("degrees_east", "degree_east", "degrees_E")
        or name in ("lon", "longitude", "nav_lon", "lon_rho")
    ):
        return "lon"
    if std == "grid_latitude" or name == "rlat":
        return "rlat"
    if std == "grid_longitude" or name == "rlon":
        return "rlon"
    if std == "projection_x_coordinate" or axis == "X" or name == "x":
        return "x"
    if std == "projection_y_coordinate" or axis == "Y" or name == "y":
        return "y"
    return None


def _sizes_check(ds: Any, name: str, path: str) -> None:
    """Refuse, from the metadata alone, axes and storage chunks too large to be a field."""
    if ds[name].dtype.kind not in "fiu":
        raise ScenarioError(f"{path}: variable {name} holds {ds[name].dtype} values, not numbers")
    for d in ds[name].dims:
        if ds.sizes[d] > MAX_AXIS:
            raise ScenarioError(
                f"{path}: dimension {d} of variable {name} declares {ds.sizes[d]} nodes, more "
                f"than the limit of {MAX_AXIS} along one axis"
            )
    chunks = ds[name].encoding.get("chunksizes")
    if chunks:
        size = int(np.prod([int(c) for c in chunks], dtype=np.float64)) * ds[name].dtype.itemsize
        if size > MAX_CHUNK_BYTES:
            raise ScenarioError(
                f"{path}: variable {name} is stored in chunks of {size} bytes ({tuple(chunks)}), "
                f"more than the limit of {MAX_CHUNK_BYTES} (reading one value decompresses a "
                "whole chunk): rechunk the file (e.g. nccopy -c)"
            )


def _coordinates_2d(ds: Any, name: str) -> tuple[str, str] | None:
    """The 2-D latitude and longitude variables of a curvilinear grid, if the variable has them."""
    var = ds[name]
    pool = [*map(str, var.coords), *str(var.encoding.get("coordinates", "")).split()]
    pool += [str(v) for v in ds.variables if str(v) not in pool]
    found: dict[str, str] = {}
    for c in pool:
        if c not in ds.variables or ds[c].ndim != 2 or not set(ds[c].dims) <= set(var.dims):
            continue
        r = _role(ds, c)
        if r in ("lat", "lon") and r not in found:
            found[r] = c
    if "lat" in found and "lon" in found and ds[found["lat"]].dims == ds[found["lon"]].dims:
        return found["lat"], found["lon"]
    return None


def _rotated_pole(ds: Any, name: str, path: str, rlat: str, rlon: str) -> tuple[Any, Any]:
    """True latitude/longitude (2-D, degrees) of a rotated-pole grid (CF
    ``rotated_latitude_longitude``)."""
    gm = str(ds[name].attrs.get("grid_mapping", ds[name].encoding.get("grid_mapping", "")))
    attrs = ds[gm].attrs if gm in ds.variables else {}
    if attrs.get("grid_mapping_name") != "rotated_latitude_longitude":
        raise ScenarioError(
            f"{path}: variable {name} is on grid_latitude/grid_longitude axes without a "
            "rotated_latitude_longitude grid_mapping: the pole is unknown"
        )
    if float(attrs.get("north_pole_grid_longitude", 0.0)) != 0.0:
        raise ScenarioError(f"{path}: grid mapping {gm}: north_pole_grid_longitude ≠ 0 is not read")
    pl = np.radians(float(attrs["grid_north_pole_latitude"]))
    pn = np.radians(float(attrs["grid_north_pole_longitude"]))
    la, lo = np.meshgrid(
        np.radians(np.asarray(ds[rlat].values, float)),
        np.radians(np.asarray(ds[rlon].values, float)),
        indexing="ij",
    )
    # The rotated frame's axes in geographic Cartesian coordinates: z' the grid's pole, x' the
    # grid's (0, 0) on the meridian opposite the pole's, y' = z' × x'.
    ez = np.array([np.cos(pl) * np.cos(pn), np.cos(pl) * np.sin(pn), np.sin(pl)])
    ex = np.array([-np.sin(pl) * np.cos(pn), -np.sin(pl) * np.sin(pn), np.cos(pl)])
    ey = np.cross(ez, ex)
    r = (
        (np.cos(la) * np.cos(lo))[..., None] * ex
        + (np.cos(la) * np.sin(lo))[..., None] * ey
        + np.sin(la)[..., None] * ez
    )
    lat = np.degrees(np.arcsin(np.clip(r[..., 2], -1.0, 1.0)))
    lon = np.degrees(np.arctan2(r[..., 1], r[..., 0]))
    return lat, lon


class _Layout:
    """One file's velocity variables and axes on Shoal's frame (before cutting)."""

    def __init__(
        self, ds: Any, path: str, cfg: Mapping[str, Any], given: Mapping[str, Any], comp: bool
    ) -> None:
        self.ds, self.path = ds, path
        names = {
            r: _find_variable(ds, r, given.get(r), path, component=comp)
            for r in ("east", "north", "up")
        }
        self.names = names
        east = ds[names["east"]]
        dims = tuple(map(str, east.dims))
        roms = [d for d in dims if d in _ROMS_DIMS]
        if roms:
            raise ScenarioError(
                f"{path}: variable {names['east']} is on ROMS' native grid (dimensions "
                f"{', '.join(roms)}): staggered, terrain-following grids are not read; "
                "interpolate u, v (and w) to depth levels on one grid first "
                "(docs/currents.md)"
            )
        for r in ("north", "up"):
            if names[r] is not None and tuple(map(str, ds[names[r]].dims)) != dims:
                raise ScenarioError(
                    f"{path}: variables {names['east']} and {names[r]} are on different "
                    f"grids ({dims} and {tuple(map(str, ds[names[r]].dims))}): staggered "
                    "grids are not read; put every component on one grid"
                )
        for n in names.values():
            if n is not None:
                _sizes_check(ds, n, path)
        # Horizontal axes: 2-D latitude/longitude (curvilinear), rotated pole, or 1-D.
        curv = _coordinates_2d(ds, names["east"])
        horizontal: tuple[str, ...] = ()
        self.lat2: Any = None
        if curv is not None:
            horizontal = tuple(map(str, ds[curv[0]].dims))
            self.lat2 = np.asarray(ds[curv[0]].values, dtype=np.float64)
            self.lon2 = np.asarray(ds[curv[1]].values, dtype=np.float64)
            self.grid = f"curvilinear ({curv[0]}, {curv[1]})"
        else:
            rot = {_role(ds, d): d for d in dims if _role(ds, d) in ("rlat", "rlon")}
            if len(rot) == 2:
                horizontal = (rot["rlat"], rot["rlon"])
                self.lat2, self.lon2 = _rotated_pole(
                    ds, names["east"], path, rot["rlat"], rot["rlon"]
                )
                self.grid = "rotated pole"
        if self.lat2 is not None:
            for r in ("east", "north"):
                std = str(ds[names[r]].attrs.get("standard_name", ""))
                if r not in std:
                    raise ScenarioError(
                        f"{path}: variable {names[r]} on a {self.grid} grid has standard_name "
                        f"{std or 'none'}: only true {r}ward components are read there "
                        "(grid-relative ones must be rotated to east and north first)"
                    )
        roles: dict[str, str] = {}
        squeeze: list[str] = []
        for d in dims:
            if d in horizontal:
                roles[("hy", "hx")[horizontal.index(d)]] = d
                continue
            r = _role(ds, d)
            if r is None or r in roles or r in ("rlat", "rlon"):
                if ds.sizes[d] == 1:
                    squeeze.append(d)
                    continue
                raise ScenarioError(
                    f"{path}: variable {names['east']}: dimension {d!r} is not a CF time, "
                    "depth, latitude/longitude or x/y axis"
                )
            roles[r] = d
        self.squeeze = squeeze
        if self.lat2 is None:
            geographic = "lat" in roles or "lon" in roles
            if geographic and ("x" in roles or "y" in roles):
                raise ScenarioError(f"{path}: variable {names['east']} mixes degrees and metres")
            hy, hx = ("lat", "lon") if geographic else ("y", "x")
            for r in (hy, hx):
                if r not in roles:
                    raise ScenarioError(
                        f"{path}: variable {names['east']} has no {r} axis (dimensions {dims})"
                    )
                roles[("hy", "hx")[(hy, hx).index(r)]] = roles.pop(r)
            for d in (roles["hy"], roles["hx"]):
                if d not in ds.variables or ds[d].ndim != 1:
                    raise ScenarioError(
                        f"{path}: coordinate {d} is missing or not 1-D, and the file has no 2-D "
                        "latitude/longitude for it"
                    )
        else:
            geographic = True
        for key in ("time", "depth"):
            d = roles.get(key)
            if d is not None and (d not in ds.variables or ds[d].ndim != 1):
                raise ScenarioError(f"{path}: coordinate {d} is missing or not 1-D")
        self.roles = roles
        self.geographic = geographic
        origin = cfg.get("origin")
        if geographic:
            if origin is None:
                raise ScenarioError(
                    f"flow.origin: {path} has latitude/longitude coordinates; give origin = "
                    "[latitude, longitude] in degrees of the workspace's x = 0, y = 0"
                )
            if not (-90.0 < float(origin[0]) < 90.0) or not (-360.0 <= float(origin[1]) <= 360.0):
                raise ScenarioError(
                    f"flow.origin: [{origin[0]}, {origin[1]}] is not a latitude in (-90, 90) "
                    "and a longitude in [-360, 360] (degrees)"
                )
        # Depth (positive down), and the horizontal nodes on Shoal's frame.
        self.depth = None
        if "depth" in roles:
            z = np.asarray(ds[roles["depth"]].values, dtype=np.float64)
            up = str(ds[roles["depth"]].attrs.get("positive", "down")).lower() == "up"
            self.depth = -z if up else z
        if self.lat2 is not None:
            self.north2, self.east2 = _project(self.lat2, self.lon2, origin)
            if not (np.all(np.isfinite(self.north2)) and np.all(np.isfinite(self.east2))):
                raise ScenarioError(f"{path}: the 2-D latitude/longitude hold missing values")
        elif geographic:
            lat = np.asarray(ds[roles["hy"]].values, dtype=np.float64)
            lon = np.asarray(ds[roles["hx"]].values, dtype=np.float64)
            self.north, self.east = _project(lat, lon, origin)
        else:
            o = origin if origin is not None else (0.0, 0.0)
            for key, d, off in (("north", roles["hy"], o[0]), ("east", roles["hx"], o[1])):
                c = np.asarray(ds[d].values, dtype=np.float64)
                units = str(ds[d].attrs.get("units", "")).strip().lower()
                if not units:
                    raise ScenarioError(
                        f"{path}: coordinate {d} has no units: a horizontal axis must be "
                        "latitude/longitude in degrees or x/y in m or km (index axes of a "
                        "curvilinear grid need its 2-D latitude/longitude variables)"
                    )
                scale = _LENGTH_UNITS.get(units)
                if scale is None:
                    raise ScenarioError(
                        f"{path}: coordinate {d}: units {units!r} are not metres or km"
                    )
                setattr(self, key, c * scale - float(off))
        self.raw_time: Any = None
        if "time" in roles:
            self.raw_time, self.time_units, self.scale = _time_numbers(ds, roles["time"], path)

    def velocity(self, role: str, index: Mapping[str, Any], order: Sequence[str]) -> Any:
        """One component (m/s, float64, ``order``'s axes) at ``index`` (dimension → indices)."""
        name = self.names[role]
        assert name is not None
        var = self.ds[name]
        if self.squeeze:
            var = var.isel({d: 0 for d in self.squeeze})
        units = str(var.attrs.get("units", "m s-1")).strip()
        scale = _SPEED_UNITS.get(units)
        if scale is None:
            raise ScenarioError(
                f"{self.path}: variable {name}: units {units!r} are not a speed Shoal knows "
                f"({', '.join(sorted(set(_SPEED_UNITS)))})"
            )
        a = np.asarray(var.isel(dict(index)).transpose(*order).values, dtype=np.float64)
        if np.isinf(a).any():
            raise ScenarioError(
                f"{self.path}: variable {name} holds infinite values in the region flown "
                "(missing values must be NaN or the _FillValue)"
            )
        return a * scale


def _project(lat: Any, lon: Any, origin: Sequence[float]) -> tuple[Any, Any]:
    """The local tangent plane about ``origin``: metres north and east."""
    lat0, lon0 = float(origin[0]), float(origin[1])
    dlon = (np.asarray(lon) - lon0 + 180.0) % 360.0 - 180.0
    north = EARTH_RADIUS * np.radians(np.asarray(lat) - lat0)
    east = EARTH_RADIUS * np.cos(np.radians(lat0)) * np.radians(dlon)
    return north, east


def _time_numbers(ds: Any, dim: str, path: str) -> tuple[Any, str, float]:
    coord = ds[dim]
    units = str(coord.attrs.get("units", "seconds"))
    m = re.match(r"^\s*(\w+)(?:\s+since\s+(.+?))?\s*$", units)
    if m is None or m.group(1).lower() not in _TIME_UNITS:
        raise ScenarioError(f"{path}: coordinate {dim}: time units {units!r} are not CF units")
    return np.asarray(coord.values, dtype=np.float64), units, _TIME_UNITS[m.group(1).lower()]


def _order(values: Any, dim: str, path: str, *, cyclic: bool = False) -> Any:
    """Indices that put an axis in increasing order: as it is, reversed, or (a longitude
    axis wrapped about the origin) rolled at its one wrap; anything else is refused."""
    n = values.size
    idx = np.arange(n)
    if n < 2:
        return idx
    d = np.diff(values)
    if np.all(d > 0):
        return idx
    if np.all(d < 0):
        return idx[::-1]
    if cyclic:
        for cand in (idx, idx[::-1]):
            v = values[cand]
            drops = np.flatnonzero(np.diff(v) <= 0)
            if drops.size == 1:
                rolled = np.roll(cand, -(int(drops[0]) + 1))
                if np.all(np.diff(values[rolled]) > 0):
                    return rolled
    i = int(np.argmax(d <= 0) if values[1] > values[0] else np.argmax(d >= 0))
    raise ScenarioError(
        f"{path}: coordinate {dim} is not strictly monotonic (values {i} and {i + 1}: "
        f"{values[i]} and {values[i + 1]})"
    )


def _covers(path: str, name: str, axis: Any, need: Sequence[float], unit: str) -> None:
    """Refuse an axis of several nodes that misses ``need``, wholly or in part."""
    if axis.size < 2:
        return
    lo, hi = float(axis[0]), float(axis[-1])
    if lo <= need[0] + 1e-9 and hi >= need[1] - 1e-9:
        return
    whole = hi < need[0] or lo > need[1]
    raise ScenarioError(
        f"{path}: the field covers {lo:g}–{hi:g}{unit} along {name}, but the workspace and the "
        f"episode need {need[0]:g}–{need[1]:g}{unit} (random offsets and start times "
        f"included){': it lies wholly outside' if whole else ''}"
    )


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


def _window(axis: NDArray[np.float64], need: Sequence[float]) -> slice:
    """The nodes covering [need[0], need[1]] plus one beyond each side (where there is one)."""
    lo = int(np.searchsorted(axis, need[0], side="right")) - 1
    hi = int(np.searchsorted(axis, need[1], side="left"))
    return slice(max(lo, 0), min(hi, axis.size - 1) + 1)


def _chain_times(layouts: Sequence[_Layout], cfg: Mapping[str, Any]) -> Any:
    """The chain's records in seconds from the episode's time origin (one axis over every file,
    in the first file's time units), checked increasing and contiguous."""
    first = layouts[0]
    if first.raw_time is None:
        if len(layouts) > 1:
            raise ScenarioError(f"{first.path}: a chain of files needs a time axis in each")
        return None
    parts = []
    for lay in layouts:
        if lay.raw_time is None:
            raise ScenarioError(f"{lay.path}: a chain of files needs a time axis in each")
        raw = lay.raw_time
        if lay.time_units != first.time_units:
            raw = _convert_time(lay, first)
        parts.append(raw)
    for a, b, prev, lay in zip(parts, parts[1:], layouts, layouts[1:], strict=False):
        if b[0] <= a[-1]:
            raise ScenarioError(
                f"{lay.path}: its first record ({b[0]:g} {first.time_units}) does not follow "
                f"the last of {prev.path} ({a[-1]:g}): chained files must be in time order "
                "without overlap"
            )
    steps = [np.diff(p) for p in parts]
    for i in range(len(parts) - 1):
        gap = parts[i + 1][0] - parts[i][-1]
        inner = [s.max() for s in (steps[i], steps[i + 1]) if s.size]
        if not inner:
            gaps = [parts[j + 1][0] - parts[j][-1] for j in range(len(parts) - 1)]
            inner = [min(gaps)]
        if gap > 1.5 * max(inner) * (1 + 1e-9):
            raise ScenarioError(
                f"{layouts[i + 1].path}: a gap of {gap * first.scale:g} s after "
                f"{layouts[i].path} (records {max(inner) * first.scale:g} s apart): chained "
                "files must be contiguous"
            )
    raw = np.concatenate(parts)
    start = cfg.get("start_time")
    if start is None:
        origin = raw[0]
    elif isinstance(start, int | float):
        origin = raw[0] + float(start) / first.scale
    else:
        if " since " not in first.time_units:
            raise ScenarioError(
                f"{first.path}: coordinate {first.roles['time']}: flow.start_time {start!r} is "
                f"a date but the time units {first.time_units!r} have no reference date"
            )
        cal = str(first.ds[first.roles["time"]].attrs.get("calendar", ""))
        origin = _date_number(str(start), first.time_units, cal, first.path)
    return (raw - origin) * first.scale


def _convert_time(lay: _Layout, first: _Layout) -> Any:
    """A file's time numbers in the first file's units (both CF ``… since <date>``)."""
    if " since " not in lay.time_units or " since " not in first.time_units:
        raise ScenarioError(
            f"{lay.path}: time units {lay.time_units!r} differ from {first.path}'s "
            f"{first.time_units!r}, and without reference dates they cannot be chained"
        )
    import cftime

    cal = str(lay.ds[lay.roles["time"]].attrs.get("calendar", "")) or "standard"
    dates = cftime.num2date(lay.raw_time, lay.time_units, calendar=cal)
    return np.asarray(cftime.date2num(dates, first.time_units, calendar=cal), dtype=np.float64)


def _same_grid(a: _Layout, b: _Layout) -> None:
    def same(x: Any, y: Any) -> bool:
        if x is None or y is None:
            return x is None and y is None
        return bool(np.shape(x) == np.shape(y) and np.allclose(x, y, rtol=0, atol=1e-6))

    pairs = [("depth", a.depth, b.depth)]
    if a.lat2 is not None or b.lat2 is not None:
        pairs += [("north", getattr(a, "north2", None), getattr(b, "north2", None))]
        pairs += [("east", getattr(a, "east2", None), getattr(b, "east2", None))]
    else:
        pairs += [("north", a.north, b.north), ("east", a.east, b.east)]
    for name, x, y in pairs:
        if not same(x, y):
            raise ScenarioError(
                f"{b.path}: its {name} axis differs from {a.path}'s: chained files must share "
                "one grid"
            )
    if a.names != b.names:
        raise ScenarioError(
            f"{b.path}: its velocity variables {a.names} differ from {a.path}'s {b.names}"
        )


def _read_chain(
    files: Sequence[str],
    cfg: Mapping[str, Any],
    given: Mapping[str, Any],
    region: Mapping[str, Any],
    max_values: int,
    *,
    component: bool = False,
) -> tuple[dict[str, Any], list[Any], str]:
    """Read one field (a file, or files chained along time) on Shoal's axes, cut to the
    region: the axes, the three components (north, east, down; float64, NaN where missing)
    and a description."""
    xr = _xarray()
    with contextlib.ExitStack() as stack:
        layouts = []
        for f in files:
            _check_storage(f)
            ds = stack.enter_context(_open(xr, f))
            layouts.append(_Layout(ds, f, cfg, given, component))
        for lay in layouts[1:]:
            _same_grid(layouts[0], lay)
        first = layouts[0]
        time = _chain_times(layouts, cfg)
        path = first.path
        axes: dict[str, Any] = {}
        order: dict[str, Any] = {}
        if time is not None:
            order["time"] = _order(time, first.roles["time"], path)
            axes["time"] = time[order["time"]]
        if first.depth is not None:
            order["depth"] = _order(first.depth, first.roles["depth"], path)
            axes["depth"] = first.depth[order["depth"]]
        need = {"time": region["time"], "north": region["north"], "east": region["east"]}
        if "time" in axes:
            _covers(path, "time", axes["time"], need["time"], " s")
        if "depth" in axes:
            deep = [region["depth"][1], region["depth"][1]]
            _covers(path, "depth", axes["depth"], deep, " m")
        if first.lat2 is not None:
            return _read_curvilinear(layouts, axes, order, need, region, max_values)
        for key, d in (("north", first.roles["hy"]), ("east", first.roles["hx"])):
            a = getattr(first, key)
            order[key] = _order(a, d, path, cyclic=first.geographic and key == "east")
            axes[key] = a[order[key]]
            _covers(path, key, axes[key], need[key], " m")
        cut: dict[str, slice] = {}
        for key in ("time", "north", "east"):
            if key in axes and axes[key].size > 1:
                cut[key] = _window(axes[key], need[key])
        if "depth" in axes and axes["depth"].size > 1:
            cut["depth"] = _window(axes["depth"], [axes["depth"][0], region["depth"][1]])
        for key, s in cut.items():
            axes[key] = axes[key][s]
            order[key] = order[key][s]
        shape = [axes[k].size if k in axes else 1 for k in AXES]
        _budget(path, shape, max_values)
        dim_of = {"time": "time", "depth": "depth", "north": "hy", "east": "hx"}
        dims = [first.roles[dim_of[k]] for k in AXES if k in axes]
        index = {first.roles[dim_of[key]]: order[key] for key in order if key != "time"}
        comps = []
        for role in ROLES:
            if first.names[role] is None:
                comps.append(np.zeros(shape))
                continue
            a = _gather(layouts, role, order.get("time"), index, dims).reshape(shape)
            comps.append(-a if role == "up" else a)
        grid = "latitude/longitude" if first.geographic else "x/y"
        described = (
            f"{Path(path).name}{f' + {len(files) - 1} chained' if len(files) > 1 else ''} "
            f"({grid}): north {first.names['north']}, east {first.names['east']}, "
            + (f"up {first.names['up']}" if first.names["up"] else "no vertical velocity")
        )
        return axes, comps, described


def _gather(
    layouts: Sequence[_Layout],
    role: str,
    records: Any,
    index: Mapping[str, Any],
    dims: Sequence[str],
) -> Any:
    """One component over a chain: ``records`` (indices on the chain's time axis, or None
    without one) read from the files that hold them, with ``index`` on the other axes."""
    if records is None:
        return layouts[0].velocity(role, index, dims)
    lengths = [lay.raw_time.size for lay in layouts]
    starts = np.cumsum([0, *lengths])
    pieces = []
    for k, lay in enumerate(layouts):
        mine = records[(records >= starts[k]) & (records < starts[k + 1])] - starts[k]
        if mine.size:
            pieces.append(lay.velocity(role, {**index, lay.roles["time"]: mine}, dims))
    return np.concatenate(pieces, axis=0)


def _budget(path: str, shape: Sequence[int], max_values: int) -> None:
    total = 3 * int(np.prod(shape, dtype=np.float64))
    if total > max_values:
        raise ScenarioError(
            f"{path}: the field needed is {list(shape)} nodes × 3 components = {total} values, "
            f"more than the limit of {max_values} values (MAX_GRID_VALUES): cut the file down "
            "to the workspace and the episode"
        )


def _read_curvilinear(
    layouts: Sequence[_Layout],
    axes: dict[str, Any],
    order: dict[str, Any],
    need: Mapping[str, Sequence[float]],
    region: Mapping[str, Any],
    max_values: int,
) -> tuple[dict[str, Any], list[Any], str]:
    """Regrid a curvilinear (or rotated-pole) field onto an even north/east grid over the
    region: linear interpolation on the Delaunay triangles of the file's nodes (projected on
    the tangent plane), exact for a field linear in north and east."""
    from scipy.interpolate import LinearNDInterpolator
    from scipy.spatial import Delaunay, QhullError

    first = layouts[0]
    path = first.path
    n2, e2 = first.north2, first.east2
    # The node spacing: the median distance between neighbours along each grid direction.
    steps = [np.hypot(np.diff(n2, axis=k), np.diff(e2, axis=k)).ravel() for k in (0, 1)]
    steps = [s for s in steps if s.size]
    if not steps:
        raise ScenarioError(f"{path}: a curvilinear grid needs at least 2 × 2 nodes")
    h = float(min(np.median(s) for s in steps))
    if not h > 0:
        raise ScenarioError(f"{path}: the 2-D latitude/longitude nodes coincide")
    # The file's nodes near the region (two nodes' margin), as index ranges.
    near = (
        (n2 >= need["north"][0] - 2 * h)
        & (n2 <= need["north"][1] + 2 * h)
        & (e2 >= need["east"][0] - 2 * h)
        & (e2 <= need["east"][1] + 2 * h)
    )
    if not near.any():
        raise ScenarioError(
            f"{path}: the {first.grid} grid spans {n2.min():g}–{n2.max():g} m north and "
            f"{e2.min():g}–{e2.max():g} m east of the origin, but the workspace and the episode "
            f"need {need['north'][0]:g}–{need['north'][1]:g} m north and "
            f"{need['east'][0]:g}–{need['east'][1]:g} m east: it lies wholly outside"
        )
    rows, cols = np.flatnonzero(near.any(axis=1)), np.flatnonzero(near.any(axis=0))
    r = np.arange(max(rows[0] - 1, 0), min(rows[-1] + 2, n2.shape[0]))
    c = np.arange(max(cols[0] - 1, 0), min(cols[-1] + 2, n2.shape[1]))
    pts = np.column_stack([n2[np.ix_(r, c)].ravel(), e2[np.ix_(r, c)].ravel()])
    try:
        tri = Delaunay(pts)
    except QhullError as e:
        raise ScenarioError(f"{path}: the curvilinear nodes near the workspace: {e}") from None

    def even(lo: float, hi: float) -> Any:
        return np.linspace(lo, hi, max(int(np.ceil((hi - lo) / h - 1e-9)) + 1, 2))

    axes["north"], axes["east"] = even(*need["north"]), even(*need["east"])
    qn, qe = np.meshgrid(axes["north"], axes["east"], indexing="ij")
    q = np.column_stack([qn.ravel(), qe.ravel()])
    outside = tri.find_simplex(q) < 0
    if outside.any():
        k = int(np.argmax(outside))
        raise ScenarioError(
            f"{path}: the {first.grid} grid does not cover the workspace and the episode: "
            f"north {q[k, 0]:g} m, east {q[k, 1]:g} m lies outside its nodes (random offsets "
            "included)"
        )
    for key in ("time", "depth"):
        if key in axes and axes[key].size > 1:
            s = (
                _window(axes[key], need[key])
                if key == "time"
                else _window(axes["depth"], [axes["depth"][0], region["depth"][1]])
            )
            axes[key], order[key] = axes[key][s], order[key][s]
    shape = [axes[k].size if k in axes else 1 for k in AXES]
    _budget(path, shape, max_values)
    hy, hx = first.roles["hy"], first.roles["hx"]
    dims = [first.roles[k] for k in ("time", "depth") if k in axes] + [hy, hx]
    index: dict[str, Any] = {hy: r, hx: c}
    if "depth" in order:
        index[first.roles["depth"]] = order["depth"]
    comps = []
    for role in ROLES:
        if first.names[role] is None:
            comps.append(np.zeros(shape))
            continue
        a = _gather(layouts, role, order.get("time"), index, dims)
        flat = a.reshape(-1, r.size * c.size).T  # (nodes, records × levels)
        out = LinearNDInterpolator(tri, flat)(q)  # (query points, records × levels)
        a = out.T.reshape(shape)
        comps.append(-a if role == "up" else a)
    described = (
        f"{Path(path).name} ({first.grid}, regridded to {h:.3g} m): north "
        f"{first.names['north']}, east {first.names['east']}, "
        + (f"up {first.names['up']}" if first.names["up"] else "no vertical velocity")
    )
    return axes, comps, described


def read_field(request: Mapping[str, Any]) -> dict[str, Any]:
    """Read one field for the core (the registered reader of gridded flows).

    ``request``: ``files`` (absolute paths: one file, or files chained along time; ``file`` is
    the first), ``components`` (for each of ``config["components"]``, its files), ``config``
    (the ``[flow]`` table), ``region`` (``north``, ``east``, ``depth``, ``time`` ranges on
    Shoal's axes) and ``max_values``. Returns the axes (float64: ``time`` s, ``depth`` m down,
    ``north`` m, ``east`` m), the ``velocity`` (float32, (time, depth, north, east, 3): north,
    east, down) — the field plus its components, interpolated onto its nodes — the first
    file's ``sha256`` and a ``description``. Errors are :class:`shoal.ScenarioError` naming
    the file and the variable. Nothing is kept here: the core shares a field between worlds.
    """
    files = [str(f) for f in (request.get("files") or [request["file"]])]
    cfg = request["config"]
    region = request["region"]
    max_values = int(request["max_values"])
    land = cfg.get("land", "error")
    axes, comps, described = _read_chain(files, cfg, cfg.get("variables") or {}, region,
                                         max_values)  # fmt: skip
    filled, land_nodes = _land(comps, axes, land, files[0])
    shape = comps[0].shape
    for i, (part, paths) in enumerate(
        zip(cfg.get("components") or [], request.get("components") or [], strict=True)
    ):
        c_axes, c_comps, c_described = _read_chain(
            [str(p) for p in paths], cfg, part.get("variables") or {}, region, max_values,
            component=True,
        )  # fmt: skip
        filled += _land(c_comps, c_axes, land, str(paths[0]))[0]
        decay = part.get("depth_decay")
        if decay is not None and c_axes.get("depth", np.zeros(1)).size > 1:
            raise ScenarioError(
                f"flow.components[{i}].depth_decay: {paths[0]} has depth levels of its own"
            )
        if decay is not None and not (np.isfinite(decay) and decay > 0):
            raise ScenarioError(f"flow.components[{i}].depth_decay: must be > 0 m, got {decay}")
        for k in range(3):
            onto = _onto(c_comps[k], c_axes, axes, shape)
            if decay is not None:
                z = np.maximum(axes.get("depth", np.zeros(1)), 0.0)
                onto = onto * np.exp(-z / float(decay))[None, :, None, None]
            comps[k] = comps[k] + onto
        described += f"; + {c_described}" + (f" × exp(−z/{decay:g} m)" if decay else "")
    velocity = np.empty((*shape, 3), dtype=np.float32)
    for k in range(3):
        velocity[..., k] = comps[k]
        comps[k] = None  # free as it goes
    if filled:
        how = "filled by free slip" if land == "free_slip" else "set to 0"
        described += f"; {filled} missing values {how} (land)"
    return {
        "time": np.asarray(axes.get("time", np.zeros(1)), dtype=np.float64),
        "depth": np.asarray(axes.get("depth", np.zeros(1)), dtype=np.float64),
        "north": np.asarray(axes["north"], dtype=np.float64),
        "east": np.asarray(axes["east"], dtype=np.float64),
        "velocity": velocity,
        "sha256": sha256(files[0]),
        "description": described,
        "land": None if land_nodes is None else np.ascontiguousarray(land_nodes, dtype=bool),
    }


def _land(comps: list[Any], axes: Mapping[str, Any], land: str, path: str) -> tuple[int, Any]:
    """Missing values: refused naming the first, or land (``land = "zero"`` still water,
    ``"free_slip"`` the coast's tangential flow). Returns the count filled and the land nodes
    (depth, north, east: missing at some record), or None."""
    missing = [np.isnan(c) for c in comps]
    mask = np.logical_or.reduce([m.any(axis=0) for m in missing])
    if not mask.any():
        return 0, None
    if land in ("zero", "free_slip"):
        filled = int(sum(m.sum() for m in missing))
        _fill(comps, mask, free_slip=land == "free_slip")
        return filled, mask
    for comp, role in zip(comps, ROLES, strict=True):
        bad = np.isnan(comp)
        if not bad.any():
            continue
        i = np.unravel_index(int(np.argmax(bad)), bad.shape)
        where = ", ".join(
            f"{k} {axes[k][j] if k in axes else 0.0:g}" for k, j in zip(AXES, i, strict=True)
        )
        raise ScenarioError(
            f"{path}: the {role}ward velocity has {int(bad.sum())} missing values (land, below "
            f"the sea floor or _FillValue) in the region flown, the first at {where} (s, m); "
            'set [flow] land = "zero" (or "free_slip") for land there, or move the workspace'
        )
    return 0, None


def _fill(comps: list[Any], land: Any, *, free_slip: bool) -> None:
    """Values at land nodes (every record): zero (no slip), or for free slip, at a land node
    next to water, the mean of its water neighbours' values with the component along each axis
    on which it has a water neighbour set to zero (no flow into the coast, the flow along it
    kept); land nodes without water neighbours are still water either way."""
    water = ~land
    total = [np.zeros_like(c) for c in comps]
    count = np.zeros(land.shape)
    across = [np.zeros(land.shape, dtype=bool) for _ in range(3)]  # depth, north, east
    for axis in range(3):
        for step in (-1, 1):
            if free_slip and land.shape[axis] > 1:
                src = [slice(None)] * 3
                dst = [slice(None)] * 3
                src[axis] = slice(1, None) if step == 1 else slice(None, -1)
                dst[axis] = slice(None, -1) if step == 1 else slice(1, None)
                nb = np.zeros_like(water)
                nb[tuple(dst)] = water[tuple(src)]
                across[axis] |= land & nb
                count += nb
                for k, c in enumerate(comps):
                    v = np.zeros_like(c)
                    v[(slice(None), *dst)] = np.nan_to_num(c[(slice(None), *src)])
                    total[k] += np.where(nb, v, 0.0)
    # The component normal to each axis: north ↔ north axis, east ↔ east axis, down ↔ depth.
    normal_of = {0: 1, 1: 2, 2: 0}
    for k, c in enumerate(comps):
        value = np.zeros_like(c)
        if free_slip:
            mean = total[k] / np.maximum(count, 1)
            value = np.where((count > 0) & ~across[normal_of[k]], mean, 0.0)
        c[:, land] = value[:, land]
        c[np.isnan(c)] = 0.0  # missing at some records only: still water then


def _onto(values: Any, src: Mapping[str, Any], dst: Mapping[str, Any], shape: Sequence[int]) -> Any:
    """A component's values on the field's nodes: linear in each axis (the core's own
    interpolation), the edge values beyond the component's nodes; an axis of one node is
    uniform."""
    out = values
    for k, key in enumerate(AXES):
        s = np.asarray(src.get(key, np.zeros(1)), dtype=np.float64)
        d = np.asarray(dst.get(key, np.zeros(1)), dtype=np.float64)
        if s.size == 1:
            out = np.repeat(out, d.size, axis=k)
            continue
        q = np.clip(d, s[0], s[-1])
        hi = np.clip(np.searchsorted(s, q, side="right"), 1, s.size - 1)
        lo = hi - 1
        w = (q - s[lo]) / (s[hi] - s[lo])
        sh = [1] * 4
        sh[k] = d.size
        out = np.take(out, lo, axis=k) * (1 - w).reshape(sh) + np.take(out, hi, axis=k) * (
            w.reshape(sh)
        )
    return out.reshape(shape)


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

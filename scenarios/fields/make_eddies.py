"""Generate Shoal's shipped current fields, ``envs/shoal/data/fields/eddies*.nc``.

``python scenarios/fields/make_eddies.py [FOLDER]`` writes the CF NetCDF-4 files: ``eddies.nc``,
which the ``gridded`` preset flies, and three more of the same kind with other eddies, drifts and
tides — ``eddies_b.nc`` and ``eddies_c.nc`` (with ``eddies.nc``, the training fields of the
``ocean_gridded`` preset and the ``ocean-gridded-v1`` task) and ``eddies_holdout.nc`` (its
held-out test field). ``eddies.nc``: three Gaussian eddies drifting with a south-westward
background current and a semi-diurnal-like oscillation sped up to a 10-minute period (so one
episode sees it change), every speed decaying with depth as exp(−z / 12 m), and a weak
upwelling ring around each eddy.

Grid: latitude/longitude about the origin (41.185° N, 8.705° W, off the Portuguese coast) at
10 m spacing over −50 … 130 m in both directions (the 80 m workspace with ±40 m random offsets
and one cell to spare); depth levels at 0.5, 1.5, 3, 5, 8, 12, 17 and 22 m (uneven, like an
ocean model's); 21 records every 30 s over 10 minutes; velocities kept to 0.1 mm/s. The field
is divergence-free in the horizontal (each eddy and the background derive from a stream
function). The tests regenerate every file and compare it with the shipped one.
"""

from __future__ import annotations

import sys
from pathlib import Path

import numpy as np
from shoal.currents import write_field

ORIGIN = (41.185, -8.705)
NORTH = np.arange(-50.0, 131.0, 10.0)
EAST = np.arange(-50.0, 131.0, 10.0)
DEPTH = np.array([0.5, 1.5, 3.0, 5.0, 8.0, 12.0, 17.0, 22.0])
TIME = np.arange(0.0, 601.0, 30.0)
#: (north m, east m, radius m, peak swirl m/s, drift north m/s, drift east m/s)
EDDIES = (
    (30.0, 20.0, 18.0, 0.30, 0.010, 0.030),
    (60.0, 65.0, 25.0, -0.25, -0.020, 0.015),
    (5.0, 75.0, 15.0, 0.20, 0.025, -0.010),
)
BACKGROUND = (-0.08, -0.05)  # north, east (m/s)
OSCILLATION = (0.06, 0.10, 600.0)  # north, east amplitudes (m/s), period (s)
DECAY = 12.0  # e-folding depth (m)
#: Every shipped field: file stem → (eddies, background, oscillation), as above.
FIELDS = {
    "eddies": (EDDIES, BACKGROUND, OSCILLATION),
    "eddies_b": (
        ((45.0, 35.0, 22.0, -0.28, 0.020, -0.015), (10.0, 10.0, 16.0, 0.22, 0.015, 0.020),
         (70.0, 15.0, 14.0, 0.18, -0.010, 0.025)),
        (0.06, -0.09),
        (0.08, 0.05, 600.0),
    ),
    "eddies_c": (
        ((25.0, 55.0, 20.0, 0.26, -0.015, -0.020), (55.0, 20.0, 18.0, 0.24, 0.010, 0.010),
         (75.0, 70.0, 24.0, -0.20, -0.020, 0.005)),
        (-0.04, 0.10),
        (0.05, 0.07, 600.0),
    ),
    "eddies_holdout": (
        ((40.0, 40.0, 20.0, -0.32, 0.015, 0.015), (5.0, 50.0, 17.0, 0.21, 0.020, -0.015),
         (65.0, 5.0, 19.0, -0.19, -0.015, 0.020)),
        (0.07, 0.06),
        (0.07, 0.08, 600.0),
    ),
}  # fmt: skip


def field(name: str = "eddies") -> np.ndarray:
    """The velocity (time, depth, north, east, 3): north, east, down (m/s)."""
    eddies, background, oscillation = FIELDS[name]
    t, z, n, e = np.meshgrid(TIME, DEPTH, NORTH, EAST, indexing="ij")
    vn = np.full(t.shape, background[0])
    ve = np.full(t.shape, background[1])
    phase = 2.0 * np.pi * t / oscillation[2]
    vn += oscillation[0] * np.cos(phase)
    ve += oscillation[1] * np.sin(phase)
    vd = np.zeros(t.shape)
    for n0, e0, r, peak, dn, de in eddies:
        cn, ce = n0 + dn * t, e0 + de * t
        dx, dy = n - cn, e - ce
        g = np.exp(-(dx * dx + dy * dy) / (2.0 * r * r))
        # Stream function ψ = peak·r·g: v_north = −∂ψ/∂east, v_east = ∂ψ/∂north.
        vn += peak * dy / r * g
        ve -= peak * dx / r * g
        ring = (dx * dx + dy * dy) / (r * r)
        vd -= 0.01 * np.sign(peak) * (1.0 - ring) * g * (z / DECAY) * np.exp(-z / DECAY)
    decay = np.exp(-z / DECAY)
    return np.stack([vn * decay, ve * decay, vd], axis=-1)


def write(out: Path, name: str = "eddies") -> None:
    """Write the field ``name`` (a key of ``FIELDS``) to the file ``out``."""
    write_field(
        out,
        time=TIME,
        depth=DEPTH,
        north=NORTH,
        east=EAST,
        velocity=field(name),
        origin=ORIGIN,
        start="2024-03-01T06:00:00",
        least_significant_digit=4,
        attrs={
            "title": TITLES[name],
            "source": "scenarios/fields/make_eddies.py (synthetic)",
        },
    )


TITLES = {
    "eddies": "Shoal example current: drifting eddies off 41.185 N, 8.705 W",
    **{n: f"Shoal example current {n}: drifting eddies off 41.185 N, 8.705 W"
       for n in FIELDS if n != "eddies"},
}  # fmt: skip


if __name__ == "__main__":
    root = Path(__file__).resolve().parents[2]
    folder = Path(sys.argv[1]) if len(sys.argv) > 1 else root / "envs/shoal/data/fields"
    for stem in FIELDS:
        write(folder / f"{stem}.nc", stem)

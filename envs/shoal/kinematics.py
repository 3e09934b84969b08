"""Vectorised zyx Euler kinematics for arrays of attitudes (the core's convention)."""

from __future__ import annotations

import numpy as np
from numpy.typing import NDArray


def rotation_matrices(attitude: NDArray[np.float64]) -> NDArray[np.float64]:
    """Body → inertial rotation matrices R = Rz(ψ) Ry(θ) Rx(φ) for attitudes (..., 3) →
    (..., 3, 3)."""
    phi, theta, psi = attitude[..., 0], attitude[..., 1], attitude[..., 2]
    cf, sf, ct, st, cp, sp = (
        np.cos(phi), np.sin(phi), np.cos(theta), np.sin(theta), np.cos(psi), np.sin(psi)
    )  # fmt: skip
    return np.stack(
        [
            np.stack([cp * ct, -sp * cf + cp * st * sf, sp * sf + cp * cf * st], -1),
            np.stack([sp * ct, cp * cf + sf * st * sp, -cp * sf + st * sp * cf], -1),
            np.stack([-st, ct * sf, ct * cf], -1),
        ],
        -2,
    )


def inertial_velocity(
    attitude: NDArray[np.float64], body_velocity: NDArray[np.float64]
) -> NDArray[np.float64]:
    """Inertial velocity R ν₁ for attitudes (..., 3) and body velocities (..., ≥3)."""
    return np.einsum("...ij,...j->...i", rotation_matrices(attitude), body_velocity[..., :3])

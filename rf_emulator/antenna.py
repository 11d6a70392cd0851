"""Antennas: half-wave dipoles (UE and UAV) and the UAV's two landing-leg antennas turned by its attitude.

Paper §III-A and §V-B: two dipoles on the landing legs, ~30 cm apart, at 90° to each other "to mitigate
polarisation effects"; UE antennas are half-wave dipoles at random orientations (§V-A).

A path's complex amplitude factor is F_t·F_r·(p_t·p_r): the far-field amplitude patterns of both ends
(half-wave dipole: √1.64·cos(π/2·cos θ)/sin θ, 2.15 dBi peak) times the polarisation match of the unit transverse
field vectors. An ``isotropic`` antenna has F = 1 and matches any polarisation.

The onboard stack's model of the same antennas (``onboard.antennas``) is written apart on purpose: the emulator is
the world and the polarimetric fit only a model of it, and the fit's tests check the one against the other.
"""

from __future__ import annotations

from dataclasses import dataclass, field

import numpy as np

DIPOLE_PEAK_GAIN = 1.64  # half-wave dipole directivity, 2.15 dBi


@dataclass(frozen=True)
class Dipole:
    """A half-wave dipole (``isotropic=True``: an ideal isotropic, polarisation-blind antenna instead).

    axis : (3,) unit vector of the dipole axis (body frame for UAV antennas, ENU for UEs).
    """

    axis: np.ndarray = field(default_factory=lambda: np.array([0.0, 0.0, 1.0]))
    isotropic: bool = False

    def __post_init__(self):
        a = np.asarray(self.axis, dtype=float).reshape(3)
        n = np.linalg.norm(a)
        if not n > 0:
            raise ValueError("Dipole: axis must be a non-zero 3-vector")
        object.__setattr__(self, "axis", a / n)


def random_dipole(rng: np.random.Generator) -> Dipole:
    """A dipole with its axis uniformly distributed on the sphere."""
    v = rng.standard_normal(3)
    return Dipole(v / np.linalg.norm(v))


def dipole_field(axis: np.ndarray, directions: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
    """Amplitude pattern F (…,) and unit transverse polarisation (…, 3) of a half-wave dipole.

    axis : (…, 3) or (3,) unit axis; directions : (…, 3) unit vectors from the antenna toward the far point.
    """
    axis = np.asarray(axis, float)
    cos_t = np.minimum(np.maximum(np.einsum("...i,...i->...", directions, axis), -1.0), 1.0)
    sin_t = np.sqrt(np.maximum(1 - cos_t**2, 1e-12))
    f = np.sqrt(DIPOLE_PEAK_GAIN) * np.cos(0.5 * np.pi * cos_t) / sin_t
    trans = axis - cos_t[..., None] * directions  # axis component transverse to the direction
    trans = trans / np.maximum(np.sqrt(np.einsum("...i,...i->...", trans, trans)), 1e-12)[..., None]
    return f, trans


@dataclass(frozen=True)
class UavAntennas:
    """The UAV's receive antennas in the body frame (x forward, y right, z down), metres.

    Default: two dipoles on the landing legs 30 cm apart along body y, 15 cm below the centre, slanted ±45° in
    the y–z plane (mutually orthogonal). Antenna 0 feeds RX channel 0, antenna 1 channel 1.
    """

    positions_body: np.ndarray = field(default_factory=lambda: np.array([[0.0, -0.15, 0.15], [0.0, 0.15, 0.15]]))
    antennas: tuple[Dipole, ...] = (
        Dipole(np.array([0.0, np.sqrt(0.5), np.sqrt(0.5)])),
        Dipole(np.array([0.0, -np.sqrt(0.5), np.sqrt(0.5)])),
    )

    def __post_init__(self):
        p = np.asarray(self.positions_body, float)
        if p.shape != (len(self.antennas), 3) or len(self.antennas) != 2:
            raise ValueError(f"UavAntennas: need 2 antennas with (2, 3) positions, got {p.shape}")
        object.__setattr__(self, "positions_body", p)

    @classmethod
    def isotropic(cls, spacing_m: float = 0.30) -> UavAntennas:
        """Two isotropic antennas ``spacing_m`` apart along body y (for checks against the formulas)."""
        h = spacing_m / 2
        return cls(np.array([[0.0, -h, 0.15], [0.0, h, 0.15]]), (Dipole(isotropic=True), Dipole(isotropic=True)))

    def world(self, position_enu: np.ndarray, rotation: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
        """Antenna positions (2, 3) and axes (2, 3) in ENU for a UAV at ``position_enu`` with body→ENU ``rotation``."""
        pos = np.asarray(position_enu, float)[None, :] + self.positions_body @ rotation.T
        axes = np.stack([a.axis for a in self.antennas]) @ rotation.T
        return pos, axes

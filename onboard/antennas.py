"""The onboard model of the radio link's antennas, for the polarimetric path-loss fit (beyond the paper).

Paper §III-A and §V-A: the UAV carries two dipoles on its landing legs, 30 cm apart and at 90° to each other "to
mitigate polarisation effects"; the UEs' antennas are half-wave dipoles of unknown orientation. The received
amplitude of a UE at UAV antenna ℓ is then, in the far field and for the direct path,

    |a_ℓ| ∝ F(θ_UE) · F(θ_ℓ) · |p_UE · p_ℓ| / d^(n/2)

with F the half-wave dipole's amplitude pattern √1.64·cos(π/2·cos θ)/sin θ (θ from the dipole's axis), p the unit
transverse polarisation vector of each dipole toward the other end, and d the distance. The onboard stack knows
its own antennas (``[antennas]`` of mission.toml, the body frame of the airframe) and its attitude (MAVLink
ATTITUDE); the UE's axis is fitted.

Body frame: x forward, y right, z down (aerospace, as MAVLink's ATTITUDE); world frame: east, north, up about the
mission origin; yaw from north, clockwise.
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np

__all__ = ["DIPOLE_PEAK_GAIN", "LegAntennas", "axis_from_angles", "body_to_enu", "dipole_field", "link_gain_db"]

DIPOLE_PEAK_GAIN = 1.64  # half-wave dipole directivity (2.15 dBi)
_S = float(np.sqrt(0.5))


@dataclass(frozen=True)
class LegAntennas:
    """The UAV's two receive antennas in the body frame (m; unit axes). Antenna ℓ feeds RX channel ℓ.

    The default is the sensing UAV's: two dipoles on the landing legs 30 cm apart along body y, 15 cm below the
    centre, slanted ±45° in the body y–z plane (mutually orthogonal). ``isotropic`` antennas ignore the pattern
    and the polarisation (F = 1, full match).
    """

    positions_body_m: tuple[tuple[float, float, float], ...] = ((0.0, -0.15, 0.15), (0.0, 0.15, 0.15))
    axes_body: tuple[tuple[float, float, float], ...] = ((0.0, _S, _S), (0.0, -_S, _S))
    isotropic: bool = False

    def __post_init__(self):
        p = np.asarray(self.positions_body_m, float)
        a = np.asarray(self.axes_body, float)
        if p.shape != (2, 3) or a.shape != (2, 3):
            raise ValueError(f"LegAntennas: need two antennas with 3-D positions and axes, got {p.shape}, {a.shape}")
        n = np.linalg.norm(a, axis=1)
        if not np.all(n > 0) or not np.all(np.isfinite(p)):
            raise ValueError("LegAntennas: axes must be non-zero and positions finite")
        object.__setattr__(self, "positions_body_m", tuple(map(tuple, p.tolist())))
        object.__setattr__(self, "axes_body", tuple(map(tuple, (a / n[:, None]).tolist())))

    def world(self, position_enu: np.ndarray, attitude: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
        """Antenna positions (R, 2, 3) m and axes (R, 2, 3) in ENU for R poses: positions (R, 3), attitudes (R, 3)
        = (roll, pitch, yaw) rad."""
        rot = body_to_enu(attitude)  # (R, 3, 3)
        offsets = np.einsum("rij,aj->rai", rot, np.asarray(self.positions_body_m))
        pos = np.asarray(position_enu, float)[:, None, :] + offsets
        axes = np.einsum("rij,aj->rai", rot, np.asarray(self.axes_body))
        return pos, axes


def body_to_enu(attitude: np.ndarray) -> np.ndarray:
    """Rotation matrices (R, 3, 3) taking body (forward, right, down) vectors to ENU, from (R, 3) roll, pitch,
    yaw (rad; ZYX Euler angles of the body relative to north-east-down, as MAVLink ATTITUDE)."""
    att = np.atleast_2d(np.asarray(attitude, float))
    r, p, y = att[:, 0], att[:, 1], att[:, 2]
    cr, sr, cp, sp, cy, sy = np.cos(r), np.sin(r), np.cos(p), np.sin(p), np.cos(y), np.sin(y)
    ned = np.empty((att.shape[0], 3, 3))  # body → NED, R = Rz(yaw)·Ry(pitch)·Rx(roll)
    ned[:, 0, 0], ned[:, 0, 1], ned[:, 0, 2] = cy * cp, cy * sp * sr - sy * cr, cy * sp * cr + sy * sr
    ned[:, 1, 0], ned[:, 1, 1], ned[:, 1, 2] = sy * cp, sy * sp * sr + cy * cr, sy * sp * cr - cy * sr
    ned[:, 2, 0], ned[:, 2, 1], ned[:, 2, 2] = -sp, cp * sr, cp * cr
    enu = np.empty_like(ned)  # NED → ENU swaps the first two rows and negates the third
    enu[:, 0], enu[:, 1], enu[:, 2] = ned[:, 1], ned[:, 0], -ned[:, 2]
    return enu


def axis_from_angles(azimuth: np.ndarray, elevation: np.ndarray) -> np.ndarray:
    """ENU unit vector(s) (…, 3) of an axis at ``azimuth`` (rad from north, clockwise) and ``elevation`` (rad)."""
    az, el = np.asarray(azimuth, float), np.asarray(elevation, float)
    return np.stack([np.cos(el) * np.sin(az), np.cos(el) * np.cos(az), np.sin(el)], axis=-1)


def dipole_field(axis: np.ndarray, directions: np.ndarray, polarisation: bool = True
                 ) -> tuple[np.ndarray, np.ndarray | None]:  # fmt: skip
    """Half-wave dipole amplitude pattern F (…,) and unit transverse polarisation (…, 3) toward ``directions``
    (…, 3 unit vectors); ``axis`` (3,) or (…, 3) unit. ``polarisation=False`` skips the polarisation (None)."""
    cos_t = np.clip(np.einsum("...i,...i->...", directions, np.broadcast_to(axis, directions.shape)), -1.0, 1.0)
    sin_t = np.sqrt(np.maximum(1.0 - cos_t**2, 1e-12))
    f = np.sqrt(DIPOLE_PEAK_GAIN) * np.cos(0.5 * np.pi * cos_t) / sin_t
    if not polarisation:
        return f, None
    trans = axis - cos_t[..., None] * directions
    trans = trans / np.maximum(np.linalg.norm(trans, axis=-1), 1e-12)[..., None]
    return f, trans


def link_gain_db(ue_axis: np.ndarray | None, ue_pos: np.ndarray, ant_pos: np.ndarray, ant_axes: np.ndarray | None,
                 floor: float = 0.0) -> tuple[np.ndarray, np.ndarray]:
    """Antenna gain of the direct path, 10·log10(|F_UE·F_ℓ·(p_UE·p_ℓ)|² + floor) dB, and the distance d (m).

    ue_axis : (3,) unit, or None for an isotropic, polarisation-blind UE; ue_pos : (3,) m;
    ant_pos : (…, 3) m; ant_axes : (…, 3) unit, or None for isotropic UAV antennas.
    ``floor`` (linear power, relative to the 1.64² peak) stands for the scattered paths that fill the nulls.
    """
    v = ant_pos - ue_pos
    d = np.linalg.norm(v, axis=-1)
    u = v / np.maximum(d, 1e-9)[..., None]
    g = np.ones(d.shape)
    if ue_axis is not None:
        fu, pu = dipole_field(ue_axis, u, ant_axes is not None)
        g = g * fu
    if ant_axes is not None:
        fa, pa = dipole_field(ant_axes, -u, ue_axis is not None)  # the polarisation matters only between dipoles
        g = g * fa
        if ue_axis is not None:
            g = g * np.einsum("...i,...i->...", pu, pa)
    return 10.0 * np.log10(g * g + floor + 1e-30), d

"""The UAV's pose as the radio world needs it: position, velocity and attitude (re-exported by ``scene``).

Frames (docs/architecture.md, "Conventions"): positions and velocities in the scenario's local ENU frame (m, m/s);
attitude as roll, pitch, yaw in the aerospace (NED) convention — yaw from north, clockwise seen from above,
pitch nose up, roll right wing down — so the body axes are x forward, y right, z down.
"""

from __future__ import annotations

import math
from dataclasses import dataclass, field

import numpy as np

# NED → ENU axis swap: (e, n, u) = (n_y, n_x, −n_z) applied to a NED vector.
_NED_TO_ENU = np.array([[0.0, 1.0, 0.0], [1.0, 0.0, 0.0], [0.0, 0.0, -1.0]])


def body_to_enu(roll: float, pitch: float, yaw: float) -> np.ndarray:
    """Rotation matrix (3, 3) taking body-frame vectors (x fwd, y right, z down) to ENU.

    R = T · Rz(yaw) · Ry(pitch) · Rx(roll), with T the NED → ENU axis swap.
    """
    cr, sr = np.cos(roll), np.sin(roll)
    cp, sp = np.cos(pitch), np.sin(pitch)
    cy, sy = np.cos(yaw), np.sin(yaw)
    r_nb = np.array(
        [
            [cy * cp, cy * sp * sr - sy * cr, cy * sp * cr + sy * sr],
            [sy * cp, sy * sp * sr + cy * cr, sy * sp * cr - cy * sr],
            [-sp, cp * sr, cp * cr],
        ]
    )
    return _NED_TO_ENU @ r_nb


@dataclass(frozen=True)
class UavPose:
    """UAV pose at one instant.

    Parameters
    ----------
    position_enu : (3,) array, m — antenna-array reference point (the airframe centre) in local ENU.
    velocity_enu : (3,) array, m/s — ground velocity in ENU (drives the Doppler of every path).
    roll, pitch, yaw : float, rad — aerospace convention, yaw from north clockwise.
    """

    position_enu: np.ndarray = field(default_factory=lambda: np.array([0.0, 0.0, 25.0]))
    velocity_enu: np.ndarray = field(default_factory=lambda: np.zeros(3))
    roll: float = 0.0
    pitch: float = 0.0
    yaw: float = 0.0

    def __post_init__(self):
        pos = np.array(self.position_enu, dtype=float).reshape(-1)  # a copy: the pose owns its vectors
        vel = np.array(self.velocity_enu, dtype=float).reshape(-1)
        if pos.shape != (3,) or vel.shape != (3,):
            raise ValueError(f"UavPose: position_enu and velocity_enu need 3 elements, got {pos.shape}, {vel.shape}")
        if not all(map(math.isfinite, pos.tolist() + vel.tolist())):  # (six floats: cheaper than np.isfinite)
            raise ValueError("UavPose: position_enu and velocity_enu must be finite")
        object.__setattr__(self, "position_enu", pos)
        object.__setattr__(self, "velocity_enu", vel)

    @property
    def rotation(self) -> np.ndarray:
        """Body → ENU rotation matrix (3, 3)."""
        return body_to_enu(self.roll, self.pitch, self.yaw)

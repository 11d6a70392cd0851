"""ArduCopter's crash check (ArduCopter/crash_check.cpp, ``Copter::crash_check``): disarm a vehicle that has lost
control and come to rest against the ground or tumbled.

Every condition as ArduCopter checks it, each resetting the counter when it fails: armed, not landed, FS_CRASH_CHECK
on, not in ACRO/FLIP; the 1 Hz low-passed earth-frame acceleration (gravity removed, ``land_accel_ef_filter``)
below 3 m/s²; lean angle acos(cos φ · cos θ) over 15°; the attitude error (angle of the rotation from the target
attitude to the actual one, ``get_att_error_angle_deg``) over 30°; speed under 10 m/s. Two seconds of that and the
motors are disarmed with MAV_SEVERITY_EMERGENCY "Crash: Disarming: AngErr=…>30, Accel=…<3.0".
"""

from __future__ import annotations

import math

from .flight_model import FT as _FT

TRIGGER_S = 2.0  # CRASH_CHECK_TRIGGER_SEC
ANGLE_DEVIATION_DEG = 30.0  # CRASH_CHECK_ANGLE_DEVIATION_DEG
ANGLE_MIN_DEG = 15.0  # CRASH_CHECK_ANGLE_MIN_DEG
SPEED_MAX = 10.0  # CRASH_CHECK_SPEED_MAX, m/s
ACCEL_MAX = 3.0  # CRASH_CHECK_ACCEL_MAX, m/s²
ACCEL_FILTER_HZ = 1.0  # land_accel_ef_filter (LAND_DETECTOR_ACCEL_LPF_CUTOFF)
SEV_EMERGENCY = 0


def _quat(roll: float, pitch: float, yaw: float) -> tuple[float, float, float, float]:
    """Body → NED quaternion (w, x, y, z) of a 3-2-1 Euler attitude (rad)."""
    cr, sr = math.cos(roll / 2), math.sin(roll / 2)
    cp, sp = math.cos(pitch / 2), math.sin(pitch / 2)
    cy, sy = math.cos(yaw / 2), math.sin(yaw / 2)
    return (cr * cp * cy + sr * sp * sy, sr * cp * cy - cr * sp * sy, cr * sp * cy + sr * cp * sy,
            cr * cp * sy - sr * sp * cy)


def attitude_error_deg(target: tuple[float, float, float], actual: tuple[float, float, float]) -> float:
    """Angle (deg) of the rotation between two (roll, pitch, yaw) attitudes (rad): 2·acos|⟨q_t, q_a⟩|."""
    a, b = _quat(*target), _quat(*actual)
    dot = abs(sum(x * y for x, y in zip(a, b)))
    return math.degrees(2.0 * math.acos(min(1.0, dot)))


class CrashCheck:
    """The crash check of one autopilot, updated from its 50 Hz outer loop (``update(dt)``)."""

    def __init__(self, ap):
        self.ap = ap
        self.acc_f = [0.0, 0.0, 0.0]  # 1 Hz low-passed earth-frame acceleration, m/s²
        self._prev_vel: tuple[float, float, float] | None = None
        self.crash_s = 0.0
        self.crashed = False

    def update(self, dt: float) -> None:
        ap = self.ap
        vel = (ap._vn() * _FT, ap._ve() * _FT, ap._vd() * _FT)  # the estimate's velocity (NED m/s)
        if self._prev_vel is not None and dt > 0:
            k = 1.0 - math.exp(-2.0 * math.pi * ACCEL_FILTER_HZ * dt)
            for i in range(3):
                self.acc_f[i] += k * ((vel[i] - self._prev_vel[i]) / dt - self.acc_f[i])
        self._prev_vel = vel
        if not ap.armed or ap.landed or not ap.params["FS_CRASH_CHECK"] or ap.mode in ("ACRO", "FLIP"):
            self.crash_s = 0.0
            return
        acc = math.sqrt(sum(a * a for a in self.acc_f))
        phi, theta, psi = ap._phi(), ap._theta(), ap._psi()
        lean = math.degrees(math.acos(max(-1.0, min(1.0, math.cos(phi) * math.cos(theta)))))
        if acc >= ACCEL_MAX or lean <= ANGLE_MIN_DEG:  # flying normally: the attitude error is not needed
            self.crash_s = 0.0
            return
        err = attitude_error_deg((ap.roll_d, ap.pitch_d, ap.tgt_yaw), (phi, theta, psi))
        speed = math.sqrt(sum(v * v for v in vel))
        if err <= ANGLE_DEVIATION_DEG or speed >= SPEED_MAX:
            self.crash_s = 0.0
            return
        self.crash_s += dt
        if self.crash_s >= TRIGGER_S:
            self.crash_s = 0.0
            self.crashed = True
            ap.text(SEV_EMERGENCY, f"Crash: Disarming: AngErr={err:.0f}>{ANGLE_DEVIATION_DEG:.0f}, "
                                   f"Accel={acc:.1f}<{ACCEL_MAX:.1f}")
            ap.disarm(force=True, reason="crash")


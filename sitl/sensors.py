"""What the autopilot senses: GNSS (u-blox M8N-like), barometer and IMU, seeded; truth stays in the flight model.

The paper's UAV (Sec. VI-A) carries an M8N GNSS receiver with 0.5 m nominal accuracy.  The GNSS model here
reports at ``rate_hz`` (5..10 Hz) with a first-order Gauss–Markov drift (metre level, minutes) plus white
noise, a 3-D fix after ``fix_time_s``, a slowly varying satellite count and HDOP.  The barometer has a slow
drift and white noise.  The IMU adds gyro bias and white noise.  All noise comes from one
``numpy.random.Generator`` drawn in blocks, so a seed fixes every sample.

The navigation solution (``NavEstimate``) is what ArduPilot's EKF would output: truth plus the slowly varying
GNSS/baro error, smoothed; it becomes usable ``ekf_ready_s`` after boot (ArduCopter refuses to arm with
"Need Position Estimate" before that).

ArduPilot SITL's GNSS faults (``sitl/sim_params.py``) act here: ``gnss_enabled`` False (SIM_GPS1_ENABLE 0) makes
the receiver report no lock with 3 satellites, as SITL's u-blox does; ``numsats`` (SIM_GPS1_NUMSATS, once set)
fixes the satellite count, with no 3-D fix below 4; ``glitch`` (SIM_GPS1_GLTCH_X/Y/Z: degrees of latitude,
degrees of longitude, metres up) is added to the reported position as SIM_GPS.cpp adds it.  Without a fix the
estimate dead-reckons: its horizontal error grows from a constant accelerometer-bias-like drift
(``DEAD_RECKON_ACCEL_MPS2``), and after ``DEAD_RECKON_S`` (EKF3's 7 s without position aiding) the estimate is no
longer a position (:meth:`Sensors.nav_position_ok`); the next 3-D fix resets it onto the GNSS.
"""

from __future__ import annotations

import math
from dataclasses import dataclass

import numpy as np


@dataclass(frozen=True)
class SensorConfig:
    """Noise and timing of the simulated sensors.

    Parameters
    ----------
    gnss_rate_hz : float
        GNSS solution rate, Hz (M8N: 5..10).
    gnss_h_drift_m, gnss_v_drift_m : float
        Standard deviation of the horizontal/vertical Gauss–Markov drift, m (0..10).
    gnss_drift_tau_s : float
        Correlation time of the drift, s.
    gnss_h_noise_m, gnss_v_noise_m : float
        White noise per fix, m.
    gnss_vel_noise_mps : float
        White velocity noise, m/s.
    fix_time_s : float
        Time from boot to a 3-D fix, s.
    ekf_ready_s : float
        Time from boot until the position estimate is usable (arming allowed), s (>= fix_time_s).
    baro_drift_m, baro_noise_m : float
        Barometer drift (1σ) and white noise, m.
    gyro_noise_rps, gyro_bias_rps : float
        Gyro white noise (1σ per 400 Hz sample) and constant bias (1σ), rad/s.
    """

    gnss_rate_hz: float = 5.0
    gnss_h_drift_m: float = 0.5
    gnss_v_drift_m: float = 0.8
    gnss_drift_tau_s: float = 120.0
    gnss_h_noise_m: float = 0.15
    gnss_v_noise_m: float = 0.3
    gnss_vel_noise_mps: float = 0.05
    fix_time_s: float = 3.0
    ekf_ready_s: float = 8.0
    baro_drift_m: float = 0.2
    baro_noise_m: float = 0.05
    gyro_noise_rps: float = 0.002
    gyro_bias_rps: float = 0.001

    def __post_init__(self):
        if not 1.0 <= self.gnss_rate_hz <= 20.0:
            raise ValueError(f"sensors.gnss_rate_hz: {self.gnss_rate_hz} out of 1..20 Hz (M8N: 5..10)")
        for name in ("gnss_h_drift_m", "gnss_v_drift_m", "gnss_h_noise_m", "gnss_v_noise_m", "baro_drift_m",
                     "baro_noise_m"):
            if not 0.0 <= getattr(self, name) <= 10.0:
                raise ValueError(f"sensors.{name}: {getattr(self, name)} out of 0..10 m")
        if not self.gnss_drift_tau_s > 0.0:
            raise ValueError("sensors.gnss_drift_tau_s must be > 0 s")
        if not 0.0 <= self.fix_time_s <= self.ekf_ready_s <= 600.0:
            raise ValueError("sensors: need 0 <= fix_time_s <= ekf_ready_s <= 600 s")

    @classmethod
    def ideal(cls, ekf_ready_s: float = 2.0) -> SensorConfig:
        """Noise-free sensors (for control-accuracy checks against truth)."""
        return cls(gnss_h_drift_m=0.0, gnss_v_drift_m=0.0, gnss_h_noise_m=0.0, gnss_v_noise_m=0.0,
                   gnss_vel_noise_mps=0.0, baro_drift_m=0.0, baro_noise_m=0.0, gyro_noise_rps=0.0,
                   gyro_bias_rps=0.0, fix_time_s=min(1.0, ekf_ready_s), ekf_ready_s=ekf_ready_s)


@dataclass(frozen=True)
class GnssFix:
    """One GNSS solution as the receiver reports it (GPS_RAW_INT)."""

    t: float
    fix_type: int  # 0 no GPS, 1 no fix, 3 3-D fix
    lat_deg: float
    lon_deg: float
    alt_m: float
    vel_ned: tuple[float, float, float]
    satellites: int
    hdop: float
    vdop: float
    h_acc_m: float
    v_acc_m: float


DEAD_RECKON_S = 7.0  # AP_NavEKF3 posRetryTimeNoVel_ms / gpsRetryTimeNoTAS_ms: aiding stops after 7 s
DEAD_RECKON_ACCEL_MPS2 = 0.05  # horizontal drift of the inertial solution without GNSS (accelerometer bias), m/s²


class Sensors:
    """Seeded sensor errors, advanced at the GNSS rate by :meth:`update_gnss` with the truth.

    ``gps_healthy`` is True while the receiver has a 3-D fix; ``gps_lost_t`` is the sim time it was lost
    (None while healthy).  The failsafes read these and :meth:`nav_position_ok`.
    """

    BLOCK = 4096

    def __init__(self, cfg: SensorConfig, rng: np.random.Generator):
        self.cfg = cfg
        self.rng = rng
        self.gyro_bias = tuple(float(x) for x in rng.normal(0.0, cfg.gyro_bias_rps, 3))
        self._gyro_block: list = []
        self._gi = 0
        self.drift = [0.0, 0.0, 0.0]  # GNSS N, E, D drift, m
        self.baro_drift = 0.0
        self.satellites = 0
        self.hdop = 99.99
        self.last_fix: GnssFix | None = None
        self.next_gnss_t = 0.0
        self.nav_error = (0.0, 0.0, 0.0)  # the estimate's error (N, E, D), m, smoothed GNSS/baro error
        self.vel_error = (0.0, 0.0, 0.0)
        # ArduPilot SITL GNSS faults (set by sitl.sim_params.SimFaults)
        self.gnss_enabled = True
        self.numsats: int | None = None
        self.glitch = (0.0, 0.0, 0.0)  # deg lat, deg lon, m up
        self.gps_healthy = False
        self.gps_lost_t: float | None = None
        self._dr_vel = (0.0, 0.0)  # dead-reckoning velocity error, m/s

    def gyro_noise(self) -> tuple[float, float, float]:
        """Bias plus white noise for one 400 Hz gyro sample (rad/s)."""
        if self._gi >= len(self._gyro_block):
            self._gyro_block = self.rng.normal(0.0, self.cfg.gyro_noise_rps, (self.BLOCK, 3)).tolist()
            self._gi = 0
        n = self._gyro_block[self._gi]
        self._gi += 1
        b = self.gyro_bias
        return (b[0] + n[0], b[1] + n[1], b[2] + n[2])

    def update_gnss(self, t: float, lat_deg: float, lon_deg: float, alt_m: float, vel_ned, k_north: float,
                    k_east: float) -> GnssFix:
        """Produce the GNSS fix at time ``t`` from the truth; advances drift and the estimate's error."""
        cfg = self.cfg
        dt = 1.0 / cfg.gnss_rate_hz
        a = math.exp(-dt / cfg.gnss_drift_tau_s)
        w = math.sqrt(1.0 - a * a)
        z = self.rng.standard_normal(9).tolist()
        sig = (cfg.gnss_h_drift_m, cfg.gnss_h_drift_m, cfg.gnss_v_drift_m)
        for i in range(3):
            self.drift[i] = a * self.drift[i] + w * sig[i] * z[i]
        self.baro_drift = a * self.baro_drift + w * cfg.baro_drift_m * z[3]
        dn = self.drift[0] + cfg.gnss_h_noise_m * z[4]
        de = self.drift[1] + cfg.gnss_h_noise_m * z[5]
        dd = self.drift[2] + cfg.gnss_v_noise_m * z[6]
        if t < cfg.fix_time_s:
            fix_type, self.satellites, self.hdop = 1, min(4, int(t * 2)), 99.99
        else:
            fix_type = 3
            if self.satellites < 10 or self.rng.random() < 0.02:
                self.satellites = int(np.clip(self.satellites + self.rng.integers(-1, 2) + (self.satellites < 10),
                                              10, 16))
            if self.numsats is not None:  # SIM_GPS1_NUMSATS
                self.satellites = self.numsats
                fix_type = 3 if self.numsats >= 4 else 1
            self.hdop = round(0.6 + 6.0 / max(self.satellites, 1) + 0.05 * abs(z[7]), 2)
        if not self.gnss_enabled:  # SIM_GPS1_ENABLE 0: SITL's u-blox reports no lock and 3 satellites
            fix_type, self.satellites, self.hdop = 1, 3, 99.99
        self.satellites = int(self.satellites)
        vn = cfg.gnss_vel_noise_mps
        gx, gy, gz = self.glitch  # SIM_GPS1_GLTCH_X/Y/Z: deg, deg, m (SIM_GPS.cpp adds them to lat, lon, alt)
        fix = GnssFix(t=t, fix_type=fix_type, lat_deg=lat_deg + math.degrees(dn / k_north) + gx,
                      lon_deg=lon_deg + math.degrees(de / k_east) + gy, alt_m=alt_m - dd + gz,
                      vel_ned=(vel_ned[0] + vn * z[8], vel_ned[1] + vn * z[7], vel_ned[2] + vn * z[6]),
                      satellites=self.satellites, hdop=self.hdop, vdop=round(self.hdop * 1.4, 2),
                      h_acc_m=cfg.gnss_h_drift_m + cfg.gnss_h_noise_m + 0.3,
                      v_acc_m=cfg.gnss_v_drift_m + cfg.gnss_v_noise_m + 0.5)
        self.last_fix = fix
        vert = self.baro_drift + cfg.baro_noise_m * z[3] * 0.3
        if fix_type >= 3 or not (self.gps_healthy or self.gps_lost_t is not None):
            # estimate: horizontal follows GNSS drift (white noise smoothed away), vertical follows the baro
            if gx or gy:  # the glitch moves the estimate too (EKF3 ends up resetting onto the GNSS)
                self.nav_error = (self.drift[0] + math.radians(gx) * k_north,
                                  self.drift[1] + math.radians(gy) * k_east, vert)
            else:
                self.nav_error = (self.drift[0], self.drift[1], vert)
            if fix_type >= 3:
                self.gps_healthy, self.gps_lost_t = True, None
        else:  # the fix was lost in use: dead reckoning
            if self.gps_healthy:
                self.gps_healthy, self.gps_lost_t = False, t
                ang = 2.0 * math.pi * (0.5 + 0.5 * math.tanh(self.gyro_bias[2] * 1e3))  # fixed by the seed
                self._dr_vel = (0.0, 0.0)
                self._dr_acc = (DEAD_RECKON_ACCEL_MPS2 * math.cos(ang), DEAD_RECKON_ACCEL_MPS2 * math.sin(ang))
            a = self._dr_acc
            self._dr_vel = (self._dr_vel[0] + a[0] * dt, self._dr_vel[1] + a[1] * dt)
            ne = self.nav_error
            self.nav_error = (ne[0] + self._dr_vel[0] * dt, ne[1] + self._dr_vel[1] * dt, vert)
        self.next_gnss_t = t + dt
        return fix

    def nav_position_ok(self, t: float) -> bool:
        """True while the estimate is a usable horizontal position: a 3-D fix, or dead reckoning < 7 s old."""
        return self.gps_healthy or (self.gps_lost_t is not None and t - self.gps_lost_t < DEAD_RECKON_S)

    def baro_alt_error(self) -> float:
        """Barometric altitude error, m (drift; white noise added per reading by the caller)."""
        return self.baro_drift

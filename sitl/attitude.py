"""Attitude and rate control and the quad-X mixer of the built-in autopilot, at 400 Hz (AC_AttitudeControl).

Angle P (ATC_ANG_*_P) → body-rate PID (ATC_RAT_*, scaled to this airframe by ``GAIN_SCALE`` in
:mod:`sitl.autopilot`) → quad-X mixer in thrust space, linearised (thrust ∝ duty²) and compensated for battery
voltage, roll/pitch before yaw.  :class:`AttitudeControl` is a mixin of :class:`sitl.autopilot.Autopilot`.

The per-step arithmetic is :func:`rate_mix`, compiled with numba (``cache=True``, fastmath off, so no fused
multiply-add contraction): the same IEEE operations in the same order as the Python it replaced, bit for bit
(``tests/sitl/test_attitude_kernel.py`` compares it with :func:`rate_mix_py`, the same source run by CPython).
"""

from __future__ import annotations

import math

import numba
import numpy as np

TWO_PI = 2.0 * math.pi
PI = math.pi
# indices of the gains vector (AttitudeControl._att_gains): angle P r/p/y, rate P r/p/y, rate I r/p/y, rate D r/p
N_GAINS = 11


def _wrap_pi(a: float) -> float:
    return (a + math.pi) % TWO_PI - math.pi


def rate_mix_py(dt, phi, theta, psi, p, q, r, rd, pd, lim, yaw_rate, use_yaw_rate, tgt_yaw, thrust, v_ratio, g,
                s):  # fmt: skip
    """One 400 Hz step of angle P → rate PID → quad-X mixer (plain Python; :func:`rate_mix` is it compiled).

    Parameters
    ----------
    dt : float
        Step, s.
    phi, theta, psi : float
        Attitude, rad.  ``p, q, r``: measured body rates (gyro with noise), rad/s.
    rd, pd : float
        Roll / pitch demand, rad (clipped to ±``lim``, ANGLE_MAX in rad).
    yaw_rate, use_yaw_rate : float, bool
        Commanded yaw rate (rad/s), used instead of the yaw angle loop when ``use_yaw_rate``.
    tgt_yaw, thrust, v_ratio : float
        Yaw target (rad), collective thrust (0..1), battery voltage / full pack.
    g : ndarray, shape (11,)
        Gains: angle P (r, p, y), rate P (r, p, y), rate I (r, p, y), rate D (r, p).
    s : ndarray, shape (7,)
        Controller state, updated in place: rate integrators (r, p, y), derivative low-pass (r, p), previous
        rates (p, q).

    Returns
    -------
    tuple of 4 float
        ESC duties 0..1, ArduPilot quad-X motor order.
    """
    rd = rd if -lim <= rd <= lim else (lim if rd > 0 else -lim)
    pd = pd if -lim <= pd <= lim else (lim if pd > 0 else -lim)
    phid = g[0] * (rd - phi)
    thetad = g[1] * (pd - theta)
    if use_yaw_rate:
        psid = yaw_rate
    else:
        psid = g[2] * ((tgt_yaw - psi + PI) % TWO_PI - PI)
        psid = psid if -1.0 <= psid <= 1.0 else (1.0 if psid > 0 else -1.0)
    sphi, cphi = math.sin(phi), math.cos(phi)
    sth, cth = math.sin(theta), math.cos(theta)
    p_d = phid - sth * psid
    q_d = cphi * thetad + sphi * cth * psid
    r_d = -sphi * thetad + cphi * cth * psid
    ep, eq, er = p_d - p, q_d - q, r_d - r
    i0, i1, i2 = s[0] + g[6] * ep * dt, s[1] + g[7] * eq * dt, s[2] + g[8] * er * dt
    s[0] = i0 if -0.2 <= i0 <= 0.2 else (0.2 if i0 > 0 else -0.2)
    s[1] = i1 if -0.2 <= i1 <= 0.2 else (0.2 if i1 > 0 else -0.2)
    s[2] = i2 if -0.2 <= i2 <= 0.2 else (0.2 if i2 > 0 else -0.2)
    # derivative on measurement, 20 Hz low-pass
    s[3] += 0.27 * ((p - s[5]) / dt - s[3])
    s[4] += 0.27 * ((q - s[6]) / dt - s[4])
    s[5], s[6] = p, q
    ur = g[3] * ep + s[0] - g[9] * s[3]
    up = g[4] * eq + s[1] - g[10] * s[4]
    uy = g[5] * er + s[2]
    uy = uy if -0.15 <= uy <= 0.15 else (0.15 if uy > 0 else -0.15)
    T = thrust
    # quad-X in thrust space, motor order 1 FR(CCW) 2 BL(CCW) 3 FL(CW) 4 BR(CW)
    hr, hp, hy = 0.5 * ur, 0.5 * up, 0.5 * uy
    t1 = T - hr + hp + hy
    t2 = T + hr - hp + hy
    t3 = T + hr + hp - hy
    t4 = T - hr - hp - hy
    hi = max(t1, t2, t3, t4)
    lo = min(t1, t2, t3, t4)
    if hi > 1.0 or lo < 0.0:
        span = hi - lo
        if span > 1.0:  # not enough room: scale roll/pitch/yaw, keep collective centred
            k = 1.0 / span
            t1, t2, t3, t4 = (0.5 + (t1 - T) * k, 0.5 + (t2 - T) * k, 0.5 + (t3 - T) * k, 0.5 + (t4 - T) * k)
            lo = min(t1, t2, t3, t4)
            hi = max(t1, t2, t3, t4)
        shift = (1.0 - hi) if hi > 1.0 else (-lo if lo < 0.0 else 0.0)
        t1 += shift
        t2 += shift
        t3 += shift
        t4 += shift
    c = 1.0 / v_ratio
    d1 = math.sqrt(t1) * c if t1 > 0.0 else 0.0
    d2 = math.sqrt(t2) * c if t2 > 0.0 else 0.0
    d3 = math.sqrt(t3) * c if t3 > 0.0 else 0.0
    d4 = math.sqrt(t4) * c if t4 > 0.0 else 0.0
    return (d1 if d1 < 1.0 else 1.0, d2 if d2 < 1.0 else 1.0, d3 if d3 < 1.0 else 1.0, d4 if d4 < 1.0 else 1.0)


rate_mix = numba.njit(cache=True, fastmath=False, error_model="python")(rate_mix_py)


class AttitudeControl:
    """The 400 Hz inner loop (mixin): reads roll_d/pitch_d/tgt_yaw/thrust, returns the four motor duties.

    Needs ``self._att_state`` (ndarray of 7, :func:`rate_mix`'s state) and ``self._att_gains`` (ndarray of 11),
    both made by :meth:`_att_init` / :meth:`_att_load_gains`.
    """

    def _att_init(self) -> None:
        self._att_state = np.zeros(7)

    def _att_load_gains(self) -> None:
        self._att_gains = np.array([*self.k_ang, *self.k_rate_p, *self.k_rate_i, *self.k_rate_d], dtype=float)

    @property
    def ir(self):
        """Rate integrators (roll, pitch, yaw), a view of the controller state; assign a 3-sequence to reset."""
        return self._att_state[0:3]

    @ir.setter
    def ir(self, value) -> None:
        self._att_state[0:3] = value

    def _attitude_rate_mix(self):
        phi, theta, psi = self._phi(), self._theta(), self._psi()
        gn = self.sensors.gyro_noise()
        yrc = self.yaw_rate_cmd
        if yrc is not None:
            self.tgt_yaw = psi
        return rate_mix(self.dt, phi, theta, psi, self._p() + gn[0], self._q() + gn[1], self._r() + gn[2],
                        self.roll_d, self.pitch_d, self.angle_max, 0.0 if yrc is None else yrc, yrc is not None,
                        self.tgt_yaw, self.thrust, self.v_ratio, self._att_gains, self._att_state)


# compile (or load from numba's cache) now, at import, not at the first armed step inside a timed flight
rate_mix(0.0025, 0.0, 0.0, 0.0, 0.0, 0.0, 0.0, 0.0, 0.0, 0.5, 0.0, False, 0.0, 0.5, 1.0, np.zeros(N_GAINS), np.zeros(7))

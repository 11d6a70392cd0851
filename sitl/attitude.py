"""Attitude and rate control and the quad-X mixer of the built-in autopilot, at 400 Hz (AC_AttitudeControl).

Angle P (ATC_ANG_*_P) → body-rate PID (ATC_RAT_*, scaled to this airframe by ``GAIN_SCALE`` in
:mod:`sitl.autopilot`) → quad-X mixer in thrust space, linearised (thrust ∝ duty²) and compensated for battery
voltage, roll/pitch before yaw.  :class:`AttitudeControl` is a mixin of :class:`sitl.autopilot.Autopilot`.
"""

from __future__ import annotations

import math

TWO_PI = 2.0 * math.pi


def _wrap_pi(a: float) -> float:
    return (a + math.pi) % TWO_PI - math.pi


class AttitudeControl:
    """The 400 Hz inner loop (mixin): reads roll_d/pitch_d/tgt_yaw/thrust, returns the four motor duties."""

    def _attitude_rate_mix(self):
        dt = self.dt
        phi, theta, psi = self._phi(), self._theta(), self._psi()
        gn = self.sensors.gyro_noise()
        p, q, r = self._p() + gn[0], self._q() + gn[1], self._r() + gn[2]
        lim = self.angle_max
        rd = self.roll_d
        rd = rd if -lim <= rd <= lim else (lim if rd > 0 else -lim)
        pd = self.pitch_d
        pd = pd if -lim <= pd <= lim else (lim if pd > 0 else -lim)
        ka = self.k_ang
        phid = ka[0] * (rd - phi)
        thetad = ka[1] * (pd - theta)
        if self.yaw_rate_cmd is not None:
            psid = self.yaw_rate_cmd
            self.tgt_yaw = psi
        else:
            psid = ka[2] * _wrap_pi(self.tgt_yaw - psi)
            psid = psid if -1.0 <= psid <= 1.0 else (1.0 if psid > 0 else -1.0)
        sphi, cphi = math.sin(phi), math.cos(phi)
        sth, cth = math.sin(theta), math.cos(theta)
        p_d = phid - sth * psid
        q_d = cphi * thetad + sphi * cth * psid
        r_d = -sphi * thetad + cphi * cth * psid
        kp, ki, kd = self.k_rate_p, self.k_rate_i, self.k_rate_d
        ir = self.ir
        ep, eq, er = p_d - p, q_d - q, r_d - r
        i0, i1, i2 = ir[0] + ki[0] * ep * dt, ir[1] + ki[1] * eq * dt, ir[2] + ki[2] * er * dt
        ir[0] = i0 if -0.2 <= i0 <= 0.2 else (0.2 if i0 > 0 else -0.2)
        ir[1] = i1 if -0.2 <= i1 <= 0.2 else (0.2 if i1 > 0 else -0.2)
        ir[2] = i2 if -0.2 <= i2 <= 0.2 else (0.2 if i2 > 0 else -0.2)
        # derivative on measurement, 20 Hz low-pass
        dl = self.dlp
        dl[0] += 0.27 * ((p - self.prev_rate[0]) / dt - dl[0])
        dl[1] += 0.27 * ((q - self.prev_rate[1]) / dt - dl[1])
        self.prev_rate[0], self.prev_rate[1] = p, q
        ur = kp[0] * ep + ir[0] - kd[0] * dl[0]
        up = kp[1] * eq + ir[1] - kd[1] * dl[1]
        uy = kp[2] * er + ir[2]
        uy = uy if -0.15 <= uy <= 0.15 else (0.15 if uy > 0 else -0.15)
        T = self.thrust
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
        c = 1.0 / self.v_ratio
        sq = math.sqrt
        d1 = sq(t1) * c if t1 > 0.0 else 0.0
        d2 = sq(t2) * c if t2 > 0.0 else 0.0
        d3 = sq(t3) * c if t3 > 0.0 else 0.0
        d4 = sq(t4) * c if t4 > 0.0 else 0.0
        return (d1 if d1 < 1.0 else 1.0, d2 if d2 < 1.0 else 1.0, d3 if d3 < 1.0 else 1.0, d4 if d4 < 1.0 else 1.0)

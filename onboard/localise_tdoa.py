"""Motion-based TDoA baseline (paper §V-C; Esrafilian et al.): ToAs along the flight, the UE's clock unknown.

A UE transmits on the gNB's grid advanced by d_gNB/c, with a clock drifting at δ (0.05 ppm: 15 m of range per
second) whose error a TA update resets every T_TA. The ToA the UAV measures at vehicle time t_r at position p_r
is, in metres,

    c·τ_r = |p_r − x| + β + α·(t_r − t̄) − c·δ·((t_r − φ) mod T_TA)        (the last term only when T_TA is known)

with β the unknown offset (the UE's TA, the receiver's window), α a residual clock slope, x = (east, north, z_UE)
with z_UE known (the UE on the ground). Differences between ToAs are what carry the position (TDoA: β cancels);
solving for β is the same thing. Fit: ``scipy.optimize.least_squares`` (soft-L1 loss) from a grid of starting
points over the flown area; with T_TA known the TA phase φ is searched on a grid and δ fitted. Without T_TA the
sawtooth is left as noise: the drift-induced error the paper names (§V-C).
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np
from scipy.optimize import least_squares

C = 299_792_458.0


@dataclass(frozen=True)
class TdoaFit:
    """east, north (m); offset_m β; slope_m_s α; drift_ppm δ (0 when not fitted); rms_m of the residual."""

    east: float
    north: float
    offset_m: float
    slope_m_s: float
    drift_ppm: float
    ta_phase_s: float
    rms_m: float
    n: int


def fit(times_s: np.ndarray, positions_enu: np.ndarray, toa_s: np.ndarray, ue_z_m: float = 1.5, *,
        fit_slope: bool = True, ta_period_s: float = 0.0, loss: str = "soft_l1", f_scale_m: float = 3.0,
        start_grid: int = 5, phase_steps: int = 24) -> TdoaFit:  # fmt: skip
    """Position of a UE from its ToAs ``toa_s`` (R,) s at ``times_s`` (R,) vehicle s, UAV ``positions_enu`` (R, 3)."""
    t = np.asarray(times_s, float)
    p = np.asarray(positions_enu, float)
    r = C * np.asarray(toa_s, float)
    if len(t) < 4 or not (len(t) == len(p) == len(r)):
        raise ValueError(f"tdoa.fit: need >= 4 aligned ToAs, got {len(t)}, {len(p)}, {len(r)}")
    tc = t - t.mean()
    lo, hi = p[:, :2].min(axis=0), p[:, :2].max(axis=0)
    span = np.maximum(hi - lo, 10.0)
    starts = [lo - 0.25 * span + (np.array([i, j]) + 0.5) / start_grid * 1.5 * span
              for i in range(start_grid) for j in range(start_grid)]  # fmt: skip
    phases = list(np.arange(phase_steps) / phase_steps * ta_period_s)

    def rng_of(xy):
        return np.sqrt((p[:, 0] - xy[0]) ** 2 + (p[:, 1] - xy[1]) ** 2 + (p[:, 2] - ue_z_m) ** 2)

    box_lo, box_hi = lo - span, hi + span  # the UE lies near the flown area: keeps a flat fit from running off

    def bounds(n):
        return (np.r_[box_lo, np.full(n - 2, -np.inf)], np.r_[box_hi, np.full(n - 2, np.inf)])

    def resid_for(saw):
        def resid(v):
            m = rng_of(v[:2]) + v[2]
            k = 3
            if fit_slope:
                m = m + v[k] * tc
                k += 1
            if saw is not None:
                m = m - C * 1e-6 * v[k] * saw
            return m - r

        return resid

    best = None  # stage 1: every start, the sawtooth left out
    for s in starts:
        v0 = [s[0], s[1], float(np.median(r - rng_of(s)))] + ([0.0] if fit_slope else [])
        sol = least_squares(resid_for(None), v0, loss=loss, f_scale=f_scale_m, x_scale="jac", bounds=bounds(len(v0)))
        if best is None or sol.cost < best[0].cost:
            best = (sol, None)
    if ta_period_s > 0:  # stage 2: the TA phase on a grid, from the stage-1 solution, δ fitted
        v1 = list(np.clip(best[0].x, *bounds(len(best[0].x))))
        best = None
        for phi in phases:
            sol = least_squares(resid_for(np.mod(t - phi, ta_period_s)), v1 + [0.0], loss=loss, f_scale=f_scale_m,
                                x_scale="jac", bounds=bounds(len(v1) + 1))  # fmt: skip
            if best is None or sol.cost < best[0].cost:
                best = (sol, phi)
    sol, phi = best
    v = sol.x
    k = 3
    slope = float(v[k]) if fit_slope else 0.0
    k += int(fit_slope)
    drift = float(v[k]) if phi is not None else 0.0
    rms = float(np.sqrt(np.mean(sol.fun**2)))
    return TdoaFit(float(v[0]), float(v[1]), float(v[2]), slope, drift, float(phi or 0.0), rms, len(t))

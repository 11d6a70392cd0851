"""Compiled inner loops of ``RfScene.synthesise`` (numba, ``cache=True``): the per-capture work on small arrays.

A 10 ms capture of the bench scene (6 UEs, 2 antennas, 33 paths, ~22 slots, 47 subcarriers) holds only a few
thousand path-slot values, so the NumPy formulation spent most of its time in the ~500 calls of array overhead
rather than in arithmetic. These kernels compute the very same formulas (``scene.py`` states them), element by
element, in one pass each; the large batched steps (the band matmul, the IFFTs) stay in BLAS/pocketfft.

Numerics: geometry and phases in float64 as before; carrier phases reduced modulo 2π in float64 and their cos/sin
taken in float32 (error ~1e-7 rad, as the NumPy path did); subcarrier phase ramps by complex128 recurrence from
float64 start and step phasors (error ~n·1e-16 over n ≤ a few hundred subcarriers), stored as complex64. The
results agree with the NumPy formulation to float32 rounding (about −120 dB relative in the samples).

The first call of each kernel in a fresh environment compiles it (a few seconds) and writes numba's cache next
to this file (or, read-only, in numba's user cache directory); later processes load it in well under a second.
"""

from __future__ import annotations

import math

import numpy as np
from numba import njit

_C = 299_792_458.0
_SQRT_PEAK = math.sqrt(1.64)  # antenna.DIPOLE_PEAK_GAIN: half-wave dipole amplitude peak
_TWO_PI = 2.0 * math.pi


@njit(cache=True, inline="always")
def _dipole(ax0, ax1, ax2, d0, d1, d2):
    """``antenna.dipole_field`` for one axis and one unit direction: (F, transverse polarisation x, y, z)."""
    c = d0 * ax0 + d1 * ax1 + d2 * ax2
    c = min(max(c, -1.0), 1.0)
    s = math.sqrt(max(1.0 - c * c, 1e-12))
    f = _SQRT_PEAK * math.cos(0.5 * math.pi * c) / s
    t0, t1, t2 = ax0 - c * d0, ax1 - c * d1, ax2 - c * d2
    tn = max(math.sqrt(t0 * t0 + t1 * t1 + t2 * t2), 1e-12)
    return f, t0 / tn, t1 / tn, t2 / tn


@njit(cache=True)
def paths(ue_pos, s_pos, cos_pol, sin_pol, ue_axes, ue_iso, ant_pos, ant_axes, ant_iso, length, g):
    """Path lengths and amplitude factors of every UE's paths at every pose sample (``RfScene._paths_all``).

    ue_pos (U, m, 3); s_pos (U, P, 3) scatterers; cos_pol, sin_pol (U, P) of their polarisation angles; ue_axes
    (U, 3); ue_iso (U,) bool; ant_pos, ant_axes (m, 2, 3); ant_iso (2,) bool. Writes length, g (U, m, 2, 1 + P):
    path 0 is the direct path, path 1 + p the single bounce at scatterer p; g = F_t·F_r·(polarisation match),
    without path powers.
    """
    n_u, n_m = ue_pos.shape[0], ue_pos.shape[1]
    n_p = s_pos.shape[1]
    any_dip = not (ant_iso[0] and ant_iso[1])
    l_us = np.empty(n_p)
    f_ts = np.empty(n_p)
    for u in range(n_u):
        a0, a1, a2 = ue_axes[u, 0], ue_axes[u, 1], ue_axes[u, 2]
        iso_u = ue_iso[u]
        for i in range(n_m):
            x0, x1, x2 = ue_pos[u, i, 0], ue_pos[u, i, 1], ue_pos[u, i, 2]
            same = i > 0 and x0 == ue_pos[u, i - 1, 0] and x1 == ue_pos[u, i - 1, 1] and x2 == ue_pos[u, i - 1, 2]
            for p in range(0 if same else n_p):  # UE → scatterer legs (both antennas; kept while the UE stays)
                h0, h1, h2 = s_pos[u, p, 0] - x0, s_pos[u, p, 1] - x1, s_pos[u, p, 2] - x2
                l_us[p] = math.sqrt(h0 * h0 + h1 * h1 + h2 * h2)
                if iso_u:
                    f_ts[p] = 1.0
                else:
                    ln = max(l_us[p], 1e-9)
                    f_ts[p] = _dipole(a0, a1, a2, h0 / ln, h1 / ln, h2 / ln)[0]
            for a in range(2):
                q0, q1, q2 = ant_pos[i, a, 0], ant_pos[i, a, 1], ant_pos[i, a, 2]
                r0, r1, r2 = ant_axes[i, a, 0], ant_axes[i, a, 1], ant_axes[i, a, 2]
                v0, v1, v2 = q0 - x0, q1 - x1, q2 - x2
                l_dir = math.sqrt(v0 * v0 + v1 * v1 + v2 * v2)
                e0, e1, e2 = v0 / l_dir, v1 / l_dir, v2 / l_dir  # departure direction of the direct path
                length[u, i, a, 0] = l_dir
                f_t, p0, p1, p2 = _dipole(a0, a1, a2, e0, e1, e2)
                if iso_u:
                    f_t = 1.0
                g0 = f_t
                dip_a = any_dip and not ant_iso[a]
                if dip_a:
                    f_r, w0, w1, w2 = _dipole(r0, r1, r2, -e0, -e1, -e2)
                    match = 1.0 if iso_u else abs(w0 * p0 + w1 * p1 + w2 * p2)
                    g0 = g0 * (f_r * match)
                g[u, i, a, 0] = g0
                for p in range(n_p):
                    k0, k1, k2 = s_pos[u, p, 0] - q0, s_pos[u, p, 1] - q1, s_pos[u, p, 2] - q2  # antenna → scatterer
                    l_sa = math.sqrt(k0 * k0 + k1 * k1 + k2 * k2)
                    length[u, i, a, 1 + p] = l_us[p] + l_sa
                    gp = f_ts[p]
                    if dip_a:
                        ln = max(l_sa, 1e-9)
                        b0, b1, b2 = k0 / ln, k1 / ln, k2 / ln
                        f_rs, w0, w1, w2 = _dipole(r0, r1, r2, b0, b1, b2)
                        # the scatterer's polarisation c·e1 + s·e2 (e1 = arr × up/h, e2 = arr × e1) on the receive one
                        hh = b0 * b0 + b1 * b1
                        inv_h = 1.0 / max(math.sqrt(hh), 1e-9)
                        cp, sp = cos_pol[u, p], sin_pol[u, p]
                        proj = cp * (b1 * w0 - b0 * w1) + sp * (b2 * (b0 * w0 + b1 * w1) - hh * w2)
                        gp = gp * (f_rs * proj * inv_h)
                    g[u, i, a, 1 + p] = gp


@njit(cache=True)
def slot_timing(t_k, t_slot, tp0, step, last, tau_c_g, d_gnb_g, drift, ta_phase, ta_period, t0, fs, n, slot_len,
                i0, w, tau_c, n_k, frac):  # fmt: skip
    """Where each slot of each UE lands (``RfScene._add_ues``): the slot's middle between pose samples (i0, w (S,)),
    the delay to the UAV centre there τ_c (U, S), and the arrival of the slot start at the UAV,
    k·T_slot − d_gNB/c − drift·((k·T_slot − ta_phase) mod ta_period) + τ_c, as sample n_k and sub-sample frac (U, S)
    of the capture starting at t0. tau_c_g, d_gnb_g (U, m) at the pose samples (d_gNB from the nearest one).
    Returns the first and one past the last slot reaching into the capture's samples [0, n) for some UE (a slot
    of slot_len samples starting at n_k)."""
    n_u, n_s = tau_c_g.shape[0], t_k.shape[0]
    s_lo, s_hi = n_s, 0
    for s in range(n_s):
        uu = min(max((t_k[s] + 0.5 * t_slot - tp0) / step, 0.0), last - 1e-9)
        j = min(np.int64(math.floor(uu)), last - 1)
        ws = uu - j
        i0[s] = j
        w[s] = ws
        near = j if ws < 0.5 else j + 1
        for u in range(n_u):
            tc = tau_c_g[u, j] + (tau_c_g[u, j + 1] - tau_c_g[u, j]) * ws
            tau_c[u, s] = tc
            dr = -drift[u] * ((t_k[s] - ta_phase[u]) % ta_period[u])
            arrival = t_k[s] - d_gnb_g[u, near] / _C + dr + tc
            x = (arrival - t0) * fs
            nk = np.int64(math.floor(x))
            n_k[u, s] = nk
            frac[u, s] = x - nk
            if nk + slot_len + 1 > 0 and nk < n:
                s_lo = min(s_lo, s)
                s_hi = max(s_hi, s + 1)
    return s_lo, s_hi


@njit(cache=True)
def slot_channel(length_g, g_g, i0, w, los, amp, sqrt_pw, tau_c, ph0, f_u, f_mean, s_mid, f0, df, frac_s, a_out, wm,
                 ramp):  # fmt: skip
    """Per-slot path phasors, the band's delay phasors and each slot's sub-sample ramp (``RfScene._add_ues``).

    length_g, g_g (U, m, 2, P1) at the pose samples; i0, w (S,) each slot's pose interval and weight; los, amp,
    tau_c (U, S) LOS state, large-scale amplitude and the delay to the UAV centre; sqrt_pw (2, U, P1) path
    amplitudes √P [NLOS, LOS]; ph0 (U, P1) path phases; f_u, f_mean, f0 (U,) carrier, band centre and first
    subcarrier (Hz, baseband); s_mid the reference slot of the excess delays; df subcarrier spacing; frac_s (U, S)
    sub-sample arrival (s). Writes a_out (U, 2, S, P1) = g·amp·√P·e^{jφ} (complex64; φ reduced to [0, 2π) in
    float64, its cos/sin in float32), wm (U, 2, P1, n_b) = e^{−j2πf·δ_mid} on the band, ramp (U, S, n_b) =
    e^{−j2πf·frac}.
    """
    n_u, n_p1 = length_g.shape[0], length_g.shape[3]
    n_s = i0.shape[0]
    n_b = wm.shape[3]
    inv_c = 1.0 / _C
    inv_2pi = 1.0 / _TWO_PI
    mid = np.empty(n_p1)
    n_z = max(n_p1, n_s)
    zr, zi, rr, ri = np.empty(n_z), np.empty(n_z), np.empty(n_z), np.empty(n_z)
    for u in range(n_u):
        k_l = _TWO_PI * f_u[u]  # carrier phase per second of path delay
        k_m = _TWO_PI * f_mean[u]
        for a in range(2):
            j = i0[s_mid]
            ws = w[s_mid]
            for p in range(n_p1):  # excess delays at the reference slot
                lm = length_g[u, j, a, p] + (length_g[u, j + 1, a, p] - length_g[u, j, a, p]) * ws
                mid[p] = lm * inv_c - tau_c[u, s_mid]
            for s in range(n_s):
                j = i0[s]
                ws = w[s]
                st = 1 if los[u, s] else 0
                au = amp[u, s]
                tc = tau_c[u, s]
                for p in range(n_p1):
                    lc = (length_g[u, j, a, p] + (length_g[u, j + 1, a, p] - length_g[u, j, a, p]) * ws) * inv_c
                    gv = g_g[u, j, a, p] + (g_g[u, j + 1, a, p] - g_g[u, j, a, p]) * ws
                    g32 = np.float32(gv * (au * sqrt_pw[st, u, p]))
                    phase = ph0[u, p] - k_l * lc - k_m * ((lc - tc) - mid[p])
                    ph32 = np.float32(phase - _TWO_PI * math.floor(phase * inv_2pi))
                    a_out[u, a, s, p] = complex(g32 * math.cos(ph32), g32 * math.sin(ph32))
            for p in range(n_p1):  # e^{−j2π f_k δ_mid}, f_k = f0 + k·df: all paths' recurrences side by side
                x0 = -_TWO_PI * mid[p] * f0[u]
                x1 = -_TWO_PI * mid[p] * df
                zr[p], zi[p] = math.cos(x0), math.sin(x0)
                rr[p], ri[p] = math.cos(x1), math.sin(x1)
            for k in range(n_b):
                for p in range(n_p1):
                    wm[u, a, p, k] = complex(zr[p], zi[p])
                    t = zr[p] * rr[p] - zi[p] * ri[p]
                    zi[p] = zr[p] * ri[p] + zi[p] * rr[p]
                    zr[p] = t
        for s in range(n_s):
            x0 = -_TWO_PI * frac_s[u, s] * f0[u]
            x1 = -_TWO_PI * frac_s[u, s] * df
            zr[s], zi[s] = math.cos(x0), math.sin(x0)
            rr[s], ri[s] = math.cos(x1), math.sin(x1)
        for k in range(n_b):
            for s in range(n_s):
                ramp[u, s, k] = complex(zr[s], zi[s])
                t = zr[s] * rr[s] - zi[s] * ri[s]
                zi[s] = zr[s] * ri[s] + zi[s] * rr[s]
                zr[s] = t


@njit(cache=True)
def srs_spectra(rx, h, ru, rs, bins, spec):
    """spec[a, r, bins[ru[r], k]] = rx[r, k]·h[ru[r], a, rs[r], k]: each SRS row's content through its slot's
    channel, on the FFT grid (spec zeroed by the caller)."""
    n_r, n_b = rx.shape[0], rx.shape[1]
    for a in range(2):
        for r in range(n_r):
            u, s = ru[r], rs[r]
            for k in range(n_b):
                spec[a, r, bins[u, k]] = rx[r, k] * h[u, a, s, k]


@njit(cache=True)
def place_symbols(td, ru, rs, rsym, ks, spf, lay_start, lay_cp, n_k, d_off, scale, t0, margin, fs, ramps, out):
    """Add each SRS row's IFFT output td (2, R, nfft) to out (2, N) where it lands, with its cyclic prefix: row r is
    symbol rsym[r] of slot ks[rs[r]] of UE ru[r], starting n_k[u, s] + lay_start[slot in frame, symbol] + margin
    with lay_cp[…] CP samples (``onboard.nr.symbol_layout``); the power scale and the CFO phase at the symbol's
    first sample (2π·d_off·(t0 + (p0 − margin)/fs)), then the CFO ramp within the symbol (``ramps``
    (U, ≥ cp + nfft), complex64). Rows that do not fit in ``out`` are skipped. (Complex64 arithmetic written out
    on the float32 views: the compiler vectorises it better.)"""
    n_r, nfft = td.shape[1], td.shape[2]
    n_out = out.shape[1]
    fr = np.empty(ramps.shape[1], np.float32)
    fi = np.empty(ramps.shape[1], np.float32)
    of = out.view(np.float32)  # (2, 2N): I, Q interleaved
    tf = td.view(np.float32)
    rf = ramps.view(np.float32)
    for r in range(n_r):
        u, s = ru[r], rs[r]
        sis = ks[s] % spf
        cp = lay_cp[sis, rsym[r]]
        start = n_k[u, s] + lay_start[sis, rsym[r]] + margin
        if start < 0 or start + cp + nfft > n_out:
            continue
        ph = _TWO_PI * d_off[u] * (t0 + (start - margin) / fs)
        f32 = np.complex64(complex(math.cos(ph), math.sin(ph)) * scale[u])
        ar, ai = f32.real, f32.imag
        for j in range(cp + nfft):  # the row's factor times the ramp, shared by both antennas
            br, bi = rf[u, 2 * j], rf[u, 2 * j + 1]
            fr[j] = ar * br - ai * bi
            fi[j] = ar * bi + ai * br
        o0 = of[0, 2 * start : 2 * (start + cp + nfft)]
        o1 = of[1, 2 * start : 2 * (start + cp + nfft)]
        x0, x1 = tf[0, r], tf[1, r]
        for j in range(cp + nfft):  # both antennas in one pass; the first cp samples are the symbol's last ones
            q = nfft - cp + j if j < cp else j - cp
            a_r, a_i = fr[j], fi[j]
            xr, xi = x0[2 * q], x0[2 * q + 1]
            o0[2 * j] += xr * a_r - xi * a_i
            o0[2 * j + 1] += xr * a_i + xi * a_r
            xr, xi = x1[2 * q], x1[2 * q + 1]
            o1[2 * j] += xr * a_r - xi * a_i
            o1[2 * j + 1] += xr * a_i + xi * a_r


@njit(cache=True)
def quantise(xf, s, d_re, d_im, lo, hi, raw, cplx):
    """The AD9361 model's ADC for one channel in one pass (``VirtualPluto.capture``): xf (2n,) the float32 I, Q
    pairs of the channel's complex64 samples, times s plus the DC offset (float32 operations, as the NumPy path
    did), clipped to lo…hi, rounded half to even; written as int16 pairs into raw (2n,) and, when cplx has 2n
    elements, as float64 pairs (the complex128 view) into cplx. (Contiguous 1-D float views: the compiler
    vectorises this loop; over complex elements it does not.)"""
    n = xf.shape[0] // 2
    if cplx.shape[0] == xf.shape[0]:
        for i in range(n):
            a = np.rint(min(max(xf[2 * i] * s + d_re, lo), hi))
            b = np.rint(min(max(xf[2 * i + 1] * s + d_im, lo), hi))
            raw[2 * i] = np.int16(a)
            raw[2 * i + 1] = np.int16(b)
            cplx[2 * i] = a
            cplx[2 * i + 1] = b
    else:
        for i in range(n):
            raw[2 * i] = np.int16(np.rint(min(max(xf[2 * i] * s + d_re, lo), hi)))
            raw[2 * i + 1] = np.int16(np.rint(min(max(xf[2 * i + 1] * s + d_im, lo), hi)))

"""Compiled inner loops of the tracking and acquisition batches (numba, ``cache=True``, fastmath off).

A 10 ms two-antenna buffer of the continuous 6-UE stream holds ~80 SRS windows of 128 samples, so the NumPy
formulation of :meth:`SrsReceiver._process_windows` spent most of its time in the overhead of ~60 array operations
per batch and in Matching Pursuit's per-component passes. These kernels compute the same formulas
(:mod:`.identify`, :mod:`.receiver` state them) row by row in one pass each; the batched FFTs stay in pocketfft.

Numerics: the same float64/complex128 arithmetic in the same order per element, but sums are accumulated
sequentially (NumPy's einsum and pocketfft pair them differently) and complex magnitudes come from libm's hypot
(NumPy uses its own vector code), so results agree with the NumPy formulation to float rounding (~1e-15 relative),
not to the bit; a decision taken on an exact tie (an argmax between two equal bins, a grid frequency on a rounding
boundary) may therefore go the other way.

The first call of each kernel in a fresh checkout compiles it (a few seconds) and writes numba's cache next to this
file (or, read-only, in numba's user cache directory); later processes load it in well under a second.
"""

from __future__ import annotations

import math

import numpy as np
from numba import njit

_TWO_PI = 2.0 * math.pi


@njit(cache=True)
def gather_rows(out, ant, a, first, start, buf, hist, rot, lane_key):
    """out[r] = samples [first[r], first[r] + W) of antenna ``a`` × rot[lane_key[r]] for every row r with
    ant[r] == a (other rows untouched).

    ``first`` is absolute, ``start`` the absolute index of the kept history ``hist`` (then ``buf``: the antenna's
    new buffer); ``rot`` (G, W) the per-group rotation (:func:`rotations`). Raises IndexError for a window beyond
    the samples held.
    """
    h = hist.shape[0]
    w = out.shape[1]
    for r in range(out.shape[0]):
        if ant[r] != a:
            continue
        q = first[r] - start
        if q < 0 or q + w > h + buf.shape[0]:
            raise IndexError("an SRS window reaches beyond the samples held")
        g = lane_key[r]
        if q >= h:  # the common case: the window lies in the new buffer (row views: a vectorised loop)
            src, rr, o = buf[q - h : q - h + w], rot[g], out[r]
            for n in range(w):
                o[n] = src[n] * rr[n]
        else:
            for n in range(w):
                s = q + n
                x = buf[s - h] if s >= h else hist[s]
                out[r, n] = x * rot[g, n]


@njit(cache=True)
def rotations(freq, width, sample_rate):
    """(G, width) e^{−j2π f_g n / fs}: removes each group's frequency offset f_g (Hz) from a window."""
    rot = np.empty((freq.shape[0], width), dtype=np.complex128)
    for g in range(freq.shape[0]):
        f = freq[g]
        for n in range(width):
            rot[g, n] = np.exp(-2j * np.pi * (f * n) / sample_rate)
    return rot


@njit(cache=True)
def mask_bins(spec, mask, sbi):
    """spec[r] *= mask[sbi[r]] (the subband's 2M bins of the N-point DFT kept, the rest zeroed)."""
    for r in range(spec.shape[0]):
        m = mask[sbi[r]]
        for k in range(spec.shape[1]):
            if m[k] == 0.0:
                spec[r, k] = 0.0
            else:
                spec[r, k] *= m[k]


@njit(cache=True)
def half_correlation_rows(seg, half_sign, sbi, p, r):
    """P = Σ_{n<L} s[n] s*[n+L] · (−1)^{k0} and R = ½ Σ_{n<2L} |s[n]|² of each channelised row (paper §IV-A)."""
    big_l = seg.shape[1] // 2
    for i in range(seg.shape[0]):
        acc = 0j
        e = 0.0
        for n in range(big_l):
            a = seg[i, n]
            b = seg[i, n + big_l]
            acc += a * b.conjugate()
            e += a.real * a.real + a.imag * a.imag + b.real * b.real + b.imag * b.imag
        p[i] = acc * half_sign[sbi[i]]
        r[i] = 0.5 * e


@njit(cache=True)
def lane_residual(p, lane_key, n_lanes, big_l, sample_rate):
    """Residual frequency offset (Hz) of each group: −∠(Σ P) · fs / (2πL), 0 where the sum is 0 (``cfo_from_p``)."""
    total = np.zeros(n_lanes, dtype=np.complex128)
    for i in range(p.shape[0]):
        total[lane_key[i]] += p[i]
    out = np.zeros(n_lanes)
    for g in range(n_lanes):
        t = total[g]
        if t.real != 0.0 or t.imag != 0.0:
            out[g] = -math.atan2(t.imag, t.real) * sample_rate / (_TWO_PI * big_l)
    return out


@njit(cache=True)
def ident_rows(seg, h, mix, lane_sb, residual, lane_key, sample_rate, p, r, ident, metric, snr_db):
    """The identification half-symbol [w, w + L) of each row, mixed to DC and with its group's residual offset
    removed (``ident`` (B, L)); the metric M = |P|²/R² (0 where R = 0) and the SNR √M/(1 − √M) in dB."""
    big_l = ident.shape[1]
    derot = rotations(residual, big_l, sample_rate)
    for g in range(residual.shape[0]):
        for n in range(big_l):
            derot[g, n] = mix[lane_sb[g], n] * derot[g, n]
    for i in range(seg.shape[0]):
        g = lane_key[i]
        src, d, o = seg[i, h : h + big_l], derot[g], ident[i]
        for n in range(big_l):
            o[n] = src[n] * d[n]
        m = (p[i].real ** 2 + p[i].imag ** 2) / (r[i] * r[i]) if r[i] > 0 else 0.0
        metric[i] = m
        s = math.sqrt(max(m, 0.0))
        lin = s / max(1.0 - s, 1e-300) if s < 1.0 else math.inf
        snr_db[i] = 10.0 * math.log10(lin) if lin > 0.0 else -math.inf


@njit(cache=True)
def despread_rows(x, despread, sbi, n_fft):
    """c[m] = X[m] · r̄*[m] √M / L for m < M (``identify.despread`` on the comb bins of the half-symbol DFT ``x``),
    and c zero-padded to ``n_fft`` for the DFT that starts Matching Pursuit."""
    b = x.shape[0]
    m_sc = despread.shape[1]
    c = np.empty((b, m_sc), dtype=np.complex128)
    pad = np.zeros((b, n_fft), dtype=np.complex128)
    for i in range(b):
        d = despread[sbi[i]]
        for m in range(m_sc):
            v = x[i, m] * d[m]
            c[i, m] = v
            pad[i, m] = v
    return c, pad


@njit(cache=True)
def mp_rows(c, spec, table, table_spec, max_components, grid_n, grid, amp, energies):
    """Algorithm 1's extraction on each row (``identify.matching_pursuit``): ``spec`` (B, n_fft) the zero-padded
    DFT of ``c`` (B, M) (both overwritten: residual and its spectrum); writes the dictionary index ``grid``
    (B, I) of each component on the 1/``grid_n`` frequency grid, its amplitude ``amp`` and the residual energy
    ``energies`` (B, I + 1) after 0..I components."""
    b, m_sc = c.shape
    n_fft = spec.shape[1]
    scale = grid_n / n_fft
    gmask = grid_n - 1
    inv_m = 1.0 / m_sc
    mag = np.empty(n_fft)
    for row in range(b):
        res, sp = c[row], spec[row]  # row views: the loops below vectorise
        energy = 0.0
        for m in range(m_sc):
            x = res[m]
            energy += x.real * x.real + x.imag * x.imag
        energies[row, 0] = energy
        for q in range(n_fft):
            x = sp[q]
            mag[q] = x.real * x.real + x.imag * x.imag  # |X|²: the peak search needs no square root
        for i in range(1, max_components + 1):
            k = 0
            top = mag[0]
            for q in range(1, n_fft):  # the first bin holding the maximum (as np.argmax)
                if mag[q] > top:
                    top, k = mag[q], q
            left = math.sqrt(mag[(k - 1) % n_fft])
            centre = math.sqrt(top)
            right = math.sqrt(mag[(k + 1) % n_fft])
            denom = left - 2 * centre + right
            shift = 0.5 * (left - right) / denom if denom < 0 else 0.0  # parabola, |shift| <= 1/2
            g = int((k + shift) * scale + 0.5) & gmask
            atom, atom_spec = table[g], table_spec[g]
            a_hat = 0j
            for m in range(m_sc):
                a_hat += res[m] * atom[m].conjugate()
            a_hat = a_hat * inv_m
            if i < max_components:  # the residual and its spectrum feed the next component only
                for m in range(m_sc):
                    res[m] -= a_hat * atom[m]
                for q in range(n_fft):
                    x = sp[q] - a_hat * atom_spec[q]
                    sp[q] = x
                    mag[q] = x.real * x.real + x.imag * x.imag
            energy = energy - m_sc * (a_hat.real * a_hat.real + a_hat.imag * a_hat.imag)
            energies[row, i] = energy
            grid[row, i - 1] = g
            amp[row, i - 1] = a_hat


@njit(cache=True)
def bic_order(energies, m_sc, grid, grid_n, amp, freq, count, bic, noise):
    """BIC(i) = 2 i log M + M log(E_i / M) over 0..I components, the model order at its (first) minimum, the
    frequencies f̂ = grid / grid_n of the supported components (NaN beyond, amplitudes 0) and the noise level
    E_count / (M − count)."""
    b, n1 = energies.shape
    log_m = math.log(m_sc)
    for row in range(b):
        k = 0
        for i in range(n1):
            v = 2 * log_m * i + m_sc * math.log(max(energies[row, i] / m_sc, 1e-300))
            bic[row, i] = v
            if v < bic[row, k]:
                k = i
        count[row] = k
        for i in range(n1 - 1):
            if i < k:
                freq[row, i] = grid[row, i] * (1.0 / grid_n)
            else:
                freq[row, i] = np.nan
                amp[row, i] = 0.0
        noise[row] = energies[row, k] / max(m_sc - k, 1)


@njit(cache=True)
def assign_rows(freq, amp, noise, shift_table, sbi, n_cs_max, big_l, m_sc, snr_gate, eps, gamma, best):
    """Nearest assigned cyclic shift of each component (``identify.assign_shifts``), ε̂ = −L (f − η̂/n_cs_max)
    (NaN where absent), γ̂ = 20 log10 |â|, and per UE slot the strongest component heard (−1 if none; with
    ``snr_gate`` not NaN only components of post-de-spreading SNR ≥ it, ``identify.component_snr_db``)."""
    b, n_i = freq.shape
    n_u = shift_table.shape[1]
    gated = not math.isnan(snr_gate)
    slot = np.empty(n_i, dtype=np.int64)
    mag = np.empty(n_i)
    for row in range(b):
        shifts = shift_table[sbi[row]]
        for i in range(n_i):
            f = freq[row, i]
            s = 0
            dmin = math.inf
            chosen = math.nan
            for u in range(n_u):
                d = f - shifts[u] / n_cs_max
                d = (d + 0.5) % 1.0 - 0.5
                dist = math.inf if math.isnan(d) else abs(d)
                if u == 0:
                    chosen = d
                if dist < dmin:
                    dmin, s, chosen = dist, u, d
            slot[i] = -1 if math.isnan(f) else s
            eps[row, i] = -big_l * chosen
            a = abs(amp[row, i])
            mag[i] = a
            gamma[row, i] = 20.0 * math.log10(a) if a > 0.0 else -math.inf
            if gated and slot[i] >= 0:
                csnr = 10.0 * math.log10(m_sc * a * a / max(noise[row], 1e-300)) if a > 0.0 else -math.inf
                if not csnr >= snr_gate:
                    slot[i] = -1  # not heard
        for u in range(n_u):
            j = 0
            top = -math.inf
            for i in range(n_i):
                score = mag[i] if slot[i] == u else -1.0
                if score > top:
                    top, j = score, i
            best[row, u] = j if top >= 0 else -1


@njit(cache=True)
def select_measurements(rows, best, ant, sbi, win, gamma, eps, snr_db, metric, ue_rank, eta_table, buf_start,
                        buf_time, sample_rate, n_ant, n_sb):
    """The measurements of the accepted ``rows`` of a batch, one per UE heard (``best`` ≥ 0), as columns in the
    order :meth:`SrsReceiver.process` returns them (window, antenna, subband, UE id): capture time, window relative
    to the buffer, antenna, subband, flat (subband, shift slot) index, η, γ̂, ε̂, SNR, M[n0]."""
    n_u = best.shape[1]
    n_ue = ue_rank.max() + 1
    count = 0
    for i in range(rows.shape[0]):
        for u in range(n_u):
            if best[rows[i], u] >= 0:
                count += 1
    rr = np.empty(count, dtype=np.int64)
    ss = np.empty(count, dtype=np.int64)
    key = np.empty(count, dtype=np.int64)
    k = 0
    lo = win.min() if win.shape[0] else 0
    for i in range(rows.shape[0]):
        r = rows[i]
        for u in range(n_u):
            if best[r, u] >= 0:
                rr[k], ss[k] = r, u
                key[k] = (((win[r] - lo) * n_ant + ant[r]) * n_sb + sbi[r]) * n_ue + ue_rank[sbi[r], u]
                k += 1
    order = np.argsort(key, kind="mergesort")
    times = np.empty(count)
    rel = np.empty(count, dtype=np.int64)
    a_out = np.empty(count, dtype=np.int64)
    sb_out = np.empty(count, dtype=np.int64)
    flat = np.empty(count, dtype=np.int64)
    eta = np.empty(count, dtype=np.int64)
    g_out = np.empty(count)
    e_out = np.empty(count)
    s_out = np.empty(count)
    m_out = np.empty(count)
    for k in range(count):
        o = order[k]
        r, u = rr[o], ss[o]
        j = best[r, u]
        b = sbi[r]
        rel[k] = win[r] - buf_start
        times[k] = buf_time + rel[k] / sample_rate
        a_out[k], sb_out[k], flat[k], eta[k] = ant[r], b, b * n_u + u, eta_table[b, u]
        g_out[k], e_out[k], s_out[k], m_out[k] = gamma[r, j], eps[r, j], snr_db[r], metric[r]
    return times, rel, a_out, sb_out, flat, eta, g_out, e_out, s_out, m_out


@njit(cache=True)
def identify_rows(c, spec, table, table_spec, max_components, grid_n, shift_table, sbi, n_cs_max, big_l, snr_gate):
    """:func:`mp_rows`, :func:`bic_order` and :func:`assign_rows` on a batch (``c`` and ``spec`` overwritten):
    returns the model order (B,), ε̂ and γ̂ (B, I) and the strongest component per UE slot (B, U)."""
    b, m_sc = c.shape
    grid = np.empty((b, max_components), dtype=np.int64)
    amp = np.empty((b, max_components), dtype=np.complex128)
    energies = np.empty((b, max_components + 1))
    mp_rows(c, spec, table, table_spec, max_components, grid_n, grid, amp, energies)
    freq = np.empty((b, max_components))
    count = np.empty(b, dtype=np.int64)
    bic = np.empty((b, max_components + 1))
    noise = np.empty(b)
    bic_order(energies, m_sc, grid, grid_n, amp, freq, count, bic, noise)
    eps = np.empty((b, max_components))
    gamma = np.empty((b, max_components))
    best = np.empty((b, shift_table.shape[1]), dtype=np.int64)
    assign_rows(freq, amp, noise, shift_table, sbi, n_cs_max, big_l, m_sc, snr_gate, eps, gamma, best)
    return count, eps, gamma, best

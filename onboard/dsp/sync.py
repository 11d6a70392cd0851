"""Coarse synchronisation on the SRS half-symbol repetition (paper §IV-A).

M[n] = |P[n]|² / R[n]² with

    P[n] = Σ_{l<L} y[n+l] y*[n+l+L],    R[n] = ½ (Σ_{l<L} |y[n+l]|² + Σ_{l<L} |y[n+l+L]|²),

computed with running sums (cumulative sums per block: O(1) per sample), smoothed by a centred rectangular window
of the CP length, and the detection rule M[n] ≥ M_th ∧ D[n−1] > δ ∧ D[n] < −δ with D[n] = M[n+1] − M[n]. The
subband SNR is √M / (1 − √M) (paper eq. SNR) and the frequency offset follows from the phase of P.
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np


def half_correlation(z: np.ndarray, big_l: int) -> tuple[np.ndarray, np.ndarray]:
    """P[n] and R[n] for every n with z[n .. n+2L−1] available (len(z) − 2L + 1 values), by running sums."""
    count = len(z) - 2 * big_l + 1
    if count <= 0:
        return np.zeros(0, dtype=complex), np.zeros(0)
    cs = np.empty(len(z) - big_l + 1, dtype=complex)
    cs[0] = 0
    np.multiply(z[:-big_l], z[big_l:].conj(), out=cs[1:])
    np.cumsum(cs[1:], out=cs[1:])
    p = cs[big_l : big_l + count] - cs[:count]
    ce = np.empty(len(z) + 1)
    ce[0] = 0
    flat = z.view(float).reshape(-1, 2) if z.flags.c_contiguous else np.column_stack((z.real, z.imag))
    np.einsum("ij,ij->i", flat, flat, out=ce[1:])  # |z|²
    np.cumsum(ce[1:], out=ce[1:])
    e1 = ce[big_l:] - ce[: len(ce) - big_l]  # Σ_{l<L} |z[n+l]|² for n = 0 .. len(z)−L
    r = 0.5 * (e1[:count] + e1[big_l : big_l + count])
    return p, r


def metric(p: np.ndarray, r: np.ndarray) -> np.ndarray:
    """M = |P|² / R², 0 where R = 0."""
    with np.errstate(divide="ignore", invalid="ignore"):
        m = (p.real * p.real + p.imag * p.imag) / (r * r)
    m[~np.isfinite(m)] = 0.0
    return m


def smooth(m: np.ndarray, width: int) -> np.ndarray:
    """Centred moving average over ``width`` samples: out[i] = mean(m[i .. i+width−1]), i.e. centred at
    i + (width−1)/2; len(m) − width + 1 values."""
    if len(m) < width:
        return np.zeros(0)
    cs = np.empty(len(m) + 1)
    cs[0] = 0
    np.cumsum(m, out=cs[1:])
    return (cs[width:] - cs[:-width]) / width


def detections(ms: np.ndarray, m_th: float, delta: float) -> np.ndarray:
    """Peaks n with ms[n] ≥ M_th, D[n−1] > δ and D[n] < −δ (D[n] = ms[n+1] − ms[n]).

    A flat top (steps |D| ≤ δ between the last rise and the first fall, as a clean CP plateau gives) counts as one
    peak, at its largest value.
    """
    return _tops(ms, m_th, delta)[0]


def _tops(ms: np.ndarray, m_th: float, delta: float) -> tuple[np.ndarray, np.ndarray, int]:
    """:func:`detections`, with for each peak the position of the rise that opens its top, and the position from
    which a search continued with more samples must restart: the first rise after the last fall (a top whose
    fall is not in ``ms`` yet), else the last position whose derivative was known (len(ms) − 2)."""
    empty = np.zeros(0, dtype=np.int64)
    if len(ms) < 3:
        return empty, empty, 0
    d = np.diff(ms)
    resume = len(ms) - 2
    if ms.max() < m_th:  # no peak can pass: only the resume position (searched from the end first)
        tail = max(len(d) - 512, 0)
        falls = np.flatnonzero(d[tail:] < -delta)
        if falls.size or tail == 0:
            last = tail + int(falls[-1]) if falls.size else -1
            rises = np.flatnonzero(d[last + 1 :] > delta)
            return empty, empty, last + 1 + int(rises[0]) if rises.size else resume
    state = np.where(d > delta, 1, np.where(d < -delta, -1, 0))
    steps = np.flatnonzero(state)
    if steps.size:
        sig = state[steps]
        falls = np.flatnonzero(sig == -1)
        after = falls[-1] + 1 if falls.size else 0  # steps after the last fall: all rises
        if after < steps.size:
            resume = int(steps[after])
    if steps.size < 2:
        return empty, empty, resume
    turn = np.flatnonzero((sig[:-1] == 1) & (sig[1:] == -1))
    lo, hi = steps[turn] + 1, steps[turn + 1] + 1  # each top: after the last rise, up to the first fall
    # within a top every step is at most δ, so its maximum is at most ms[lo] + δ·(hi − lo − 1)
    maybe = ms[lo] + delta * (hi - lo - 1) >= m_th
    peaks, rises = [], []
    for a, b in zip(lo[maybe].tolist(), hi[maybe].tolist()):
        n = a + int(np.argmax(ms[a:b]))
        if ms[n] >= m_th:
            peaks.append(n)
            rises.append(a - 1)
    return np.asarray(peaks, dtype=np.int64), np.asarray(rises, dtype=np.int64), resume


def snr_from_metric(m: np.ndarray | float) -> np.ndarray | float:
    """Linear subband SNR √M / (1 − √M) (paper §IV-A, valid for moderate SNR); inf for M ≥ 1."""
    s = np.sqrt(np.clip(m, 0.0, None))
    with np.errstate(divide="ignore"):
        return np.where(s < 1, s / np.maximum(1 - s, 1e-300), np.inf)


def cfo_from_p(p: np.ndarray | complex, big_l: int, sample_rate: float) -> np.ndarray | float:
    """Frequency offset (Hz) from the phase of P: y[n+L] = y[n] e^{j2πfL/fs} ⇒ f = −∠P · fs / (2πL).

    Unambiguous within ±fs/(2L) (±30 kHz at 3.84 MS/s, L = 64); P must be taken with the comb's half-symbol sign
    removed (a comb with odd k0 repeats negated: multiply P by −1).
    """
    return -np.angle(p) * sample_rate / (2 * np.pi * big_l)


@dataclass(frozen=True)
class Detection:
    """A coarse-sync hit: ``index`` is the smoothed-metric peak (CP plateau centre) in the caller's stream."""

    index: int
    metric: float


def find_first(
    z: np.ndarray, big_l: int, cp: int, m_th: float, delta: float, start: int = 0
) -> tuple[Detection | None, int]:
    """Search the filtered stream ``z`` for the first SRS from window position ``start``.

    Parameters
    ----------
    z : numpy.ndarray
        Channelised samples.
    big_l : int
        Half-symbol length L.
    cp : int
        CP length (smoothing width).
    m_th, delta : float
        Threshold M_th and derivative margin δ.
    start : int
        First window position n to consider.

    Returns
    -------
    detection, next_start
        The first detection (its index is the position n of the smoothed peak, ≈ the middle of the CP plateau,
        refined to the maximum of the smoothed metric within the following 2·CP positions) or None, and where to
        resume when more samples arrive: the first window position not yet fully examined, or earlier, at the
        rise of a peak whose fall or refinement window is not in ``z`` yet (so the search finds it wherever the
        samples are cut).
    """
    seg = z[start:]
    p, r = half_correlation(seg, big_l)
    m = metric(p, r)
    ms = smooth(m, cp)  # ms[i] is centred on window position i + (cp − 1)/2
    hits, rises, resume = _tops(ms, m_th, delta)
    for i, rise in zip(hits.tolist(), rises.tolist()):
        hi = i + 2 * cp + 1
        if hi > len(ms):  # refinement window incomplete: wait for more samples
            return None, start + rise
        j = i + int(np.argmax(ms[i:hi]))
        centre = j + (cp - 1) // 2
        return Detection(index=start + centre, metric=float(ms[j])), start + j + 1
    return None, start + resume

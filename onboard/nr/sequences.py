"""Low-PAPR sequences (TS 38.211 §5.2.2) and the pseudo-random sequence c(n) (§5.2.1)."""

from __future__ import annotations

from fractions import Fraction
from functools import lru_cache

import numpy as np

from .tables import PHI

N_SC_RB = 12
"""Subcarriers per resource block, N_sc^RB (TS 38.211 §4.4.4.1)."""


def largest_prime_below(m: int) -> int:
    """Largest prime strictly smaller than ``m`` (N_ZC of TS 38.211 §5.2.2.1)."""
    for n in range(m - 1, 1, -1):
        if all(n % d for d in range(2, int(n**0.5) + 1)):
            return n
    raise ValueError(f"no prime below {m}")


@lru_cache(maxsize=1024)
def _base_phase(m_zc: int, u: int, v: int) -> np.ndarray:
    """Phase (rad) of the base sequence r̄_{u,v}(n), n = 0..M_ZC−1 (TS 38.211 §5.2.2.1, §5.2.2.2)."""
    n = np.arange(m_zc)
    if m_zc in PHI:  # Tables 5.2.2.2-1 .. -4
        phase = np.asarray(PHI[m_zc][u], dtype=float) * (np.pi / 4)
    elif m_zc == 30:  # §5.2.2.2, M_ZC = 30
        phase = -np.pi * (u + 1) * (n + 1) * (n + 2) / 31
    else:  # §5.2.2.1: cyclically extended Zadoff-Chu, M_ZC >= 36
        n_zc = largest_prime_below(m_zc)
        q_bar = Fraction(n_zc * (u + 1), 31)
        q = int(q_bar + Fraction(1, 2)) + v * (-1) ** int(2 * q_bar)
        m = n % n_zc
        # reduce q·m·(m+1) modulo 2·N_ZC exactly before scaling, to keep the phase accurate for long sequences
        phase = -np.pi * ((q * m * (m + 1)) % (2 * n_zc)) / n_zc
    phase.setflags(write=False)
    return phase


def low_papr_sequence(m_zc: int, u: int, v: int = 0, alpha: float = 0.0) -> np.ndarray:
    """Low-PAPR sequence r_{u,v}^{(α)}(n) = e^{jαn} r̄_{u,v}(n) of TS 38.211 §5.2.2.

    Parameters
    ----------
    m_zc : int
        Sequence length M_ZC: 6, 12, 18, 24 (Tables 5.2.2.2-1 to -4), 30 (the §5.2.2.2 formula) or any
        length >= 36 (cyclic extension of the Zadoff-Chu sequence of the largest prime length N_ZC < M_ZC,
        §5.2.2.1).
    u : int
        Sequence group, 0..29.
    v : int
        Base sequence number within the group: 0, or 1 for M_ZC >= 72 (two base sequences per group only from
        6 resource blocks of length, §5.2.2).
    alpha : float
        Cyclic shift α (rad).

    Returns
    -------
    numpy.ndarray
        complex128 array of length M_ZC, every element of unit modulus.
    """
    if not isinstance(m_zc, (int, np.integer)) or isinstance(m_zc, bool):
        raise TypeError(f"m_zc must be an int, got {type(m_zc).__name__}")
    if m_zc not in PHI and m_zc != 30 and m_zc < 36:
        raise ValueError(f"m_zc = {m_zc}: TS 38.211 §5.2.2 defines M_ZC = 6, 12, 18, 24, 30 or M_ZC >= 36")
    if not 0 <= u <= 29:
        raise ValueError(f"u = {u}: the sequence group is 0..29 (TS 38.211 §5.2.2)")
    if v not in (0, 1):
        raise ValueError(f"v = {v}: the base sequence number is 0 or 1 (TS 38.211 §5.2.2)")
    if v == 1 and m_zc < 6 * N_SC_RB:
        raise ValueError(f"v = 1 needs M_ZC >= 72 (TS 38.211 §5.2.2: one base sequence per group below), got {m_zc}")
    phase = _base_phase(int(m_zc), int(u), int(v))
    if alpha:
        phase = phase + float(alpha) * np.arange(m_zc)
    return np.exp(1j * phase)


_NC = 1600


def pseudo_random(c_init: int, length: int, offset: int = 0) -> np.ndarray:
    """Gold sequence c(n), n = offset..offset+length−1, of TS 38.211 §5.2.1 (N_C = 1600), as uint8 bits.

    Parameters
    ----------
    c_init : int
        Initialisation of the second m-sequence, 0 <= c_init < 2**31.
    length, offset : int
        Number of bits wanted and index of the first.
    """
    if not 0 <= c_init < 2**31:
        raise ValueError(f"c_init = {c_init}: must be in 0..2^31−1 (TS 38.211 §5.2.1)")
    total = _NC + offset + length
    x1 = np.zeros(total + 31, dtype=np.uint8)
    x2 = np.zeros(total + 31, dtype=np.uint8)
    x1[0] = 1
    x2[:31] = [(c_init >> i) & 1 for i in range(31)]
    for n in range(total):
        x1[n + 31] = x1[n + 3] ^ x1[n]
        x2[n + 31] = x2[n + 3] ^ x2[n + 2] ^ x2[n + 1] ^ x2[n]
    start = _NC + offset
    return x1[start : start + length] ^ x2[start : start + length]


@lru_cache(maxsize=64)
def _pseudo_random_cached(c_init: int, length: int) -> np.ndarray:
    bits = pseudo_random(c_init, length)
    bits.setflags(write=False)
    return bits


def pseudo_random_bits(c_init: int, length: int) -> np.ndarray:
    """Cached c(0..length−1) for ``c_init`` (read-only array); see :func:`pseudo_random`."""
    return _pseudo_random_cached(int(c_init), int(length))

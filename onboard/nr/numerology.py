"""NR numerology and the normal cyclic prefix (TS 38.211 §4.2, §4.3.2, §5.3.1).

Lengths are in samples at ``fft_size`` samples per useful symbol, i.e. at a sample rate of fft_size·Δf. The
normal CP is N_CP = 144κ·2^−μ T_c, plus 16κ T_c for the symbols l = 0 and l = 7·2^μ of each subframe (the first
symbol of each half subframe); with N_u = 2048κ·2^−μ T_c this is 144·N/2048 samples (+ 16·2^μ·N/2048).
"""

from __future__ import annotations

from fractions import Fraction
from functools import lru_cache

import numpy as np

SYMBOLS_PER_SLOT = 14
"""N_symb^slot for the normal cyclic prefix (TS 38.211 Table 4.3.2-1)."""

MAX_MU = 4


def _check_mu(mu: int) -> None:
    if mu not in range(MAX_MU + 1):
        raise ValueError(f"numerology mu = {mu}: must be 0..{MAX_MU} (TS 38.211 Table 4.2-1)")


def subcarrier_spacing(mu: int) -> float:
    """Δf = 2^μ · 15 kHz, in Hz (TS 38.211 Table 4.2-1)."""
    _check_mu(mu)
    return 15e3 * 2**mu


def slots_per_subframe(mu: int) -> int:
    """N_slot^subframe,μ = 2^μ (TS 38.211 Table 4.3.2-1)."""
    _check_mu(mu)
    return 2**mu


def slots_per_frame(mu: int) -> int:
    """N_slot^frame,μ = 10·2^μ (TS 38.211 Table 4.3.2-1)."""
    return 10 * slots_per_subframe(mu)


def slot_duration(mu: int) -> float:
    """Slot duration in seconds, 1 ms / 2^μ."""
    return 1e-3 / slots_per_subframe(mu)


def fft_size_for(sample_rate: float, mu: int) -> int:
    """FFT size N = sample_rate / Δf; raises unless it is a whole number of samples."""
    ratio = Fraction(sample_rate).limit_denominator(1000) / Fraction(int(subcarrier_spacing(mu)))
    if ratio.denominator != 1 or ratio <= 0:
        raise ValueError(
            f"sample_rate {sample_rate} Hz is not a whole multiple of the subcarrier spacing "
            f"{subcarrier_spacing(mu):.0f} Hz (numerology {mu}, TS 38.211 §4.2)"
        )
    return int(ratio)


def _cp_samples(fft_size: int, mu: int, long: bool) -> int:
    cp = Fraction(144 * fft_size, 2048)
    if long:
        cp += Fraction(16 * 2**mu * fft_size, 2048)
    if cp.denominator != 1:
        raise ValueError(
            f"fft_size {fft_size} gives a cyclic prefix of {float(cp)} samples at numerology {mu}: the normal CP "
            "(TS 38.211 §5.3.1) needs whole samples, i.e. an FFT size that is a multiple of 128"
        )
    return int(cp)


def cp_lengths(fft_size: int, mu: int) -> tuple[int, int]:
    """(normal, long) cyclic prefix lengths in samples: (9, 11) for a 128-point FFT at μ = 1."""
    _check_mu(mu)
    if fft_size <= 0:
        raise ValueError(f"fft_size must be positive, got {fft_size}")
    return _cp_samples(fft_size, mu, False), _cp_samples(fft_size, mu, True)


@lru_cache(maxsize=256)
def _layout(fft_size: int, mu: int, slot_in_subframe: int) -> tuple[np.ndarray, np.ndarray]:
    short, long_ = cp_lengths(fft_size, mu)
    half = 7 * 2**mu  # symbols per half subframe
    cps = np.empty(SYMBOLS_PER_SLOT, dtype=np.int64)
    for s in range(SYMBOLS_PER_SLOT):
        l_subframe = slot_in_subframe * SYMBOLS_PER_SLOT + s
        cps[s] = long_ if l_subframe % half == 0 else short
    starts = np.concatenate(([0], np.cumsum(cps + fft_size)[:-1]))
    cps.setflags(write=False)
    starts.setflags(write=False)
    return starts, cps


def symbol_layout(fft_size: int, mu: int, slot: int = 0) -> tuple[np.ndarray, np.ndarray]:
    """Where the 14 symbols of a slot lie, relative to the slot's first sample.

    Parameters
    ----------
    fft_size : int
        Samples per useful symbol N.
    mu : int
        Numerology.
    slot : int
        Slot number in the frame, n_s,f^μ (only its position within the subframe matters).

    Returns
    -------
    starts, cp : numpy.ndarray
        Index of the first CP sample of each symbol, and each symbol's CP length. Symbol ``s`` occupies
        ``starts[s] .. starts[s] + cp[s] + fft_size − 1``; its useful part starts at ``starts[s] + cp[s]``.
    """
    _check_mu(mu)
    if slot < 0:
        raise ValueError(f"slot must be >= 0, got {slot}")
    return _layout(int(fft_size), int(mu), int(slot) % slots_per_subframe(mu))


def samples_per_slot(fft_size: int, mu: int, slot: int = 0) -> int:
    """Samples in the slot (1920 for a 128-point FFT at μ = 1)."""
    starts, cps = symbol_layout(fft_size, mu, slot)
    return int(starts[-1] + cps[-1] + fft_size)

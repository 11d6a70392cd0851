"""OFDM baseband modulation with the normal cyclic prefix (TS 38.211 §5.3.1).

The resource grid of ``n_sc`` subcarriers is centred on the local oscillator: subcarrier k sits at baseband
frequency (k − n_sc//2)·Δf (the k − N_grid^size·N_sc^RB/2 of §5.3.1), i.e. FFT bin k − n_sc//2.
"""

from __future__ import annotations

import numpy as np

from .numerology import SYMBOLS_PER_SLOT, symbol_layout


def subcarrier_bins(n_sc: int, fft_size: int) -> np.ndarray:
    """FFT bin (0..fft_size−1) of each grid subcarrier k = 0..n_sc−1: (k − n_sc//2) mod fft_size."""
    if n_sc >= fft_size:
        raise ValueError(f"a grid of {n_sc} subcarriers does not fit a {fft_size}-point FFT (needs n_sc < fft_size)")
    return (np.arange(n_sc) - n_sc // 2) % fft_size


def ofdm_modulate(
    grid: np.ndarray,
    fft_size: int,
    mu: int = 1,
    slot: int = 0,
    first_symbol: int = 0,
) -> np.ndarray:
    """Time-domain samples of an OFDM resource grid, with the normal cyclic prefix.

    Parameters
    ----------
    grid : numpy.ndarray
        Complex (n_subcarriers, n_symbols) resource elements a_{k,l}; subcarrier k goes to baseband bin
        k − n_subcarriers//2.
    fft_size : int
        FFT size N (samples per useful symbol); the sample rate is N·Δf.
    mu : int
        Numerology μ (Δf = 15·2^μ kHz).
    slot : int
        Slot number (in the frame) of the first symbol; sets where the long CPs fall.
    first_symbol : int
        Symbol index (0..13) within ``slot`` of the grid's first column; the columns then run on through the
        following symbols and slots.

    Returns
    -------
    numpy.ndarray
        complex128 samples, each symbol as CP + N useful samples, x[n] = (1/√N) Σ_k a_k e^{j2π(k−K/2)n/N}, so a
        symbol's useful-part energy equals Σ_k |a_k|² (its mean power is Σ_k |a_k|² / N).
    """
    grid = np.asarray(grid)
    if grid.ndim != 2:
        raise ValueError(f"grid must be 2-D (n_subcarriers, n_symbols), got shape {grid.shape}")
    if not 0 <= first_symbol < SYMBOLS_PER_SLOT:
        raise ValueError(f"first_symbol must be 0..13, got {first_symbol}")
    n_sc, n_sym = grid.shape
    bins = subcarrier_bins(n_sc, fft_size)
    spectrum = np.zeros((fft_size, n_sym), dtype=complex)
    spectrum[bins, :] = grid
    useful = np.fft.ifft(spectrum, axis=0) * np.sqrt(fft_size)
    pieces = []
    for col in range(n_sym):
        absolute = first_symbol + col
        s_slot, s_sym = slot + absolute // SYMBOLS_PER_SLOT, absolute % SYMBOLS_PER_SLOT
        cp = int(symbol_layout(fft_size, mu, s_slot)[1][s_sym])
        sym = useful[:, col]
        pieces.append(sym[fft_size - cp :])
        pieces.append(sym)
    if not pieces:
        return np.zeros(0, dtype=complex)
    return np.concatenate(pieces)

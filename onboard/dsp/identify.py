"""UE identification from the de-spread SRS channel (paper §IV-B, §IV-C, §IV-D; Algorithm 1).

At a known timing the half-symbol window gives, on the subband's comb bins, c[m] = Y[m] S*[m] =
Σ_{u,p} a_{p,u} e^{j2π m f_{p,u}} with f_{p,u} = η_u/8 − ε_{p,u}/L. Matching Pursuit over the (oversampled) DFT
dictionary extracts the components one by one, with parabolic interpolation of the peak, until the BIC

    BIC(i) = 2 i log M + M log( (1/M) Σ_m |c^(i)[m]|² )

reaches its minimum. Each frequency is mapped to the nearest cyclic shift assigned in the subband (the paper's
η̂ = ⌊U mod(f + 1/(2U), 1)⌋ for uniformly spaced shifts), which with the subband gives the UE; ε̂ = −L·(f − η̂/8).
All functions work on a batch of windows at once (rows).
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np
import scipy.fft

from . import _kernels as _k


@dataclass(frozen=True)
class Components:
    """Matching Pursuit output for B rows and up to I components each (padded with NaN / 0).

    Attributes
    ----------
    freq : numpy.ndarray
        (B, I) normalised frequencies f̂ in [0, 1).
    amp : numpy.ndarray
        (B, I) complex amplitudes â.
    count : numpy.ndarray
        (B,) number of components the BIC supports (0: the detection is a false positive).
    bic : numpy.ndarray
        (B, I + 1) BIC after 0..I components.
    noise : numpy.ndarray
        (B,) residual energy per sample left after the ``count`` supported components, E_count/(M − count): the
        noise level each component's M·|â|² is measured against (:func:`component_snr_db`).
    """

    freq: np.ndarray
    amp: np.ndarray
    count: np.ndarray
    bic: np.ndarray
    noise: np.ndarray


def component_snr_db(comp: Components, m_sc: int) -> np.ndarray:
    """(B, I) post-de-spreading SNR of every component, 10·log₁₀(M·|â|² / noise), dB (−inf for padding).

    Beyond the paper: a UE's component at SNR ρ per subcarrier measures about M·ρ (M = 24: ρ + 13.8 dB, +0.5 dB
    from the residual's lost degrees of freedom). A component of pure noise that the BIC keeps (the strongest of
    the dictionary bins, against a residual it has left lower) measures 9 dB at the median and below 12.6 dB in
    99 % of cases (M = 24). The receiver's ``component_snr_db`` gate drops components below it: the noise the BIC
    lets through when a UE is not heard (an antenna in a polarisation null, a phone behind a building).
    """
    with np.errstate(divide="ignore", invalid="ignore"):
        return 10 * np.log10(m_sc * np.abs(comp.amp) ** 2 / np.maximum(comp.noise, 1e-300)[:, None])


def despread(spectrum: np.ndarray, base: np.ndarray, big_l: int) -> np.ndarray:
    """c[m] = Y[m] r̄*[m] · √M / L: for an SRS of mean power A² per sample, |c[m]| = A (so γ̂ = 20 log10 |â| is the
    UE's received SRS power in dB of the sample unit²)."""
    m_sc = spectrum.shape[-1]
    return spectrum * np.conj(base) * (np.sqrt(m_sc) / big_l)


_ATOM_GRID = 8192
_ATOMS: dict[int, np.ndarray] = {}


def _atoms(m_sc: int) -> np.ndarray:
    """Table of dictionary atoms e^{j2π m f}, f = g / 8192 (timing resolution L/8192 of a sample)."""
    if m_sc not in _ATOMS:
        g = np.arange(_ATOM_GRID) / _ATOM_GRID
        _ATOMS[m_sc] = np.exp(2j * np.pi * np.outer(g, np.arange(m_sc)))
    return _ATOMS[m_sc]


_ATOM_SPECTRA: dict[tuple[int, int], np.ndarray] = {}


def _atom_spectra(m_sc: int, n_fft: int) -> np.ndarray:
    """n_fft-point DFT of every atom, so the residual's spectrum is updated instead of recomputed."""
    key = (m_sc, n_fft)
    if key not in _ATOM_SPECTRA:
        _ATOM_SPECTRA[key] = scipy.fft.fft(_atoms(m_sc), n=n_fft, axis=1)
    return _ATOM_SPECTRA[key]


def matching_pursuit(c: np.ndarray, big_l: int, max_components: int, oversample: int = 2) -> Components:
    """Algorithm 1 on each row of ``c`` (B, M): strongest DFT-dictionary component first, BIC model order.

    Parameters
    ----------
    c : numpy.ndarray
        (B, M) de-spread channel per row.
    big_l : int
        Half-symbol length L: the dictionary is the L-point DFT, refined by ``oversample`` and a parabolic fit of
        the peak magnitude (frequencies then snap to a grid of 1/8192).
    max_components : int
        Components extracted per row (U_b plus a margin for paths).

    Notes
    -----
    With â = (1/M) Σ c^{(i−1)}[m] e^{−j2πm f̂} the residual energy drops by exactly M |â|², which the BIC uses.
    The model order is the number of components with the smallest BIC over 0..max_components: stopping at the
    first increase would end too early when several UEs of similar power share the subband (each one alone then
    explains too little of what remains), while the global minimum still rejects windows of pure noise.
    The loops run compiled (:mod:`._kernels`); the peak search compares |spectrum|², equal to the former NumPy
    formulation to float rounding (issue #18).
    """
    c = np.atleast_2d(np.asarray(c, dtype=complex))
    res = np.array(c, dtype=complex, order="C")  # the residual, overwritten by the kernel
    return _pursue(res, big_l * oversample, max_components)


def _pursue(res: np.ndarray, n_fft: int, max_components: int) -> Components:
    """:func:`matching_pursuit` on ``res`` (B, M), which it overwrites (the compiled loops of ``_kernels``)."""
    b, m_sc = res.shape
    spec = scipy.fft.fft(res, n=n_fft, axis=1)
    grid = np.empty((b, max_components), dtype=np.int64)
    amp = np.empty((b, max_components), dtype=complex)
    energies = np.empty((b, max_components + 1))
    _k.mp_rows(res, spec, _atoms(m_sc), _atom_spectra(m_sc, n_fft), max_components, _ATOM_GRID, grid, amp, energies)
    freq = np.empty((b, max_components))
    count = np.empty(b, dtype=np.int64)
    bic = np.empty((b, max_components + 1))
    noise = np.empty(b)
    _k.bic_order(energies, m_sc, grid, _ATOM_GRID, amp, freq, count, bic, noise)
    return Components(freq=freq, amp=amp, count=count, bic=bic, noise=noise)


def assign_shifts(freq: np.ndarray, shifts: np.ndarray, n_cs_max: int, big_l: int) -> tuple[np.ndarray, np.ndarray]:
    """Nearest assigned cyclic shift for each component, and its timing offset.

    Parameters
    ----------
    freq : numpy.ndarray
        (B, I) component frequencies (NaN where absent).
    shifts : numpy.ndarray
        (B, U) cyclic shifts assigned in each row's subband (NaN padding for fewer).
    n_cs_max : int
        n_cs^max (8 for K_TC = 2): shift η sits at f = η / n_cs_max.
    big_l : int
        L, to express the offset in samples.

    Returns
    -------
    slot, epsilon : numpy.ndarray
        (B, I) index into the row's ``shifts`` (−1 where absent) and ε̂ = −L (f − η̂/n_cs_max) in samples
        (positive: the component arrives after the window start).
    """
    d = freq[:, :, None] - shifts[:, None, :] / n_cs_max
    d = (d + 0.5) % 1.0 - 0.5
    dist = np.where(np.isnan(d), np.inf, np.abs(d))
    slot = np.argmin(dist, axis=2)
    b, i, u = d.shape
    chosen = d.reshape(b * i, u)[np.arange(b * i), slot.ravel()].reshape(b, i)
    absent = np.isnan(freq)
    slot = np.where(absent, -1, slot)
    return slot, -big_l * chosen

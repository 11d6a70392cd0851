"""Channelisation: each SRS subband to its own stream (paper §III-B subbands K_b, design note on P[n]).

Two subbands whose k_0 have different parity cancel each other in P[n] (their halves repeat with opposite signs),
and a strong neighbouring subband inflates R[n]; so every subband is separated before the metric:

* for acquisition, a streaming complex band-pass FIR (scipy.signal) over the subband's comb span
  (:class:`BandFilter`);
* at a known timing, an exact selection of the subband's 2M bins in the N-point DFT of the window centred in the
  CP (:func:`band_mask`): within the CP every subcarrier is orthogonal over N samples, so the other subbands
  vanish, whereas a half-symbol (L-point) DFT would leak the other comb's subcarriers, which fall half-way between
  its bins, into ours. The sync metric, the CFO and the identification then work on that band-limited window.
"""

from __future__ import annotations

from collections.abc import Sequence
from dataclasses import dataclass

import numpy as np
import scipy.signal

from onboard.nr import N_SC_RB, SrsConfig, fft_size_for, low_papr_sequence, subcarrier_spacing, symbol_layout


@dataclass(frozen=True)
class Subband:
    """One SRS subband K_b = {k_0 + m·K_TC} shared by the UEs whose comb is identical (paper §III-B).

    Attributes
    ----------
    index : int
        b, numbered 0, 1, … by ascending frequency.
    k0, k_tc, m_sc : int
        First grid subcarrier, comb and number of active subcarriers M_SRS.
    k0_baseband : int
        k_0 − 6·n_rb_grid: the first subcarrier's offset from the LO in subcarriers.
    base : numpy.ndarray
        Base sequence r̄(m) (unit modulus, no cyclic shift) shared by the subband's UEs.
    shifts : tuple of int
        Cyclic shifts n_cs assigned in the subband, ascending.
    ue_ids : tuple of str
        UE of each entry of ``shifts``.
    n_cs_max : int
        n_cs^max of the comb (8 for K_TC = 2).
    periodicity, offset : int
        T_SRS and T_offset in slots, common to the subband's UEs.
    symbol : int
        The (first) SRS symbol in the slot, l_0.
    cp : int
        Cyclic prefix of that symbol, samples.
    """

    index: int
    k0: int
    k_tc: int
    m_sc: int
    k0_baseband: int
    base: np.ndarray
    shifts: tuple[int, ...]
    ue_ids: tuple[str, ...]
    n_cs_max: int
    periodicity: int
    offset: int
    symbol: int
    cp: int

    @property
    def centre_baseband(self) -> float:
        """Centre of the comb span in subcarriers from the LO: k0_baseband + K_TC·(M−1)/2."""
        return self.k0_baseband + self.k_tc * (self.m_sc - 1) / 2

    @property
    def span_subcarriers(self) -> tuple[float, float]:
        """Lowest and highest baseband frequency (in subcarriers) the comb occupies, ±half a comb step."""
        half = self.k_tc / 2
        return self.k0_baseband - half, self.k0_baseband + self.k_tc * (self.m_sc - 1) + half


def build_subbands(ues: Sequence[tuple[str, SrsConfig]], sample_rate: float, n_rb_grid: int) -> list[Subband]:
    """Group UEs into subbands by their comb (same k_0, K_TC and M_sc,b), numbered by ascending frequency.

    Raises
    ------
    ValueError
        For configurations the receiver cannot serve, naming the UE and the reason: frequency or group/sequence
        hopping (a passive receiver does not know the slot number), K_TC ≠ 2 (the half-symbol metric of §IV-A),
        numerology above 1 (unequal slot lengths), UEs of one subband with different base sequences, periodicities
        or duplicate cyclic shifts, or subbands that overlap in frequency.
    """
    if not ues:
        raise ValueError("the receiver needs at least one UE SRS configuration")
    mus = {cfg.mu for _, cfg in ues}
    if len(mus) != 1:
        raise ValueError(f"all UEs must share one numerology, got {sorted(mus)}")
    seen: set[str] = set()
    groups: dict[tuple[int, int, int], list[tuple[str, SrsConfig]]] = {}
    for ue_id, cfg in ues:
        if ue_id in seen:
            raise ValueError(f"UE id {ue_id!r} appears twice")
        seen.add(ue_id)
        if cfg.mu > 1:
            raise ValueError(f"UE {ue_id!r}: numerology {cfg.mu} has unequal slot lengths; the receiver supports 0, 1")
        if cfg.k_tc != 2:
            raise ValueError(f"UE {ue_id!r}: K_TC = {cfg.k_tc}; the half-symbol metric (paper §IV-A) needs K_TC = 2")
        if cfg.frequency_hopping:
            raise ValueError(f"UE {ue_id!r}: frequency hopping (b_hop < B_SRS) is not supported by the receiver")
        if cfg.hopping != "neither":
            raise ValueError(f"UE {ue_id!r}: {cfg.hopping} needs the slot number, which a passive receiver lacks")
        if cfg.highest_subcarrier() >= n_rb_grid * N_SC_RB:
            raise ValueError(f"UE {ue_id!r}: SRS reaches subcarrier {cfg.highest_subcarrier()}, beyond the "
                             f"{n_rb_grid}-RB grid")  # fmt: skip
        groups.setdefault((cfg.k0, cfg.k_tc, cfg.m_sc_b), []).append((ue_id, cfg))
    fft_size = fft_size_for(sample_rate, next(iter(mus)))
    subbands = []
    for index, key in enumerate(sorted(groups)):
        members = sorted(groups[key], key=lambda item: item[1].n_cs)
        first = members[0][1]
        for ue_id, cfg in members[1:]:
            if cfg.n_id % 30 != first.n_id % 30:
                raise ValueError(f"UE {ue_id!r}: sequence group n_ID mod 30 = {cfg.n_id % 30} differs from the "
                                 f"{first.n_id % 30} of its subband (k0 = {key[0]}); cyclic shifts separate UEs only "
                                 "on one base sequence")  # fmt: skip
            if (cfg.periodicity, cfg.offset) != (first.periodicity, first.offset):
                raise ValueError(f"UE {ue_id!r}: periodicity/offset differ within its subband (k0 = {key[0]})")
            if cfg.start_symbol != first.start_symbol:
                raise ValueError(f"UE {ue_id!r}: start symbol differs within its subband (k0 = {key[0]})")
        shifts = [cfg.n_cs for _, cfg in members]
        if len(set(shifts)) != len(shifts):
            raise ValueError(f"subband k0 = {key[0]}: two UEs share a cyclic shift ({shifts})")
        k0, k_tc, m_sc = key
        base = low_papr_sequence(m_sc, first.n_id % 30)
        base.setflags(write=False)
        _, cps = symbol_layout(fft_size, first.mu, 0)
        subbands.append(
            Subband(
                index=index, k0=k0, k_tc=k_tc, m_sc=m_sc, k0_baseband=k0 - n_rb_grid * N_SC_RB // 2, base=base,
                shifts=tuple(shifts), ue_ids=tuple(u for u, _ in members), n_cs_max=first.n_cs_max,
                periodicity=first.periodicity, offset=first.offset, symbol=first.start_symbol,
                cp=int(cps[first.start_symbol]),
            )  # fmt: skip
        )
    for a, b in zip(subbands, subbands[1:]):
        if b.span_subcarriers[0] < a.span_subcarriers[1]:
            raise ValueError(
                f"subbands k0 = {a.k0} and k0 = {b.k0} overlap in frequency; the receiver separates subbands by "
                "frequency (interleaved combs of different parity would cancel in P[n])"
            )
    return subbands


class BandFilter:
    """Complex band-pass FIR isolating one subband in a stream (scipy.signal.firwin, Kaiser window).

    The pass band covers the comb span (M·K_TC subcarriers, 1.44 MHz for 4 RBs at 30 kHz) centred on the
    subband; the output keeps the subband at its own frequency (no mixing: the metric ignores a constant
    rotation). Output sample i of :meth:`apply` corresponds to input sample i + :attr:`delay`.

    Parameters
    ----------
    subband : Subband
    sample_rate : float
    mu : int
    numtaps : int
        FIR length (odd): longer separates adjacent subbands better but blurs the CP plateau of M[n].
    """

    def __init__(self, subband: Subband, sample_rate: float, mu: int, numtaps: int = 49) -> None:
        if numtaps % 2 == 0:
            raise ValueError(f"numtaps must be odd (linear phase, integer delay), got {numtaps}")
        df = subcarrier_spacing(mu)
        half_width = subband.m_sc * subband.k_tc / 2 * df
        proto = scipy.signal.firwin(numtaps, half_width, window=("kaiser", 5.0), fs=sample_rate)
        n = np.arange(numtaps) - (numtaps - 1) / 2
        self.taps = (proto * np.exp(2j * np.pi * subband.centre_baseband * df * n / sample_rate)).astype(complex)
        self.delay = (numtaps - 1) // 2
        self.numtaps = numtaps

    def apply(self, x: np.ndarray) -> np.ndarray:
        """Filter ``x`` ('valid' part only): len(x) − numtaps + 1 samples; output i ↔ input i + delay."""
        if len(x) < self.numtaps:
            return np.zeros(0, dtype=complex)
        return scipy.signal.convolve(x, self.taps, mode="valid", method="direct")  # the short FIR: direct is fastest


def band_mask(subband: Subband, fft_size: int) -> np.ndarray:
    """0/1 weights over the N FFT bins keeping the subband: its comb subcarriers and the bins between them,
    k0 − 1 … k0 + K_TC·M − 2 from the LO (2M bins for K_TC = 2: a noise bandwidth of M·K_TC·Δf)."""
    mask = np.zeros(fft_size)
    mask[(subband.k0_baseband - 1 + np.arange(subband.k_tc * subband.m_sc)) % fft_size] = 1.0
    return mask

"""Synthetic multi-UE SRS scenes for tests, the demo and the DSP benchmark (built on :mod:`onboard.nr`).

Each UE transmits its SRS (``onboard.nr.srs_grid``) and optionally OFDM traffic (random QPSK) on the other symbols
of every slot; its stream gets a fractional delay (optionally drifting, for clock drift), a carrier offset and a
random phase per antenna; the receiver's own CFO and complex AWGN are added, and the result is scaled like
12-bit sample values (optionally rounded and clipped as a Pluto would deliver them).

SNR convention: a UE's ``snr_db`` is its *subband* SNR, SRS mean power over the noise power in the comb span
M·K_TC·Δf (1.44 MHz for 4 RBs at 30 kHz), as the receiver's √M/(1−√M) estimate measures it.
"""

from __future__ import annotations

from collections.abc import Sequence
from dataclasses import dataclass, field

import numpy as np
import scipy.fft

from onboard.nr import (
    N_SC_RB,
    SYMBOLS_PER_SLOT,
    SrsConfig,
    fft_size_for,
    samples_per_slot,
    slots_per_frame,
    srs_grid,
    symbol_layout,
)


@dataclass(frozen=True)
class SceneUe:
    """One emulated UE of a synthetic scene.

    Parameters
    ----------
    ue_id : str
    srs : SrsConfig
    snr_db : float
        Subband SNR of its SRS (see module docstring).
    delay : float
        Arrival delay in samples (fractional allowed) relative to the stream's slot grid.
    cfo_hz : float
        The UE's carrier offset (Hz).
    drift_ppm : float
        Timing drift: the delay grows by drift_ppm·1e-6 samples per elapsed sample.
    srs_on : bool
        False: the UE sends only traffic (no SRS).
    traffic_db : float | None
        If set, QPSK traffic on the symbols not used by its SRS, per resource element at this power relative to an
        SRS resource element.
    traffic_rbs : tuple[int, int] | None
        (first RB, number of RBs) of the traffic; default: the RBs its SRS spans.
    antenna_gain_db : tuple of float
        Extra gain per antenna (default 0 dB on every antenna).
    """

    ue_id: str
    srs: SrsConfig
    snr_db: float = 10.0
    delay: float = 0.0
    cfo_hz: float = 0.0
    drift_ppm: float = 0.0
    srs_on: bool = True
    traffic_db: float | None = None
    traffic_rbs: tuple[int, int] | None = None
    antenna_gain_db: tuple[float, ...] = ()


@dataclass(frozen=True)
class Scene:
    """A synthesised capture.

    Attributes
    ----------
    samples : numpy.ndarray
        (n_antennas, n) complex samples in 12-bit units.
    sample_rate, n_rb_grid, noise_rms :
        Stream parameters; noise_rms is the per-sample complex noise standard deviation (counts).
    arrivals : dict
        ue_id → (occasion slot indices counted from the stream start, true arrival of the SRS symbol's useful part
        in samples from the stream start, as floats).
    srs_power : dict
        ue_id → SRS mean power (counts²) per sample, before the antenna gains.
    """

    samples: np.ndarray
    sample_rate: float
    n_rb_grid: int
    noise_rms: float
    arrivals: dict[str, tuple[np.ndarray, np.ndarray]] = field(default_factory=dict)
    srs_power: dict[str, float] = field(default_factory=dict)

    def buffers(self, size: int) -> list[tuple[list[np.ndarray], int]]:
        """Split into consecutive rx()-like buffers: [(per-antenna arrays, first sample index), ...]."""
        n = self.samples.shape[1]
        return [([a for a in self.samples[:, i : i + size]], i) for i in range(0, n, size)]


def _slot_ofdm(grids: np.ndarray, fft_size: int, mu: int) -> np.ndarray:
    """Vectorised OFDM of whole slots: grids (n_slots, n_sc, 14) → (n_slots, samples_per_slot), same scaling and
    CP layout as ``onboard.nr.ofdm_modulate`` (all slots share the layout at μ ≤ 1)."""
    n_slots, n_sc, _ = grids.shape
    bins = (np.arange(n_sc) - n_sc // 2) % fft_size
    spectrum = np.zeros((n_slots, SYMBOLS_PER_SLOT, fft_size), dtype=complex)
    spectrum[:, :, bins] = np.transpose(grids, (0, 2, 1))
    useful = scipy.fft.ifft(spectrum, axis=2) * np.sqrt(fft_size)
    starts, cps = symbol_layout(fft_size, mu, 0)
    sym = np.repeat(np.arange(SYMBOLS_PER_SLOT), cps + fft_size)
    within = np.concatenate([np.arange(-cp, fft_size) % fft_size for cp in cps])
    return useful[:, sym, within]


def build_scene(
    ues: Sequence[SceneUe],
    n_slots: int,
    rng: np.random.Generator,
    sample_rate: float = 3.84e6,
    n_rb_grid: int = 10,
    n_antennas: int = 2,
    noise_rms: float = 20.0,
    rx_cfo_hz: float = 0.0,
    start_slot: int = 0,
    start_frame: int = 0,
    quantise: bool = False,
    lead_samples: int = 0,
) -> Scene:
    """Synthesise ``n_slots`` slots of the UEs' uplink at the UAV's antennas.

    Parameters
    ----------
    ues : sequence of SceneUe
    n_slots : int
        Length in slots (the stream has n_slots · samples_per_slot samples, plus ``lead_samples``).
    rng : numpy.random.Generator
        The only source of randomness (phases, traffic, noise): same seed, same samples.
    sample_rate : float
        3.84 MS/s gives a 128-point FFT at μ = 1.
    n_rb_grid : int
        Grid width in RBs, centred on the LO.
    n_antennas : int
    noise_rms : float
        Complex AWGN standard deviation per sample (counts).
    rx_cfo_hz : float
        The receiver's own frequency offset (applied to every signal).
    start_slot, start_frame : int
        Slot and frame numbers of the first slot (decide the SRS occasions).
    quantise : bool
        Round to integers and clip to ±2047 like 12-bit samples.
    lead_samples : int
        Noise-only samples before the first slot (shifts everything later).
    """
    if n_slots <= 0:
        raise ValueError(f"n_slots must be positive, got {n_slots}")
    mus = {u.srs.mu for u in ues} or {1}
    if len(mus) != 1 or next(iter(mus)) > 1:
        raise ValueError(f"scene UEs must share numerology 0 or 1, got {sorted(mus)}")
    mu = next(iter(mus))
    fft_size = fft_size_for(sample_rate, mu)
    slot_len = samples_per_slot(fft_size, mu)
    n_sc = n_rb_grid * N_SC_RB
    n_total = lead_samples + n_slots * slot_len
    n_abs = np.arange(n_total)
    out = np.zeros((n_antennas, n_total), dtype=complex)
    noise_var = noise_rms**2
    arrivals: dict[str, tuple[np.ndarray, np.ndarray]] = {}
    powers: dict[str, float] = {}
    slots_frame = slots_per_frame(mu)
    slot_ids = [((start_slot + i) % slots_frame, start_frame + (start_slot + i) // slots_frame) for i in range(n_slots)]
    for ue in ues:
        cfg = ue.srs
        ue_rng = rng.spawn(1)[0]
        band_fraction = cfg.m_sc_b * cfg.k_tc / fft_size  # comb span / sample rate
        power = 10 ** (ue.snr_db / 10) * noise_var * band_fraction
        powers[ue.ue_id] = power
        beta = np.sqrt(fft_size / cfg.m_sc_b)  # unit mean SRS power over the useful symbol
        grids = np.zeros((n_slots, n_sc, SYMBOLS_PER_SLOT), dtype=complex)
        occ = []
        if ue.srs_on:
            for i, (slot, frame) in enumerate(slot_ids):
                if cfg.occasion(frame, slot):
                    grids[i] = beta * srs_grid(cfg, n_rb_grid, slot, frame)
                    occ.append(i)
        if ue.traffic_db is not None:
            first, count = ue.traffic_rbs or (cfg.k0 // N_SC_RB, cfg.m_srs_b)
            if first < 0 or first + count > n_rb_grid:
                raise ValueError(f"SceneUe {ue.ue_id!r}: traffic RBs {first}..{first + count - 1} outside the grid")
            k = slice(first * N_SC_RB, (first + count) * N_SC_RB)
            qpsk = (ue_rng.integers(0, 2, (n_slots, count * N_SC_RB, SYMBOLS_PER_SLOT, 2)) * 2 - 1) / np.sqrt(2)
            data = (qpsk[..., 0] + 1j * qpsk[..., 1]) * beta * 10 ** (ue.traffic_db / 20)
            mask = np.ones((n_slots, SYMBOLS_PER_SLOT), dtype=bool)
            for i in occ:
                mask[i, list(cfg.symbols)] = False
            grids[:, k, :] += data * mask[:, None, :]
        tx = _slot_ofdm(grids, fft_size, mu) * np.sqrt(power)  # (n_slots, slot_len)
        srs_pos = symbol_layout(fft_size, mu, 0)
        srs_offset = int(srs_pos[0][cfg.start_symbol] + srs_pos[1][cfg.start_symbol])
        slot_starts = lead_samples + np.arange(n_slots) * slot_len
        delays = ue.delay + ue.drift_ppm * 1e-6 * (slot_starts + srs_offset)
        stream = _place_delayed(tx, slot_starts, delays, n_total)
        arrivals[ue.ue_id] = (np.array(occ, dtype=np.int64), (slot_starts + srs_offset + delays)[occ])
        if ue.cfo_hz:
            stream *= np.exp(2j * np.pi * ue.cfo_hz * n_abs / sample_rate)
        gains = ue.antenna_gain_db or (0.0,) * n_antennas
        if len(gains) != n_antennas:
            raise ValueError(f"SceneUe {ue.ue_id!r}: {len(gains)} antenna gains for {n_antennas} antennas")
        phases = ue_rng.uniform(0, 2 * np.pi, n_antennas)
        for a in range(n_antennas):
            out[a] += stream * (10 ** (gains[a] / 20) * np.exp(1j * phases[a]))
    if rx_cfo_hz:
        out *= np.exp(2j * np.pi * rx_cfo_hz * n_abs / sample_rate)[None, :]
    noise_rng = rng.spawn(1)[0]
    out += (noise_rng.standard_normal(out.shape) + 1j * noise_rng.standard_normal(out.shape)) * (noise_rms / np.sqrt(2))
    if quantise:
        out = np.clip(np.round(out.real), -2048, 2047) + 1j * np.clip(np.round(out.imag), -2048, 2047)
    return Scene(samples=out, sample_rate=sample_rate, n_rb_grid=n_rb_grid, noise_rms=noise_rms, arrivals=arrivals,
                 srs_power=powers)  # fmt: skip


def _place_delayed(tx: np.ndarray, slot_starts: np.ndarray, delays: np.ndarray, n_total: int) -> np.ndarray:
    """Sum of each slot's samples delayed by its own (fractional) delay: integer part by placement, fraction by a
    phase ramp on a zero-padded block (band-limited interpolation)."""
    n_slots, slot_len = tx.shape
    out = np.zeros(n_total, dtype=complex)
    whole = np.floor(delays).astype(np.int64)
    frac = delays - whole
    pad = 128
    if np.all(frac == 0):
        for i in range(n_slots):
            lo = slot_starts[i] + whole[i]
            a, b = max(lo, 0), min(lo + slot_len, n_total)
            if b > a:
                out[a:b] += tx[i, a - lo : b - lo]
        return out
    n_fft = scipy.fft.next_fast_len(slot_len + 2 * pad)
    freqs = np.fft.fftfreq(n_fft)
    for first in range(0, n_slots, 256):
        block = np.zeros((min(256, n_slots - first), n_fft), dtype=complex)
        block[:, pad : pad + slot_len] = tx[first : first + len(block)]
        spec = scipy.fft.fft(block, axis=1) * np.exp(-2j * np.pi * np.outer(frac[first : first + len(block)], freqs))
        shifted = scipy.fft.ifft(spec, axis=1)
        for j in range(len(block)):
            i = first + j
            lo = slot_starts[i] + whole[i] - pad
            a, b = max(lo, 0), min(lo + n_fft, n_total)
            if b > a:
                out[a:b] += shifted[j, a - lo : b - lo]
    return out


def six_ue_configs(n_shift: int = 1, periodicity: int = 1) -> list[tuple[str, SrsConfig]]:
    """The 6-UE layout of the paper's field campaign (§V): two 4-RB subbands (C_SRS = 1, B_SRS = 1, n_RRC = 0, 1),
    three UEs per subband on cyclic shifts 0, 3, 6 (subband 1 on the odd comb), one SRS symbol per slot."""
    ues = []
    for b, (n_rrc, comb) in enumerate(((0, 0), (1, 1))):
        for j, n_cs in enumerate((0, 3, 6)):
            cfg = SrsConfig(c_srs=1, b_srs=1, n_rrc=n_rrc, n_shift=n_shift, k_tc_bar=comb, n_cs=n_cs,
                            n_id=10 + b, periodicity=periodicity)  # fmt: skip
            ues.append((f"ue{3 * b + j + 1}", cfg))
    return ues

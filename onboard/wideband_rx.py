"""The baselines' wideband measurement: ToA and the array snapshot of one UE from one 40 MHz SRS symbol.

Paper §V-C: the AoA and TDoA benchmarks use the same synchronisation and identification as the proposed method;
here the UE is identified by its own SRS (comb, sequence, cyclic shift: ``onboard.nr``) and the symbol's window
comes from the receiver's timing. For each element n: Y_n[k] = DFT of the useful part on the SRS subcarriers,
de-spread by the UE's sequence, Z_n[k] = Y_n[k]·conj(r_u[k]). The delay profile P(τ) = Σ_n |Σ_k Z_n[k]
e^{j2πf_kτ}|² is searched within ±``gate_s`` (half the cyclic-shift spacing: the other UEs of the comb sit at
multiples of it), first on an 8× oversampled IDFT over the comb, then refined (bounded scalar search); the ToA is
the strongest peak (s, relative to the window start; + = later). The snapshot a_n = Σ_k Z_n[k] e^{j2πf_kτ̂} / M is the
array response at that delay: multipath more than ~1/B (27 ns, 8 m) away from the direct path is filtered out.
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np
from scipy.optimize import minimize_scalar

from onboard.nr import N_SC_RB, SrsConfig


@dataclass(frozen=True)
class WidebandMeasurement:
    """One UE's wideband observation of one occasion.

    toa_s : s, arrival of the strongest path relative to the window start; snapshot : (N,) complex array response
    at that delay (sample units); snr_db : peak power over the profile's noise floor; capture_time : vehicle time of
    the window start (s).
    """

    capture_time: float
    ue_id: str
    toa_s: float
    snapshot: np.ndarray
    snr_db: float


def despread(samples: np.ndarray, cfg: SrsConfig, n_rb_grid: int, cp: int, slot: int = 0,
             frame: int = 0) -> tuple[np.ndarray, np.ndarray]:  # fmt: skip
    """Z (N, M) de-spread SRS on the UE's subcarriers and their baseband frequencies f_k (M,) Hz.

    samples : (N, cp + N_FFT) of one SRS symbol (CP first); the grid of ``n_rb_grid`` RBs is centred on the LO."""
    y = np.atleast_2d(np.asarray(samples))
    nfft = y.shape[1] - cp
    sym = cfg.start_symbol
    k = cfg.subcarriers(slot, sym, frame)
    n_sc = n_rb_grid * N_SC_RB
    f = np.fft.fft(y[:, cp:], axis=1) / np.sqrt(nfft)
    z = f[:, (k - n_sc // 2) % nfft] * np.conj(cfg.sequence(slot, sym))[None]
    return z, (k - n_sc // 2) * 15e3 * 2**cfg.mu


def cyclic_shift_gate_s(cfg: SrsConfig, min_shift_step: int = 1) -> float:
    """Half the delay between neighbouring cyclic shifts used (s): T_u / (K_TC · n_cs_max) · step / 2."""
    t_u = 1 / (15e3 * 2**cfg.mu)
    return t_u / (cfg.k_tc * cfg.n_cs_max) * min_shift_step / 2


def measure(samples: np.ndarray, cfg: SrsConfig, n_rb_grid: int, cp: int, capture_time: float, ue_id: str,
            gate_s: float, slot: int = 0, frame: int = 0) -> WidebandMeasurement:  # fmt: skip
    """ToA and array snapshot of UE ``ue_id`` in one wideband SRS symbol (see the module docstring)."""
    z, f = despread(samples, cfg, n_rb_grid, cp, slot, frame)
    m = z.shape[1]
    df = float(f[1] - f[0])  # the comb's spacing K_TC·Δf: the profile is an oversampled IDFT over the comb index
    n_fft = 1 << int(np.ceil(np.log2(8 * m)))
    prof = np.abs(np.fft.ifft(z, n_fft, axis=1)) ** 2  # |Σ_n Z[n] e^{j2π n·df·τ}|² at τ = i/(n_fft·df)
    p_all = prof.sum(axis=0)
    taus_all = np.fft.fftfreq(n_fft, df)  # s, wrapped to ±1/(2·df)
    inside = np.abs(taus_all) <= gate_s
    order = np.argsort(taus_all[inside])
    taus, p = taus_all[inside][order], p_all[inside][order]
    i = int(np.argmax(p))

    def neg(tau: float) -> float:
        return -float(np.sum(np.abs(z @ np.exp(2j * np.pi * f * tau)) ** 2))

    lo, hi = taus[max(i - 1, 0)], taus[min(i + 1, len(taus) - 1)]
    tau = float(minimize_scalar(neg, bounds=(lo, hi), method="bounded", options={"xatol": 1e-12}).x) if hi > lo \
        else float(taus[i])  # fmt: skip
    a = z @ np.exp(2j * np.pi * f * tau) / m
    floor = float(np.median(p)) * n_fft**2  # the IDFT's 1/n_fft, squared
    snr_db = 10 * np.log10(max(-neg(tau), 1e-300) / max(floor, 1e-300))
    return WidebandMeasurement(capture_time, str(ue_id), tau, a, float(snr_db))

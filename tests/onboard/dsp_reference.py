"""The receiver's window batch written plainly in NumPy: the formulation the compiled kernels replaced (issue #18).

:class:`ReferenceReceiver` is an :class:`SrsReceiver` whose ``_band_windows`` and ``_process_windows`` are the
NumPy code of before the kernels (array operations over the batch, Matching Pursuit by ``np.abs``/``np.argmax``
per component), so the two can be run on the same captures and every measurement compared.
"""

from __future__ import annotations

import numpy as np
import scipy.fft

from onboard.dsp.identify import _ATOM_GRID, Components, _atom_spectra, _atoms, component_snr_db
from onboard.dsp.receiver import SrsReceiver, _Batch
from onboard.dsp.sync import cfo_from_p, snr_from_metric


def matching_pursuit_ref(c: np.ndarray, big_l: int, max_components: int, oversample: int = 1) -> Components:
    """Algorithm 1 over the DFT dictionary, parabolic refinement, BIC model order (``identify.matching_pursuit``)."""
    c = np.atleast_2d(np.asarray(c, dtype=complex))
    b, m_sc = c.shape
    n_fft = big_l * oversample
    table, table_spec = _atoms(m_sc), _atom_spectra(m_sc, n_fft)
    freq = np.full((b, max_components), np.nan)
    amp = np.zeros((b, max_components), dtype=complex)
    res = c.copy()
    energy = np.einsum("ij,ij->i", c, np.conj(c)).real
    row_start = (np.arange(b) * n_fft)[:, None]
    scale = _ATOM_GRID / n_fft
    spec = scipy.fft.fft(res, n=n_fft, axis=1)
    energies = np.empty((b, max_components + 1))
    energies[:, 0] = energy
    grid = np.empty((b, max_components), dtype=np.int64)
    for i in range(1, max_components + 1):
        mag = np.abs(spec)
        k = np.argmax(mag, axis=1)
        left, centre, right = mag.ravel()[row_start + (k[:, None] + np.array([-1, 0, 1])) % n_fft].T
        denom = left - 2 * centre + right
        shift = np.divide(0.5 * (left - right), denom, out=np.zeros(b), where=denom < 0)
        g = ((k + shift) * scale + 0.5).astype(np.int64) & (_ATOM_GRID - 1)
        atoms = table[g]
        a_hat = np.einsum("ij,ij->i", res, atoms.conj()) * (1.0 / m_sc)
        if i < max_components:
            res -= a_hat[:, None] * atoms
            spec -= a_hat[:, None] * table_spec[g]
        energy = energy - m_sc * np.abs(a_hat) ** 2
        energies[:, i] = energy
        grid[:, i - 1] = g
        amp[:, i - 1] = a_hat
    bic = 2 * np.log(m_sc) * np.arange(max_components + 1) + m_sc * np.log(np.maximum(energies / m_sc, 1e-300))
    freq[:] = grid * (1.0 / _ATOM_GRID)
    count = np.argmin(bic, axis=1)
    beyond = np.arange(max_components)[None, :] >= count[:, None]
    freq[beyond] = np.nan
    amp[beyond] = 0
    noise = energies[np.arange(b), count] / np.maximum(m_sc - count, 1)
    return Components(freq=freq, amp=amp, count=count, bic=bic, noise=noise)


def assign_shifts_ref(freq, shifts, n_cs_max, big_l):
    """Nearest assigned cyclic shift of each component and ε̂ = −L (f − η̂/n_cs_max) (``identify.assign_shifts``)."""
    d = freq[:, :, None] - shifts[:, None, :] / n_cs_max
    d = (d + 0.5) % 1.0 - 0.5
    dist = np.where(np.isnan(d), np.inf, np.abs(d))
    slot = np.argmin(dist, axis=2)
    b, i, u = d.shape
    chosen = d.reshape(b * i, u)[np.arange(b * i), slot.ravel()].reshape(b, i)
    return np.where(np.isnan(freq), -1, slot), -big_l * chosen


def _gather(ext, ant, first, width):
    out = np.empty((len(first), width), dtype=complex)
    for r, (a, f) in enumerate(zip(ant.tolist(), first.tolist())):
        out[r] = ext.span(a, f, f + width)
    return out


class ReferenceReceiver(SrsReceiver):
    """:class:`SrsReceiver` with the window batch in plain NumPy."""

    def _band_windows(self, ext, ant, win, sbi, prior, lane_key):
        big_l = self.half
        seg = _gather(ext, ant, win - self._cp_half, 2 * big_l)
        seg *= np.exp(-2j * np.pi * np.outer(prior, np.arange(2 * big_l)) / self.sample_rate)[lane_key]
        spec = scipy.fft.fft(seg, axis=1)
        spec *= self._band_mask[sbi]
        seg = scipy.fft.ifft(spec, axis=1)
        p = np.einsum("ij,ij->i", seg[:, :big_l], seg[:, big_l:].conj()) * self._half_sign[sbi]
        flat = seg.view(float)
        return seg, p, 0.5 * np.einsum("ij,ij->i", flat, flat)

    def _residual(self, p, lane_key, n_lanes):
        total = np.bincount(lane_key, weights=p.real, minlength=n_lanes) + 1j * np.bincount(
            lane_key, weights=p.imag, minlength=n_lanes)  # fmt: skip
        return np.where(total != 0, cfo_from_p(total, self.half, self.sample_rate), 0.0)

    def _process_windows(self, ext, ext_start, ant, sbi, win, prior=None, group=None):
        big_l, h = self.half, self._cp_half
        m_sc = self.subbands[0].m_sc
        if group is None:
            lane_key = ant * len(self.subbands) + sbi
            n_lanes = self._n_ant * len(self.subbands)
            prior = np.array([lane.cfo_hz for lanes in self._lanes for lane in lanes])
            lane_sb = np.arange(n_lanes) % len(self.subbands)
        else:
            lane_key, n_lanes = group, len(prior)
            lane_sb = np.zeros(n_lanes, dtype=np.int64)
            lane_sb[group] = sbi
        seg, p, r = self._band_windows(ext, ant, win, sbi, prior, lane_key)
        residual = self._residual(p, lane_key, n_lanes)
        n = np.arange(big_l)
        derot = self._mix[lane_sb] * np.exp(-2j * np.pi * np.outer(residual, n) / self.sample_rate)
        cfo = (prior + residual)[lane_key]
        ident = seg[:, h : h + big_l] * derot[lane_key]
        c = scipy.fft.fft(ident, axis=1)[:, :m_sc] * self._despread[sbi]
        with np.errstate(divide="ignore", invalid="ignore"):
            metric = np.where(r > 0, (p.real**2 + p.imag**2) / (r * r), 0.0)
            snr_db = 10 * np.log10(snr_from_metric(metric))
        comp = matching_pursuit_ref(c, big_l, self.max_components, self.oversample)
        slot, eps = assign_shifts_ref(comp.freq, self._shift_table[sbi], self.subbands[0].n_cs_max, big_l)
        with np.errstate(divide="ignore"):
            gamma = 20 * np.log10(np.abs(comp.amp))
        heard = slot[:, :, None] == self._slots
        if self.component_snr_db is not None:
            heard &= (component_snr_db(comp, m_sc) >= self.component_snr_db)[:, :, None]
        score = np.where(heard, np.abs(comp.amp)[:, :, None], -1.0)
        j = np.argmax(score, axis=1)
        best = np.where(np.max(score, axis=1) >= 0, j, -1)
        return _Batch(count=comp.count, eps_ref=eps[:, 0], cfo=cfo, snr_db=snr_db, metric=metric, best=best,
                      gamma=gamma, eps=eps)  # fmt: skip

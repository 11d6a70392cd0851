"""A 40 MHz SRS at the UAV's N-element array, sampled at 61.44 MS/s: what the AoA and TDoA baselines receive.

Paper §V-C: the benchmarks run "over a 40 MHz single SRS subband" with the same synchronisation and
identification. Here every UE of the scene sends, on its SRS occasions, a wideband SRS (TS 38.211 §6.4.1.4:
C_SRS = 25, B_SRS = 0 → m_SRS = 104 RBs = 37.44 MHz, comb K_TC = 2, 624 subcarriers; the UE's own cyclic shift)
on a 106-RB grid (a 40 MHz carrier at 30 kHz, TS 38.101-1 Table 5.3.2-1). Sample rate 61.44 MS/s (FFT 2048, CP
144 samples): exactly the AD9361's limit, so a real Pluto could take it — but one Pluto has two RX channels, and
an N > 2 element array needs N/2 phase-locked Plutos (or another front end): that is the deviation from the
paper's hardware, stated in docs/baselines.md.

The channel is the scene's own (``RfScene``): the same UEs, scatterers (single bounce, TR 38.901 §7.5), LOS state,
path loss and shadowing fields, each path's length evaluated at each element (``_kernels.paths``, two elements at
a time) at the symbol's middle; the element's calibration factor (``UavArray.calibration``) multiplies its port.
Timing as the narrowband scene: the UE transmits the slot at k·T_slot − d_gNB/c plus its drift error
(``Ue.timing_error_s``: 0.05 ppm, reset by each TA update); the receiver's window is the gNB grid plus a fixed
``rx_offset_s``, the offset it acquired (unknown to onboard). The channel is applied on the subcarriers (delays
within the CP are exact; beyond it they wrap cyclically); CFO is left out (±300 Hz turns the 33 µs symbol by
< 0.07 rad). Thermal noise k·T0·F·f_s per sample.
"""

from __future__ import annotations

import math
from dataclasses import dataclass

import numpy as np

from onboard.nr import N_SC_RB, SrsConfig, slot_duration, symbol_layout

from . import _kernels as _k
from . import channel as ch
from .array import UavArray
from .pose import UavPose

WIDEBAND_C_SRS = 25  # m_SRS,0 = 104 RBs (Table 6.4.1.4.3-1)
WIDEBAND_N_RB_GRID = 106  # 40 MHz at 30 kHz (TS 38.101-1 Table 5.3.2-1)
WIDEBAND_SAMPLE_RATE = 61.44e6  # the AD9361's maximum
PLUTO_MAX_SAMPLE_RATE = 61.44e6


def wideband_srs(narrow: SrsConfig, c_srs: int = WIDEBAND_C_SRS, n_rb_grid: int = WIDEBAND_N_RB_GRID) -> SrsConfig:
    """The UE's wideband SRS: its comb, cyclic shift, sequence id and timing on ``c_srs`` (B_SRS = 0), centred."""
    probe = SrsConfig(mu=narrow.mu, c_srs=c_srs, b_srs=0, k_tc=narrow.k_tc, n_cs=narrow.n_cs, n_id=narrow.n_id)
    n_shift = max((n_rb_grid - probe.m_srs_b) // 2, 0)
    return SrsConfig(mu=narrow.mu, c_srs=c_srs, b_srs=0, k_tc=narrow.k_tc, k_tc_bar=narrow.k_tc_bar,
                     n_cs=narrow.n_cs, n_id=narrow.n_id, n_shift=n_shift, start_symbol=narrow.start_symbol,
                     periodicity=narrow.periodicity, offset=narrow.offset)  # fmt: skip


@dataclass(frozen=True)
class WidebandSettings:
    """The wideband receiver: SRS bandwidth configuration, grid, sample rate, UE power offset, window offset."""

    c_srs: int = WIDEBAND_C_SRS
    n_rb_grid: int = WIDEBAND_N_RB_GRID
    sample_rate: float = WIDEBAND_SAMPLE_RATE
    power_offset_db: float = 0.0  # the UEs' wideband SRS power relative to their narrowband SRS power
    rx_offset_s: float = 0.0  # the receiver window's offset from the gNB grid (acquired, unknown onboard)

    def __post_init__(self):
        if not 0 < self.sample_rate <= PLUTO_MAX_SAMPLE_RATE:
            raise ValueError(f"wideband sample_rate {self.sample_rate} outside (0, 61.44e6] S/s (the AD9361's limit)")
        if self.n_rb_grid * N_SC_RB * 30e3 >= self.sample_rate:
            raise ValueError(f"wideband grid of {self.n_rb_grid} RBs does not fit {self.sample_rate} S/s")


class WidebandArrayReceiver:
    """Synthesises one SRS symbol per occasion at an N-element array from an ``RfScene``'s channel.

    Parameters
    ----------
    scene : the narrowband scene (its UEs, environment and random fields are used as they are).
    array : ``UavArray`` (true geometry and calibration).
    settings : ``WidebandSettings``.
    rng : generator of the receiver noise.
    """

    def __init__(self, scene, array: UavArray, settings: WidebandSettings = WidebandSettings(),
                 rng: np.random.Generator | None = None):  # fmt: skip
        self.scene = scene
        self.array = array
        self.settings = settings
        self.rng = rng if rng is not None else np.random.default_rng(0)
        self.configs = {st.ue.ue_id: wideband_srs(st.cfg, settings.c_srs, settings.n_rb_grid) for st in scene._states}
        mus = {c.mu for c in self.configs.values()}
        if len(mus) != 1:
            raise ValueError(f"wideband receiver: UEs of one numerology only, got {sorted(mus)}")
        self.mu = mus.pop()
        self.nfft = int(round(settings.sample_rate / (15e3 * 2**self.mu)))
        starts, cps = symbol_layout(self.nfft, self.mu, 0)
        self._starts, self._cps = starts, cps
        self.noise_w = ch.thermal_noise_w(settings.sample_rate, scene.noise_figure_db)

    def symbol_start_s(self, slot_k: int, symbol: int) -> float:
        """gNB-grid time (s) of the useful part of ``symbol`` in absolute slot ``slot_k``."""
        t_slot = slot_duration(self.mu)
        sis = slot_k % (2**self.mu)  # position in the subframe: the long CP of the first symbol of each half
        starts, cps = symbol_layout(self.nfft, self.mu, sis)
        return slot_k * t_slot + (starts[symbol] + cps[symbol]) / self.settings.sample_rate

    def cp_samples(self, symbol: int) -> int:
        return int(self._cps[symbol])

    def first_occasion(self, t_s: float) -> int:
        """The first absolute slot at or after sim time ``t_s`` in which the first UE has an SRS occasion."""
        cfg = next(iter(self.configs.values()))
        spf = 10 * 2**self.mu
        k = int(math.ceil(t_s / slot_duration(self.mu) - 1e-9))
        for _ in range(cfg.periodicity + 1):
            if cfg.occasion(k // spf, k % spf):
                return k
            k += 1
        raise ValueError("wideband receiver: the first UE has no SRS occasion")

    def occasion(self, slot_k: int, pose: UavPose, ue_ids=None,
                 rng: np.random.Generator | None = None) -> tuple[np.ndarray, float]:  # fmt: skip
        """The SRS symbol of absolute slot ``slot_k`` at every element: (N, CP + N_FFT) complex √W, and the time
        (s) of its first useful sample (window start; the CP precedes it). UEs without an occasion in that slot
        send nothing. ``rng``: the noise generator of this occasion (default the receiver's own stream)."""
        sc = self.scene
        fs = self.settings.sample_rate
        sym = next(iter(self.configs.values())).start_symbol
        t_win = self.symbol_start_s(slot_k, sym) + self.settings.rx_offset_s
        t_mid = t_win + 0.5 * self.nfft / fs
        spf = 10 * 2**self.mu
        frame, slot = divmod(slot_k, spf)
        group = tuple(i for i, st in enumerate(sc._states)
                      if (ue_ids is None or st.ue.ue_id in ue_ids) and self.configs[st.ue.ue_id].occasion(frame, slot)
                      and sc._active_at(i, t_mid))  # fmt: skip
        cp = self.cp_samples(sym)
        n_el = self.array.n
        grid = np.zeros((n_el, self.nfft), complex)
        if group:
            uav = np.asarray(pose.position_enu, float)
            el_pos = self.array.world(uav, pose.rotation)  # (N, 3)
            ls = sc._large_scale_all(group, np.array([t_mid]), uav[None])
            los = ls["los"][:, 0]
            amp = 10 ** (-(ls["pathloss_db"] + ls["shadowing_db"] + ls["o2i_db"])[:, 0] / 20)
            ue_pos = sc._ue_positions(group, np.array([t_mid]))  # (U, 1, 3)
            length, g = self._paths(group, ue_pos, el_pos)  # (U, N, 1 + P)
            _, pw, ph0, _, _, _ = sc._stack(group)
            n_sc = self.settings.n_rb_grid * N_SC_RB
            for r, i in enumerate(group):
                st = sc._states[i]
                cfg = self.configs[st.ue.ue_id]
                k = cfg.subcarriers(slot, sym, frame)
                f_bb = (k - n_sc // 2) * (15e3 * 2**self.mu)
                d_gnb = float(np.linalg.norm(sc.gnb - ue_pos[r, 0]))
                shift = -d_gnb / ch.C + float(st.ue.timing_error_s(np.array([t_mid]))[0]) - self.settings.rx_offset_s
                a_p = np.sqrt(pw[int(los[r]), r]) * amp[r] * np.exp(1j * ph0[r])  # (1 + P,)
                delay = length[r] / ch.C + shift  # (N, 1 + P) s, relative to the window
                phase = -2 * np.pi * sc.carrier_hz * length[r] / ch.C
                h = np.einsum("np,npk->nk", a_p[None] * g[r] * np.exp(1j * phase),
                              np.exp(-2j * np.pi * f_bb[None, None, :] * delay[..., None]))  # fmt: skip
                h *= self.array.calibration[:, None]
                p_tx = 10 ** ((st.ue.tx_power_dbm + self.settings.power_offset_db - 30) / 10)
                beta = math.sqrt(self.nfft / cfg.m_sc_b)
                grid[:, (k - n_sc // 2) % self.nfft] += math.sqrt(p_tx) * beta * h * cfg.sequence(slot, sym)[None]
        td = np.fft.ifft(grid, axis=1) * math.sqrt(self.nfft)
        y = np.concatenate([td[:, -cp:], td], axis=1)
        z = (self.rng if rng is None else rng).standard_normal((2, n_el, y.shape[1]))
        y += math.sqrt(self.noise_w / 2) * (z[0] + 1j * z[1])
        return y, t_win

    def _paths(self, group, ue_pos, el_pos):
        """Path lengths and UE-side factors (U, N, 1 + P) at the N elements (isotropic), two at a time."""
        sc = self.scene
        s_pos, _, _, pol, axes, iso = sc._stack(group)
        n_el = len(el_pos)
        pad = el_pos if n_el % 2 == 0 else np.vstack([el_pos, el_pos[-1:]])
        n_u, n_p1 = ue_pos.shape[0], 1 + s_pos.shape[1]
        out_l = np.empty((n_u, len(pad), n_p1))
        out_g = np.empty_like(out_l)
        iso_a = np.array([True, True])
        axes_a = np.zeros((1, 2, 3))
        axes_a[..., 2] = 1.0
        for j in range(0, len(pad), 2):
            length = np.empty((n_u, 1, 2, n_p1))
            g = np.empty_like(length)
            _k.paths(np.ascontiguousarray(ue_pos, float), s_pos, np.cos(pol), np.sin(pol), axes, iso,
                     np.ascontiguousarray(pad[None, j : j + 2], float), axes_a, iso_a, length, g)  # fmt: skip
            out_l[:, j : j + 2] = length[:, 0]
            out_g[:, j : j + 2] = g[:, 0]
        return out_l[:, :n_el], out_g[:, :n_el]

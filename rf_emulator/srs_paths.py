"""Where each UE's SRS really arrives in a capture: the truth behind a measurement's label (issue #15, item 3).

For one capture of :class:`rf_emulator.scene.RfScene` (start ``t0_s``, ``n_samples`` at ``sample_rate``, the UAV's
pose in the middle of it), per transmitting UE: the arrival of the useful part of each SRS symbol of the UE's
occasions, in samples from the capture's first sample, for its reference path (the UE to the UAV's centre: the
same slot timing as the synthesis, ``_kernels.slot_timing``: k·T_slot − d_gNB/c + the drift's timing error + τ_c,
plus the symbol's start and cyclic prefix of ``onboard.nr.symbol_layout``); and per UAV antenna the paths that
carry its energy there — excess delay over the reference (samples) and power share — the direct path and the
single-bounce scatterers (TR 38.901 §7.5 steps 5–6) of the scene's LOS state, the strongest four within 20 dB of
the strongest (the rule of the link-level trials, ``tools.linklevel.draw_diameter``). Path powers include both
dipoles' patterns and polarisation match (``RfScene._paths_all``).

The geometry is taken once per capture (at its middle): over a 10 ms capture the UAV moves centimetres, a few
thousandths of a sample at 3.84 MS/s.
"""

from __future__ import annotations

import math
from typing import Any

import numpy as np

from onboard.nr.numerology import slot_duration, slots_per_frame, subcarrier_spacing, symbol_layout
from rf_emulator import channel as ch

MAX_PATHS = 4  # paths kept per UE and antenna
MIN_SHARE = 0.01  # of the strongest path's power (−20 dB)


def srs_paths(scene: Any, t0_s: float, n_samples: int, sample_rate: float, pose: Any) -> list[dict[str, Any]]:
    """Per transmitting UE of ``scene`` in the capture [t0, t0 + n/fs): ``{"ue_id", "n_cs", "k0", "arrivals",
    "paths"}``.

    ``arrivals``: useful-part start (samples from the capture's first sample, float) of every SRS symbol of the
    UE's occasions that starts within [−N_FFT, n); ``paths``: per UAV antenna [[excess delay (samples), power
    share of the antenna's strongest path], ...], strongest first. ``pose`` (UavPose) the UAV at the capture's
    middle; ``sample_rate`` the rate the capture was synthesised at (the Pluto's, crystal error included).
    """
    states = scene._states
    if not states:
        return []
    fs = float(sample_rate)
    t_mid = t0_s + 0.5 * n_samples / fs
    pos = np.asarray(pose.position_enu, float)[None, :]
    ant_pos, ant_axes = scene._antenna_world(pos, pose.rotation[None])
    group = tuple(range(len(states)))
    ls = scene._large_scale_all(group, np.array([t_mid]), pos)
    ue_pos = ls["ue_pos"]  # (U, 1, 3)
    length, g = scene._paths_all(group, ue_pos, ant_pos, ant_axes)  # (U, 1, 2, 1 + P)
    length, g = length[:, 0], g[:, 0]
    _, pw, _, _, _, _ = scene._stack(group)
    los = ls["los"][:, 0]
    out = []
    for u, st in enumerate(states):
        if not scene._active_at(u, t_mid):
            continue
        cfg = st.cfg
        mu = cfg.mu
        t_slot, spf = slot_duration(mu), slots_per_frame(mu)
        nfft = int(round(fs / subcarrier_spacing(mu)))
        tau_c = float(np.linalg.norm(pos[0] - ue_pos[u, 0])) / ch.C
        d_gnb = float(np.linalg.norm(scene.gnb - ue_pos[u, 0])) / ch.C
        k_lo = int(math.floor((t0_s - 2e-5) / t_slot)) - 1
        k_hi = int(math.ceil((t0_s + n_samples / fs + 2e-5) / t_slot)) + 1
        arrivals = []
        for k in range(k_lo, k_hi + 1):
            if (k - cfg.offset) % cfg.periodicity:
                continue
            t_k = k * t_slot
            x0 = (t_k - d_gnb + float(st.ue.timing_error_s(t_k)) + tau_c - t0_s) * fs
            starts, cps = symbol_layout(nfft, mu, k % spf)
            for sym in cfg.symbols:
                a = x0 + float(starts[sym] + cps[sym])
                if -nfft <= a < n_samples:
                    arrivals.append(round(a, 4))
        power = pw[1 if los[u] else 0, u]  # (1 + P,)
        per_ant = []
        for a in range(length.shape[1]):
            share = power * np.abs(g[u, a]) ** 2
            top = float(share.max())
            order = [int(j) for j in np.argsort(-share, kind="stable")[:MAX_PATHS]
                     if top > 0 and share[j] >= MIN_SHARE * top]  # fmt: skip
            excess = (length[u, a] / ch.C - tau_c) * fs
            per_ant.append([[round(float(excess[j]), 4), round(float(share[j] / top), 5)] for j in order])
        out.append({"ue_id": str(st.ue.ue_id), "n_cs": int(cfg.n_cs), "k0": int(cfg.k0), "arrivals": arrivals,
                    "paths": per_ant})
    return out

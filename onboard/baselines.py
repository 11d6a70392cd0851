"""The baselines as the UAV runs them: wideband SRS symbols in, AoA- and TDoA-based UE positions out (§V-C).

``BaselineLocaliser(config, ues, carrier_hz)`` takes, per wideband SRS occasion, the N-element samples of the
symbol (``onboard.wideband_rx``), the vehicle time of its window, and the UAV pose the vehicle reported then
(ENU position about the mission origin, roll/pitch/yaw). Each UE of the occasion gets a ToA and an array
snapshot; ``estimate(ue_id)`` gives ``{"aoa": (east, north), "tdoa": (east, north)}`` for the methods of
``[baselines] methods`` that have enough measurements (AoA: 2 bearings, TDoA: 4 ToAs).
"""

from __future__ import annotations

from collections.abc import Mapping

import numpy as np

from onboard.antennas import body_to_enu
from onboard.baseline_config import BaselinesConfig
from onboard.localise_aoa import C, array_positions, directions_body, triangulate
from onboard.localise_tdoa import fit as tdoa_fit
from onboard.nr import SrsConfig
from onboard.wideband_rx import cyclic_shift_gate_s, measure


def wideband_config(narrow: SrsConfig, c_srs: int, n_rb_grid: int) -> SrsConfig:
    """The UE's wideband SRS as the UAV expects it: its comb, shift, sequence id and timing on C_SRS, centred."""
    probe = SrsConfig(mu=narrow.mu, c_srs=c_srs, b_srs=0, k_tc=narrow.k_tc, n_cs=narrow.n_cs, n_id=narrow.n_id)
    return SrsConfig(mu=narrow.mu, c_srs=c_srs, b_srs=0, k_tc=narrow.k_tc, k_tc_bar=narrow.k_tc_bar,
                     n_cs=narrow.n_cs,
                     n_id=narrow.n_id, n_shift=max((n_rb_grid - probe.m_srs_b) // 2, 0),
                     start_symbol=narrow.start_symbol, periodicity=narrow.periodicity, offset=narrow.offset)


class BaselineLocaliser:
    """Collects wideband measurements and localises each UE by AoA triangulation and motion-based TDoA.

    ues : {ue_id: narrowband SrsConfig} (the mission's ``[[ue]]``); carrier_hz : the SRS carrier;
    ue_z_m : the UEs' assumed height in the ENU frame of the poses.
    """

    def __init__(self, config: BaselinesConfig, ues: Mapping[str, SrsConfig], carrier_hz: float, ue_z_m: float = 1.5):
        self.config = config
        self.configs = {str(k): wideband_config(v, config.c_srs, config.n_rb_grid) for k, v in ues.items()}
        a = config.aoa
        self.positions_body = array_positions(a.geometry, a.elements, a.spacing_m)
        self.calibration = np.exp(1j * np.deg2rad(np.array(a.calibration_deg))) if a.calibration_deg else None
        self.wavelength = C / carrier_hz
        self.ue_z = ue_z_m
        steps = sorted({c.n_cs for c in self.configs.values()})
        n_max = next(iter(self.configs.values())).n_cs_max if steps else 8
        diffs = [(b - a_) % n_max for a_, b in zip(steps, steps[1:] + steps[:1])] if len(steps) > 1 else [n_max]
        self.gate_s = {k: cyclic_shift_gate_s(c, max(min(diffs), 1)) for k, c in self.configs.items()}
        self.rows: dict[str, list[tuple]] = {k: [] for k in self.configs}

    def add(self, samples: np.ndarray, window_time_s: float, cp: int, slot: int, frame: int,
            position_enu, attitude, ue_ids=None) -> list:  # fmt: skip
        """Measure every UE (or those of ``ue_ids``) with an occasion in this symbol; returns the measurements."""
        out = []
        for ue_id, cfg in self.configs.items():
            if ue_ids is not None and ue_id not in ue_ids or not cfg.occasion(frame, slot):
                continue
            m = measure(samples, cfg, self.config.n_rb_grid, cp, window_time_s, ue_id, self.gate_s[ue_id], slot, frame)
            if m.snr_db < self.config.min_snr_db:
                continue
            self.rows[ue_id].append((window_time_s, np.asarray(position_enu, float), tuple(attitude), m))
            out.append(m)
        return out

    def bearings(self, ue_id: str) -> np.ndarray:
        """ENU unit directions (R, 3) of the measurements of ``ue_id``."""
        rows = self.rows[str(ue_id)]
        u = directions_body(np.array([r[3].snapshot for r in rows]), self.positions_body, self.wavelength,
                            self.calibration)  # fmt: skip
        rot = body_to_enu(np.array([r[2] for r in rows]))
        return np.einsum("rij,rj->ri", rot, u)

    def array_centres(self, ue_id: str) -> np.ndarray:
        """ENU positions (R, 3) of the array's centre (the lever arm from the reported position turned too)."""
        rows = self.rows[str(ue_id)]
        rot = body_to_enu(np.array([r[2] for r in rows]))
        return np.array([r[1] for r in rows]) + rot @ self.positions_body.mean(axis=0)

    def estimate(self, ue_id: str) -> dict[str, tuple[float, float]]:
        """{"aoa": (east, north), "tdoa": (east, north)} of the configured methods with enough measurements."""
        rows = self.rows.get(str(ue_id), [])
        out: dict[str, tuple[float, float]] = {}
        if not rows:
            return out
        pos = self.array_centres(str(ue_id))
        if "aoa" in self.config.methods and len(rows) >= 2:
            snr = np.array([10 ** (r[3].snr_db / 10) for r in rows])
            x = triangulate(pos, self.bearings(str(ue_id)), np.minimum(snr, 1e4) / 1e4)
            out["aoa"] = (float(x[0]), float(x[1]))
        if "tdoa" in self.config.methods and len(rows) >= 4:
            t = self.config.tdoa
            f = tdoa_fit(np.array([r[0] for r in rows]), pos,
                         np.array([r[3].toa_s for r in rows]), self.ue_z, fit_slope=t.fit_slope,
                         ta_period_s=t.ta_period_s, f_scale_m=t.f_scale_m)  # fmt: skip
            out["tdoa"] = (f.east, f.north)
        return out

"""The AoA/TDoA baselines in the flight loop (paper §V-C; docs/baselines.md): array windows in, estimates at REPORT.

:class:`BaselineFeed` is the flight's second receiver when ``[baselines] methods`` is set: each turn, after the
narrowband buffer, it reads one wideband window from the array port (``onboard.array_port``: libiio, device
``[baselines] device`` at ``[baselines] uri``, default the SDR's own URI) and, while the mission collects, hands it
to ``onboard.baselines.BaselineLocaliser`` with the UAV pose the vehicle reported at the window's middle
(``Vehicle.positions_at`` / ``attitudes_at``, as the narrowband measurements are tagged); windows the telemetry
does not cover are skipped (``untagged``).

**Window time.** The device names the window's absolute slot k on the cell's grid (``window_slot``); the window
starts at k·T_slot + the SRS symbol's useful-part offset in that slot (TS 38.211 §5.3.1, ``onboard.nr``), in vehicle
time: the harness's gNB grid starts at vehicle time 0 (a real UAV would align the two from the SSB's SFN and GNSS
time). The receiver's acquired window offset (< 1 µs) is not known and not needed: the TDoA fit's clock offset
absorbs it.

flight.mcap: ``/baselines/measurements`` per window used ({t_window, slot, east, north, up, roll, pitch, yaw,
measurements: [{ue_id, toa_s, snr_db, snapshot: [[re, im], …]}]}), ``/baselines/estimates`` at REPORT (and at the
end of a flight that never reached it): {t, final, ues: [{ue_id, n, aoa: {east, north, lat, lon}, tdoa: …}]}.
"""

from __future__ import annotations

import numpy as np

from onboard.nr import slot_duration, symbol_layout


class BaselineFeed:
    """Reads the array each turn and localises every UE by the configured baselines (module docstring).

    Parameters
    ----------
    mission : MissionConfig (its ``[baselines]``, ``[[ue]]``, carrier, ``localise.ue_height_m``, area)
    uri : the array's libiio URI; log : the flight's ``FlightLog`` or None
    """

    def __init__(self, mission, uri: str, log=None):
        from onboard.array_port import ArrayPort
        from onboard.baselines import BaselineLocaliser
        from onboard.mission_config import make_srs_config

        self.mission = mission
        cfg = mission.baselines
        self.config = cfg
        self.port = ArrayPort(uri, cfg.device)
        if abs(self.port.sample_rate - cfg.sample_rate_hz) > 1.0:
            self.port.close()
            raise ValueError(f"baselines array {uri}: samples at {self.port.sample_rate:g} S/s, [baselines] "
                             f"sample_rate_hz is {cfg.sample_rate_hz:g}")  # fmt: skip
        ues = {u.ue_id: make_srs_config(u.srs) for u in mission.ues}
        self.localiser = BaselineLocaliser(cfg, ues, mission.radio.carrier_hz, ue_z_m=mission.localise.ue_height_m)
        first = next(iter(self.localiser.configs.values()))
        self.mu, self.symbol = first.mu, first.start_symbol
        self.nfft = int(round(cfg.sample_rate_hz / (15e3 * 2**self.mu)))
        self.log = log
        self.windows = 0  # windows read
        self.used = 0  # windows handed to the localiser
        self.untagged = 0  # windows without a reported pose
        self.final: dict[str, dict] = {}

    def window_start(self, slot_k: int) -> tuple[float, int]:
        """(vehicle time of the window's first useful sample, CP samples) of the SRS symbol in slot ``slot_k``."""
        starts, cps = symbol_layout(self.nfft, self.mu, slot_k % (2**self.mu))
        fs = self.config.sample_rate_hz
        return slot_k * slot_duration(self.mu) + (starts[self.symbol] + cps[self.symbol]) / fs, int(cps[self.symbol])

    def step(self, vehicle, collecting: bool) -> int:
        """Read one window; localise with it while ``collecting``. Returns the UE measurements it gave."""
        w = self.port.read()
        if w is None:
            return 0
        self.windows += 1
        if not collecting or w.slot < 0:
            return 0
        t_win, cp = self.window_start(w.slot)
        t_mid = t_win + 0.5 * self.nfft / self.config.sample_rate_hz
        pos = vehicle.positions_at(np.array([t_mid]))[0]
        att = vehicle.attitudes_at(np.array([t_mid]))[0]
        if not np.all(np.isfinite(pos)) or not np.all(np.isfinite(att)):
            self.untagged += 1
            return 0
        spf = 10 * 2**self.mu
        ms = self.localiser.add(w.samples, t_win, cp, w.slot % spf, w.slot // spf, pos, att)
        self.used += 1
        if self.log is not None:
            e, n, u = pos.tolist()
            ro, pi, ya = att.tolist()
            self.log.write("/baselines/measurements", {
                "t_window": t_win, "slot": w.slot, "east": e, "north": n, "up": u, "roll": ro, "pitch": pi,
                "yaw": ya, "measurements": [{"ue_id": m.ue_id, "toa_s": m.toa_s, "snr_db": m.snr_db,
                                             "snapshot": [[float(z.real), float(z.imag)] for z in m.snapshot]}
                                            for m in ms]}, t=t_win)  # fmt: skip
        return len(ms)

    def estimates(self) -> dict[str, dict]:
        """Per UE: n (windows used) and each method's {east, north, lat, lon} (mission ENU, m)."""
        out = {}
        area = self.mission.area
        for ue_id in self.localiser.configs:
            est = self.localiser.estimate(ue_id)
            d: dict = {"n": len(self.localiser.rows[ue_id])}
            for method, (e, n) in est.items():
                lat, lon = area.to_geodetic(e, n)
                d[method] = {"east": e, "north": n, "lat": float(lat), "lon": float(lon)}
            out[ue_id] = d
        return out

    def report(self, now: float, final: bool = True) -> dict[str, dict]:
        """The estimates now, logged on ``/baselines/estimates``; kept as the flight's result when ``final``."""
        est = self.estimates()
        if final:
            self.final = est
        if self.log is not None:
            self.log.write("/baselines/estimates", {"t": now, "final": final, "windows": self.windows,
                                                    "used": self.used, "untagged": self.untagged,
                                                    "ues": [{"ue_id": u, **d} for u, d in est.items()]}, t=now)
        return est

    def close(self) -> None:
        self.port.close()

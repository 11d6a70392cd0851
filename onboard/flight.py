"""The onboard main loop: one turn per SDR buffer (design.md, Time).

Each :meth:`Flight.step`: take the next ``sdr.rx()`` buffer; drain whatever MAVLink has arrived (non-blocking);
update the onboard clock; give the buffer its capture time; run the SRS receiver (while collecting) and tag each
measurement with the UAV position interpolated at its own time; advance the mission; let the vehicle port send
heartbeats and re-send unacknowledged commands; send GCS telemetry; log everything and flush the chunk.

**Clock.** The onboard clock is vehicle time: the newest ``time_boot_ms`` received. When a turn brings no new
vehicle time (a MAVLink outage) the clock is extrapolated by the mean vehicle-time advance per turn over the
recent turns, so timeouts and link-loss detection keep running; it never runs backwards.

**Capture time rule.** In lockstep the harness sends telemetry up to the end of a capture before returning the
buffer, and a real vehicle's telemetry is as fresh as its link: so a buffer of N samples at f_s that returns
when the newest vehicle time is T_v started at ``T_v − N/f_s`` — unless that is earlier than the end of the
previous buffer, in which case the stream was continuous (telemetry older than the buffer) and the buffer starts
where the previous one ended: ``t_k = max(T_v − N_k/f_s, t_{k−1} + N_{k−1}/f_s)``, and a start within
``CONTIGUOUS_TOLERANCE_S`` (2 ms: time_boot_ms is in whole ms) after the previous end is snapped to it, so the
receiver's tracker does not see a false gap. A measurement at sample
index i has time ``t_k + i/f_s`` and is tagged with the UAV position interpolated there
(:meth:`onboard.vehicle.Vehicle.positions_at`); measurements whose time the telemetry does not cover are dropped
(counted in ``FlightResult.measurements_untagged``).
"""

from __future__ import annotations

import dataclasses
from math import isfinite

import numpy as np

from onboard.gamma_map import GammaCells, GammaGrid
from onboard.gcs import GcsSender, status_message
from onboard.gcs_mavlink import MavlinkReporter
from onboard.localise import Localiser, UeEstimate
from onboard.log import FlightLog
from onboard.mission import Mission
from onboard.mission_config import MissionConfig, make_srs_config
from onboard.result import FlightResult
from onboard.sdr_link import SdrLink
from onboard.vehicle import Vehicle

__all__ = ["CONTIGUOUS_TOLERANCE_S", "Flight", "FlightResult"]

CONTIGUOUS_TOLERANCE_S = 2e-3  # time_boot_ms is whole ms: a start this close to the previous end is contiguous


class _Clock:
    """Vehicle time, extrapolated over turns without new vehicle time (see the module docstring)."""

    def __init__(self, window: int = 20):
        self.now: float | None = None
        self.fresh_t: float | None = None  # newest vehicle time
        self.fresh_turn = 0
        self._hist: list[tuple[int, float]] = []
        self.window = window

    def update(self, turn: int, vehicle_time: float | None) -> float | None:
        if vehicle_time is not None and (self.fresh_t is None or vehicle_time > self.fresh_t):
            self.fresh_t, self.fresh_turn = vehicle_time, turn
            self._hist.append((turn, vehicle_time))
            del self._hist[: -self.window]
            self.now = vehicle_time if self.now is None else max(self.now, vehicle_time)
        elif self.fresh_t is not None and len(self._hist) >= 2:
            (k0, t0), (k1, t1) = self._hist[0], self._hist[-1]
            rate = (t1 - t0) / max(k1 - k0, 1)
            self.now = max(self.now, self.fresh_t + rate * (turn - self.fresh_turn))
        return self.now

    def since_fresh(self) -> float:
        return 0.0 if self.now is None or self.fresh_t is None else self.now - self.fresh_t


class Flight:
    """The flight software's main loop.

    Parameters
    ----------
    sdr : an object with pyadi-iio's ``adi.ad9361`` interface, or a URI for ``onboard.sdr.open_sdr``
    mavlink_url : pymavlink connection string (or an open pymavlink connection)
    mission : MissionConfig
    gcs : ``HOST:PORT`` for UDP telemetry, a GcsSender, or None
    log_path : flight.mcap to write, or None
    receiver : an object with ``process(buffers, capture_time) -> list[Measurement]``; default
        ``onboard.dsp.receiver.SrsReceiver`` built from the mission
    configure_sdr : write the mission's radio settings to the SDR (default True)
    sdr_timeout_s : how long (s, wall time, start-up only) to keep trying to open an SDR given as a URI before
        ``onboard.sdr.SdrUnreachable``
    baselines_uri : the wideband array's libiio URI when ``[baselines] methods`` is set (default ``[baselines] uri``,
        else the SDR's URI; ``onboard.baseline_flight``)
    """

    def __init__(self, sdr, mavlink_url, mission: MissionConfig, gcs=None, log_path=None, *, receiver=None,
                 configure_sdr: bool = True, sdr_timeout_s: float = 0.0, baselines_uri: str | None = None):
        self.cfg = mission
        self.sdr_source = sdr if isinstance(sdr, str) else None
        self._baselines_uri = baselines_uri or mission.baselines.uri or self.sdr_source
        if isinstance(sdr, str):  # before the log: an unreachable SDR (SdrUnreachable) leaves no empty flight.mcap
            from onboard.sdr import open_sdr_within

            sdr = open_sdr_within(sdr, sdr_timeout_s)
        self.log = FlightLog(log_path) if log_path else None
        try:
            self._start(sdr, mavlink_url, mission, gcs, receiver, configure_sdr)
        except BaseException:  # a start that fails after the log opened leaves a finished (empty) flight.mcap
            if self.log is not None:
                self.log.close()
            raise

    def _start(self, sdr, mavlink_url, mission, gcs, receiver, configure_sdr) -> None:
        """The rest of ``__init__``, after the log is open."""
        self.sdr = sdr
        self.configure_sdr = configure_sdr
        self.radio = self._configure_sdr() if configure_sdr else self._read_radio()
        self.receiver = receiver if receiver is not None else self._build_receiver()
        self.vehicle = Vehicle(mavlink_url, mission, on_receive=self._on_rx, on_send=self._on_tx)
        self.localiser = Localiser(mission)
        self.gamma_grid = GammaGrid.for_area(mission.area.polygon_enu)
        self._gamma_cells = {u.ue_id: GammaCells(self.gamma_grid) for u in mission.ues}  # γ maps, incremental
        self.mission = Mission(mission, self.vehicle, self.localiser, on_phase=self._on_phase, on_event=self._event,
                               on_text=self._text, on_operator=self._on_operator)  # fmt: skip
        self.reporter = MavlinkReporter(self.vehicle, self.mission, self.localiser, mission, mission.gcs.period_s)
        self.sdr_link = SdrLink(self.sdr, self._reopen_sdr if self.sdr_source else None, mission.safety.sdr_lost_s,
                                on_event=self._event, on_text=self._text)  # fmt: skip
        self.gcs = GcsSender(gcs) if isinstance(gcs, str | tuple) else gcs
        self.clock = _Clock()
        self.turn = 0
        self.buffers = 0
        self.buffers_lost = 0
        self.n_measurements = 0
        self.n_untagged = 0
        self.ended = False
        self.end_reason = "sdr stream ended"
        self._prev_capture_end: float | None = None
        self._last_gcs: float | None = None
        self._last_est_log: float | None = None
        self._iq_seq = 0
        self._n_events = 0
        self.result: FlightResult | None = None
        self.baselines = None  # onboard.baseline_flight.BaselineFeed when [baselines] methods is set
        if mission.baselines.methods:
            if not self._baselines_uri:
                raise ValueError("[baselines] methods need the array's URI: [baselines] uri, or an SDR given by URI")
            from onboard.baseline_flight import BaselineFeed

            self.baselines = BaselineFeed(mission, self._baselines_uri, self.log)
        if self.log:
            self.log.log(f"onboard flight: mission {mission.name!r} from {mission.source}, {len(mission.ues)} UEs")

    # --- ports --------------------------------------------------------------------------------------------------
    def _configure_sdr(self) -> dict:
        r, s = self.cfg.radio, self.sdr
        settings = [
            ("sample_rate", int(r.sample_rate_hz)), ("rx_rf_bandwidth", int(r.rf_bandwidth_hz)),
            ("rx_lo", int(r.carrier_hz)), ("rx_enabled_channels", [0, 1]),
            ("gain_control_mode_chan0", r.gain_mode), ("gain_control_mode_chan1", r.gain_mode),
        ]  # fmt: skip
        if r.gain_mode == "manual":
            settings += [("rx_hardwaregain_chan0", r.gains_db[0]), ("rx_hardwaregain_chan1", r.gains_db[1])]
        settings.append(("rx_buffer_size", int(r.buffer_size)))
        for name, value in settings:
            try:
                setattr(s, name, value)
            except (AttributeError, NotImplementedError) as e:
                self._event(f"SDR has no settable {name} ({e}); keeping its value", "warning")
            except Exception as e:  # noqa: BLE001 - refusals (ValueError, OSError, a replay's ReplayMismatch)
                raise ValueError(f"the SDR refused radio.{name} = {value!r}: {e}") from e
        return self._read_radio()

    def _read_radio(self) -> dict:
        r, s = self.cfg.radio, self.sdr

        def get(name, default):
            try:
                v = getattr(s, name)
            except Exception:  # noqa: BLE001 - a recorded SDR may not have every attribute
                return default
            return v.item() if isinstance(v, np.generic) else v

        return {
            "sample_rate": float(get("sample_rate", r.sample_rate_hz)),
            "rx_lo": float(get("rx_lo", r.carrier_hz)),
            "rx_rf_bandwidth": float(get("rx_rf_bandwidth", r.rf_bandwidth_hz)),
            "gain_control_modes": [str(get("gain_control_mode_chan0", r.gain_mode)),
                                   str(get("gain_control_mode_chan1", r.gain_mode))],
            "hardware_gains": [float(get("rx_hardwaregain_chan0", r.gains_db[0])),
                               float(get("rx_hardwaregain_chan1", r.gains_db[1]))],
        }  # fmt: skip

    def _reopen_sdr(self):
        """Open the SDR again from its URI (after a USB disconnect) and write the mission's radio settings."""
        from onboard.sdr import close_sdr, open_sdr

        close_sdr(self.sdr)
        self.sdr = open_sdr(self.sdr_source)
        if self.configure_sdr:
            self._configure_sdr()
        return self.sdr

    def _build_receiver(self):
        from onboard.dsp.receiver import SrsReceiver, UeSrs

        ues = [UeSrs(u.ue_id, make_srs_config(u.srs)) for u in self.cfg.ues]
        det = self.cfg.detection
        return SrsReceiver(ues, self.radio["sample_rate"], self.cfg.radio.n_rb_grid, m_th=det.m_th,
                           component_snr_db=det.component_snr_db)

    # --- logging hooks ------------------------------------------------------------------------------------------
    def _on_rx(self, m) -> None:
        if self.log is None:
            return
        t = m.get_type()
        self.log.write("/mavlink/in", _mav_dict(m))
        if t == "GLOBAL_POSITION_INT" and (m.lat or m.lon):
            self.log.fix("/uav/fix", "uav", m.lat * 1e-7, m.lon * 1e-7, m.alt * 1e-3, t=m.time_boot_ms / 1000)

    def _on_tx(self, m) -> None:
        if self.log is not None:
            self.log.write("/mavlink/out", _mav_dict(m))

    def _event(self, msg: str, level: str = "info") -> None:
        if self.log is not None:
            self.log.log(msg, level)

    def _text(self, severity: int, text: str) -> None:
        self.reporter.text(severity, text)

    def _on_operator(self, action: dict) -> None:
        if self.log is not None:
            self.log.write("/operator", action, t=action["t"])

    def _on_phase(self, prev: str, phase: str, now: float) -> None:
        if self.log is not None:
            self.log.write("/mission/state", {"t": now, "phase": phase, "previous": prev}, t=now)
            self.log.log(f"phase {prev} → {phase}", t=now)
        if phase == "REPORT":
            self._log_estimates(now, final=True)
            if self.baselines is not None:
                self.baselines.report(now)
            if self.gcs is not None:
                self.gcs.send(self._status("final", now))

    # --- the loop -----------------------------------------------------------------------------------------------
    def step(self) -> bool:
        """One turn. Returns False when the flight is over (landed, aborted, or the SDR stream ended)."""
        if self.mission.done or self.ended:
            return False
        try:
            bufs = self.sdr_link.rx(self.clock.now if self.clock.now is not None else float(self.turn))
        except (StopIteration, EOFError):
            self.ended = True
            self._event("SDR stream ended")
            return False
        if bufs is None:
            self.buffers_lost += 1
        self.turn += 1
        self.vehicle.poll()
        now = self.clock.update(self.turn, self.vehicle.time_s)
        if self.log is not None and now is not None:
            self.log.t = now
        link_ok = now is not None and self.clock.since_fresh() <= self.cfg.safety.link_lost_s
        if bufs is not None and len(bufs) > 0:
            self.buffers += 1
            self._process(bufs)
            if self.baselines is not None:  # the array's window of this capture (one per narrowband buffer)
                self.baselines.step(self.vehicle, self.mission.collecting)
        if self.sdr_link.lost and now is not None:
            self.mission.sdr_lost(now, "SDR lost")
            if self.clock.since_fresh() > self.cfg.safety.sdr_lost_s:  # and no vehicle time either: nothing moves
                self.ended, self.end_reason = True, "SDR and MAVLink lost"
                self._event("SDR and MAVLink lost: the flight software stops", "error")
                return False
        self.mission.step(now, link_ok)
        self.vehicle.service(now)
        self.reporter.service(now)
        if now is not None:
            if self.mission.collecting and (
                self._last_est_log is None or now - self._last_est_log >= self.cfg.localise.update_period_s
            ):
                self.localiser.estimates(now)  # all UEs, at most every localise.update_period_s
                self._log_estimates(now)
            if self.gcs is not None and (self._last_gcs is None or now - self._last_gcs >= self.cfg.gcs.period_s):
                self._last_gcs = now
                self.gcs.send(self._status("status", now, link_ok))
        if self.log is not None:
            self.log.flush()
        return not self.mission.done

    def _process(self, bufs) -> None:
        fs = self.radio["sample_rate"]
        n = len(bufs[0])
        vt = self.vehicle.time_s
        if vt is None:
            capture = None
        else:
            capture = vt - n / fs
            if self._prev_capture_end is not None and capture < self._prev_capture_end + CONTIGUOUS_TOLERANCE_S:
                capture = self._prev_capture_end  # continuous stream (telemetry no newer than the buffer)
            self._prev_capture_end = capture + n / fs
        if self.log is not None and self.cfg.radio.log_iq:
            header = dict(self.radio, seq=self._iq_seq)
            if capture is not None:  # absent before any vehicle time is known
                header["capture_time"] = capture
            self.log.iq(bufs, header, t=capture if capture is not None else None)
        self._iq_seq += 1
        if capture is None or not self.mission.collecting:
            return
        ms = self.receiver.process(bufs, capture)
        self._log_sync_events(capture)
        if not ms:
            return
        tagged, rows, untagged = tag_measurements(ms, capture, fs, self.vehicle)
        self.n_untagged += untagged
        self.n_measurements += len(tagged)
        if tagged:
            self.localiser.add(tagged)
        if self.log is not None:
            self.log.write("/measurements", {"capture_time": capture, "measurements": rows}, t=capture)

    def _log_sync_events(self, t) -> None:
        """The receiver's sync events (``pop_events()``, or a list attribute ``events``) to ``/sync``."""
        if self.log is None:
            return
        pop = getattr(self.receiver, "pop_events", None)
        if callable(pop):
            events = list(pop() or [])
        else:
            events = getattr(self.receiver, "events", None)
            if not isinstance(events, list):
                return
            if len(events) < self._n_events:  # the receiver cleared its list
                self._n_events = 0
            events, self._n_events = events[self._n_events :], len(events)
        for ev in events:
            if dataclasses.is_dataclass(ev):
                d = dataclasses.asdict(ev)
            else:
                d = ev if isinstance(ev, dict) else {"event": str(ev)}
            d = {k: (None if isinstance(v, float) and not np.isfinite(v) else v) for k, v in d.items()}
            self.log.write("/sync", d, t=t)

    def _estimates(self, now) -> dict[str, UeEstimate]:
        return self.mission.estimates if self.mission.final else self.localiser.latest()

    def _log_estimates(self, now: float, final: bool = False) -> None:
        self._last_est_log = now
        if self.log is None:
            return
        ests = self._estimates(now)
        self.log.write(
            "/estimates",
            {"t": now, "phase": self.mission.phase, "final": final, "ues": [e.to_dict() for e in ests.values()]},
            t=now,
        )
        for uid, e in ests.items():
            p = e.position
            if p is None:
                continue
            lat, lon = self.cfg.area.to_geodetic(*p)
            cov = None
            if e.cov is not None and e.steer == "path_loss":
                cov = np.zeros((3, 3))
                cov[:2, :2] = e.cov
            self.log.fix("/ue/estimate", uid, float(lat), float(lon), self.cfg.area.ground_alt_m, cov, t=now)

    def _status(self, kind: str, now: float, link_ok: bool = True) -> dict:
        ests = self._estimates(now)
        maps = {}
        for uid in ests:
            _, gamma_db, pos = self.localiser.arrays(uid)
            cells = self._gamma_cells.get(uid)
            maps[uid] = cells.update(pos, gamma_db) if cells is not None else self.gamma_grid.cells(pos, gamma_db)
        return status_message(kind, self.gcs.seq if self.gcs else 0, now, self.cfg.name, self.mission.phase,
                              self.vehicle, ests, link_ok, gamma=(self.gamma_grid, maps))  # fmt: skip

    def make_result(self) -> FlightResult:
        now = self.clock.now
        m = self.mission
        ests = m.estimates if m.final else self.localiser.estimates(now)
        end = m.t_done if m.t_done is not None else now
        return FlightResult(
            estimates=ests, phase=m.phase,
            mission_time_s=None if m.t_armed is None or end is None else end - m.t_armed,
            reason=m.reason or (self.end_reason if self.ended else ""),
            missing=[u for u, e in ests.items() if not e.found], turns=self.turn, buffers=self.buffers,
            buffers_lost=self.buffers_lost, measurements=self.n_measurements,
            measurements_untagged=self.n_untagged, t_end=now, refine_log=list(m.refine_log),
            operator_actions=list(m.auth.actions), timeline=list(m.timeline), sdr_errors=self.sdr_link.errors,
            sdr_reopens=self.sdr_link.reopens, t_initial=self.localiser.t_initial,
            alg2_windows=dict(self.localiser.refine_windows),
            baselines=self._baseline_result(),
        )  # fmt: skip

    def _baseline_result(self) -> dict:
        """The baselines' estimates of the result: those of REPORT, else (a flight cut short) the latest."""
        b = self.baselines
        if b is None:
            return {}
        if b.final:
            return b.final
        return b.report(self.clock.now if self.clock.now is not None else 0.0, final=False)

    def run(self, max_turns: int | None = None) -> FlightResult:
        """Turn until the mission is over (or ``max_turns``); writes ``/result`` and closes the log."""
        try:
            while (max_turns is None or self.turn < max_turns) and self.step():
                pass
        finally:
            self.close()
        return self.result

    def close(self) -> FlightResult:
        """Finish: compute the result, log it, close the log, the GCS socket and the MAVLink link."""
        if self.result is not None:
            return self.result
        self.result = self.make_result()
        if self.baselines is not None:
            self.baselines.close()
        if self.log is not None:
            self.log.write("/result", self.result.to_dict())
            self.log.log(f"flight over: phase {self.result.phase}, found {len(self.result.found)}/{len(self.cfg.ues)}")
            self.log.close()
        if self.gcs is not None and not self.mission.final and self.clock.now is not None:
            self.gcs.send(self._status("final", self.clock.now))
        if isinstance(self.gcs, GcsSender):
            self.gcs.close()
        self.vehicle.close()
        return self.result


def tag_measurements(ms, capture: float, fs: float, vehicle) -> tuple[list[tuple], list[dict], int]:
    """Tag receiver measurements with the UAV's pose at their time (``capture + sample_index/fs``).

    Returns the localiser's tuples (ue_id, t, antenna, γ dB, east, north, up, roll, pitch, yaw), the
    ``/measurements`` rows (roll/pitch/yaw null when no ATTITUDE is known) and how many measurements had no
    position (dropped). Shared by the flight and ``hil replay``.
    """
    if not ms:
        return [], [], 0
    times = np.array([capture + m.sample_index / fs for m in ms])
    pos = vehicle.positions_at(times).tolist()  # plain floats: no numpy scalar per field below
    att = vehicle.attitudes_at(times).tolist()
    tagged, rows, untagged = [], [], 0
    for m, t, (e, n, u), (ro, pi, ya) in zip(ms, times.tolist(), pos, att):
        if e != e:  # NaN: no vehicle position at t
            untagged += 1
            continue
        uid = str(m.ue_id)
        ant, gamma = int(m.antenna), float(m.gamma_db)
        tagged.append((uid, t, ant, gamma, e, n, u, ro, pi, ya))
        known = ro == ro
        rows.append({"t": t, "sample_index": int(m.sample_index), "antenna": ant,
                     "subband": int(m.subband), "ue_id": uid, "eta": float(m.eta), "gamma_db": gamma,
                     "epsilon": float(m.epsilon), "snr_db": float(m.snr_db), "metric": float(m.metric),
                     "east": e, "north": n, "up": u, "roll": ro if known else None,
                     "pitch": pi if known else None, "yaw": ya if known else None})  # fmt: skip
    return tagged, rows, untagged


def _mav_dict(m) -> dict:
    d = m.to_dict()
    d["srcSystem"], d["srcComponent"] = m.get_srcSystem(), m.get_srcComponent()
    for k, v in d.items():  # values only are replaced: safe while iterating (math.isfinite: 20x np.isfinite)
        if isinstance(v, float):
            if not isfinite(v):
                d[k] = None
        elif isinstance(v, bytes | bytearray):
            d[k] = list(v)
    return d

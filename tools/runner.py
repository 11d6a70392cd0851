"""`hil run [SCENARIO]`: fly a whole mission through the harness and say how well the onboard stack did.

Builds the world of the scenario (``tools.world``: SITL vehicle, RF scene, virtual Pluto, one clock), starts the
onboard stack with the scenario's mission — in this process (``--onboard inprocess``: the virtual Pluto object is
handed over as its SDR) or as its own ``onboard fly`` process (``--onboard subprocess``: the virtual Pluto behind
the iiod server, the vehicle's MAVLink TCP port) — runs to the end of the mission with a progress display (sim
time, phase, UEs found), and writes into ``--out DIR``:

- ``world.mcap``: the truth (tools.worldlog);
- ``flight.mcap``: the onboard stack's own log (onboard.log);
- ``mission.toml``: the mission handed to onboard (the scenario's ``[mission]`` completed by the network's part);
- ``summary.json``: per UE the true position, each estimator's estimate and error (m), measurements used,
  identification errors; mission time; wall time; real-time factor; scenario name and seed; lawn-hil version.

In lockstep (the default) the world only moves when onboard asks for its next buffer, so a run is deterministic:
the same scenario and seed give the same summary (but for wall time and real-time factor) and the same message
payloads in both logs, in-process or subprocess. ``--clock realtime`` paces the world to the wall clock (times
``--speedup``) for rehearsal.

Ground stations attach through ``--gcs URL`` links (``tcpin:``, ``udp:``, ``udpin:``, ``tcp:HOST:PORT``, ``none``;
default in real time ``tcpin:127.0.0.1:5760`` and ``udp:127.0.0.1:14550``, in lockstep none), printed at start; the
vehicle routes between them and onboard's own link (docs/rehearsal.md, "Ground-station links").
"""

from __future__ import annotations

import argparse
import dataclasses
import gc
import json
import math
import os
import signal
import socket
import subprocess
import sys
import threading
import time
from dataclasses import dataclass, field
from importlib import metadata as importlib_metadata
from pathlib import Path
from typing import Any

import numpy as np

from onboard.log import json_default
from tools import scenario as scenario_mod
from tools.events import EventBus, TimelineCollector, onboard_record
from tools.gcs_links import DEFAULT_GCS, describe_gcs, gcs_links, gcs_url_arg  # noqa: F401 - DEFAULT_GCS re-exported
from tools.scenario import Scenario, ScenarioError

#: Identification errors (summary.json): a measurement labelled with UE u is counted as misidentified when u's
#: true link at that capture and antenna could not have produced it — its SNR was below MISID_SNR_DB (the sync
#: metric cannot pass M_th = 0.6, SNR ≈ 5 dB, §IV-A, that far below the noise), or the measured γ exceeds what u's
#: true received power predicts by more than MISID_EXCESS_DB (the energy came from another UE). The prediction is
#: γ = P_rx + offset, the offset (receive gain and scaling) being the median over the run's measurements.
MISID_SNR_DB = -5.0
MISID_EXCESS_DB = 20.0
#: A UE counts as identified when it was found and at most this fraction of its measurements were misidentified.
MISID_MAX_FRACTION = 0.05

#: ``hil run``'s exit code per outcome (summary.json ``outcome``; docs in the README, "Exit codes"): ``completed`` the
#: mission ended landed (DONE) with every scenario UE found and identified; ``partial`` it ended landed but some UE
#: was not found or not identified; ``aborted`` it did not end landed (onboard aborted, the vehicle failed, the
#: time limit); ``error`` the onboard stack stopped without its result (crashed, or refused to start). 2 stays a
#: usage or configuration error and 128 + N the run ended by signal N (``interrupted``: 130 SIGINT, 143 SIGTERM).
EXIT_CODES = {"completed": 0, "error": 1, "partial": 3, "aborted": 4}
EXIT_USAGE = 2


def outcome(summary: dict, *, onboard_failed: bool = False) -> str:
    """The run's outcome (a key of :data:`EXIT_CODES`, or ``interrupted``) from its summary."""
    if summary.get("interrupted"):
        return "interrupted"
    if summary.get("completed") and summary.get("phase") == "DONE":
        ok = summary.get("all_identified") and summary.get("n_found") == summary.get("n_ues")
        return "completed" if ok else "partial"
    return "error" if onboard_failed else "aborted"


def exit_code(summary: dict) -> int:
    """``hil run``'s exit code for a summary (its ``outcome``; 128 + the signal number when interrupted)."""
    if summary.get("outcome") == "interrupted":
        return 128 + int(signal.Signals[summary["interrupted"]])
    return EXIT_CODES[summary["outcome"]]


#: Keys of summary.json that depend on the wall clock (left out when runs are compared for determinism).
WALL_KEYS = ("wall_time_s", "realtime_factor", "out_dir")



def version() -> str:
    try:
        return importlib_metadata.version("lawn-hil")
    except importlib_metadata.PackageNotFoundError:
        return "unknown"


# ------------------------------------------------------------------------------------------------------------
# progress


class Progress:
    """One status line: sim time, mission phase, UEs found, real-time factor (from onboard's GCS telemetry).

    The GCS datagrams are read non-blocking on a loopback UDP socket; on a terminal the line is redrawn in
    place, otherwise a line is printed every ``every_s`` of sim time. Display only: nothing here feeds back.
    """

    def __init__(self, stream=sys.stderr, every_s: float = 30.0, enabled: bool = True):
        self.stream = stream
        self.enabled = enabled
        self.tty = enabled and hasattr(stream, "isatty") and stream.isatty()
        self.every_s = every_s
        self.sock = socket.socket(socket.AF_INET, socket.SOCK_DGRAM)
        self.sock.bind(("127.0.0.1", 0))
        self.sock.setblocking(False)
        self.addr = f"127.0.0.1:{self.sock.getsockname()[1]}"
        self.phase = "-"
        self.found = 0
        self.n_ues = 0
        self.last_print = -math.inf
        self.wall0 = time.perf_counter()
        self.last: dict | None = None

    def poll(self) -> None:
        while True:
            try:
                data = self.sock.recv(65536)
            except (BlockingIOError, OSError):
                return
            try:
                msg = json.loads(data)
            except ValueError:
                continue
            if not isinstance(msg, dict) or msg.get("v") != 1:
                continue
            self.last = msg
            self.phase = str(msg.get("phase", self.phase))
            ues = msg.get("ues") or []
            self.n_ues = len(ues)
            self.found = sum(1 for u in ues if u.get("found"))

    def update(self, t: float) -> None:
        self.poll()  # also when quiet: the live view reads ``last``
        if not self.enabled:
            return
        if not self.tty and t - self.last_print < self.every_s:
            return
        self.last_print = t
        wall = time.perf_counter() - self.wall0
        rtf = t / wall if wall > 0 else float("nan")
        line = f"t {t:7.1f} s  phase {self.phase:<14} UEs found {self.found}/{self.n_ues}  {rtf:6.1f}x real time"
        if self.tty:
            self.stream.write("\r" + line)
        else:
            self.stream.write(line + "\n")
        self.stream.flush()

    def close(self) -> None:
        if self.tty:
            self.stream.write("\n")
        self.sock.close()


# ------------------------------------------------------------------------------------------------------------
# the summary


def _xy(d: dict | None) -> tuple[float, float] | None:
    if not d:
        return None
    return float(d["east"]), float(d["north"])


def summarise(scenario: Scenario, result: dict, *,
              links: dict[str, dict[int, list[tuple[float, float, float]]]] | None = None,
              captures: list[tuple[float, float, float, float]] | None = None,
              measurements: list[dict] | None = None, sim_time_s: float, wall_time_s: float, clock: str,
              onboard: str, completed: bool, out_dir: Path | None = None, note: str = "",
              timeline: list[dict] | None = None) -> dict[str, Any]:
    """summary.json of a run.

    Parameters
    ----------
    result : ``FlightResult.to_dict()`` (estimates about the mission origin, with lat/lon)
    links : per UE id, per antenna, (capture start s, SNR dB, received SRS power dBm) at every capture, from the
        world's link reports (``World.link_tracks``), for identification errors (:data:`MISID_SNR_DB`)
    measurements : the flight log's measurement rows (t, ue_id, antenna, gamma_db, ...)
    captures : (t_start, east, north, up) of the UAV at every capture (truth, scenario ENU), for the oracle
    timeline : the run's events in time order ({t, kind, name, source, detail}: the event stream's faults,
        ground-station parameters, ..., merged with onboard's own timeline and operator actions,
        ``tools.events.TimelineCollector``); None: onboard's alone (``result["timeline"]``, ``["operator_actions"]``)

    Each UE also gets an ``oracle``: the mean-shift of Algorithm 2 (the mission's h, γ_th) run on the *true*
    best-antenna received SRS power at every capture flown at mission altitude, at the true UAV positions — what a
    perfect receiver would have given the localiser on this very trajectory. It separates measurement error
    (receiver, tagging) from what the estimator and the flight pattern can do.

    Errors are horizontal (the estimators are 2-D, §IV-E), in the scenario's ENU frame, against the UE's true
    position at the estimate's time. A UE is *identified* when it was found and at most
    :data:`MISID_MAX_FRACTION` of its measurements were misidentified; ``nearest_ue`` says whose true position
    its estimate is closest to.
    """
    from tools.world import enu_to_geodetic, geodetic_to_enu

    m = scenario.mission_dict()
    centre = m.get("area", {}).get("centre", [scenario.origin.lat_deg, scenario.origin.lon_deg])
    ground = float(m.get("area", {}).get("ground_alt_m", scenario.origin.alt_m))
    mission_origin = geodetic_to_enu(scenario, float(centre[0]), float(centre[1]), ground)
    estimates = result.get("estimates") or {}
    rows = measurements or []
    per_ue_rows: dict[str, list[dict]] = {}
    for r in rows:
        per_ue_rows.setdefault(str(r.get("ue_id")), []).append(r)

    def to_scenario_enu(est: dict | None) -> tuple[float, float] | None:
        if not est:
            return None
        if est.get("lat") is not None and est.get("lon") is not None:
            e, n, _ = geodetic_to_enu(scenario, float(est["lat"]), float(est["lon"]), ground)
            return e, n
        xy = _xy(est)
        return None if xy is None else (xy[0] + mission_origin[0], xy[1] + mission_origin[1])

    t_end = float(result.get("t_end") or sim_time_s)
    try:
        from onboard.mission_config import MissionConfig

        cfg = MissionConfig.from_dict(m, source=scenario.source)
    except (ImportError, ValueError):
        cfg = None
    misid_causes = identification_errors(rows, links, by_cause=True) if links is not None else {}
    ues_out = []
    for ue in scenario.ues:
        est = estimates.get(ue.id) or {}
        t_est = est.get("t") if est.get("t") is not None else t_end
        true = ue.position_at(float(t_est))
        lat, lon, alt = enu_to_geodetic(scenario, *true)
        out_est: dict[str, Any] = {}
        for name in ("mean_shift", "path_loss", "mean_shift_initial"):
            xy = to_scenario_enu(est.get(name))
            if xy is None:
                continue
            lat_e, lon_e = (est[name].get("lat"), est[name].get("lon"))  # (none for mean_shift_initial)
            entry = {"east": xy[0], "north": xy[1], "lat": lat_e, "lon": lon_e,
                     "error_m": float(math.hypot(xy[0] - true[0], xy[1] - true[1]))}
            if name == "path_loss" and est.get("cov") is not None:
                entry["cov"] = est["cov"]
            out_est[name] = entry
        nearest = None
        steer = out_est.get("mean_shift") or out_est.get("path_loss")
        if steer is not None:
            nearest = min(scenario.ues, key=lambda o: math.hypot(steer["east"] - o.position_at(t_est)[0],
                                                                 steer["north"] - o.position_at(t_est)[1])).id
        stage = _alg2_stage(result, ue.id, cfg)
        oracle = _oracle(scenario, cfg, ue.id, links, captures, true, stage) if links and captures and cfg else None
        causes = misid_causes.get(ue.id, {"inaudible": 0, "excess": 0})
        misid = causes["inaudible"] + causes["excess"]
        n_rows = len(per_ue_rows.get(ue.id, []))
        identified = bool(est.get("found")) and misid <= MISID_MAX_FRACTION * max(n_rows, 1)
        ues_out.append({
            "id": ue.id,
            "placement": ue.placement,
            "true": {"east": true[0], "north": true[1], "up": true[2], "lat": lat, "lon": lon, "alt": alt},
            "found": bool(est.get("found", False)),
            "identified": identified,
            "measurements": int(est.get("n_measurements", 0)),
            "measurements_used": int(est.get("n_valid", 0)),
            "measurement_rows": n_rows,
            "identification_errors": misid,
            "identification_errors_by_cause": causes,
            "nearest_ue": nearest,
            "estimates": out_est,
            "oracle": oracle,
        })
    unknown = sorted(set(per_ue_rows) - {u.id for u in scenario.ues})

    def mean_error(name: str, placements: tuple[str, ...] | None = None) -> float | None:
        v = [u["estimates"][name]["error_m"] for u in ues_out if name in u["estimates"]
             and (placements is None or u["placement"] in placements)]
        return float(np.mean(v)) if v else None

    placements = sorted({u.placement for u in scenario.ues})
    summary = {
        "scenario": scenario.name,
        "seed": scenario.seed,
        "source": Path(scenario.source).name,
        "lawn_hil_version": version(),
        "clock": clock,
        "onboard": onboard,
        "completed": completed,
        "phase": result.get("phase"),
        "reason": result.get("reason", ""),
        "note": note,
        "mission_time_s": result.get("mission_time_s"),
        "sim_time_s": sim_time_s,
        "wall_time_s": wall_time_s,
        "realtime_factor": sim_time_s / wall_time_s if wall_time_s > 0 else None,
        "mission_origin_enu": list(mission_origin),
        "fit_model": cfg.localise.fit_model if cfg is not None else None,
        "all_identified": all(u["identified"] for u in ues_out),
        "n_found": sum(u["found"] for u in ues_out),
        "n_ues": len(ues_out),
        "identification_errors": sum(u["identification_errors"] for u in ues_out),
        "measurements_for_unknown_ues": len([r for r in rows if str(r.get("ue_id")) in unknown]),
        "mean_error_m": {name: {"all": mean_error(name), **{p: mean_error(name, (p,)) for p in placements}}
                         for name in ("mean_shift", "path_loss")},
        "oracle_mean_error_m": (float(np.mean([u["oracle"]["error_m"] for u in ues_out if u["oracle"]]))
                                if any(u["oracle"] for u in ues_out) else None),
        "oracle_budget_m": mean_budget([u["oracle"] for u in ues_out if u["oracle"]]),
        "buffers": result.get("buffers"),
        "buffers_lost": result.get("buffers_lost"),
        "measurements": result.get("measurements"),
        "ues": ues_out,
        "timeline": timeline if timeline is not None else _onboard_timeline(result),
    }
    if out_dir is not None:
        summary["out_dir"] = str(out_dir)
    return summary


def _onboard_timeline(result: dict) -> list[dict]:
    return TimelineCollector(EventBus()).timeline(onboard_record(result))


def mean_budget(oracles: list[dict]) -> dict | None:
    """Mean of each error-budget entry of the UEs' oracles (m), or None when none has a budget."""
    bs = [o["budget_m"] for o in oracles if o.get("budget_m")]
    return {k: float(np.mean([b[k] for b in bs])) for k in bs[0] if all(k in b for b in bs)} if bs else None


#: The oracle's error-budget steps (summary.json ``budget_m`` keys) and how the run and sweep lines name them.
BUDGET_STEPS = (("path_loss_only", "path loss only"), ("with_shadowing", "+ shadowing"),
                ("with_antennas", "+ antennas"), ("with_antennas_and_fading", "+ fading"))


def budget_line(budget: dict) -> str:
    """One line of an oracle error budget (m): each step that is present, in order."""
    parts = [f"{label} {budget[k]:.2f} m" + (" (the flight pattern)" if k == "path_loss_only" else "")
             for k, label in BUDGET_STEPS if k in budget]
    return ", ".join(parts)


def _alg2_stage(result: dict, ue_id: str, cfg: Any) -> tuple | None:
    """(t_initial, refine window (t0, t1, radius)) of the UE as the flight ran Algorithm 2 (onboard.alg2), or None
    for the ``"all"`` reading (or a log from before the stages)."""
    if cfg is None or getattr(cfg.localise, "alg2", "all") == "all" or result.get("t_initial") is None:
        return None
    w = (result.get("alg2_windows") or {}).get(ue_id)
    refine = (float(w[0]), float(w[1]), float(w[2])) if w else None
    return float(result["t_initial"]), refine


def _oracle(scenario: Scenario, cfg: Any, ue_id: str, links, captures, true, stage: tuple | None = None) -> dict | None:
    """Mean-shift (Alg. 2) on the true link power along the flown captures (see :func:`summarise`), and its error
    budget, each step adding one part of the channel: the mean path loss alone (what the flight pattern allows),
    with the shadowing (and the car's O2I loss), with the direct path's antenna patterns and polarisation match
    (the better antenna), and with everything (multipath fading too: the full oracle). ``stage``
    (:func:`_alg2_stage`): the captures, bandwidths and start of the flight's refined stage (onboard.alg2)."""
    from onboard.alg2 import select
    from onboard.localise import mean_shift_localise

    tracks = links.get(ue_id) or {}
    if not tracks:
        return None
    per_t: dict[float, list[float]] = {}
    for track in tracks.values():
        for row in track:
            t, rx = row[0], row[2]
            mean_rx, pl = (row[3], row[4]) if len(row) >= 5 else (math.nan, math.nan)
            ant = mean_rx + row[5] if len(row) >= 6 else math.nan
            old = per_t.get(t)
            if old is None:
                per_t[t] = [rx, -pl, mean_rx, ant]
            else:
                old[0] = max(old[0], rx)
                old[3] = max(old[3], ant)
    alt = cfg.flight.altitude_m
    pts, g = [], []
    for t, e, n, u in captures:
        if t in per_t and math.isfinite(per_t[t][0]) and u - scenario.uav.home[2] >= 0.8 * alt:
            pts.append((e, n))
            g.append(per_t[t])
    if len(g) < cfg.localise.min_measurements:
        return None
    lc = cfg.localise
    garr, parr = np.asarray(g), np.asarray(pts)
    tarr = np.asarray([t for t, e, n, u in captures if t in per_t and math.isfinite(per_t[t][0])
                       and u - scenario.uav.home[2] >= 0.8 * alt])  # fmt: skip

    def alg2(col):
        # received power in dB is 20·log10 of an amplitude: the localiser's default "amplitude" scale
        h, mask, start = (lc.h_x_m, lc.h_y_m), np.ones(len(garr), bool), None
        if stage is not None:
            ini = select(lc.alg2, tarr, h, stage[0], None, None, lc.min_measurements)
            r0 = mean_shift_localise(garr[ini.mask, col], parr[ini.mask], cfg.detection.gamma_th, ini.h,
                                     lc.tolerance_m, lc.max_iterations, cfg.detection.gamma_scale)  # fmt: skip
            sel = select(lc.alg2, tarr, h, stage[0], stage[1], tuple(r0.position), lc.min_measurements)
            h, mask, start = sel.h, sel.mask, (None if sel.start is None else np.asarray(sel.start))
        r = mean_shift_localise(garr[mask, col], parr[mask], cfg.detection.gamma_th, h, lc.tolerance_m,
                                lc.max_iterations, cfg.detection.gamma_scale, start)  # fmt: skip
        return float(r.position[0]), float(r.position[1])

    e, n = alg2(0)
    out = {"east": e, "north": n, "error_m": float(math.hypot(e - true[0], n - true[1])), "n": len(g)}
    if np.all(np.isfinite(garr[:, 1:3])):
        budget = {}
        steps = [("path_loss_only", 1), ("with_shadowing", 2)]
        if np.all(np.isfinite(garr[:, 3])):  # logs from before the antenna gain was recorded lack this step
            steps.append(("with_antennas", 3))
        for key, col in steps:
            be, bn = alg2(col)
            budget[key] = float(math.hypot(be - true[0], bn - true[1]))
        budget["with_antennas_and_fading"] = out["error_m"]
        out["budget_m"] = budget
    return out


def identification_errors(rows: list[dict], links: dict[str, dict[int, list[tuple[float, float, float]]]],
                          by_cause: bool = False) -> dict[str, Any]:
    """Misidentified measurements per UE id (see :data:`MISID_SNR_DB` and :data:`MISID_EXCESS_DB`); with
    ``by_cause`` per UE id {"inaudible": n (its link was below MISID_SNR_DB), "excess": n (γ more than
    MISID_EXCESS_DB above its link: another UE's energy)}."""
    # the link report of the capture whose start is nearest each measurement's time: onboard stamps a buffer with
    # the newest vehicle time it has, which lags the capture by up to a telemetry period (flight.py, "Capture time
    # rule": 70 ms at 10 Hz), so "the last capture started before it" would often pick the capture before. Exact for
    # discontinuous captures (the paper's 1 s); with continuous capture the lag spans several buffers and the
    # truth is that of a buffer a few tens of ms away. One searchsorted per (UE, antenna) track.
    groups: dict[tuple[str, int], list[int]] = {}
    for j, r in enumerate(rows):
        groups.setdefault((str(r.get("ue_id")), int(r.get("antenna", 0))), []).append(j)
    truths: list = [None] * len(rows)
    for (uid, ant), js in groups.items():
        track = links.get(uid, {}).get(ant)
        if not track:
            continue
        starts = np.array([x[0] for x in track], float)
        t = np.array([float(rows[j]["t"]) for j in js], float)
        hi = np.clip(np.searchsorted(starts, t), 1, len(starts) - 1) if len(starts) > 1 else np.zeros(len(t), int)
        lo = np.maximum(hi - 1, 0)
        idx = np.where(np.abs(starts[lo] - t) <= np.abs(starts[hi] - t), lo, hi)
        for j, i in zip(js, idx.tolist()):
            truths[j] = track[i]
    pairs = list(zip(rows, truths))
    audible = [float(r["gamma_db"]) - tr[2] for r, tr in pairs if tr is not None and tr[1] >= MISID_SNR_DB]
    offset = float(np.median(audible)) if audible else 0.0
    out: dict[str, Any] = {}
    for r, tr in pairs:
        if tr is None:
            continue
        cause = ("inaudible" if tr[1] < MISID_SNR_DB else
                 "excess" if float(r["gamma_db"]) - tr[2] - offset > MISID_EXCESS_DB else None)  # fmt: skip
        if cause is None:
            continue
        uid = str(r.get("ue_id"))
        if by_cause:
            c = out.setdefault(uid, {"inaudible": 0, "excess": 0})
            c[cause] += 1
        else:
            out[uid] = out.get(uid, 0) + 1
    return out


def comparable(summary: dict) -> dict:
    """The summary without the wall-clock keys (what must be equal between two lockstep runs)."""
    return {k: v for k, v in summary.items() if k not in WALL_KEYS}


# ------------------------------------------------------------------------------------------------------------
# signals: SIGINT / SIGTERM end a run with its logs finished and a summary


class Interrupted(BaseException):  # noqa: N818 - a control-flow signal like KeyboardInterrupt, not an error
    """Raised in the main thread by SIGINT or SIGTERM during :func:`run` (see :func:`interruptible`).

    A ``BaseException``, so that no ``except Exception`` of the onboard stack swallows it; :func:`run` catches it,
    finishes both MCAP logs (footer, summary section, index: readable by any MCAP reader) and writes
    summary.json with ``completed: false``, ``interrupted`` and the reason in ``note``.
    """

    def __init__(self, signum: int):
        self.signum = int(signum)
        self.signal_name = signal.Signals(self.signum).name
        super().__init__(f"interrupted by {self.signal_name}")

    @property
    def exit_code(self) -> int:
        """128 + the signal number, as a shell reports a process ended by it (130 SIGINT, 143 SIGTERM)."""
        return 128 + self.signum


class interruptible:  # noqa: N801 - used as a context manager, like contextlib's
    """Within the block, SIGINT and SIGTERM end the run at the next safe point.

    The handler only records the signal; :meth:`check` (called between world steps, from the capture callback,
    and by the subprocess supervisor) raises :class:`Interrupted` there, never in the middle of a log write. A
    second signal before a safe point is reached raises at once (a run stuck elsewhere can still be stopped).
    """

    SIGNALS = (signal.SIGINT, signal.SIGTERM)
    pending: int | None = None

    def __enter__(self):
        self._old = {}
        interruptible.pending = None
        if threading.current_thread() is threading.main_thread():
            for s in self.SIGNALS:
                self._old[s] = signal.signal(s, self._on_signal)
        return self

    @staticmethod
    def _on_signal(signum, frame):
        if interruptible.pending is not None:
            raise Interrupted(signum)
        interruptible.pending = signum

    @staticmethod
    def check() -> None:
        """Raise :class:`Interrupted` if a signal arrived (and forget it: the run is ending)."""
        if interruptible.pending is not None and threading.current_thread() is threading.main_thread():
            signum, interruptible.pending = interruptible.pending, None
            raise Interrupted(signum)

    def __exit__(self, *exc):
        for s, h in self._old.items():
            signal.signal(s, h)
        interruptible.pending = None
        return False


# ------------------------------------------------------------------------------------------------------------
# running


@dataclass
class RunResult:
    summary: dict
    out_dir: Path
    flight_result: dict = field(default_factory=dict)


def _flight_rows(flight_path: Path) -> tuple[list[dict], dict | None]:
    """All measurement rows and the /result of a flight.mcap (empty when there is none), in one pass.

    When onboard was stopped before writing /result, the result is rebuilt from its last /estimates and phase.
    """
    if not flight_path.is_file():
        return [], None
    from tools.replay import _file_order

    wanted = {"/measurements", "/result", "/estimates", "/mission/state"}
    rows: list[dict] = []
    result = last_est = None
    phase = t_phase = None
    for topic, enc, _log_time, data in _file_order(flight_path):
        if topic not in wanted or enc != "json":
            continue
        msg = json.loads(data)
        if topic == "/measurements":
            rows.extend(msg.get("measurements", []))
        elif topic == "/result":
            result = msg
        elif topic == "/estimates":
            last_est = msg
        else:
            phase, t_phase = msg.get("phase"), msg.get("t")
    if result is None and (last_est is not None or phase is not None):
        ues = (last_est or {}).get("ues", [])
        result = {"phase": phase or (last_est or {}).get("phase"), "mission_time_s": None,
                  "reason": "no /result in flight.mcap (onboard stopped)",
                  "t_end": (last_est or {}).get("t", t_phase), "estimates": {u["ue_id"]: u for u in ues}}
    return rows, result


def run(scenario: Scenario, out_dir: Path, *, clock: str = "lockstep", speedup: float = 1.0,
        onboard: str = "inprocess", progress: bool = True, log_iq: bool | None = None,
        gcs=None, signing_key=None, foxglove: int | None = None,
        view: tuple | None = None) -> RunResult:
    """Fly ``scenario`` and write world.mcap, flight.mcap, mission.toml and summary.json into ``out_dir``.

    ``gcs``: ground-station link URLs (``tcpin:``, ``tcp:``, ``udpin:``, ``udp:HOST:PORT`` or ``none``); None gives
    :data:`DEFAULT_GCS` of the clock. Their addresses are printed on stderr, one line each, and a warning for every
    link beyond loopback. Raises ``sitl.mavlink_transport.LinkError`` when a link cannot be opened (port in use).
    ``signing_key``: a key file (``sitl.mavlink_signing.load_signing_key``; ``SigningKeyError`` when unusable): every
    vehicle link signs and refuses unsigned input, and onboard signs with it too (``[mavlink] signing_key`` of the
    mission.toml written).
    ``foxglove``: serve world.mcap's topics live on a Foxglove WebSocket server at 127.0.0.1 on this port (0: any
    free one; tools.foxglove_live), its URL printed on stderr; ``tools.foxglove_live.LiveError`` when it cannot listen.
    ``view``: (host, port[, basemap MBTiles path]) of the live page (``tools.view_live``; its address printed at
    start), or None.
    """
    from sitl.mavlink_transport import exposure, parse_link_url
    from tools import world as world_mod

    if clock not in ("lockstep", "realtime"):
        raise ValueError(f"clock must be lockstep or realtime, got {clock!r}")
    if onboard not in ("inprocess", "subprocess"):
        raise ValueError(f"onboard must be inprocess or subprocess, got {onboard!r}")
    out_dir = Path(out_dir)
    out_dir.mkdir(parents=True, exist_ok=True)
    for name in ("world.mcap", "flight.mcap", "summary.json"):
        (out_dir / name).unlink(missing_ok=True)
    mission = scenario.mission_dict()
    key = None
    if signing_key is not None:
        from sitl.mavlink_signing import load_signing_key

        key = load_signing_key(signing_key)
        mission.setdefault("mavlink", {})["signing_key"] = str(Path(signing_key).resolve())
    if log_iq is not None:
        mission.setdefault("radio", {})["log_iq"] = bool(log_iq)
    mission_path = out_dir / "mission.toml"
    mission_path.write_text(f"# mission of scenario {scenario.name} (seed {scenario.seed}), written by hil run\n"
                            + scenario_mod.dump_toml(mission))
    sc_text = scenario_mod.scenario_toml(scenario)
    if sc_text is not None:  # what hil view rebuilds a custom scenario from
        (out_dir / "scenario.toml").write_text(sc_text)
    links = gcs_links(gcs, clock, scenario.uav.autopilot)
    if view is not None and scenario.uav.autopilot == "builtin":
        from tools.view_live import VIEW_GCS_URL

        links.append(VIEW_GCS_URL)  # the page's own ground-station link
    for url in links:
        warning = exposure(parse_link_url(url))
        if warning:
            print(f"hil run: warning: {warning}", file=sys.stderr, flush=True)
    fox = None
    if foxglove is not None:
        from tools.foxglove_live import FoxgloveLive

        fox = FoxgloveLive(foxglove)
        print(f"foxglove: {fox.url} (Foxglove or Lichtblick >= 1.22: open connection, Foxglove WebSocket; "
              "docs/rehearsal.md)", file=sys.stderr, flush=True)
    prog = Progress(enabled=progress)
    wall0 = time.perf_counter()
    def on_capture(cap) -> None:
        prog.update(cap.t_start)
        interruptible.check()  # the world stands between two steps: a safe point to end the run

    events = EventBus()
    collector = TimelineCollector(events)
    try:
        world = world_mod.build_world(scenario, out_dir / "world.mcap", realtime=(clock == "realtime"),
                                      speedup=speedup, on_capture=on_capture, events=events, gcs=links,
                                      signing_key=key, log_tee=fox)
    except BaseException:
        prog.close()
        if fox is not None:
            fox.close()
        raise
    for url, addr in world.gcs_addresses[:len(world.gcs_addresses) - (view is not None and
                                                                 scenario.uav.autopilot == "builtin")]:
        print(describe_gcs(url, addr), file=sys.stderr, flush=True)
    control = _control_server(out_dir, world, events)
    if control is not None and progress:
        print(f"control socket: {control.path} (hil inject {out_dir} FAULT ...; hil inject {out_dir} --list)",
              file=sys.stderr)
    page = _live_view(view, world, out_dir, prog)  # the live page; ``fox`` is the Foxglove server
    # The heap built so far (modules, the world) lives as long as the run: frozen, the collector stops re-scanning
    # it in every full collection (~3 % of a lockstep mission's CPU time; issue #18). Unfrozen when the run ends.
    gc.collect()
    gc.freeze()
    completed, note = False, ""
    flight_result: dict | None = None
    interrupted: Interrupted | None = None
    try:
        if onboard == "inprocess":
            from onboard.flight import Flight
            from onboard.mission_config import MissionConfig

            cfg = MissionConfig.from_dict(mission, source=str(mission_path))
            flight = Flight(world.pluto, world.mavlink_url, cfg, gcs=prog.addr, log_path=out_dir / "flight.mcap")
            try:
                res = flight.run()
                completed = True
            except world_mod.SimulationOver as exc:
                note = str(exc)
                res = flight.result
            except Interrupted as exc:  # flight.run's finally has closed flight.mcap with its /result
                interrupted, note = exc, str(exc)
                res = flight.result
            flight_result = res.to_dict() if res is not None else None
        else:
            completed, note = _run_subprocess(world, mission_path, out_dir, prog)
    except Interrupted as exc:
        interrupted, note, completed = exc, str(exc), False
    finally:
        if page is not None:
            page.stop()
        if control is not None:
            control.stop()
        world.close()
        if fox is not None:
            fox.close()
        prog.close()
        events.close()
        gc.unfreeze()
    wall = time.perf_counter() - wall0
    rows, logged = _flight_rows(out_dir / "flight.mcap")
    if flight_result is None:
        flight_result = logged or {}
    summary = summarise(scenario, flight_result, links=world.link_tracks, captures=world.capture_positions,
                        measurements=rows,
                        sim_time_s=world.timeline.t, wall_time_s=wall, clock=clock, onboard=onboard,
                        completed=completed and flight_result.get("phase") == "DONE",
                        out_dir=out_dir, note=note, timeline=collector.timeline(onboard_record(flight_result)))
    if interrupted is not None:
        summary["interrupted"] = interrupted.signal_name
    # onboard stopped without writing its /result (a crash, or onboard fly refusing its SDR or mission): an error
    failed = not logged_result_ok(flight_result)
    summary["outcome"] = outcome(summary, onboard_failed=failed)
    tmp = out_dir / "summary.json.tmp"  # written whole, then renamed: never a half summary
    tmp.write_text(json.dumps(summary, indent=2, allow_nan=False, default=json_default) + "\n")
    tmp.replace(out_dir / "summary.json")
    return RunResult(summary, out_dir, flight_result)


def logged_result_ok(result: dict | None) -> bool:
    """Whether onboard's result is its own (``FlightResult``), not missing or made up from its last estimates."""
    return bool(result) and "phase" in result and not str(result.get("reason", "")).startswith("no /result")


def _control_server(out_dir: Path, world, events):
    """The run's control socket (``hil inject``, tools.control), or None when this system cannot serve one."""
    from tools.control import ControlServer

    try:
        return ControlServer(out_dir, world.faults, events).start()
    except OSError as exc:
        if world.log is not None:
            world.log.log(f"no control socket in {out_dir}: {exc}", world.timeline.t, 3)
        return None


def _live_view(view, world, out_dir: Path, prog: Progress):
    """The live page (``hil run --view``), started and its address printed; None without ``view``."""
    if view is None:
        return None
    from tools.view_live import LiveView

    own = world.scenario.uav.autopilot == "builtin" and world.gcs_addresses  # run() appended the page's link last
    gcs_url = "tcp:{}:{}".format(*world.gcs_addresses[-1][1]) if own else None
    try:
        live = LiveView(world, out_dir, lambda: prog.last, host=view[0], port=view[1], gcs_url=gcs_url,
                        basemap=view[2] if len(view) > 2 else None).start()
    except OSError as exc:
        print(f"hil run: no live view: cannot listen on {view[0]}:{view[1]}: {exc.strerror or exc}", file=sys.stderr)
        return None
    print(f"hil run: live view {live.url}", file=sys.stderr, flush=True)
    return live


def _run_subprocess(world, mission_path: Path, out_dir: Path, prog: Progress) -> tuple[bool, str]:
    """``onboard fly`` as a child process against the iiod server and the vehicle's MAVLink TCP port."""
    from rf_emulator.iiod import IiodServer

    server = IiodServer(world.pluto, host="127.0.0.1", port=0, realtime=world.realtime).start()
    cmd = [sys.executable, "-m", "onboard.cli", "fly", "--sdr", server.uri, "--mavlink", world.mavlink_url,
           "--mission", str(mission_path), "--log", str(out_dir / "flight.mcap"), "--gcs", prog.addr,
           "--parent-pid", str(os.getpid())]  # onboard fly ends with hil run, even after a kill -9 of it
    env = dict(os.environ, JSBSIM_DEBUG="0", PYTHONHASHSEED="0")
    stderr_path = out_dir / "onboard.stderr"
    note = ""
    try:
        with open(stderr_path, "wb") as err:
            child = subprocess.Popen(cmd, stdout=subprocess.DEVNULL, stderr=err, env=env)
            try:
                while True:
                    try:
                        rc = child.wait(timeout=0.2)
                        break
                    except subprocess.TimeoutExpired:
                        prog.update(world.timeline.t)
                        interruptible.check()
                        if world.timeline.over is not None:
                            note = world.timeline.over
                            child.terminate()
                            rc = child.wait(timeout=10)
                            break
            except Interrupted:
                if child.poll() is None:  # SIGTERM: onboard fly finishes flight.mcap with its /result
                    child.terminate()
                    try:
                        child.wait(timeout=10)
                    except subprocess.TimeoutExpired:
                        pass
                raise
            finally:
                if child.poll() is None:
                    child.kill()
                    child.wait()
    finally:
        server.stop()
    if rc != 0 and not note:
        tail = stderr_path.read_text(errors="replace").strip().splitlines()[-5:]
        note = f"onboard fly exited with {rc}: " + " | ".join(tail)
    return rc == 0 and not note, note


# ------------------------------------------------------------------------------------------------------------
# command line


def print_summary(summary: dict, out=sys.stdout) -> None:
    """A short human-readable table of a run."""
    s = summary
    mt = s.get("mission_time_s")
    mission = f"mission {mt / 60:.2f} min" if mt is not None else "mission time unknown"
    outcome_txt = f"{s['outcome']}, " if s.get("outcome") else ""
    print(f"scenario {s['scenario']} seed {s['seed']} ({s['clock']}, onboard {s['onboard']}): {outcome_txt}"
          f"phase {s['phase']}, {mission}", file=out)
    print(f"  {'UE':<6} {'where':<8} {'ident':<6} {'meas':>6} {'mean-shift err':>15} {'path-loss err':>14} "
          f"{'misid':>6} {'oracle err':>11}", file=out)

    def fmt(x):
        return "-" if x is None else f"{x:.2f} m"

    for u in s["ues"]:
        ms = u["estimates"].get("mean_shift", {}).get("error_m")
        pl = u["estimates"].get("path_loss", {}).get("error_m")
        orc = (u.get("oracle") or {}).get("error_m")
        print(f"  {u['id']:<6} {u['placement']:<8} {('yes' if u['identified'] else 'NO'):<6} {u['measurements']:>6} "
              f"{fmt(ms):>15} {fmt(pl):>14} {u['identification_errors']:>6} {fmt(orc):>11}", file=out)
    labels = {"mean_shift": "mean_shift (Alg. 2)", "path_loss": f"path_loss ({s.get('fit_model') or 'fit'} fit)"}
    for name, by in s["mean_error_m"].items():
        parts = ", ".join(f"{k} {v:.2f} m" for k, v in by.items() if v is not None)
        print(f"  mean error {labels.get(name, name)}: {parts or '-'}", file=out)
    if s.get("oracle_mean_error_m") is not None:
        print(f"  oracle (mean-shift on the true link power along the same flight): {s['oracle_mean_error_m']:.2f} m",
              file=out)
    if s.get("oracle_budget_m"):
        b = s["oracle_budget_m"]
        print(f"  oracle error budget: {budget_line(b)}", file=out)
    rtf = s.get("realtime_factor")
    rtf_txt = f"{rtf:.1f}x real time" if rtf else ""
    print(f"  sim {s['sim_time_s']:.1f} s in {s['wall_time_s']:.1f} s wall: {rtf_txt}", file=out)
    if s.get("note"):
        print(f"  note: {s['note']}", file=out)


def main(argv: list[str]) -> int:
    parser = argparse.ArgumentParser(prog="hil run", description=__doc__.split("\n\n")[0])
    parser.add_argument("scenario", nargs="?", default=scenario_mod.DEFAULT_SCENARIO,
                        help=f"shipped scenario name ({', '.join(scenario_mod.available())}) or a .toml file")
    parser.add_argument("--out", type=Path, default=None, help="output directory (default runs/SCENARIO-seedN)")
    parser.add_argument("--seed", type=int, default=None, help="override the scenario's seed")
    parser.add_argument("--clock", choices=("lockstep", "realtime"), default="lockstep")
    parser.add_argument("--speedup", type=float, default=1.0, help="real-time clock: sim seconds per wall second")
    parser.add_argument("--onboard", choices=("inprocess", "subprocess"), default="inprocess")
    parser.add_argument("--gcs", action="append", type=gcs_url_arg, default=None, metavar="URL",
                        help="ground-station link (repeatable): tcpin:HOST:PORT (serve TCP), udp:HOST:PORT (send to, "
                             "like ArduPilot's --out), udpin:HOST:PORT (listen), tcp:HOST:PORT (connect out), none; "
                             "default with --clock realtime tcpin:127.0.0.1:5760 and udp:127.0.0.1:14550, in "
                             "lockstep none")
    parser.add_argument("--autopilot", choices=scenario_mod.AUTOPILOTS, default=None,
                        help="override the scenario's [uav] autopilot (ardupilot: docs/ardupilot.md)")
    parser.add_argument("--arducopter", default=None,
                        help="arducopter binary (default: [uav] arducopter, else $ARDUCOPTER)")
    parser.add_argument("--signing-key", default=None, metavar="FILE",
                        help="MAVLink 2 signing key file (64 hex digits or a MAVProxy passphrase): the vehicle and "
                             "onboard sign, unsigned commands are refused (docs/rehearsal.md)")
    parser.add_argument("--foxglove", action="store_true",
                        help="serve world.mcap's topics live to Foxglove/Lichtblick on ws://127.0.0.1:8765 "
                             "(--foxglove-port; docs/rehearsal.md)")
    parser.add_argument("--foxglove-port", type=int, default=None, metavar="PORT",
                        help="the Foxglove server's port (default 8765, 0: a free one); implies --foxglove")
    parser.add_argument("--view", action="store_true",
                        help="serve the live page (docs/view.md); on by default with --clock realtime")
    parser.add_argument("--view-port", type=int, default=None, metavar="PORT",
                        help="the live page's port (default 0: a free one, printed); implies --view")
    parser.add_argument("--basemap", type=Path, default=None, metavar="FILE",
                        help="an MBTiles file of the site drawn under the live page's map (docs/view.md)")
    parser.add_argument("--no-view", action="store_true", help="no live page (also in real time)")
    parser.add_argument("--view-bind", default="127.0.0.1", metavar="HOST",
                        help="address the live page listens on (default 127.0.0.1)")
    parser.add_argument("--no-iq", action="store_true", help="do not log I/Q buffers in flight.mcap")
    parser.add_argument("--quiet", action="store_true", help="no progress display")
    parser.add_argument("--json", action="store_true", help="print summary.json instead of the table")
    args = parser.parse_args(argv)
    if args.speedup <= 0:
        parser.error("--speedup must be > 0")
    if args.scenario.isdigit():  # the options of before took a port: `hil run --view 8080 ci_smoke`
        parser.error(f"scenario {args.scenario!r} looks like a port: --view and --foxglove take none, give "
                     "--view-port PORT or --foxglove-port PORT")
    foxglove = (8765 if args.foxglove_port is None else args.foxglove_port) \
        if args.foxglove or args.foxglove_port is not None else None
    if foxglove is not None and not 0 <= foxglove <= 65535:
        parser.error("--foxglove-port PORT must be 0..65535")
    if args.view_port is not None and not 0 <= args.view_port < 65536:
        parser.error("--view-port PORT must be in 0..65535")
    if args.no_view and (args.view or args.view_port is not None):
        parser.error("--no-view contradicts --view/--view-port")
    wants_view = args.view or args.view_port is not None or args.clock == "realtime"
    view = (args.view_bind, args.view_port or 0) if wants_view and not args.no_view else None
    if args.basemap is not None:
        if view is None:
            parser.error("--basemap draws under the live page: give --view (or --clock realtime)")
        from tools.view_basemap import Basemap, BasemapError

        try:
            Basemap(args.basemap)
        except BasemapError as exc:
            print(f"hil run: --basemap: {exc}", file=sys.stderr)
            return 2
        view = (*view, args.basemap)
    try:
        sc = scenario_mod.load(args.scenario)
        if args.seed is not None:
            sc = sc.with_seed(args.seed)
        if args.autopilot or args.arducopter:
            uav = dataclasses.replace(sc.uav, autopilot=args.autopilot or sc.uav.autopilot,
                                      arducopter=args.arducopter or sc.uav.arducopter)
            sc = dataclasses.replace(sc, uav=uav)
    except ScenarioError as exc:
        print(f"hil run: {exc}", file=sys.stderr)
        return 2
    for w in sc.warnings:
        print(f"hil run: warning: {sc.source}: {w}", file=sys.stderr)
    out = args.out or Path("runs") / f"{sc.name}-seed{sc.seed}"
    try:
        gcs = gcs_links(args.gcs, args.clock, sc.uav.autopilot)
    except ValueError as exc:
        parser.error(f"--gcs: {exc}")
    if args.gcs and sc.uav.autopilot != "builtin" and gcs:
        parser.error("--gcs needs the builtin autopilot; with arducopter connect the ground station to its own ports")
    from sitl.mavlink_signing import SigningKeyError
    from sitl.mavlink_transport import LinkError
    from tools.foxglove_live import LiveError

    try:
        with interruptible():
            result = run(sc, out, clock=args.clock, speedup=args.speedup, onboard=args.onboard,
                         progress=not args.quiet, log_iq=False if args.no_iq else None, gcs=gcs,
                         signing_key=args.signing_key, foxglove=foxglove, view=view)
    except SigningKeyError as exc:
        print(f"hil run: {exc}", file=sys.stderr)
        return 2
    except Interrupted as exc:  # a signal outside run()'s own handling (while building the world)
        print(f"hil run: {exc}; nothing recorded yet in {out}", file=sys.stderr)
        return exc.exit_code
    except LinkError as exc:
        print(f"hil run: ground-station link: {exc.strerror or exc}; choose another with --gcs URL, or --gcs none",
              file=sys.stderr)
        return 2
    except LiveError as exc:
        print(f"hil run: --foxglove: {exc}; choose another port", file=sys.stderr)
        return 2
    if result.summary.get("interrupted"):
        code = 128 + int(signal.Signals[result.summary["interrupted"]])
        print(f"hil run: {result.summary['note']} at sim time {result.summary['sim_time_s']:.1f} s; logs and "
              f"summary written in {out} (completed: false)", file=sys.stderr)
        return code
    s = result.summary
    if args.json:
        print(json.dumps(s, indent=2))
    else:
        print_summary(s)
        print(f"  logs: {out / 'world.mcap'}, {out / 'flight.mcap'}; summary: {out / 'summary.json'}")
    code = exit_code(s)
    if code:
        print(f"hil run: {s['outcome']} (exit {code}): phase {s['phase']}, {s['n_found']}/{s['n_ues']} UEs found"
              + (", not all identified" if s["n_found"] == s["n_ues"] and not s["all_identified"] else "")
              + (f"; {s['note']}" if s.get("note") else ""), file=sys.stderr)
    return code


def resummarise(run_dir: Path, scenario: Scenario | None = None) -> dict[str, Any]:
    """summary.json recomputed from a run directory's logs (e.g. after the summary format grew a field).

    The scenario defaults to the shipped one named in the old summary, at its seed; wall-clock figures are kept.
    """
    from tools.worldlog import iter_topic, link_tracks

    run_dir = Path(run_dir)
    old = json.loads((run_dir / "summary.json").read_text())
    sc = scenario or scenario_mod.load(old["scenario"]).with_seed(int(old["seed"]))
    captures = [(m["t_start"], m["east"], m["north"], m["up"]) for _, _, m in iter_topic(run_dir / "world.mcap",
                                                                                           "/captures")]
    rows, result = _flight_rows(run_dir / "flight.mcap")
    bus = EventBus()
    collector = TimelineCollector(bus)
    from tools.events import Event

    for _, _, m in iter_topic(run_dir / "world.mcap", "/events"):
        bus.publish(Event(m["t"], m["kind"], m["name"], m["source"], m.get("detail") or {}))
    new = summarise(sc, result or {}, links=link_tracks(run_dir / "world.mcap"), captures=captures,
                    measurements=rows, sim_time_s=old["sim_time_s"], wall_time_s=old["wall_time_s"],
                    clock=old["clock"], onboard=old["onboard"], completed=old["completed"],
                    out_dir=Path(old["out_dir"]) if old.get("out_dir") else None, note=old.get("note", ""),
                    timeline=collector.timeline(onboard_record(result)))
    if old.get("interrupted"):
        new["interrupted"] = old["interrupted"]
    new["outcome"] = outcome(new, onboard_failed=not logged_result_ok(result))
    return new

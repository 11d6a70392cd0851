"""`hil replay flight.mcap`: re-run the onboard processing on a recorded flight and compare with the record.

The recorded I/Q buffers (``/sdr/iq``) and the telemetry as it was received (``/mavlink/in``) are fed, in the
order the flight wrote them, through the onboard processing of today's code — the SRS receiver
(``onboard.dsp.receiver.SrsReceiver``), the tagging of each measurement with the UAV position interpolated at its
own time (``onboard.vehicle.Vehicle``), the localiser (Algorithm 2 and the path-loss fit, ``onboard.localise``) —
but not the flight: no mission state machine, no MAVLink commands. A buffer is processed when the recorded
mission phase at that turn collected measurements (``/mission/state``), as the flight did.

Compared with the record: every turn's measurements (``/measurements``: same UEs, antennas, subbands, cyclic
shifts, sample indices; γ, ε, SNR and the tagged position within tolerance) and the final estimates
(``/result``: found, measurement counts, both estimators' positions within tolerance). The first divergence is
reported with the capture where it happened; the exit status is non-zero on any divergence.

A log cut short (no summary: the flight was killed, ``onboard.mcap_file.scan``) is replayed as far as it goes and
reported as truncated (``truncated`` in the report, a ``TRUNCATED`` line, exit status 3 when nothing diverged):
its final estimates were never written, so "matches" would claim more than was compared.

Works on field logs as on harness logs: the mission comes from ``--mission``, else from ``mission.toml`` next to
the log (``hil run`` writes it there), else from a ``/mission/config`` topic when the log carries one.
"""

from __future__ import annotations

import argparse
import json
import math
import sys
from dataclasses import dataclass, field
from pathlib import Path
from types import SimpleNamespace

EXIT_TRUNCATED = 3  # hil replay's exit status for a truncated log that matched as far as it goes


class ReplayError(ValueError):
    """The log cannot be replayed (not an MCAP flight log, no mission, no I/Q)."""


@dataclass(frozen=True)
class Tolerances:
    """How far replayed values may be from the recorded ones."""

    gamma_db: float = 0.01
    snr_db: float = 0.01
    epsilon: float = 1e-3
    position_m: float = 1e-3
    estimate_m: float = 0.01


@dataclass
class Divergence:
    """Where the replay differs from the record."""

    where: str
    detail: str

    def __str__(self) -> str:
        return f"{self.where}: {self.detail}"


@dataclass
class ReplayReport:
    """Result of a replay: counts, divergences, the recomputed final estimates (``UeEstimate.to_dict()``)."""

    path: Path
    buffers: int = 0
    processed: int = 0
    measurements_recorded: int = 0
    measurements_replayed: int = 0
    divergences: list[Divergence] = field(default_factory=list)
    estimates: dict[str, dict] = field(default_factory=dict)
    recorded_estimates: dict[str, dict] = field(default_factory=dict)
    truncated: bool = False  # the file has no summary (cut short by a kill): replayed as far as it goes
    log_note: str | None = None  # what onboard.mcap_file.LogStatus.note() says about a truncated file
    has_result: bool = False  # the log holds the flight's /result (its final estimates were compared)

    @property
    def ok(self) -> bool:
        return not self.divergences

    def to_dict(self) -> dict:
        return {"path": str(self.path), "ok": self.ok, "buffers": self.buffers, "processed": self.processed,
                "measurements_recorded": self.measurements_recorded,
                "measurements_replayed": self.measurements_replayed,
                "divergences": [str(d) for d in self.divergences], "estimates": self.estimates,
                "truncated": self.truncated, "log_note": self.log_note, "has_result": self.has_result}


class _NoLink:
    """The MAVLink connection of a replay: nothing ever arrives, nothing is sent."""

    def recv_msg(self):
        return None

    def write(self, _data) -> None:  # pragma: no cover - replay never sends
        pass

    def close(self) -> None:
        pass


def _file_order(path: Path):
    """(topic, encoding, log_time, data) of every message in file order; tolerant of a file cut short."""
    from onboard.log import iter_records

    try:
        for ch, rec in iter_records(path):
            yield ch.topic, ch.message_encoding, rec.log_time, rec.data
    except ValueError as exc:  # not an MCAP file at all
        raise ReplayError(str(exc)) from None


def _mission(path: Path, mission_path: Path | None):
    from onboard.mission_config import MissionConfig, load_mission

    if mission_path is not None:
        return load_mission(mission_path)
    sibling = path.parent / "mission.toml"
    if sibling.is_file():
        return load_mission(sibling)
    for topic, enc, _, data in _file_order(path):
        if topic == "/mission/config" and enc == "json":
            return MissionConfig.from_dict(json.loads(data), source=f"{path} /mission/config")
    raise ReplayError(f"{path}: no mission: give --mission FILE (no mission.toml next to the log and no "
                      "/mission/config topic in it)")


def _close(a: float, b: float, tol: float) -> bool:
    if a is None or b is None:
        return a is None and b is None
    if isinstance(a, float) and math.isnan(a) or isinstance(b, float) and math.isnan(b):
        return (isinstance(a, float) and math.isnan(a)) and (isinstance(b, float) and math.isnan(b))
    return abs(float(a) - float(b)) <= tol


_KEY = ("antenna", "subband", "ue_id")


def compare_rows(where: str, recorded: list[dict], replayed: list[dict], tol: Tolerances) -> Divergence | None:
    """The first difference between two turns' measurement rows, or None."""
    def key(r):
        return (round(float(r["t"]), 9), int(r["antenna"]), int(r["subband"]), str(r["ue_id"]))

    a = sorted(recorded, key=key)
    b = sorted(replayed, key=key)
    if len(a) != len(b):
        ka = {key(r)[1:] for r in a}
        kb = {key(r)[1:] for r in b}
        extra = sorted(kb - ka)
        missing = sorted(ka - kb)
        return Divergence(where, f"{len(a)} measurements recorded, {len(b)} replayed"
                          + (f"; only recorded (antenna, subband, UE): {missing}" if missing else "")
                          + (f"; only replayed: {extra}" if extra else ""))
    for ra, rb in zip(a, b):
        ident = f"UE {ra['ue_id']} antenna {ra['antenna']} subband {ra['subband']}"
        for k in _KEY + ("eta", "sample_index"):
            if ra.get(k) != rb.get(k) and not (k == "eta" and _close(ra.get(k), rb.get(k), 1e-9)):
                return Divergence(where, f"{ident}: {k} recorded {ra.get(k)!r}, replayed {rb.get(k)!r}")
        for k, t in (("t", 1e-9), ("gamma_db", tol.gamma_db), ("snr_db", tol.snr_db), ("epsilon", tol.epsilon),
                     ("east", tol.position_m), ("north", tol.position_m), ("up", tol.position_m)):
            if not _close(ra.get(k), rb.get(k), t):
                return Divergence(where, f"{ident}: {k} recorded {ra.get(k)!r}, replayed {rb.get(k)!r} "
                                  f"(tolerance {t:g})")
    return None


def compare_estimates(recorded: dict[str, dict], replayed: dict[str, dict], tol: Tolerances) -> list[Divergence]:
    """Differences between recorded and replayed final estimates (``UeEstimate.to_dict()`` by UE id)."""
    out = []
    for uid in sorted(set(recorded) | set(replayed)):
        ra, rb = recorded.get(uid), replayed.get(uid)
        where = f"final estimate of UE {uid}"
        if ra is None or rb is None:
            out.append(Divergence(where, "only " + ("replayed" if ra is None else "recorded")))
            continue
        for k in ("found", "n_measurements", "n_valid"):
            if ra.get(k) != rb.get(k):
                out.append(Divergence(where, f"{k} recorded {ra.get(k)!r}, replayed {rb.get(k)!r}"))
        for k in ("mean_shift", "path_loss"):
            pa, pb = ra.get(k), rb.get(k)
            if (pa is None) != (pb is None):
                out.append(Divergence(where, f"{k} recorded {pa!r}, replayed {pb!r}"))
            elif pa is not None:
                d = math.hypot(pa["east"] - pb["east"], pa["north"] - pb["north"])
                if d > tol.estimate_m:
                    out.append(Divergence(where, f"{k} moved {d:.3f} m: recorded ({pa['east']:.3f}, "
                                          f"{pa['north']:.3f}), replayed ({pb['east']:.3f}, {pb['north']:.3f})"))
    return out


def replay(path: str | Path, mission_path: str | Path | None = None, tol: Tolerances | None = None,
           stop_at_first: bool = False) -> ReplayReport:
    """Replay a flight.mcap (see the module docstring) and return what matched and what did not."""
    from onboard.dsp.receiver import SrsReceiver, UeSrs
    from onboard.flight import tag_measurements
    from onboard.localise import Localiser
    from onboard.log import decode_iq
    from onboard.mcap_file import scan
    from onboard.mission import COLLECT_PHASES
    from onboard.mission_config import make_srs_config
    from onboard.vehicle import Vehicle

    path = Path(path)
    if not path.is_file():
        raise ReplayError(f"{path}: no such file")
    tol = tol or Tolerances()
    try:
        status = scan(path)
    except ValueError as exc:  # not an MCAP file at all
        raise ReplayError(str(exc)) from None
    cfg = _mission(path, Path(mission_path) if mission_path is not None else None)
    report = ReplayReport(path)
    report.truncated, report.log_note = not status.complete, status.note()
    vehicle = Vehicle(_NoLink(), cfg)
    localiser = Localiser(cfg)
    receiver = None
    phase = "INIT"
    recorded_by_capture: dict[float, list[dict]] = {}
    replayed_by_capture: dict[float, list[dict]] = {}
    order: list[tuple[int, float]] = []
    final_t = None
    for topic, enc, _log_time, data in _file_order(path):
        if topic == "/mavlink/in" and enc == "json":
            d = json.loads(data)
            mtype = d.get("mavpackettype")
            if mtype:
                vehicle._handle(mtype, SimpleNamespace(**d))
        elif topic == "/mission/state" and enc == "json":
            phase = json.loads(data).get("phase", phase)
        elif topic == "/measurements" and enc == "json":
            m = json.loads(data)
            rows = m.get("measurements", [])
            recorded_by_capture.setdefault(m.get("capture_time"), []).extend(rows)
            report.measurements_recorded += len(rows)
        elif topic == "/result" and enc == "json":
            res = json.loads(data)
            report.recorded_estimates = res.get("estimates") or {}
            report.has_result = True
            final_t = res.get("t_end")
        elif topic == "/sdr/iq":
            header, bufs = decode_iq(data)
            report.buffers += 1
            capture = header.get("capture_time")
            if capture is None or phase not in COLLECT_PHASES:
                continue
            if receiver is None:
                ues = [UeSrs(u.ue_id, make_srs_config(u.srs)) for u in cfg.ues]
                receiver = SrsReceiver(ues, float(header["sample_rate"]), cfg.radio.n_rb_grid,
                                       m_th=cfg.detection.m_th, component_snr_db=cfg.detection.component_snr_db)
            fs = float(header["sample_rate"])
            report.processed += 1
            order.append((report.buffers - 1, capture))
            ms = receiver.process(bufs, capture)
            tagged, rows, _ = tag_measurements(ms, capture, fs, vehicle)
            if tagged:
                localiser.add(tagged)
            replayed_by_capture[capture] = rows
            report.measurements_replayed += len(rows)
    if report.buffers == 0:
        raise ReplayError(f"{path}: no /sdr/iq buffers (was the flight logged with radio.log_iq = false?)")
    for index, capture in order:
        where = f"buffer {index} (capture at t = {capture:.6f} s)"
        div = compare_rows(where, recorded_by_capture.get(capture, []), replayed_by_capture.get(capture, []), tol)
        if div is not None:
            report.divergences.append(div)
            if stop_at_first:
                break
    stray = sorted(set(recorded_by_capture) - set(replayed_by_capture), key=lambda c: (c is None, c or 0.0))
    for c in stray:
        report.divergences.append(Divergence(f"capture at t = {c}", f"{len(recorded_by_capture[c])} measurements "
                                             "recorded for a buffer the replay did not process"))
    report.estimates = {u: e.to_dict() for u, e in localiser.estimates(final_t, final=True).items()}
    if report.recorded_estimates:
        report.divergences += compare_estimates(report.recorded_estimates, report.estimates, tol)
    return report


def main(argv: list[str]) -> int:
    parser = argparse.ArgumentParser(prog="hil replay", description=__doc__.split("\n\n")[0])
    parser.add_argument("flight", type=Path, help="a flight.mcap (harness or field)")
    parser.add_argument("--mission", type=Path, default=None, help="mission.toml (default: next to the log)")
    parser.add_argument("--tol-db", type=float, default=Tolerances.gamma_db, help="tolerance on γ and SNR (dB)")
    parser.add_argument("--tol-m", type=float, default=Tolerances.estimate_m, help="tolerance on estimates (m)")
    parser.add_argument("--all", action="store_true", help="list every divergence, not only the first 10")
    parser.add_argument("--json", action="store_true", help="print the report as JSON")
    args = parser.parse_args(argv)
    tol = Tolerances(gamma_db=args.tol_db, snr_db=args.tol_db, estimate_m=args.tol_m)
    try:
        rep = replay(args.flight, args.mission, tol)
    except (ReplayError, ValueError, OSError) as exc:
        print(f"hil replay: {exc}", file=sys.stderr)
        return 2
    if args.json:
        print(json.dumps(rep.to_dict(), indent=2))
    else:
        print(f"{rep.path}: {rep.buffers} buffers, {rep.processed} processed; measurements recorded "
              f"{rep.measurements_recorded}, replayed {rep.measurements_replayed}")
        for uid, e in rep.estimates.items():
            ms = e.get("mean_shift")
            txt = f"({ms['east']:.2f}, {ms['north']:.2f}) m" if ms else "not found"
            print(f"  {uid}: {e.get('n_measurements', 0)} measurements, mean-shift {txt}")
        shown = rep.divergences if args.all else rep.divergences[:10]
        for d in shown:
            print(f"DIVERGENCE {d}")
        if len(rep.divergences) > len(shown):
            print(f"... and {len(rep.divergences) - len(shown)} more (--all)")
        if rep.truncated:
            print(f"TRUNCATED {rep.log_note}" + ("" if rep.has_result else "; no /result: the final estimates "
                                                  "were not compared"))
        if not rep.ok:
            print(f"replay DIVERGES from the record ({len(rep.divergences)} difference(s))"
                  + (" (the log is truncated)" if rep.truncated else ""))
        elif rep.truncated:
            print(f"replay matches the truncated record as far as it goes ({rep.buffers} buffers); the log is "
                  "TRUNCATED (exit 3)")
        else:
            print("replay matches the record")
    return 1 if not rep.ok else EXIT_TRUNCATED if rep.truncated else 0

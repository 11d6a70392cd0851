"""summary.json of a run (docs/architecture.md, "summary.json"): per UE its truth, estimates and errors,
identification errors by cause, the oracle's error budget (Algorithm 2 on the true link power along the flown
path, by stage), the outcome and its exit code, and the table `hil run` prints."""

from __future__ import annotations

import math
import signal
import sys
from importlib import metadata as importlib_metadata
from pathlib import Path
from typing import Any

import numpy as np

from tools.events import EventBus, TimelineCollector, onboard_record
from tools.gcs_links import DEFAULT_GCS, describe_gcs, gcs_links, gcs_url_arg  # noqa: F401 - DEFAULT_GCS re-exported
from tools.scenario import Scenario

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
# the summary


def _xy(d: dict | None) -> tuple[float, float] | None:
    if not d:
        return None
    return float(d["east"]), float(d["north"])


BASELINE_NAMES = ("aoa", "tdoa")  # the in-flight baselines' estimates (docs/baselines.md), when flown


def summarise(scenario: Scenario, result: dict, *,
              links: dict[str, dict[int, list[tuple[float, float, float]]]] | None = None,
              captures: list[tuple[float, float, float, float]] | None = None,
              measurements: list[dict] | None = None, sim_time_s: float, wall_time_s: float, clock: str,
              onboard: str, completed: bool, out_dir: Path | None = None, note: str = "",
              timeline: list[dict] | None = None, labels: list[str | None] | None = None) -> dict[str, Any]:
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
    labels : the truth label of each of ``measurements`` (``tools.truth_labels``: the UE that really sent it, or
        None), for ``identification_errors_by_truth_label`` (overall and per UE); None: that key is absent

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
    by_truth = None
    if labels is not None:
        from tools.truth_labels import misid_by_truth

        by_truth = misid_by_truth(rows, labels)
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
        base = (result.get("baselines") or {}).get(ue.id) or {}
        for name in ("aoa", "tdoa"):  # the in-flight baselines (onboard.baseline_flight), when flown
            xy = to_scenario_enu(base.get(name))
            if xy is not None:
                out_est[name] = {"east": xy[0], "north": xy[1], "lat": base[name]["lat"], "lon": base[name]["lon"],
                                 "error_m": float(math.hypot(xy[0] - true[0], xy[1] - true[1])),
                                 "windows": int(base.get("n", 0))}  # fmt: skip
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
            **({} if by_truth is None else {"identification_errors_by_truth_label": by_truth["per_ue"].get(
                ue.id, {"measurements": 0, "misidentified": 0, "unlabelled": 0, "rate": None})}),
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
        **({} if by_truth is None else {"identification_errors_by_truth_label": by_truth["all"]}),
        "measurements_for_unknown_ues": len([r for r in rows if str(r.get("ue_id")) in unknown]),
        "mean_error_m": {name: {"all": mean_error(name), **{p: mean_error(name, (p,)) for p in placements}}
                         for name in ("mean_shift", "path_loss") + (BASELINE_NAMES if result.get("baselines") else ())},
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

"""`hil run [SCENARIO]`: fly a whole mission through the harness and say how well the onboard stack did.

(Its command line is :mod:`tools.cmd_run`, summary.json's content :mod:`tools.summary`; this module runs the world.)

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

import json
import os
import subprocess
import sys
import time
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any

from onboard.log import json_default
from tools import scenario as scenario_mod
from tools.events import EventBus, TimelineCollector, onboard_record
from tools.gcs_links import DEFAULT_GCS, describe_gcs, gcs_links, gcs_url_arg
from tools.run_control import Interrupted, Progress, interruptible
from tools.scenario import Scenario
from tools.summary import (
    BUDGET_STEPS,
    EXIT_CODES,
    EXIT_USAGE,
    MISID_EXCESS_DB,
    MISID_MAX_FRACTION,
    MISID_SNR_DB,
    WALL_KEYS,
    _alg2_stage,
    _oracle,
    budget_line,
    comparable,
    exit_code,
    identification_errors,
    mean_budget,
    outcome,
    print_summary,
    summarise,
    version,
)
from tools.timeline import freeze_heap, thaw_heap

#: tools.runner stays the public name of the summary's parts (tools.summary) and of `hil run` (tools.cmd_run)
__all__ = ["BUDGET_STEPS", "DEFAULT_GCS", "EXIT_CODES", "EXIT_USAGE", "MISID_EXCESS_DB", "MISID_MAX_FRACTION",
           "MISID_SNR_DB", "WALL_KEYS", "Interrupted", "Progress", "RunResult", "_alg2_stage", "_oracle",
           "budget_line", "comparable", "exit_code", "gcs_links", "gcs_url_arg", "identification_errors",
           "interruptible", "logged_result_ok", "main", "mean_budget", "outcome", "print_summary", "resummarise",
           "run", "summarise", "version"]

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
    freeze_heap()
    completed, note = False, ""
    flight_result: dict | None = None
    interrupted: Interrupted | None = None
    try:
        if onboard == "inprocess":
            from onboard.flight import Flight
            from onboard.mission_config import MissionConfig

            cfg = MissionConfig.from_dict(mission, source=str(mission_path))
            array_server = _array_server(world)  # the baselines' array is read with libiio, in-process too
            try:
                flight = Flight(world.pluto, world.mavlink_url, cfg, gcs=prog.addr, log_path=out_dir / "flight.mcap",
                                baselines_uri=array_server.uri if array_server is not None else None)
            except BaseException:
                if array_server is not None:
                    array_server.stop()
                raise
            try:
                res = flight.run()
                completed = True
            except world_mod.SimulationOver as exc:
                note = str(exc)
                res = flight.result
            except Interrupted as exc:  # flight.run's finally has closed flight.mcap with its /result
                interrupted, note = exc, str(exc)
                res = flight.result
            finally:
                if array_server is not None:
                    array_server.stop()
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
        thaw_heap()
    wall = time.perf_counter() - wall0
    rows, logged = _flight_rows(out_dir / "flight.mcap")
    if flight_result is None:
        flight_result = logged or {}
    labels = _truth_labels(scenario, rows, world.srs_paths, out_dir)
    summary = summarise(scenario, flight_result, links=world.link_tracks, captures=world.capture_positions,
                        measurements=rows, labels=labels,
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


def _truth_labels(scenario: Scenario, rows: list[dict], srs_paths: list[dict], out_dir: Path | None):
    """Each measurement row's truth label (tools.truth_labels), written to ``out_dir/truth_labels.jsonl``."""
    from tools.truth_labels import labels_for_run, write_jsonl

    labels = labels_for_run(scenario, rows, srs_paths)
    if out_dir is not None:
        write_jsonl(out_dir / "truth_labels.jsonl", rows, labels)
    return labels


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
    from tools.world_baselines import serving_context

    ctx = serving_context(world, "ip:127.0.0.1:0") if world.array is not None else None  # + the baselines' array
    server = IiodServer(world.pluto, host="127.0.0.1", port=0, realtime=world.realtime, context=ctx).start()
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


def _array_server(world):
    """With the baselines' array (``world.array``): an iiod server of the run's context on a free loopback port, from
    which an in-process onboard reads the array with libiio (its narrowband buffers come from the object); else
    None."""
    if world.array is None:
        return None
    from rf_emulator.iiod import IiodServer
    from tools.world_baselines import serving_context

    return IiodServer(world.pluto, host="127.0.0.1", port=0, realtime=world.realtime,
                      context=serving_context(world, "ip:127.0.0.1:0")).start()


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
    paths = [m for _, _, m in iter_topic(run_dir / "world.mcap", "/srs_paths")]
    labels = _truth_labels(sc, rows, paths, None) if paths else None
    bus = EventBus()
    collector = TimelineCollector(bus)
    from tools.events import Event

    for _, _, m in iter_topic(run_dir / "world.mcap", "/events"):
        bus.publish(Event(m["t"], m["kind"], m["name"], m["source"], m.get("detail") or {}))
    new = summarise(sc, result or {}, links=link_tracks(run_dir / "world.mcap"), captures=captures,
                    measurements=rows, labels=labels, sim_time_s=old["sim_time_s"], wall_time_s=old["wall_time_s"],
                    clock=old["clock"], onboard=old["onboard"], completed=old["completed"],
                    out_dir=Path(old["out_dir"]) if old.get("out_dir") else None, note=old.get("note", ""),
                    timeline=collector.timeline(onboard_record(result)))
    if old.get("interrupted"):
        new["interrupted"] = old["interrupted"]
    new["outcome"] = outcome(new, onboard_failed=not logged_result_ok(result))
    return new


def main(argv: list[str]) -> int:
    """`hil run` (tools.cmd_run.main)."""
    from tools.cmd_run import main as _main

    return _main(argv)

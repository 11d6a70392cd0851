"""`hil bench realtime`: how closely the real-time clock keeps to the wall clock, with ground stations attached.

A ``ci_smoke``-derived mission flown as ``hil run --clock realtime --speedup 1 --onboard subprocess`` would fly
it (SITL, RF emulator, virtual Pluto behind the iiod server, ``onboard fly`` as its own process as on the UAV's own
computer, both logs written), for ``duration`` seconds of wall time (120 s; 20 s with
``--quick``), with two ground stations attached to the vehicle's MAVLink links as QGroundControl and MAVProxy
are (each its own process): each sends a GCS HEARTBEAT at 1 Hz, asks for every stream at 10 Hz and reads
everything. Figures (ms):

- ``autopilot_lateness_ms``: per wake-up of the clock thread, how long after its due wall time the earliest
  autopilot step (400 Hz) of the batch was reached (p50, p99, max);
- ``capture_lateness_ms``: how long after the wall time of its end each capture was handed to onboard.

The live page's server side is on (``view=True``), as ``hil run --clock realtime`` has it by default: its HTTP
server, its 10 Hz poller and its own MAVLink ground station on a link of the vehicle (no browser attached).

The goal (issue #13) is p99 ≤ 5 ms for both.
"""

from __future__ import annotations

import dataclasses
import tempfile
import time
from pathlib import Path


def _gcs_main(url: str, sysid: int) -> None:
    """A ground station on a pymavlink connection (its own process, as QGroundControl and MAVProxy are): 1 Hz GCS
    heartbeat, every stream asked for at 10 Hz, reads everything; ends when its stdin closes and prints the number
    of messages it received."""
    import select
    import sys

    from pymavlink import mavutil

    m = mavutil.mavlink_connection(url, source_system=sysid, source_component=190)
    received, next_hb, asked = 0, 0.0, False
    try:
        while not select.select([sys.stdin], [], [], 0)[0]:
            now = time.monotonic()
            if now >= next_hb:
                m.mav.heartbeat_send(6, 8, 0, 0, 0)  # MAV_TYPE_GCS, MAV_AUTOPILOT_INVALID
                next_hb = now + 1.0
                if not asked:
                    m.mav.request_data_stream_send(1, 0, 0, 10, 1)  # MAV_DATA_STREAM_ALL at 10 Hz
                    asked = True
            while m.recv_match(blocking=True, timeout=0.05) is not None:
                received += 1
    finally:
        m.close()
        print(received, flush=True)


class _Gcs:
    """:func:`_gcs_main` in a child process; ``stop()`` ends it and returns what it received."""

    def __init__(self, url: str, sysid: int):
        import subprocess
        import sys

        self.received = 0
        self.proc = subprocess.Popen([sys.executable, "-m", "tools.bench_realtime", url, str(sysid)],
                                     stdin=subprocess.PIPE, stdout=subprocess.PIPE, text=True)

    def stop(self) -> None:
        try:
            out, _ = self.proc.communicate(input="", timeout=10)
            self.received = int(out.strip() or 0)
        except Exception:  # noqa: BLE001 - a ground station that did not end is killed; the bench goes on
            self.proc.kill()
            self.proc.wait()


def run(quick: bool = False, duration_s: float | None = None, speedup: float = 1.0,
        onboard: str = "subprocess", view: bool = True) -> dict:
    from tools import runner
    from tools import scenario as scenario_mod
    from tools import world as world_mod

    duration = duration_s if duration_s is not None else (20.0 if quick else 120.0)
    sc = scenario_mod.load("ci_smoke")
    sc = dataclasses.replace(sc, time_limit_s=duration * speedup)
    from onboard.flight import Flight
    from onboard.mission_config import MissionConfig

    with tempfile.TemporaryDirectory(prefix="lawnhil-bench-rt-") as tmp:
        out = Path(tmp)
        from tools.view_live import VIEW_GCS_URL

        world = world_mod.build_world(sc, out / "world.mcap", realtime=True, speedup=speedup,
                                      gcs=[VIEW_GCS_URL] if view else ())
        gcs, live = [], None
        prog = runner.Progress(enabled=False)
        try:
            host, port = world.vehicle.addresses["tcp"]
            gcs = [_Gcs(f"tcp:{host}:{port}", 255), _Gcs(f"tcp:{host}:{port}", 254)]
            if view:  # as `hil run --clock realtime` has it by default: the page's server, poller and link
                from tools.view_live import LiveView

                live = LiveView(world, out, lambda: prog.last,
                                gcs_url="tcp:{}:{}".format(*world.gcs_addresses[-1][1])).start()
            if onboard == "inprocess":
                cfg = MissionConfig.from_dict(sc.mission_dict(), source=sc.source)
                flight = Flight(world.pluto, world.mavlink_url, cfg, log_path=out / "flight.mcap")
                try:
                    flight.run()
                except world_mod.SimulationOver:
                    pass
            else:
                mission_path = out / "mission.toml"
                mission_path.write_text(scenario_mod.dump_toml(sc.mission_dict()))
                runner._run_subprocess(world, mission_path, out, prog)
        finally:
            if live is not None:
                live.stop()
            prog.close()
            for g in gcs:
                g.stop()
            world.close()
        tl = world.timeline
    return {
        "scenario": sc.name,
        "speedup": speedup,
        "onboard": onboard,
        "wall_s": duration,
        "sim_time_s": round(tl.t, 3),
        "ground_stations": len(gcs),
        "live_view": view,
        "gcs_messages_received": [g.received for g in gcs],
        "autopilot_lateness_ms": tl.step_lateness.stats_ms(),
        "capture_lateness_ms": tl.capture_lateness.stats_ms(),
        "captures": len(tl.captures),
        "p99_ms": max(tl.step_lateness.stats_ms()["p99"] or 0.0, tl.capture_lateness.stats_ms()["p99"] or 0.0),
    }


if __name__ == "__main__":  # a ground station of the bench: python -m tools.bench_realtime URL SYSID
    import sys

    _gcs_main(sys.argv[1], int(sys.argv[2]))

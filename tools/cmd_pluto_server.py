"""`hil pluto-server`: serve a scenario's virtual Pluto over libiio's iiod protocol.

    hil pluto-server --scenario FILE [--port 30431] [--bind 127.0.0.1] [--realtime]
                     [--idle-timeout 120] [--max-per-address 16]

A Jetson on the bench, or a process on this machine, then opens ``ip:HOST:PORT`` with pyadi-iio
(``adi.ad9361``) or the iio tools exactly as it opens a real Pluto at ``ip:192.168.2.1``. The server binds
127.0.0.1 unless ``--bind`` says otherwise, and warns when it is exposed.

The radio is the scenario's ``rf_emulator.pluto.VirtualPluto`` over its ``RfScene`` (UEs, gNB, channel), as
``hil run`` builds them (``tools.world``), with the UAV hovering 25 m above its home. Alone (without
``hil run``) the world has no flight: captures follow their own clock, ``radio.capture_interval_s`` apart
in lockstep (one capture per ``READBUF``), back to back in real time (``--realtime``: streaming at the
sample rate into a ring of ``BUFFERS_COUNT`` kernel buffers, dropping what the client does not fetch in
time).

The server is ready before it listens: the radio's kernels are loaded (compiled on a fresh install, seconds)
and a first capture is made (``VirtualPluto.warm_up``, on a copy of the scene: the served bytes do not change)
before the socket accepts, so the first ``READBUF`` is answered within the client's timeout. A connection that
sends no command for ``--idle-timeout`` seconds is closed, and one address holds at most ``--max-per-address``
connections (a newer one closes its longest-idle), so idle clients cannot lock others out.

The harness runner starts the same server in a thread when onboard runs as its own process:
``rf_emulator.iiod.IiodServer(world.pluto, host, port, realtime=…).start()``.
"""

from __future__ import annotations

import argparse
import logging
import signal
import sys

import numpy as np

from rf_emulator.iiod import IDLE_TIMEOUT_S, MAX_CLIENTS_PER_ADDRESS, IiodServer, is_loopback

HOVER_HEIGHT_M = 25.0


def build_device(scenario, realtime: bool = False):
    """The scenario's VirtualPluto for a standalone server, built as ``hil run`` builds it.

    Scene and device come from ``tools.world`` (``build_rf_scene`` with the ``scene`` stream, ``build_pluto``
    with the ``pluto`` stream), so the same scenario and seed give the same radio as in a harness run; only the
    clock differs: a ``StandaloneTimeline`` with the UAV hovering ``HOVER_HEIGHT_M`` above its home.
    """
    from rf_emulator.pluto import StandaloneTimeline
    from rf_emulator.pose import UavPose
    from tools import world

    rngs = world.streams(scenario)
    scene = world.build_rf_scene(scenario, rngs["scene"])
    east, north, up = scenario.uav.home
    pose = UavPose(position_enu=np.array([east, north, up + HOVER_HEIGHT_M]), yaw=0.0)  # the UAV starts facing north
    timeline = StandaloneTimeline(0.0 if realtime else scenario.radio.capture_interval_s, pose=pose)
    return world.build_pluto(scenario, scene, timeline, rngs["pluto"])


def main(argv: list[str]) -> int:
    parser = argparse.ArgumentParser(prog="hil pluto-server", description=__doc__.split("\n\n")[0],
                                     formatter_class=argparse.RawDescriptionHelpFormatter)
    parser.add_argument("--scenario", required=True, help="scenario TOML file or shipped scenario name")
    parser.add_argument("--port", type=int, default=30431, help="TCP port (default 30431, iiod's; 0 picks one)")
    parser.add_argument("--bind", default="127.0.0.1", help="address to listen on (default 127.0.0.1)")
    parser.add_argument("--realtime", action="store_true",
                        help="stream at the sample rate into BUFFERS_COUNT kernel buffers (default: lockstep)")
    parser.add_argument("--idle-timeout", type=float, default=IDLE_TIMEOUT_S, metavar="S",
                        help=f"close a connection that sends no command for S seconds (default {IDLE_TIMEOUT_S:g}; "
                             "0: never)")
    parser.add_argument("--max-per-address", type=int, default=MAX_CLIENTS_PER_ADDRESS, metavar="N",
                        help=f"connections at once from one address (default {MAX_CLIENTS_PER_ADDRESS}); a newer "
                             "one closes the longest-idle")
    parser.add_argument("-v", "--verbose", action="store_true", help="log every refused write and dropped client")
    args = parser.parse_args(argv)
    if not 0 <= args.port <= 65535:
        parser.error(f"--port {args.port}: not a TCP port (0…65535)")
    if not args.idle_timeout >= 0:
        parser.error(f"--idle-timeout {args.idle_timeout:g}: must be ≥ 0 s (0: never)")
    if args.max_per_address < 1:
        parser.error(f"--max-per-address {args.max_per_address}: must be ≥ 1")

    logging.basicConfig(level=logging.INFO if args.verbose else logging.WARNING,
                        format="%(asctime)s %(name)s %(levelname)s %(message)s")
    from tools import scenario as scenario_mod

    try:
        scenario = scenario_mod.load(args.scenario)
    except (OSError, ValueError) as exc:
        print(f"hil pluto-server: {exc}", file=sys.stderr)
        return 2
    device = build_device(scenario, realtime=args.realtime)
    what = f"scenario {scenario.name!r} ({len(scenario.ues)} UEs, LO {scenario.gnb.carrier_hz / 1e6:g} MHz)"
    if callable(getattr(device, "warm_up", None)):
        device.warm_up()  # kernels loaded and a first capture made before anyone can connect
    server = IiodServer(device, host=args.bind, port=args.port, realtime=args.realtime,
                        idle_timeout_s=args.idle_timeout, max_clients_per_address=args.max_per_address)
    try:
        server.start()
    except OSError as exc:
        print(f"hil pluto-server: {exc}", file=sys.stderr)
        return 1
    if not is_loopback(args.bind):
        print(f"hil pluto-server: WARNING: listening on {args.bind}:{server.port}, reachable from other machines; "
              "the iiod protocol has no authentication", file=sys.stderr)
    mode = "real time" if args.realtime else "lockstep"
    print(f"hil pluto-server: virtual Pluto of {what}", flush=True)
    print(f"hil pluto-server: serving {server.uri} ({mode}); Ctrl-C stops", flush=True)

    def _stop(signum, frame):
        server.stopping.set()

    signal.signal(signal.SIGTERM, _stop)
    try:
        server.serve_forever()
    except KeyboardInterrupt:
        pass
    finally:
        server.stop()
    stats = server.stream_stats()
    print(f"hil pluto-server: stopped ({server.stats['clients']} clients, {stats.captured} captures, "
          f"{stats.dropped} buffers dropped)", flush=True)
    return 0

"""`hil run`: its command line (options, the scenario, links, the signing key, the live page and Foxglove), the
run itself being :func:`tools.runner.run`."""

from __future__ import annotations

import argparse
import dataclasses
import json
import signal
import sys
from pathlib import Path

from tools import runner
from tools import scenario as scenario_mod
from tools.gcs_links import gcs_links, gcs_url_arg
from tools.runner import Interrupted, interruptible
from tools.scenario import ScenarioError
from tools.summary import exit_code, print_summary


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
            result = runner.run(sc, out, clock=args.clock, speedup=args.speedup, onboard=args.onboard,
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

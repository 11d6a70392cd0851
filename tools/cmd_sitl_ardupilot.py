"""`hil sitl --autopilot ardupilot`: a real arducopter SITL flies the JSBSim F450, for any ground station.

    hil sitl --autopilot ardupilot [--arducopter PATH] --home LAT,LON,ALT[,HEADING] [--instance N]
             [--speedup S] [--isolation auto|netns|none] [--defaults FILE ...] [--workdir DIR] [--seed 0]
             [--duration S] [--no-time-sync]

PATH defaults to the ``ARDUCOPTER`` environment variable. arducopter is started with ``-S --model
JSON:127.0.0.1`` and ``sitl/ardupilot/f450_quadx.parm`` in a scratch directory; the JSBSim F450 answers its
servo packets on UDP 9002+10·N. arducopter paces itself at ``--speedup`` against the wall clock (the physics
answers as fast as it is asked). Prints where MAVLink listens (TCP 5760, 5762, 5763 + 10·N on 127.0.0.1) and
how arducopter was kept on loopback. See ``docs/ardupilot.md``.
"""

from __future__ import annotations

import argparse
import sys
import time
from pathlib import Path

import numpy as np

AUTOPILOTS = ("builtin", "ardupilot")


def split_autopilot(argv: list[str]) -> tuple[str, list[str]]:
    """Take ``--autopilot NAME`` (or ``--autopilot=NAME``) out of ``argv``; ``builtin`` when absent.

    Raises
    ------
    SystemExit
        (status 2, argparse style) for a name not in :data:`AUTOPILOTS` or a missing value.
    """
    rest: list[str] = []
    autopilot = "builtin"
    it = iter(range(len(argv)))
    for i in it:
        arg = argv[i]
        if arg == "--autopilot" or arg.startswith("--autopilot="):
            if arg == "--autopilot":
                if i + 1 >= len(argv):
                    print("hil sitl: --autopilot needs a value: builtin or ardupilot", file=sys.stderr)
                    raise SystemExit(2)
                value = argv[i + 1]
                next(it, None)
            else:
                value = arg.split("=", 1)[1]
            if value not in AUTOPILOTS:
                print(f"hil sitl: --autopilot {value!r}: choose builtin or ardupilot", file=sys.stderr)
                raise SystemExit(2)
            autopilot = value
        else:
            rest.append(arg)
    return autopilot, rest


def _home(text: str) -> tuple[float, float, float, float]:
    try:
        values = [float(x) for x in text.split(",")]
    except ValueError:
        values = []
    if len(values) not in (3, 4):
        raise argparse.ArgumentTypeError(
            f"--home {text!r}: expected LAT,LON,ALT[,HEADING] (degrees, degrees, metres AMSL, degrees)")
    return values[0], values[1], values[2], values[3] if len(values) == 4 else 0.0


def main(argv: list[str]) -> int:
    parser = argparse.ArgumentParser(prog="hil sitl --autopilot ardupilot", description=__doc__,
                                     formatter_class=argparse.RawDescriptionHelpFormatter)
    parser.add_argument("--arducopter", default=None, help="arducopter SITL binary (default: $ARDUCOPTER)")
    parser.add_argument("--home", type=_home, required=True, help="LAT,LON,ALT[,HEADING] of the take-off ground")
    parser.add_argument("--instance", type=int, default=0, help="arducopter instance: ports +10 each (default 0)")
    parser.add_argument("--speedup", type=float, default=1.0, help="arducopter --speedup (default 1)")
    parser.add_argument("--isolation", choices=("auto", "netns", "none"), default="auto",
                        help="keep arducopter on loopback in a network namespace (default: auto, if possible)")
    parser.add_argument("--defaults", type=Path, action="append", default=[],
                        help="more parameter files after sitl/ardupilot/f450_quadx.parm (repeatable)")
    parser.add_argument("--workdir", type=Path, default=None, help="arducopter's working directory (default: temp)")
    parser.add_argument("--seed", type=int, default=0, help="random seed of the flight model (default 0)")
    parser.add_argument("--duration", type=float, default=None, help="stop after this many simulated seconds")
    parser.add_argument("--no-time-sync", action="store_true", help="send SIM_JSON's no_time_sync flag")
    args = parser.parse_args(argv)

    from sitl.ardupilot import DEFAULTS_FILE
    from sitl.ardupilot.launcher import ArduCopterNotFound, ArduCopterOptions, ArduPilotSitl, find_arducopter
    from sitl.json_bridge import FlightModelPhysics

    lat, lon, alt, heading = args.home
    try:
        binary = find_arducopter(args.arducopter)
        physics = FlightModelPhysics.create((lat, lon, alt), np.random.default_rng(args.seed), heading_deg=heading)
        home = (*physics.home, heading)  # the resting CG: arducopter's altitudes then match the truth
        options = ArduCopterOptions(binary=binary, home=home, instance=args.instance, speedup=args.speedup,
                                    defaults=(DEFAULTS_FILE, *args.defaults), isolation=args.isolation,
                                    workdir=args.workdir)
        vehicle = ArduPilotSitl(options, physics, no_time_sync=args.no_time_sync)
        vehicle.start()
    except (ArduCopterNotFound, ValueError, OSError, RuntimeError) as exc:
        print(f"hil sitl: {exc}", file=sys.stderr)
        return 2
    try:
        vehicle.run_free()
        print(f"hil sitl: arducopter {binary} flies the JSBSim F450 at {lat:.7f},{lon:.7f},{alt:.1f} m, "
              f"speed-up {args.speedup:g}", flush=True)
        print(f"  isolation: {vehicle.isolation}", flush=True)
        print(f"  physics: SIM_JSON on UDP 127.0.0.1:{vehicle.server.port} (arducopter's loopback)", flush=True)
        for url in vehicle.mavlink_urls:
            port = url.rsplit(":", 1)[1]
            print(f"  MAVLink TCP 127.0.0.1:{port}   pymavlink {url}   MAVSDK tcpout://127.0.0.1:{port}", flush=True)
        print(f"  arducopter console: {vehicle.process.log_path}", flush=True)
        while args.duration is None or vehicle.time < args.duration:
            code = vehicle.process.poll()
            if code is not None:
                print(f"hil sitl: arducopter exited with {code}:\n{vehicle.process.tail_log()}", file=sys.stderr)
                return 1
            time.sleep(0.1)
    except KeyboardInterrupt:
        pass
    finally:
        vehicle.stop()
    return 0


if __name__ == "__main__":
    raise SystemExit(main(sys.argv[1:]))

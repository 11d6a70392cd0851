"""`hil sitl`: fly the SITL F450 alone, paced to the wall clock, so that any ground station can connect.

    hil sitl --home 45.4642,9.19,120 [--speedup 1] [--port 5760] [--udp PORT ...] [--out HOST:PORT ...]
             [--gcs URL ...] [--seed 0] [--duration S] [--signing-key FILE]

``--gcs URL`` (repeatable) opens ground-station links as ``hil run --gcs`` does: ``tcpin:HOST:PORT``,
``udp:HOST:PORT`` (send to, like --out), ``udpin:HOST:PORT``, ``tcp:HOST:PORT`` (connect out); with ``--gcs``
and no ``--port`` the TCP port 5760 is not opened. Every link is a ground-station link (role ``gcs``, read at a
bounded rate). Prints where it listens.  pymavlink: ``tcp:127.0.0.1:5760``; MAVSDK: ``tcpout://127.0.0.1:5760``;
with ``--out 127.0.0.1:14550``: ``udpin:127.0.0.1:14550`` (pymavlink) or ``udpin://127.0.0.1:14550`` (MAVSDK,
QGroundControl, MAVProxy ``--master=udpin:...``). ``--signing-key FILE`` (64 hex digits or a MAVProxy passphrase):
MAVLink 2 signing on every link, unsigned commands refused (docs/rehearsal.md).
"""

from __future__ import annotations

import argparse
import sys
import time

import numpy as np

from tools.gcs_links import gcs_url_arg


def _home(text: str) -> tuple[float, float, float]:
    try:
        lat, lon, alt = (float(x) for x in text.split(","))
    except ValueError:
        raise argparse.ArgumentTypeError(
            f"--home {text!r}: expected LAT,LON,ALT (degrees, degrees, metres AMSL)") from None
    return lat, lon, alt


def _hostport(text: str) -> tuple[str, int]:
    host, _, port = text.rpartition(":")
    if not host or not port.isdigit():
        raise argparse.ArgumentTypeError(f"--out {text!r}: expected HOST:PORT")
    return host, int(port)


def _client_hint(url: str, where: tuple[str, int]) -> str:
    """The line ``hil sitl`` prints for a link: where it is and how pymavlink / MAVSDK reach it."""
    h, p = where
    return {"tcpin": f"TCP  {h}:{p}   pymavlink tcp:{h}:{p}   MAVSDK tcpout://{h}:{p}",
            "udpin": f"UDP  {h}:{p} (replies to senders)   pymavlink udpout:{h}:{p}",
            "udp": f"UDP out {h}:{p}   pymavlink udpin:{h}:{p}   MAVSDK udpin://{h}:{p}",
            "tcp": f"TCP out {h}:{p} (connecting, again every second)   the server there sees the vehicle"}[
        url.split(":", 1)[0]]


def main(argv: list[str]) -> int:
    # --autopilot ardupilot [--arducopter PATH]: a real arducopter flies the F450 (tools/cmd_sitl_ardupilot.py)
    from tools.cmd_sitl_ardupilot import main as ardupilot_main
    from tools.cmd_sitl_ardupilot import split_autopilot

    autopilot, argv = split_autopilot(argv)
    if autopilot == "ardupilot":
        return ardupilot_main(argv)
    parser = argparse.ArgumentParser(prog="hil sitl", description=__doc__,
                                     formatter_class=argparse.RawDescriptionHelpFormatter)
    parser.add_argument("--home", type=_home, required=True, help="LAT,LON,ALT of the take-off point (m AMSL)")
    parser.add_argument("--speedup", type=float, default=1.0, help="simulated seconds per wall second (default 1)")
    parser.add_argument("--port", type=int, default=None, help="TCP port (default 5760 unless --gcs is given)")
    parser.add_argument("--udp", type=int, action="append", default=[], help="UDP port to listen on (repeatable)")
    parser.add_argument("--out", type=_hostport, action="append", default=[],
                        help="HOST:PORT to stream to, like ArduPilot's --out (repeatable)")
    parser.add_argument("--bind", default="127.0.0.1", help="local address to bind (default 127.0.0.1)")
    parser.add_argument("--gcs", action="append", type=gcs_url_arg, default=[], metavar="URL",
                        help="ground-station link (repeatable): tcpin:HOST:PORT, udp:HOST:PORT, udpin:HOST:PORT, "
                             "tcp:HOST:PORT, none")
    parser.add_argument("--seed", type=int, default=0, help="random seed (default 0)")
    parser.add_argument("--duration", type=float, default=None, help="stop after this many simulated seconds")
    parser.add_argument("--signing-key", default=None, metavar="FILE",
                        help="MAVLink 2 signing key file: 64 hex digits or a passphrase (MAVProxy's signing setup)")
    args = parser.parse_args(argv)

    from sitl.clock import SimClock
    from sitl.mavlink_signing import SigningKeyError, load_signing_key
    from sitl.mavlink_transport import LinkError, exposure, parse_link_url
    from sitl.vehicle import SitlVehicle

    gcs = [u for u in args.gcs if u != "none"]
    port = args.port if args.port is not None or args.gcs else 5760
    urls = (([f"tcpin:{args.bind}:{port}"] if port is not None else []) + [f"udpin:{args.bind}:{p}" for p in args.udp]
            + [f"udp:{h}:{p}" for h, p in args.out] + gcs)
    try:
        key = load_signing_key(args.signing_key) if args.signing_key else None
    except SigningKeyError as exc:
        print(f"hil sitl: {exc}", file=sys.stderr)
        return 2
    try:
        for url in urls:
            warning = exposure(parse_link_url(url))
            if warning:
                print(f"hil sitl: warning: {warning}", file=sys.stderr, flush=True)
        clock = SimClock(speedup=args.speedup)
        # paced to the wall clock: a ground station's link timeout (FS_GCS_TIMEOUT) counts wall seconds
        vehicle = SitlVehicle(args.home, np.random.default_rng(args.seed), tcp_port=None,
                              links=[(u, "gcs") for u in urls], link_clock=time.monotonic, signing_key=key)
    except LinkError as exc:
        print(f"hil sitl: {exc.strerror or exc}", file=sys.stderr)
        return 2
    except (ValueError, OSError) as exc:
        print(f"hil sitl: {exc}", file=sys.stderr)
        return 2
    print(f"hil sitl: F450 at {args.home[0]:.7f},{args.home[1]:.7f},{args.home[2]:.1f} m, speed-up {args.speedup:g}",
          flush=True)
    for url, _role, (host, p) in vehicle.endpoint.link_addresses:
        print("  " + _client_hint(url, (host, p)), flush=True)
    try:
        warned = False
        while args.duration is None or vehicle.time < args.duration:
            vehicle.advance_to(clock.next_tick())
            if not warned and clock.lag_s() > 2.0:
                warned = True
                print(f"hil sitl: cannot keep up with speed-up {args.speedup:g}; running as fast as it can",
                      file=sys.stderr, flush=True)
    except KeyboardInterrupt:
        pass
    finally:
        vehicle.close()
    return 0

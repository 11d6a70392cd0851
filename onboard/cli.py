"""``onboard``: the flight software's command line.

``onboard fly --sdr URI --mavlink URL --mission mission.toml [--gcs HOST:PORT] [--log flight.mcap]
[--signing-key FILE] [--sdr-timeout S] [--parent-pid PID]`` flies the mission (one turn per SDR buffer) and prints
the result as one JSON line; ``onboard gcs [--listen HOST:PORT]`` shows the ground-station telemetry as a live
table.

Exit status of ``onboard fly``: 0 mission done, 1 ended otherwise, 2 could not start (bad mission, an SDR still
unreachable after ``--sdr-timeout``, ...: one line on stderr), 3 its ``--parent-pid`` died and it did not finish
within the grace time. ``--parent-pid PID`` (what ``hil run --onboard subprocess`` passes) makes it end with that
process: Linux's ``prctl(PR_SET_PDEATHSIG, SIGTERM)`` and a thread watching ``getppid()`` deliver SIGTERM (the
log is finished with its ``/result``), and after ``PARENT_GRACE_S`` it exits at once.
"""

from __future__ import annotations

import argparse
import ctypes
import dataclasses
import json
import os
import signal
import sys
import threading
import time

__all__ = ["main"]

PARENT_POLL_S = 0.5  # how often the watcher looks at getppid() (s)
PARENT_GRACE_S = 5.0  # after SIGTERM for a dead parent, the time to finish flight.mcap before exiting anyway (s)
PR_SET_PDEATHSIG = 1  # <linux/prctl.h>


def die_with_parent(pid: int) -> bool:
    """End this process (SIGTERM, then ``os._exit(3)`` after :data:`PARENT_GRACE_S`) when process ``pid``, its
    parent, dies. Returns False when ``pid`` is not (or no longer) the parent."""
    if os.getppid() != pid:
        return False
    try:  # Linux: the kernel sends SIGTERM the moment the parent dies
        libc = ctypes.CDLL(None, use_errno=True)
        libc.prctl(PR_SET_PDEATHSIG, int(signal.SIGTERM), 0, 0, 0)
    except (OSError, AttributeError):  # another OS: the watcher below alone
        pass
    if os.getppid() != pid:  # it died before prctl took effect
        return False

    def watch() -> None:
        while os.getppid() == pid:
            time.sleep(PARENT_POLL_S)
        os.kill(os.getpid(), signal.SIGTERM)  # a no-op when PR_SET_PDEATHSIG already did it
        time.sleep(PARENT_GRACE_S)
        print(f"onboard fly: parent process {pid} died; exiting", file=sys.stderr, flush=True)
        os._exit(3)

    threading.Thread(target=watch, name="onboard-parent-watch", daemon=True).start()
    return True


def _fly(args) -> int:
    # SIGTERM (and SIGINT) before anything slow: while it starts (imports, SDR, receiver, MAVLink) a signal is held
    # and the flight, once built, is closed at once (flight.mcap finished with its /result); in the loop it ends it
    held: list[int] = []
    signal.signal(signal.SIGTERM, lambda signum, frame: held.append(signum))
    signal.signal(signal.SIGINT, lambda signum, frame: held.append(signum))
    from onboard.flight import Flight
    from onboard.mission_config import MissionConfigError, load_mission
    from onboard.sdr import SdrUnreachable
    from onboard.signing import SigningKeyError, load_signing_key

    if args.parent_pid is not None and not die_with_parent(args.parent_pid):
        print(f"onboard fly: --parent-pid {args.parent_pid} is not this process's parent (it has died?)",
              file=sys.stderr)
        return 2
    try:
        mission = load_mission(args.mission)
        if args.signing_key:  # overrides [mavlink] signing_key
            load_signing_key(args.signing_key)
            mission = dataclasses.replace(mission, mavlink=dataclasses.replace(mission.mavlink,
                                                                               signing_key=args.signing_key))
    except (MissionConfigError, SigningKeyError) as e:
        print(f"onboard fly: {e}", file=sys.stderr)
        return 2
    try:
        flight = Flight(args.sdr, args.mavlink, mission, gcs=args.gcs, log_path=args.log,
                        sdr_timeout_s=args.sdr_timeout)
    except SdrUnreachable as e:
        print(f"onboard fly: cannot start: {e}", file=sys.stderr)
        return 2
    except ImportError as e:
        print(f"onboard fly: a part of the flight software is missing: {e}", file=sys.stderr)
        return 2
    except (ValueError, OSError, ConnectionError) as e:
        print(f"onboard fly: cannot start: {e}", file=sys.stderr)
        return 2

    def stop(signum, frame):  # SIGTERM: finish the log properly, like Ctrl-C
        ignore_more()
        raise KeyboardInterrupt

    def ignore_more() -> None:  # one SIGTERM ends the flight; a second (the parent watcher's own after the kernel's
        signal.signal(signal.SIGTERM, signal.SIG_IGN)  # PR_SET_PDEATHSIG one) must not interrupt close(); a second
        # Ctrl-C still does, the user's way out of a close that hangs

    signal.signal(signal.SIGTERM, stop)
    signal.signal(signal.SIGINT, signal.default_int_handler)
    last = None
    try:
        if held:  # a signal came while it started
            raise KeyboardInterrupt
        while args.max_turns is None or flight.turn < args.max_turns:
            alive = flight.step()
            if not args.quiet and flight.mission.phase != last:
                last = flight.mission.phase
                t = flight.clock.now
                print(f"[t={t if t is None else round(t, 1)} s] phase {last}", file=sys.stderr, flush=True)
            if not alive:
                break
    except KeyboardInterrupt:
        print("onboard fly: interrupted; writing the result", file=sys.stderr)
    ignore_more()  # also when the mission ended by itself: a SIGTERM during close() must not cut /result off
    result = flight.close()
    print(json.dumps(result.to_dict(), separators=(",", ":")), flush=True)
    return 0 if result.phase == "DONE" else 1


def _gcs(args) -> int:
    from onboard.gcs import run_gcs

    try:
        return run_gcs(args.listen, count=args.count, timeout=args.timeout)
    except (ValueError, OSError) as e:
        print(f"onboard gcs: {e}", file=sys.stderr)
        return 2


def main(argv: list[str] | None = None) -> int:
    p = argparse.ArgumentParser(prog="onboard", description="The sensing UAV's flight software (lawn-hil).")
    sub = p.add_subparsers(dest="cmd", required=True)
    f = sub.add_parser("fly", help="fly a mission: SDR and MAVLink in, GCS telemetry and flight.mcap out")
    f.add_argument("--sdr", required=True, help="ip:192.168.2.1, ip:127.0.0.1:30431 or a recorded flight.mcap")
    f.add_argument("--mavlink", required=True, help="pymavlink connection string, e.g. tcp:127.0.0.1:5760")
    f.add_argument("--mission", required=True, help="mission.toml (docs/mission.md)")
    f.add_argument("--gcs", default=None, metavar="HOST:PORT", help="send UDP telemetry there")
    f.add_argument("--log", default=None, metavar="flight.mcap", help="write the flight log there")
    f.add_argument("--signing-key", default=None, metavar="FILE",
                   help="sign the MAVLink link with this key file (64 hex digits or a MAVProxy passphrase); "
                        "overrides [mavlink] signing_key")
    f.add_argument("--max-turns", type=int, default=None, help="stop after this many SDR buffers")
    f.add_argument("--quiet", action="store_true", help="no phase lines on stderr")
    f.add_argument("--sdr-timeout", type=float, default=10.0, metavar="S",
                   help="keep trying to open the SDR for this long (s) before exit 2 (default 10)")
    f.add_argument("--parent-pid", type=int, default=None, metavar="PID",
                   help="end when this process (the parent, e.g. hil run) dies")
    g = sub.add_parser("gcs", help="show ground-station telemetry as a live table")
    g.add_argument("--listen", default="127.0.0.1:14600", metavar="HOST:PORT")
    g.add_argument("--count", type=int, default=None, help="exit after this many datagrams")
    g.add_argument("--timeout", type=float, default=None, help="exit after this many seconds without telemetry")
    args = p.parse_args(argv)
    return _fly(args) if args.cmd == "fly" else _gcs(args)


if __name__ == "__main__":
    sys.exit(main())

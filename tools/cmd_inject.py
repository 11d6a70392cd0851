"""`hil inject RUN_DIR FAULT [--duration S] [key=value ...]`: start a fault in a running `hil run`.

Talks to the run's control socket ``RUN_DIR/control.sock`` (tools.control): the fault starts at the run's
current sim time and ends ``--duration`` seconds of sim time later (without it: until the end of the run, or at
once for a burst such as ``sdr_overflow``). ``--list`` prints the fault catalogue, ``--status`` the active and
scheduled faults. Faults and their parameters: docs/faults.md. Exit status 0 when the run took the fault, 2 on
an error (no run there, unknown fault, bad value), with the reason on stderr.

Examples::

    hil inject runs/ci_smoke-seed3 gnss_loss --duration 30
    hil inject runs/ci_smoke-seed3 ue_silent ue=UE2 --duration 20
    hil inject runs/ci_smoke-seed3 wind speed_ms=8 direction_deg=270 --duration 15
    hil inject runs/ci_smoke-seed3 --list
"""

from __future__ import annotations

import argparse
import json
import sys
from pathlib import Path

from tools.control import request, socket_path


def _value(text: str):
    """A key=value value: JSON when it parses (numbers, true/false), else the text itself."""
    try:
        return json.loads(text)
    except ValueError:
        return text


def _print_catalogue(faults: list[dict], out=None) -> None:
    out = out or sys.stdout
    for f in faults:
        kind = "burst" if f["instant"] else "duration"
        sim = f" [{', '.join(f['sim_params'])}]" if f["sim_params"] else ""
        print(f"{f['fault']:<18} {f['sink']:<6} {kind:<8} {f['doc']}{sim}", file=out)
        for p in f["params"]:
            rng = "|".join(map(str, p["choices"])) if p["choices"] else \
                f"{'' if p['lo'] is None else p['lo']:}…{'' if p['hi'] is None else p['hi']}"
            rng = "" if rng == "…" else f" {rng}"
            dflt = "required" if p["required"] else ("optional" if p["default"] is None else f"default {p['default']}")
            unit = f" {p['unit']}" if p["unit"] else ""
            print(f"    {p['name']}={p['type']}{rng}{unit} ({dflt}) {p['doc']}", file=out)


def main(argv: list[str]) -> int:
    parser = argparse.ArgumentParser(prog="hil inject", description=__doc__.split("\n\n")[0])
    parser.add_argument("run_dir", type=Path, help="the output directory of a running `hil run` (--out)")
    parser.add_argument("fault", nargs="?", help="fault name (hil inject RUN_DIR --list)")
    parser.add_argument("params", nargs="*", metavar="key=value", help="the fault's parameters")
    parser.add_argument("--duration", type=float, default=None, metavar="S", help="sim seconds until it ends")
    parser.add_argument("--list", action="store_true", help="print the fault catalogue")
    parser.add_argument("--status", action="store_true", help="print the active and scheduled faults")
    parser.add_argument("--json", action="store_true", help="print the run's JSON reply")
    args = parser.parse_args(argv)

    def fail(msg: str) -> int:
        print(f"hil inject: {msg}", file=sys.stderr)
        return 2

    if not args.run_dir.is_dir():
        return fail(f"no run directory {args.run_dir}")
    if not socket_path(args.run_dir).exists():
        return fail(f"no run is live in {args.run_dir} (no {socket_path(args.run_dir).name}: the run has ended, "
                    "or was not started by hil run)")
    if args.list:
        msg: dict = {"cmd": "list"}
    elif args.status:
        msg = {"cmd": "status"}
    else:
        if not args.fault:
            return fail("name a fault (hil inject RUN_DIR --list shows them)")
        params = {}
        for kv in args.params:
            key, sep, val = kv.partition("=")
            if not sep or not key:
                return fail(f"parameter {kv!r} is not key=value")
            params[key] = _value(val)
        msg = {"fault": args.fault, "params": params}
        if args.duration is not None:
            msg["duration_s"] = args.duration
    try:
        reply = request(args.run_dir, msg)
    except (ConnectionRefusedError, FileNotFoundError):
        return fail(f"no run is live in {args.run_dir} (its control socket does not answer)")
    except (OSError, ValueError) as exc:
        return fail(f"control socket of {args.run_dir}: {exc}")
    if not reply.get("ok"):
        return fail(str(reply.get("error", reply)))
    if args.json:
        print(json.dumps(reply, indent=2))
    elif args.list:
        _print_catalogue(reply["faults"])
    elif args.status:
        print(f"sim time {reply['t_sim']:.1f} s, {reply.get('events', 0)} events")
        for key in ("active", "scheduled"):
            for r in reply[key]:
                dur = "until the end" if r["duration_s"] is None else f"{r['duration_s']:g} s"
                print(f"  {key:<9} {r['fault']} at {r['start_s']:.1f} s for {dur} ({r['source']}) {r['params']}")
    else:
        ev = reply["event"]
        dur = "until the end of the run" if ev["duration_s"] is None else f"for {ev['duration_s']:g} s"
        print(f"{ev['fault']} starts at sim time {ev['start_s']:.1f} s {dur} {ev['params'] or ''}".rstrip())
    return 0

"""`hil bench [NAME ...]`: benchmarks, each printing one JSON line with its figure.

Each benchmark lives in ``tools/bench_<name>.py`` with ``run(args) -> dict``. With no name every benchmark
runs and a final JSON object gathers them (its ``mission`` entry is the lockstep real-time factor of
``helifly_6ue``).
"""

from __future__ import annotations

import argparse
import importlib
import json
import sys

BENCHES = ["dsp", "rf", "sitl", "iiod", "mission", "realtime", "campaign"]
#: What ``hil bench`` with no name runs: ``realtime`` (120 s of wall time by design) and ``campaign`` (six whole
#: missions) are left out.
DEFAULT_BENCHES = ["dsp", "rf", "sitl", "iiod", "mission"]


def _run_one(name: str, quick: bool) -> dict:
    module = importlib.import_module(f"tools.bench_{name}")
    result = module.run(quick=quick)
    result = {"bench": name, **result}
    print(json.dumps(result), flush=True)
    return result


def main(argv: list[str]) -> int:
    parser = argparse.ArgumentParser(prog="hil bench", description=__doc__)
    parser.add_argument("names", nargs="*",
                        help=f"benchmarks to run, of {', '.join(BENCHES)} (default: all but realtime, campaign)")
    parser.add_argument("--quick", action="store_true", help="shorter runs (for smoke tests)")
    args = parser.parse_args(argv)
    unknown = [n for n in args.names if n not in BENCHES]
    if unknown:
        parser.error(f"unknown benchmark {unknown[0]!r}; choose from {', '.join(BENCHES)}")
    names = args.names or DEFAULT_BENCHES
    results = {}
    for name in names:
        try:
            results[name] = _run_one(name, args.quick)
        except ModuleNotFoundError as exc:
            print(f"hil bench: {name} is not available ({exc})", file=sys.stderr)
            results[name] = {"error": str(exc)}
    if not args.names:
        # one figure per benchmark; `mission` is the lockstep real-time factor of a whole helifly_6ue mission
        summary = {name: r.get("realtime_factor", r.get("msps")) for name, r in results.items()}
        summary["mission"] = results.get("mission", {}).get("realtime_factor")
        print(json.dumps(summary))
    return 0

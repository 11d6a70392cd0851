"""`hil bench [NAME ...]`: benchmarks, each printing one JSON line with its figure.

Each benchmark lives in ``tools/bench_<name>.py`` with ``run(args) -> dict``. With no name every benchmark
runs and a final JSON object gathers them (its ``mission`` entry is the lockstep real-time factor of
``helifly_6ue``).

``--profile DIR`` runs each named benchmark under cProfile, writes ``DIR/bench-<name>.pstats`` (read it with
``python -m pstats`` or snakeviz) and prints the top functions by own time to stderr, so that a speed claim comes
with where the time went; the JSON line gets ``"profile": PATH``. Profiling slows Python code ~1.5-2×: the
figure of a profiled run is not the benchmark's figure.
"""

from __future__ import annotations

import argparse
import importlib
import json
import sys
from pathlib import Path

BENCHES = ["dsp", "rf", "sitl", "iiod", "mission", "realtime", "ratio", "campaign", "view"]
#: What ``hil bench`` with no name runs: ``realtime`` (120 s of wall time by design), ``ratio`` (it is ``sitl`` and
#: ``mission`` again), ``campaign`` (six whole missions) and ``view`` (a whole real-time run in a browser) are left
#: out.
DEFAULT_BENCHES = ["dsp", "rf", "sitl", "iiod", "mission"]
TOP = 25  # functions printed by --profile


def _run_one(name: str, quick: bool, profile_dir: Path | None = None, continuous: bool = False) -> dict:
    module = importlib.import_module(f"tools.bench_{name}")
    extra = {}
    kwargs = {"quick": quick, **({"continuous": True} if continuous else {})}
    if profile_dir is None:
        result = module.run(**kwargs)
    else:
        import cProfile
        import pstats

        profile_dir.mkdir(parents=True, exist_ok=True)
        path = profile_dir / f"bench-{name}.pstats"
        prof = cProfile.Profile()
        result = prof.runcall(module.run, **kwargs)
        prof.dump_stats(path)
        print(f"hil bench {name}: profile in {path}; top {TOP} by own time:", file=sys.stderr)
        pstats.Stats(str(path), stream=sys.stderr).sort_stats("tottime").print_stats(TOP)
        extra = {"profile": str(path)}
    result = {"bench": name, **result, **extra}
    print(json.dumps(result), flush=True)
    return result


def main(argv: list[str]) -> int:
    parser = argparse.ArgumentParser(prog="hil bench", description=__doc__)
    parser.add_argument("names", nargs="*",
                        help=f"benchmarks to run, of {', '.join(BENCHES)} (default: all but realtime, ratio, campaign, "
                             "view)")
    parser.add_argument("--quick", action="store_true", help="shorter runs (for smoke tests)")
    parser.add_argument("--profile", metavar="DIR", type=Path,
                        help="run each benchmark under cProfile: DIR/bench-NAME.pstats and the top functions")
    parser.add_argument("--continuous", action="store_true",
                        help="dsp only: the receiver on a continuous stream in 38400-sample buffers, on one core")
    args = parser.parse_args(argv)
    if args.continuous and args.names != ["dsp"]:
        parser.error("--continuous applies to the dsp benchmark alone: hil bench dsp --continuous")
    unknown = [n for n in args.names if n not in BENCHES]
    if unknown:
        parser.error(f"unknown benchmark {unknown[0]!r}; choose from {', '.join(BENCHES)}")
    names = args.names or DEFAULT_BENCHES
    results = {}
    for name in names:
        try:
            results[name] = _run_one(name, args.quick, args.profile, args.continuous)
        except ModuleNotFoundError as exc:
            print(f"hil bench: {name} is not available ({exc})", file=sys.stderr)
            results[name] = {"error": str(exc)}
    if not args.names:
        # one figure per benchmark; `mission` is the lockstep real-time factor of a whole helifly_6ue mission
        summary = {name: r.get("realtime_factor", r.get("msps")) for name, r in results.items()}
        summary["mission"] = results.get("mission", {}).get("realtime_factor")
        print(json.dumps(summary))
    return 0

"""`hil sweep SCENARIO --seeds A-B`: fly one scenario over many seeds and aggregate, as the paper's §V-C does.

Each seed is a full lockstep ``hil run`` in its own process into ``OUT/seed<N>/``, run by the campaign engine
(``tools.campaign``: ``--engine local|dask``, retries, ``OUT/campaign.jsonl``, ``--resume``); the
aggregate ``OUT/sweep.json`` holds, per estimator, the mean and standard deviation of the localisation error (the
paper's ALE) over all UEs of all runs, also per placement (outdoor, car), the fraction of UEs found and
identified, the mission times, and the list of runs; ``OUT/error_cdf.png`` is the CDF of the errors
(``tools.report``). The paper's rural and urban set-ups flew 20 channel realisations (§V-C): ``--seeds 1-20``.
"""

from __future__ import annotations

import argparse
import json
import sys
from pathlib import Path
from typing import Any

import numpy as np

from tools import campaign, runner
from tools import scenario as scenario_mod


def parse_seeds(text: str) -> list[int]:
    """``"1-20"``, ``"3,5,9"`` or a mix (``"1-3,10"``) → sorted unique seeds."""
    seeds: set[int] = set()
    for part in text.split(","):
        part = part.strip()
        if not part:
            continue
        try:
            if "-" in part:
                a, b = (int(x) for x in part.split("-", 1))
                if b < a:
                    raise ValueError
                seeds.update(range(a, b + 1))
            else:
                seeds.add(int(part))
        except ValueError:
            raise ValueError(f"--seeds: {part!r} is not N or A-B with A ≤ B") from None
    if not seeds or min(seeds) < 0:
        raise ValueError(f"--seeds: need non-negative seeds, got {text!r}")
    return sorted(seeds)


def aggregate(summaries: list[dict[str, Any]]) -> dict[str, Any]:
    """Error statistics over the UEs of all runs, per estimator and per placement; found/identified rates."""
    out: dict[str, Any] = {"runs": len(summaries)}
    ues = [u for s in summaries for u in s.get("ues", [])]
    placements = sorted({u["placement"] for u in ues})
    for name in ("mean_shift", "path_loss", "mean_shift_initial"):
        stats = {}
        for group in ["all", *placements]:
            v = [u["estimates"][name]["error_m"] for u in ues
                 if name in u.get("estimates", {}) and (group == "all" or u["placement"] == group)]
            stats[group] = {"mean_m": float(np.mean(v)), "std_m": float(np.std(v)), "median_m": float(np.median(v)),
                            "n": len(v)} if v else {"n": 0}
        out[name] = stats
    orc = [u["oracle"]["error_m"] for u in ues if u.get("oracle")]
    out["oracle"] = {"mean_m": float(np.mean(orc)), "std_m": float(np.std(orc)), "n": len(orc)} if orc else {"n": 0}
    bud = runner.mean_budget([u["oracle"] for u in ues if u.get("oracle")])
    if bud:
        out["oracle"]["budget_m"] = bud
    out["found_fraction"] = float(np.mean([u["found"] for u in ues])) if ues else None
    out["identified_fraction"] = float(np.mean([u["identified"] for u in ues])) if ues else None
    out["identification_errors"] = int(sum(u.get("identification_errors", 0) for u in ues))
    times = [s["mission_time_s"] for s in summaries if s.get("mission_time_s") is not None]
    out["mission_time_s"] = {"mean": float(np.mean(times)), "max": float(np.max(times))} if times else None
    out["completed"] = sum(bool(s.get("completed")) for s in summaries)
    rtf = [s["realtime_factor"] for s in summaries if s.get("realtime_factor")]
    out["realtime_factor_mean"] = float(np.mean(rtf)) if rtf else None
    return out


def main(argv: list[str]) -> int:
    parser = argparse.ArgumentParser(prog="hil sweep", description=__doc__.split("\n\n")[0])
    parser.add_argument("scenario", help="shipped scenario name or .toml file")
    parser.add_argument("--seeds", default="1-20", help="seeds: N, A-B or a comma list (default 1-20)")
    parser.add_argument("--out", type=Path, default=None, help="output directory (default sweeps/SCENARIO)")
    parser.add_argument("--jobs", type=int, default=1, help="runs at once, each in its own process")
    parser.add_argument("--iq", action="store_true", help="log I/Q in every flight.mcap (large)")
    campaign.add_arguments(parser)
    args = parser.parse_args(argv)
    try:
        seeds = parse_seeds(args.seeds)
        sc = scenario_mod.load(args.scenario)
    except (ValueError, scenario_mod.ScenarioError) as exc:
        print(f"hil sweep: {exc}", file=sys.stderr)
        return 2
    if args.jobs < 1 or args.retries < 0:
        parser.error("--jobs must be ≥ 1 and --retries ≥ 0")
    out = args.out or Path("sweeps") / sc.name
    out.mkdir(parents=True, exist_ok=True)
    summaries_by_seed, failed = campaign.run(args.scenario, seeds, out, engine=args.engine, jobs=args.jobs,
                                             retries=args.retries, address=args.address, resume=args.resume,
                                             iq=args.iq, report=lambda line: print(line, flush=True))
    if not summaries_by_seed:
        print(f"hil sweep: no seed flew ({len(failed)} failed)", file=sys.stderr)
        return 1
    seeds = sorted(summaries_by_seed)
    summaries = [summaries_by_seed[s] for s in seeds]
    agg = aggregate(summaries)
    agg.update({"scenario": sc.name, "seeds": seeds})
    (out / "sweep.json").write_text(json.dumps(agg, indent=2) + "\n")
    from tools import report

    runs = [report.load_run(out / f"seed{seed}") for seed in seeds]
    report.plot_cdf(runs, out / "error_cdf.png")
    for name in ("mean_shift", "path_loss"):
        st = agg[name]["all"]
        if st.get("n"):
            groups = [(g, v) for g, v in agg[name].items() if g != "all" and v.get("n")]
            split = "; " + ", ".join(f"{g} {v['mean_m']:.2f} m ± {v['std_m']:.2f} m" for g, v in groups) \
                if len(groups) > 1 else ""
            print(f"{name}: mean error {st['mean_m']:.2f} m ± {st['std_m']:.2f} m over {st['n']} UE estimates{split}")
    b = agg["oracle"].get("budget_m")
    if b:
        print(f"oracle (Alg. 2 on the true link power): {agg['oracle']['mean_m']:.2f} m; {runner.budget_line(b)}")
    mt = agg.get("mission_time_s")
    mt_txt = f"mission {mt['mean'] / 60:.2f} min (max {mt['max'] / 60:.2f}); " if mt else ""
    print(f"found {agg['found_fraction']:.0%}, identified {agg['identified_fraction']:.0%}; {mt_txt}"
          f"{out / 'sweep.json'}, {out / 'error_cdf.png'}")
    if failed:
        print(f"hil sweep: seeds {', '.join(map(str, sorted(failed)))} failed (campaign.jsonl); sweep.json "
              f"aggregates the {len(seeds)} that flew", file=sys.stderr)
    return 1 if failed else 0

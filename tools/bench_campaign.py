"""`hil bench campaign`: missions per hour of the local campaign engine with 1 and with 2 workers, in one run.

The engine of ``hil sweep`` (``tools.campaign``, one ``hil run`` subprocess per mission) flies ci_smoke seeds
1..2 with ``--jobs 1``, then seeds 1..4 with ``--jobs 2``, into a temporary directory. ``missions_per_hour`` is
missions over the campaign's wall time (process start-up, world build and the whole flight included);
``parallel_efficiency`` = rate(2) / (2 · rate(1)) (goal ≥ 0.9 on a machine with two free cores);
``sim_efficiency`` is the same ratio on simulated seconds per wall second, which does not depend on how long the
seeds' missions happen to be. ``load_avg`` (the 1-minute load before each campaign) and ``cpus`` say how free the
machine was. ``quick`` flies 1 and 2 missions of ci_smoke cut to 20 s of sim time.

Then the campaign engine's second task type (``tools.campaign.run_tasks``): one fixed block of link-level trials,
``misid-diameter``'s U_b = 4 at a 1 km diameter (relative noise, RMa, seed 0; ``tools.linklevel``), 200 trials in
chunks of 20 (``quick``: 40), with 1 local worker (in this process, after one warm-up trial) and with 2 (worker
processes, their start-up included). ``linklevel.trials_per_s_per_core`` = trials / wall / workers for each, and
``linklevel.parallel_efficiency`` = rate(2) / (2 · rate(1)); both blocks must give the same trials.
"""

from __future__ import annotations

import contextlib
import json
import os
import tempfile
import time
from pathlib import Path


def _campaign(scenario: str, jobs: int, n: int, out: Path) -> dict:
    from tools import campaign

    load = os.getloadavg()[0] if hasattr(os, "getloadavg") else None
    t0 = time.perf_counter()
    summaries, failed = campaign.run(scenario, list(range(1, n + 1)), out, engine="local", jobs=jobs, retries=0,
                                     report=lambda line: None)
    wall = time.perf_counter() - t0
    if failed:
        raise RuntimeError(f"bench campaign: seeds {sorted(failed)} failed: {next(iter(failed.values()))['error']}")
    sim = sum(s["sim_time_s"] for s in summaries.values())
    return {"jobs": jobs, "missions": n, "wall_s": round(wall, 2), "missions_per_hour": round(n / wall * 3600, 1),
            "sim_per_wall": round(sim / wall, 2), "load_avg": None if load is None else round(load, 2)}


#: The link-level block: misid-diameter's U_b = 4 at 1 km (issue #15's Done-when), trials and chunk size.
LINK_POINT = {"diameter_m": 1000.0}
LINK_TRIALS, LINK_TRIALS_QUICK, LINK_CHUNK = 200, 40, 20


def _trial_block(jobs: int, trials: int) -> tuple[dict, list]:
    from threadpoolctl import threadpool_limits

    from tools import campaign
    from tools.linklevel import LinkConfig, chunks_of, run_chunk

    cfg = LinkConfig("diameter", 4, noise="relative")
    chunks = chunks_of(cfg, [LINK_POINT], trials, LINK_CHUNK)
    rows: dict[int, list] = {}
    load = os.getloadavg()[0] if hasattr(os, "getloadavg") else None
    t0 = time.perf_counter()
    with threadpool_limits(1) if jobs == 1 else contextlib.nullcontext():  # one core's worth, as each worker
        campaign.run_tasks(run_chunk, chunks, lambda c, r: rows.__setitem__(c.first, r), engine="local", jobs=jobs,
                           retries=0, log=lambda line: None)
    wall = time.perf_counter() - t0
    flat = [t for k in sorted(rows) for t in rows[k]]
    misid = sum(1 for t in flat for said, truth in t["labels"] if said != truth)
    n_meas = sum(len(t["labels"]) for t in flat)
    return {"jobs": jobs, "trials": trials, "wall_s": round(wall, 3),  # ms: a quick block lasts ~0.2 s
            "trials_per_s_per_core": round(trials / wall / jobs, 2), "p_misid": misid / n_meas if n_meas else None,
            "load_avg": None if load is None else round(load, 2)}, flat


def link_level(quick: bool = False) -> dict:
    """Link-level trials per second per core with 1 and 2 local workers (see the module docstring)."""
    from tools.linklevel import LinkConfig, run_trial

    trials = LINK_TRIALS_QUICK if quick else LINK_TRIALS
    run_trial(LinkConfig("diameter", 4, noise="relative"), LINK_POINT, 0, 0)  # imports and caches, untimed
    one, a = _trial_block(1, trials)
    two, b = _trial_block(2, trials)
    if json.dumps(a) != json.dumps(b):  # (NaN M[n0] of a trial that acquired nothing: not equal to itself)
        raise RuntimeError("bench campaign: 1 and 2 workers gave different link-level trials")
    return {"point": "misid-diameter U_b = 4, 1 km, relative noise", "workers_1": one, "workers_2": two,
            "trials_per_s_per_core": one["trials_per_s_per_core"],
            "parallel_efficiency": round(two["trials_per_s_per_core"] / one["trials_per_s_per_core"], 3)}


def run(quick: bool = False) -> dict:
    n1 = 1 if quick else 2
    with tempfile.TemporaryDirectory(prefix="lawnhil-bench-campaign-") as tmp:
        scenario = "ci_smoke"
        if quick:
            scenario = str(Path(tmp) / "ci_smoke_20s.toml")
            Path(scenario).write_text('extends = "ci_smoke"\nname = "ci_smoke_20s"\ntime_limit_s = 20.0\n')
        one = _campaign(scenario, 1, n1, Path(tmp) / "jobs1")
        two = _campaign(scenario, 2, 2 * n1, Path(tmp) / "jobs2")
    link = link_level(quick)
    return {
        "scenario": "ci_smoke" + (" (20 s)" if quick else ""),
        "quick": quick,
        "cpus": os.cpu_count(),
        "workers_1": one,
        "workers_2": two,
        "missions_per_hour": two["missions_per_hour"],
        "parallel_efficiency": round(two["missions_per_hour"] / (2 * one["missions_per_hour"]), 3),
        "sim_efficiency": round(two["sim_per_wall"] / (2 * one["sim_per_wall"]), 3),
        "trials_per_s_per_core": link["trials_per_s_per_core"],
        "trials_parallel_efficiency": link["parallel_efficiency"],
        "linklevel": link,
    }

"""`hil bench campaign`: missions per hour of the local campaign engine with 1 and with 2 workers, in one run.

The engine of ``hil sweep`` (``tools.campaign``, one ``hil run`` subprocess per mission) flies ci_smoke seeds
1..2 with ``--jobs 1``, then seeds 1..4 with ``--jobs 2``, into a temporary directory. ``missions_per_hour`` is
missions over the campaign's wall time (process start-up, world build and the whole flight included);
``parallel_efficiency`` = rate(2) / (2 · rate(1)) (goal ≥ 0.9 on a machine with two free cores);
``sim_efficiency`` is the same ratio on simulated seconds per wall second, which does not depend on how long the
seeds' missions happen to be. ``load_avg`` (the 1-minute load before each campaign) and ``cpus`` say how free the
machine was. ``quick`` flies 1 and 2 missions of ci_smoke cut to 20 s of sim time.
"""

from __future__ import annotations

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


def run(quick: bool = False) -> dict:
    n1 = 1 if quick else 2
    with tempfile.TemporaryDirectory(prefix="lawnhil-bench-campaign-") as tmp:
        scenario = "ci_smoke"
        if quick:
            scenario = str(Path(tmp) / "ci_smoke_20s.toml")
            Path(scenario).write_text('extends = "ci_smoke"\nname = "ci_smoke_20s"\ntime_limit_s = 20.0\n')
        one = _campaign(scenario, 1, n1, Path(tmp) / "jobs1")
        two = _campaign(scenario, 2, 2 * n1, Path(tmp) / "jobs2")
    return {
        "scenario": "ci_smoke" + (" (20 s)" if quick else ""),
        "quick": quick,
        "cpus": os.cpu_count(),
        "workers_1": one,
        "workers_2": two,
        "missions_per_hour": two["missions_per_hour"],
        "parallel_efficiency": round(two["missions_per_hour"] / (2 * one["missions_per_hour"]), 3),
        "sim_efficiency": round(two["sim_per_wall"] / (2 * one["sim_per_wall"]), 3),
    }

"""`hil bench mission`: real-time factor of a whole helifly_6ue mission in lockstep (the harness's main job).

The paper's field mission (``helifly_6ue``: six UEs, two subbands, 1 s captures) flown end to end exactly as
``hil run`` flies it — SITL, RF emulator and virtual Pluto, the onboard stack in-process, world.mcap and
flight.mcap (I/Q included) written to a temporary directory. ``realtime_factor`` = simulated mission seconds per
wall second; ``cpu_realtime_factor`` = simulated seconds per CPU second of this process (steadier on a shared
machine); both exclude the one-off module imports (``import_s``) and include building the world. ``quick``
stops the mission after 60 s of sim time (take-off and the start of the scan).
"""

from __future__ import annotations

import dataclasses
import tempfile
import time
from pathlib import Path


def run(quick: bool = False) -> dict:
    from tools import runner
    from tools import scenario as scenario_mod

    # Import the whole stack before the clocks start: the figure is the mission's, not the interpreter's one-off
    # ~2 s of module imports (scipy.signal alone ~1.3 s), which would otherwise weigh 15 % of a full mission and
    # 40 % of a --quick one.  ``import_s`` reports that cost.
    t_imp = time.perf_counter()
    import onboard.flight  # noqa: F401
    import rf_emulator.pluto  # noqa: F401
    import rf_emulator.scene  # noqa: F401
    import sitl.vehicle  # noqa: F401
    import_s = time.perf_counter() - t_imp
    sc = scenario_mod.load("helifly_6ue")
    if quick:
        sc = dataclasses.replace(sc, time_limit_s=60.0)
    with tempfile.TemporaryDirectory(prefix="lawnhil-bench-") as tmp:
        cpu0 = time.process_time()
        res = runner.run(sc, Path(tmp) / "run", progress=False)
        cpu = time.process_time() - cpu0
    s = res.summary
    return {
        "scenario": s["scenario"],
        "seed": s["seed"],
        "quick": quick,
        "completed": s["completed"],
        "mission_time_s": s["mission_time_s"],
        "sim_time_s": s["sim_time_s"],
        "wall_time_s": round(s["wall_time_s"], 3),
        "realtime_factor": round(s["realtime_factor"], 2),
        "cpu_realtime_factor": round(s["sim_time_s"] / cpu, 2) if cpu > 0 else None,
        "import_s": round(import_s, 3),
        "n_found": s["n_found"],
        "mean_error_m": s["mean_error_m"],
    }

"""`hil bench ratio`: what the whole mission costs against its flight model alone (issue #18).

Runs ``hil bench sitl`` (the flight simulation alone: built-in autopilot + JSBSim, no RF, no onboard) and
``hil bench mission`` (the whole ``helifly_6ue`` mission in lockstep) back to back in this one process, and states
their ratio rather than two absolutes, so that the figure means the same on a fast and a slow machine:

- ``ratio`` = mission real-time factor / sitl real-time factor (wall clock; goal ≥ 0.5);
- ``cpu_ratio`` = the same with CPU-time real-time factors (steadier on a shared machine).

``quick`` runs both benchmarks' short versions.
"""

from __future__ import annotations


def run(quick: bool = False) -> dict:
    from tools import bench_mission, bench_sitl

    sitl = bench_sitl.run(quick=quick)
    mission = bench_mission.run(quick=quick)

    def ratio(key: str) -> float | None:
        a, b = mission.get(key), sitl.get(key)
        return round(a / b, 3) if a and b else None

    return {"ratio": ratio("realtime_factor"), "cpu_ratio": ratio("cpu_realtime_factor"),
            "sitl_realtime_factor": sitl["realtime_factor"], "sitl_cpu_realtime_factor": sitl["cpu_realtime_factor"],
            "mission_realtime_factor": mission["realtime_factor"],
            "mission_cpu_realtime_factor": mission["cpu_realtime_factor"], "quick": quick}

"""`hil bench dsp`: real-time factor of the onboard SRS chain (``onboard.dsp.SrsReceiver``).

A continuous two-antenna 3.84 MS/s stream carrying 6 UEs in 2 subbands (three cyclic shifts each, k0 of different
parity) with SRS in every slot is synthesised first (not timed), then fed to the receiver in rx()-sized buffers.
``realtime_factor`` is stream seconds processed per wall-clock second on one core; every SRS occasion is
processed (the paper's field system managed one measurement per second).

The mission case is timed too: the lockstep mission (``helifly_6ue``) hands the receiver one 38400-sample (10 ms)
two-antenna capture every second of sim time, so every capture follows a gap and every lane starts in acquisition.
``capture_ms`` is the wall time per such capture (``capture_cpu_ms`` its CPU time: steadier on a shared machine)
and ``mission_realtime_factor`` the sim seconds per wall second of the receiver alone (1 s per capture), for the
6 UEs at a field-like SNR (15–35 dB per UE; the helifly mission measures 25–45 dB per subband), arriving anywhere
in the slot but within ±2 samples of each other (timing advance aligns them at the gNB), with a receiver offset
of 6 ppm at 866 MHz.
"""

from __future__ import annotations

import contextlib
import json
import os
import sys
import time

import numpy as np

from onboard.dsp.receiver import SrsReceiver, UeSrs
from tools.synthetic_scene import SceneUe, build_scene, six_ue_configs

SAMPLE_RATE = 3.84e6
N_RB_GRID = 10


def _scene(n_slots: int, seed: int = 2026):
    cfgs = six_ue_configs()
    rng = np.random.default_rng(seed)
    ues = [
        SceneUe(ue_id, cfg, snr_db=12.0, delay=417.3 + 1.1 * i, cfo_hz=float(rng.uniform(-300, 300)))
        for i, (ue_id, cfg) in enumerate(cfgs)
    ]
    scene = build_scene(ues, n_slots, rng, sample_rate=SAMPLE_RATE, n_rb_grid=N_RB_GRID, rx_cfo_hz=6500.0,
                        quantise=True)  # fmt: skip
    return cfgs, scene


def _time_receiver(cfgs, scene, buffer_samples: int, repeats: int) -> dict:
    buffers = scene.buffers(buffer_samples)
    best_wall = best_cpu = float("inf")
    stats: dict = {}
    for _ in range(repeats):
        rx = SrsReceiver([UeSrs(u, c) for u, c in cfgs], SAMPLE_RATE, N_RB_GRID)
        wall0, cpu0 = time.perf_counter(), time.process_time()
        n_meas = 0
        for bufs, i0 in buffers:
            n_meas += len(rx.process(bufs, i0 / SAMPLE_RATE))
        best_wall = min(best_wall, time.perf_counter() - wall0)
        best_cpu = min(best_cpu, time.process_time() - cpu0)
        stats = dict(rx.stats, measurements=n_meas)
    stream_s = scene.samples.shape[1] / SAMPLE_RATE
    occasions = stats["occasions"]
    return {
        "realtime_factor": round(stream_s / best_wall, 2),
        "cpu_realtime_factor": round(stream_s / best_cpu, 2),
        "buffer_samples": buffer_samples,
        "stream_s": round(stream_s, 3),
        "measurements": stats["measurements"],
        "measurements_per_stream_s": round(stats["measurements"] / stream_s, 1),
        "occasions_detected": round(stats["detections"] / occasions, 4) if occasions else 0.0,
        "acquisitions": stats["acquisitions"],
        "losses": stats["losses"],
    }


MISSION_CAPTURE = 38400
MISSION_INTERVAL_S = 1.0


def _mission_captures(n_captures: int, seed: int = 2027) -> tuple[list, list[list[np.ndarray]]]:
    """``n_captures`` independent 10 ms two-antenna captures of the 6-UE layout (each its own draw of arrival
    times, SNRs and phases, as captures 1 s apart are)."""
    cfgs = six_ue_configs()
    rng = np.random.default_rng(seed)
    slot = 1920
    slots = MISSION_CAPTURE // slot + 2
    captures = []
    for _ in range(n_captures):
        arrival = float(rng.uniform(0.0, 40.0))  # the UEs' common offset from the gNB's slot grid
        ues = [SceneUe(ue_id, cfg, snr_db=float(rng.uniform(15.0, 35.0)), delay=arrival + float(rng.uniform(-2, 2)),
                       cfo_hz=float(rng.uniform(-300, 300))) for ue_id, cfg in cfgs]  # fmt: skip
        scene = build_scene(ues, slots, rng.spawn(1)[0], sample_rate=SAMPLE_RATE, n_rb_grid=N_RB_GRID,
                            rx_cfo_hz=5200.0, quantise=True)  # fmt: skip
        first = slot + int(rng.integers(0, slot))  # the capture starts anywhere in a slot, SRS before and after
        captures.append([a for a in scene.samples[:, first : first + MISSION_CAPTURE]])
    return cfgs, captures


def _time_mission(cfgs, captures, repeats: int) -> dict:
    best_wall = best_cpu = float("inf")
    n_meas = 0
    stats: dict = {}
    for _ in range(repeats):
        rx = SrsReceiver([UeSrs(u, c) for u, c in cfgs], SAMPLE_RATE, N_RB_GRID)
        wall = cpu = 0.0
        n_meas = 0
        for k, bufs in enumerate(captures):
            wall0, cpu0 = time.perf_counter(), time.process_time()
            n_meas += len(rx.process(bufs, k * MISSION_INTERVAL_S))
            wall += time.perf_counter() - wall0
            cpu += time.process_time() - cpu0
        best_wall, best_cpu = min(best_wall, wall), min(best_cpu, cpu)
        stats = rx.stats
    n = len(captures)
    return {
        "capture_ms": round(1e3 * best_wall / n, 3),
        "capture_cpu_ms": round(1e3 * best_cpu / n, 3),
        "mission_realtime_factor": round(n * MISSION_INTERVAL_S / best_wall, 1),
        "mission_cpu_realtime_factor": round(n * MISSION_INTERVAL_S / best_cpu, 1),
        "mission_captures": n,
        "mission_measurements_per_capture": round(n_meas / n, 1),
        "mission_acquisitions_per_capture": round(stats["acquisitions"] / n, 2),
    }


CONTINUOUS_BUFFER = 38400  # the missions' rx() buffer (radio.buffer_size of helifly_6ue): 10 ms at 3.84 MS/s


@contextlib.contextmanager
def _one_core():
    """Pin this process to one CPU (Linux) and limit the BLAS/OpenMP pools to one thread while inside; yields what
    was done. The previous affinity is restored on leaving."""
    from threadpoolctl import threadpool_limits

    before = os.sched_getaffinity(0) if hasattr(os, "sched_setaffinity") else None
    cpu = max(before) if before else None
    try:
        if before:
            os.sched_setaffinity(0, {cpu})
        with threadpool_limits(limits=1):
            yield {"cpu": cpu, "threads": 1}
    finally:
        if before:
            os.sched_setaffinity(0, before)


def run_continuous(quick: bool = False) -> dict:
    """``hil bench dsp --continuous``: the receiver on a continuous two-antenna 3.84 MS/s stream (6 UEs in two
    subbands, SRS in every slot: 2000 occasions per second per subband) in the missions' 38400-sample rx() buffers,
    on one core (the process pinned to one CPU, BLAS/OpenMP pools at one thread). ``realtime_factor`` = stream
    seconds per wall second, ``cpu_realtime_factor`` per CPU second (steadier on a shared machine); best of 3
    (1 with ``quick``) over 2 s of stream (0.2 s with ``quick``). Goal (issue #18): ≥ 20×.
    """
    cfgs, scene = _scene(400 if quick else 4000)
    with _one_core() as core:
        out = _time_receiver(cfgs, scene, CONTINUOUS_BUFFER, 1 if quick else 3)
    return {**out, "continuous": True, "antennas": 2, "sample_rate": SAMPLE_RATE, "ues": len(cfgs), "subbands": 2,
            "srs_period_slots": 1, "one_core": core, "quick": quick}


def run(quick: bool = False, continuous: bool = False) -> dict:
    """Benchmark the chain; returns a dict whose ``realtime_factor`` is for 65536-sample buffers (continuous
    stream) and whose ``capture_ms`` / ``mission_realtime_factor`` are for the mission's discontinuous captures.
    ``continuous``: :func:`run_continuous` instead.

    The machine may be shared: the best of a few repeats is reported (wall and CPU time).
    """
    if continuous:
        return run_continuous(quick)
    n_slots = 400 if quick else 4000
    repeats = 1 if quick else 3
    cfgs, scene = _scene(n_slots)
    main = _time_receiver(cfgs, scene, 65536, repeats)
    result = {
        **main,
        "antennas": 2,
        "sample_rate": SAMPLE_RATE,
        "ues": len(cfgs),
        "subbands": 2,
        "srs_period_slots": 1,
    }
    if not quick:
        big = _time_receiver(cfgs, scene, 262144, repeats)
        result["realtime_factor_262144"] = big["realtime_factor"]
    mission_cfgs, captures = _mission_captures(8 if quick else 40)
    result.update(_time_mission(mission_cfgs, captures, repeats))
    return result


def main(argv: list[str] | None = None) -> int:
    argv = list(sys.argv[1:] if argv is None else argv)
    print(json.dumps(run(quick="--quick" in argv, continuous="--continuous" in argv)))
    return 0


if __name__ == "__main__":
    raise SystemExit(main())

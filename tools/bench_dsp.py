"""`hil bench dsp`: real-time factor of the onboard SRS chain (``onboard.dsp.SrsReceiver``).

A continuous two-antenna 3.84 MS/s stream carrying 6 UEs in 2 subbands (three cyclic shifts each, k0 of different
parity) with SRS in every slot is synthesised first (not timed), then fed to the receiver in rx()-sized buffers.
``realtime_factor`` is stream seconds processed per wall-clock second on one core; every SRS occasion is
processed (the paper's field system managed one measurement per second).
"""

from __future__ import annotations

import json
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


def run(quick: bool = False) -> dict:
    """Benchmark the chain; returns a dict whose ``realtime_factor`` is for 65536-sample buffers.

    The machine may be shared: the best of a few repeats is reported (wall and CPU time).
    """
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
    return result


def main(argv: list[str] | None = None) -> int:
    argv = list(sys.argv[1:] if argv is None else argv)
    print(json.dumps(run(quick="--quick" in argv)))
    return 0


if __name__ == "__main__":
    raise SystemExit(main())

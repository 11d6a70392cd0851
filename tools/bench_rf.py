"""`hil bench rf`: seconds of two-antenna stream the RF emulator synthesises per wall-clock second, on one core.

The scene is the paper's field layout (§V): six UEs in two 4-RB subbands (three cyclic shifts each), UMa with
multipath and shadowing on, a UAV flying at 5 m/s at 25 m; two antennas at 3.84 MS/s. It is captured
continuously through ``VirtualPluto.rx()`` (AD9361 model, 12-bit output) in 38400-sample buffers (onboard's
default, 10 ms), as a real-time rehearsal streams it.

Figures (stream seconds per wall second; > 1 is faster than real time):

``realtime_factor``
    through the virtual Pluto, SRS only (target ≥ 10);
``realtime_factor_traffic``
    the same with PUSCH-like traffic on every UE's other symbols (target ≥ 2);
``scene_realtime_factor``, ``scene_realtime_factor_traffic``
    ``RfScene.synthesise`` alone (the Pluto's receive model excluded);
``realtime_factor_1s``
    through the virtual Pluto with one-second buffers (the per-buffer overhead amortised), SRS only;
``capture_ms_discontinuous``, ``capture_link_ms_discontinuous``
    wall milliseconds per 38400-sample capture taken every second (the lockstep mission's pattern: nothing is
    shared with the previous capture), without and with the ``link_report`` the harness logs per capture;
``cpu_*``
    the same from process CPU time (less sensitive to other load on the machine).

The benchmark runs with the BLAS and OpenMP thread pools limited to one thread (threadpoolctl), so that it
measures one core: with the default pools OpenBLAS's idle threads spin, and the one-second figure spent about
twice its wall time in CPU time without running faster. Each figure is timed after one warm-up call, so the
compilation of the scene's numba kernels (``rf_emulator._kernels``: a few seconds on the first run of a fresh
checkout, then loaded from numba's cache) is not in it. The machine is shared with other jobs: expect ±30 %
between runs (December 2026, 2 shared cores at load 1–4: ``realtime_factor`` 10.7–16.3 and
``realtime_factor_traffic`` 2.8–4.6, against 5.1–7.3 and 2.4–3.6 before the kernels).
"""

from __future__ import annotations

import time

import numpy as np
from threadpoolctl import threadpool_limits

from onboard.nr import SrsConfig
from rf_emulator.pluto import StandaloneTimeline, VirtualPluto
from rf_emulator.scene import Environment, RfScene, UavPose
from rf_emulator.ue import Traffic, Ue

FS = 3_840_000
FC = 2_400_000_000
BUFFER = 38_400  # onboard's default rx_buffer_size (10 ms)


def build_scene(traffic: bool, seed: int = 7) -> RfScene:
    """The 6-UE, 2-subband scene of the benchmark."""
    rng = np.random.default_rng(seed)
    ues = []
    for b, (n_rrc, comb) in enumerate(((0, 0), (1, 1))):
        for j, n_cs in enumerate((0, 3, 6)):
            cfg = SrsConfig(c_srs=1, b_srs=1, n_rrc=n_rrc, n_shift=1, k_tc_bar=comb, n_cs=n_cs, n_id=10 + b)
            pos = [rng.uniform(-60, 60), rng.uniform(-40, 40), 1.5]
            ues.append(Ue.random(f"ue{3 * b + j + 1}", cfg, pos, rng, in_car=(j == 2),
                                 traffic=Traffic() if traffic else None))  # fmt: skip
    env = Environment(model="UMa", multipath=True, shadowing=True)
    return RfScene(ues, [500.0, 200.0, 25.0], env, carrier_hz=FC, rng=rng.spawn(1)[0])


def _pose(t: float) -> UavPose:
    return UavPose(position_enu=[-50.0 + 5.0 * t, 0.0, 25.0], velocity_enu=[5.0, 0.0, 0.0], yaw=np.pi / 2)


def _time(fn, n_calls: int) -> tuple[float, float]:
    fn()  # warm-up (caches, first allocations)
    w0, c0 = time.perf_counter(), time.process_time()
    for _ in range(n_calls):
        fn()
    return time.perf_counter() - w0, time.process_time() - c0


def run(quick: bool = False) -> dict:
    """Run the benchmark (on one thread); returns the figures described in the module docstring."""
    with threadpool_limits(limits=1):
        return _run(quick)


def _run(quick: bool) -> dict:
    stream_s = 0.5 if quick else 3.0
    n_calls = max(1, int(round(stream_s * FS / BUFFER)))
    streamed = n_calls * BUFFER / FS
    out: dict = {"stream_s": round(streamed, 3), "buffer": BUFFER, "sample_rate": FS, "ues": 6, "subbands": 2}
    for traffic in (False, True):
        tag = "_traffic" if traffic else ""
        scene = build_scene(traffic)
        sdr = VirtualPluto(scene, StandaloneTimeline(interval_s=0.0, pose=_pose), rng=np.random.default_rng(1),
                           rx_lo=FC, rx_buffer_size=BUFFER, rx_rf_bandwidth=FS)  # fmt: skip
        wall, cpu = _time(sdr.rx, n_calls)
        out[f"realtime_factor{tag}"] = round(streamed / wall, 2)
        out[f"cpu_realtime_factor{tag}"] = round(streamed / cpu, 2)
        clock = {"t": 0.0}

        def synth(scene=scene, clock=clock):
            scene.synthesise(clock["t"], BUFFER, FS, FC, _pose, reuse_buffer=True)
            clock["t"] += BUFFER / FS

        wall, cpu = _time(synth, n_calls)
        out[f"scene_realtime_factor{tag}"] = round(streamed / wall, 2)
        out[f"cpu_scene_realtime_factor{tag}"] = round(streamed / cpu, 2)
    scene = build_scene(False)
    timeline = StandaloneTimeline(interval_s=1.0, pose=_pose)
    sdr = VirtualPluto(scene, timeline, rng=np.random.default_rng(1), rx_lo=FC, rx_buffer_size=BUFFER,
                       rx_rf_bandwidth=FS)  # fmt: skip

    def with_link(sdr=sdr, scene=scene, timeline=timeline):
        sdr.rx()
        t = sdr.last_capture_start_s
        scene.link_report(t, _pose(t))

    n_disc = 10 if quick else 40
    for tag, fn in (("", sdr.rx), ("_link", with_link)):
        wall, cpu = _time(fn, n_disc)
        out[f"capture{tag}_ms_discontinuous"] = round(wall / n_disc * 1e3, 2)
        out[f"cpu_capture{tag}_ms_discontinuous"] = round(cpu / n_disc * 1e3, 2)
    if not quick:
        scene = build_scene(False)
        sdr = VirtualPluto(scene, StandaloneTimeline(interval_s=0.0, pose=_pose), rng=np.random.default_rng(1),
                           rx_lo=FC, rx_buffer_size=FS, rx_rf_bandwidth=FS)  # fmt: skip
        wall, cpu = _time(sdr.rx, 2)
        out["realtime_factor_1s"] = round(2.0 / wall, 2)
        out["cpu_realtime_factor_1s"] = round(2.0 / cpu, 2)
    return out


def main(argv: list[str] | None = None) -> int:
    import json

    print(json.dumps(run(quick="--quick" in (argv or []))))
    return 0


if __name__ == "__main__":
    raise SystemExit(main())

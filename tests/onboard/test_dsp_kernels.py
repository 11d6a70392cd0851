"""The compiled window batch (onboard/dsp/_kernels.py) against the NumPy formulation it replaced (issue #18).

Every measurement (UE, cyclic shift, window, ε̂, γ̂, M[n0], SNR), every sync event and every counter of the
receiver must be the same on the same captures, to float rounding: the continuous stream of ``hil bench dsp
--continuous`` (tracking batches), the mission's discontinuous captures (acquisition with its CFO hypotheses and
fine-sync re-identification) and the component-SNR gate.
"""

from __future__ import annotations

import math

import numpy as np
import pytest

from onboard.dsp.identify import matching_pursuit
from onboard.dsp.receiver import SrsReceiver, UeSrs
from tests.onboard.dsp_reference import ReferenceReceiver, matching_pursuit_ref
from tools import bench_dsp
from tools.synthetic_scene import SceneUe, build_scene, six_ue_configs

FS = bench_dsp.SAMPLE_RATE
REL = 1e-9


def _close(a: float, b: float, scale: float = 1.0) -> bool:
    if a == b:  # also ±inf
        return True
    return math.isfinite(a) and math.isfinite(b) and abs(a - b) <= REL * max(abs(a), abs(b), scale)


@pytest.mark.parametrize("oversample", [1, 2])
def test_matching_pursuit_equals_the_numpy_formulation(oversample):
    rng = np.random.default_rng(5)
    m, big_l = 24, 64
    rows = []
    for _ in range(300):  # 0..4 tones of random power and frequency in noise of random level, as de-spread rows
        n = rng.integers(0, 5)
        f = rng.uniform(0, 1, n)
        a = 10 ** rng.uniform(-1, 2, n) * np.exp(2j * np.pi * rng.uniform(0, 1, n))
        x = (a[:, None] * np.exp(2j * np.pi * np.outer(f, np.arange(m)))).sum(axis=0)
        rows.append(x + 10 ** rng.uniform(-2, 0.5) * (rng.normal(size=m) + 1j * rng.normal(size=m)))
    c = np.array(rows)
    before = c.copy()
    got = matching_pursuit(c, big_l, 5, oversample)
    want = matching_pursuit_ref(c, big_l, 5, oversample)
    assert np.array_equal(c, before), "the input must not be overwritten"
    np.testing.assert_array_equal(got.count, want.count)
    np.testing.assert_array_equal(got.freq, want.freq)  # the same grid points (NaN beyond the model order)
    np.testing.assert_allclose(got.amp, want.amp, rtol=REL, atol=1e-12)
    np.testing.assert_allclose(got.bic, want.bic, rtol=REL, atol=1e-8)  # BIC values crossing 0
    # the residual left after strong components is a difference of large energies: compare it at their scale
    e0 = np.sum(np.abs(before) ** 2, axis=1)
    assert np.all(np.abs(got.noise - want.noise) <= REL * want.noise + 1e-14 * e0)
    assert 0 < np.mean(got.count == 0) < 0.5 and got.count.max() >= 3  # the BIC both rejected and kept


def _compare(captures, cfgs, **kwargs) -> int:
    """Run both receivers on ``captures`` [(buffers, capture_time)]; assert equal outputs; return the count."""
    ues = [UeSrs(u, c) for u, c in cfgs]
    new, ref = SrsReceiver(ues, FS, bench_dsp.N_RB_GRID, **kwargs), ReferenceReceiver(ues, FS, bench_dsp.N_RB_GRID,
                                                                                       **kwargs)  # fmt: skip
    total = 0
    for bufs, t in captures:
        got, want = new.process(bufs, t), ref.process(bufs, t)
        assert [(m.sample_index, m.antenna, m.subband, m.ue_id, m.eta) for m in got] == [
            (m.sample_index, m.antenna, m.subband, m.ue_id, m.eta) for m in want], f"capture at {t} s"  # fmt: skip
        for m, w in zip(got, want):
            assert m.capture_time == w.capture_time
            assert _close(m.gamma_db, w.gamma_db) and _close(m.snr_db, w.snr_db), (m, w)
            assert _close(m.metric, w.metric) and _close(m.epsilon, w.epsilon), (m, w)
        total += len(got)
        ev_new, ev_ref = new.pop_events(), ref.pop_events()
        assert [(e.kind, e.antenna, e.subband, e.sample_index) for e in ev_new] == [
            (e.kind, e.antenna, e.subband, e.sample_index) for e in ev_ref]  # fmt: skip
        for e, w in zip(ev_new, ev_ref):
            for f in ("metric", "snr_db", "cfo_hz"):
                a, b = getattr(e, f), getattr(w, f)
                assert (math.isnan(a) and math.isnan(b)) or _close(a, b, scale=1e-3), (e, w)
    assert new.stats == ref.stats
    return total


def test_continuous_stream_measurements_equal_the_numpy_formulation():
    cfgs = six_ue_configs()
    rng = np.random.default_rng(31)
    ues = [SceneUe(u, c, snr_db=float(rng.uniform(0, 25)), delay=417.3 + 1.1 * i, cfo_hz=float(rng.uniform(-300, 300)))
           for i, (u, c) in enumerate(cfgs)]  # fmt: skip
    scene = build_scene(ues, 240, rng, sample_rate=FS, n_rb_grid=bench_dsp.N_RB_GRID, rx_cfo_hz=6500.0,
                        quantise=True)  # fmt: skip
    caps = [(bufs, i0 / FS) for bufs, i0 in scene.buffers(38400)]
    assert _compare(caps, cfgs) > 2500  # of 2880 UE occasions at two antennas


def test_mission_captures_measurements_equal_the_numpy_formulation():
    cfgs, captures = bench_dsp._mission_captures(8)
    caps = [(c, float(k)) for k, c in enumerate(captures)]
    assert _compare(caps, cfgs) > 1000
    assert _compare(caps, cfgs, component_snr_db=28.0) > 300  # the gate drops some, keeps others


def test_receiver_warms_every_kernel_up_when_made():
    """A fresh checkout compiles the kernels (~7 s): when the receiver is made, not at the first buffer."""
    from onboard.dsp import _kernels

    SrsReceiver([UeSrs(u, c) for u, c in six_ue_configs()], FS, bench_dsp.N_RB_GRID)
    names = ("rotations", "gather_rows", "mask_bins", "half_correlation_rows", "lane_residual", "ident_rows",
             "despread_rows", "identify_rows", "select_measurements")  # what the receiver calls  # fmt: skip
    assert [n for n in names if not getattr(_kernels, n).signatures] == []

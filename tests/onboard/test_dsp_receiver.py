"""SrsReceiver on scenes synthesised with onboard.nr (the Proof list of the signal-chain issue).

Scenes: AWGN, receiver CFO, fractional delays, up to 8 UEs per subband, two subbands with k0 of different parity,
OFDM traffic on the other symbols of the slot.
"""

from __future__ import annotations

from collections import Counter, defaultdict

import numpy as np
import pytest

from onboard.dsp.receiver import Measurement, SrsReceiver, UeSrs
from onboard.nr import SrsConfig
from tools.synthetic_scene import SceneUe, build_scene, six_ue_configs

FS = 3.84e6
SLOT = 1920
LO = dict(c_srs=1, b_srs=1, n_rrc=0, n_shift=1, n_id=3)  # subband 0: RBs 1-4, even k0 = 12
HI = dict(c_srs=1, b_srs=1, n_rrc=1, n_shift=1, k_tc_bar=1, n_id=7)  # subband 1: RBs 5-8, odd k0 = 61


def run(scene, ues, buffer=40_000, gap_every=None, **kwargs):
    """Feed the scene as rx() buffers; returns the receiver and [(absolute window index, Measurement)]."""
    rx = SrsReceiver([UeSrs(u.ue_id, u.srs) for u in ues], FS, scene.n_rb_grid, **kwargs)
    found = []
    for k, (bufs, i0) in enumerate(scene.buffers(buffer)):
        t = i0 / FS + (10.0 * k if gap_every else 0.0)  # gap_every: every buffer is its own capture
        for m in rx.process(bufs, t):
            found.append((i0 + m.sample_index, m))
    return rx, found


def complete_occasions(scene, ue_id, buffer=None):
    """True arrivals of the UE's occasions whose whole SRS symbol lies inside the stream (or one buffer)."""
    slots, arrivals = scene.arrivals[ue_id]
    n = scene.samples.shape[1]
    ok = (arrivals - 9 >= 0) & (arrivals + 128 <= n)
    if buffer is not None:
        ok &= np.floor((arrivals - 9) / buffer) == np.floor((arrivals + 128) / buffer)
    return arrivals[ok]


def match(found, ue_id, antenna, arrivals, tol=1.0):
    """For each true arrival, the measurement of that UE whose window + ε lands within ``tol`` samples."""
    got = {}
    for idx, m in found:
        if m.ue_id == ue_id and m.antenna == antenna:
            got[round(idx + m.epsilon)] = m
    hits = []
    for t in arrivals:
        m = next((got[k] for k in (round(t) - 1, round(t), round(t) + 1) if k in got), None)
        hits.append(m if m is not None and abs(idx_of(found, m) + m.epsilon - t) <= tol else None)
    return hits


def idx_of(found, m):
    for idx, mm in found:
        if mm is m:
            return idx
    raise KeyError


def test_detection_at_10db_with_threshold_06():
    ues = [
        SceneUe("a", SrsConfig(**LO, n_cs=2), snr_db=10, delay=733.41, cfo_hz=150),
        SceneUe("b", SrsConfig(**HI, n_cs=5), snr_db=10, delay=729.08, cfo_hz=-90),
    ]
    scene = build_scene(ues, 400, np.random.default_rng(11), rx_cfo_hz=8000.0)
    rx, found = run(scene, ues, m_th=0.6)
    for ue in ues:
        arrivals = complete_occasions(scene, ue.ue_id)
        for a in (0, 1):
            hits = match(found, ue.ue_id, a, arrivals)
            rate = np.mean([h is not None for h in hits])
            assert rate >= 0.99, f"{ue.ue_id} antenna {a}: detected {rate:.3f}"
            assert all(h.eta == ue.srs.n_cs for h in hits if h is not None)
    assert rx.stats["losses"] == 0 and rx.stats["rejections"] == 0
    # no measurement that is not one of the UEs' occasions
    assert len(found) <= sum(2 * len(complete_occasions(scene, u.ue_id)) for u in ues)
    assert abs(rx.cfo_hz(0, 0) - 8000) < 500 and abs(rx.cfo_hz(1, 1) - 8000) < 500


def test_acquisition_detection_at_10db_every_capture():
    """Every capture re-acquires (the paper's field setup with gaps): the metric threshold must fire each time."""
    ues = [SceneUe("a", SrsConfig(**LO, n_cs=4), snr_db=10, delay=401.7)]
    scene = build_scene(ues, 600, np.random.default_rng(12), n_antennas=1, rx_cfo_hz=-5000.0)
    buffer = 4 * SLOT
    rx, found = run(scene, ues, buffer=buffer, gap_every=True, m_th=0.6)
    arrivals = complete_occasions(scene, "a", buffer=buffer)
    hits = match(found, "a", 0, arrivals)
    assert np.mean([h is not None for h in hits]) >= 0.99
    assert rx.stats["gaps"] == 600 // 4 - 1
    assert rx.stats["acquisitions"] >= 0.99 * (600 // 4)


def test_every_capture_measures_its_first_occasion_wherever_it_falls():
    """The mission's discontinuous captures start anywhere in the slot: acquisition (searched chunk by chunk) must
    find the first complete occasion of each capture, whichever sample the SRS arrives at."""
    ues = [SceneUe("a", SrsConfig(**LO, n_cs=4), snr_db=20, delay=0.0)]
    rx = SrsReceiver([UeSrs(u.ue_id, u.srs) for u in ues], FS, 10)
    rng = np.random.default_rng(25)
    missed = []
    for k, delay in enumerate(np.arange(0.0, SLOT, 11.3)):
        scene = build_scene([SceneUe("a", ues[0].srs, snr_db=20, delay=delay)], 4, rng.spawn(1)[0], n_antennas=1,
                            rx_cfo_hz=3000.0)  # fmt: skip
        found = [(m.sample_index, m) for m in rx.process(list(scene.samples), 10.0 * k)]
        hits = match(found, "a", 0, complete_occasions(scene, "a"))
        if hits[0] is None:
            missed.append(delay)
    assert not missed, missed


def test_u4_identified_without_error_inside_delay_bound():
    """U_b = 4 on shifts 0, 2, 4, 6: relative delays inside (−L/(2U), L/(2U)] = (−8, 8] samples.

    The bound keeps every component inside its own shift's decision region. (Two UEs on neighbouring shifts at
    opposite ends of it, more than ~12 samples apart, come within one main lobe of each other for M = 24 and can
    no longer be told apart — the paper's misidentification at large delay spreads; the random draws below stay
    within ±6 samples, the fixed cases put UEs at ±7: one sample of margin for the integer window and the
    tracking noise.)
    """
    rng = np.random.default_rng(13)
    cases = [np.array([0.0, 7.0, 7.0, 7.0]), np.array([0.0, -7.0, -7.0, -7.0]), np.array([0.0, 7.0, 0.0, -7.0]),
             np.array([0.0, -7.0, 0.0, 7.0])]  # fmt: skip
    cases += [np.concatenate([[0.0], rng.uniform(-6.0, 6.0, 3)]) for _ in range(6)]
    errors = total = 0
    for trial, rel in enumerate(cases):
        snr = np.array([16.0, 11.0, 11.0, 11.0])  # the reference (fine-sync) UE is the strongest
        ues = [
            SceneUe(f"u{j}", SrsConfig(**LO, n_cs=2 * j), snr_db=float(snr[j]), delay=512.3 + rel[j],
                    cfo_hz=float(rng.uniform(-200, 200)))  # fmt: skip
            for j in range(4)
        ]
        scene = build_scene(ues, 30, np.random.default_rng(100 + trial), n_antennas=1, rx_cfo_hz=3000.0)
        _, found = run(scene, ues)
        for ue in ues:
            arrivals = complete_occasions(scene, ue.ue_id)
            hits = match(found, ue.ue_id, 0, arrivals, tol=1.5)
            total += len(hits)
            errors += sum(h is None for h in hits)
        # every measurement is the right UE: the component it was made from, at f = η̂/8 − ε̂/L, is nearest to the
        # one that UE's shift and true arrival give (and close to it)
        for idx, m in found:
            f_meas = m.eta / 8 - m.epsilon / 64
            dist = {}
            for u in ues:
                arr = scene.arrivals[u.ue_id][1]
                eps_true = arr[np.argmin(np.abs(arr - idx))] - idx
                dist[u.ue_id] = abs((f_meas - (u.srs.n_cs / 8 - eps_true / 64) + 0.5) % 1.0 - 0.5) * 64
            assert dist[m.ue_id] < 1.5 and dist[m.ue_id] == min(dist.values()), (trial, m, dist)
    assert total > len(cases) * 4 * 25 and errors == 0


def test_eight_ues_per_subband_two_subbands_with_traffic():
    ues = []
    rng = np.random.default_rng(14)
    for sb, cfg in enumerate((LO, HI)):
        for j in range(8):
            ues.append(SceneUe(f"s{sb}u{j}", SrsConfig(**cfg, n_cs=j), snr_db=14.0 if j == 0 else 9.0,
                               delay=800.0 + (0.0 if j == 0 else float(rng.uniform(-1.5, 1.5))) + 2.5 * sb,
                               traffic_db=0.0))  # fmt: skip
    scene = build_scene(ues, 60, np.random.default_rng(15), n_antennas=1, rx_cfo_hz=-2000.0)
    _, found = run(scene, ues)
    counts = Counter()
    for idx, m in found:
        true = scene.arrivals[m.ue_id][1]
        assert np.min(np.abs(true - (idx + m.epsilon))) < 1.0, m
        counts[m.ue_id] += 1
    n_occ = len(complete_occasions(scene, "s0u0"))
    assert all(counts[u.ue_id] >= 0.95 * n_occ for u in ues), counts


@pytest.mark.parametrize("snr_db", [0.0, 5.0, 10.0, 15.0])
def test_snr_estimate_within_1db(snr_db):
    ues = [
        SceneUe("a", SrsConfig(**LO), snr_db=snr_db, delay=300.37),
        SceneUe("b", SrsConfig(**HI, n_cs=2), snr_db=snr_db, delay=303.8, cfo_hz=300),
    ]
    scene = build_scene(ues, 200, np.random.default_rng(int(snr_db) + 20), n_antennas=1, rx_cfo_hz=-9000.0)
    # M at 0 dB is (1/2)² = 0.25: acquire with a lower threshold to measure the estimator there
    _, found = run(scene, ues, m_th=0.1 if snr_db < 5 else 0.6)
    for ue in ues:
        est = [m.snr_db for _, m in found if m.ue_id == ue.ue_id]
        assert len(est) > 150
        assert abs(np.mean(est) - snr_db) < 1.0, (ue.ue_id, np.mean(est))


def test_tracker_holds_lock_over_ten_minutes_of_drift():
    """10 minutes at T_SRS = 2560 slots (1.28 s) are 469 occasions, each 0.05 ppm × 1.28 s × 3.84 MS/s = 0.246
    samples later than the last (115 samples in all). The scene replays that per-occasion drift on consecutive
    slots (T_SRS = 1), which is the same sequence of arrivals as far as the tracker can tell."""
    per_occasion = 0.05e-6 * 2560 * 0.5e-3 * FS
    drift_ppm = per_occasion / SLOT * 1e6
    n_occ = 470
    ues = [SceneUe("a", SrsConfig(**LO, n_cs=3), snr_db=8.0, delay=350.2, drift_ppm=drift_ppm)]
    scene = build_scene(ues, n_occ, np.random.default_rng(16), n_antennas=1)
    _, arrivals = scene.arrivals["a"]
    assert arrivals[-1] - arrivals[0] - (n_occ - 1) * SLOT == pytest.approx(115, abs=1.5)
    rx, found = run(scene, ues, buffer=65536)
    hits = match(found, "a", 0, complete_occasions(scene, "a"))
    assert np.mean([h is not None for h in hits]) >= 0.99
    assert rx.stats["losses"] == 0 and rx.stats["acquisitions"] == 1
    eps = np.array([m.epsilon for _, m in found])
    assert np.max(np.abs(eps[5:])) < 2.0  # the window keeps following the drifting arrivals


def test_stream_continuity_srs_straddling_buffers():
    cfgs = six_ue_configs()
    ues = [SceneUe(u, c, snr_db=12, delay=640.6 + 0.8 * i) for i, (u, c) in enumerate(cfgs)]
    scene = build_scene(ues, 60, np.random.default_rng(17), rx_cfo_hz=4000.0)
    rx_big, big = run(scene, ues, buffer=10**6)
    rx_small, small = run(scene, ues, buffer=777)  # almost every SRS symbol straddles two buffers
    def by_occasion(found):  # (slot, antenna, ue) → (arrival = window + ε, γ)
        return {(round(i / SLOT), m.antenna, m.ue_id): (i + m.epsilon, m.gamma_db) for i, m in found}

    a, b = by_occasion(big), by_occasion(small)
    assert len(a) > 6 * 2 * 55
    assert set(a) == set(b)
    d_arrival = np.array([abs(arrival - b[k][0]) for k, (arrival, _) in a.items()])
    d_gamma = np.array([abs(gamma - b[k][1]) for k, (_, gamma) in a.items()])
    # a window may sit one sample apart between the two runs (tracker rounding): then the noise differs a little
    assert np.max(d_arrival) < 0.25 and np.max(d_gamma) < 1.0 and np.mean(d_gamma) < 0.1
    assert rx_small.stats["gaps"] == 0 and rx_small.stats["acquisitions"] == 4


def test_measurements_fields_and_capture_time():
    cfgs = six_ue_configs()
    ues = [SceneUe(u, c, snr_db=15, delay=500.0 + i) for i, (u, c) in enumerate(cfgs)]
    scene = build_scene(ues, 30, np.random.default_rng(18), quantise=True)
    rx = SrsReceiver([UeSrs(u, c) for u, c in cfgs], FS, 10)
    t0 = 1234.5
    out = []
    for bufs, i0 in scene.buffers(20_000):
        out += [(i0, m) for m in rx.process(bufs, t0 + i0 / FS)]
    assert out and all(isinstance(m, Measurement) for _, m in out)
    per = defaultdict(list)
    for i0, m in out:
        assert m.capture_time == pytest.approx(t0 + (i0 + m.sample_index) / FS)
        per[m.ue_id].append(m)
        assert m.subband == (0 if m.ue_id in ("ue1", "ue2", "ue3") else 1)
        assert m.eta == dict(cfgs)[m.ue_id].n_cs
        assert abs(m.gamma_db - 10 * np.log10(scene.srs_power[m.ue_id])) < 1.5
    assert set(per) == {u for u, _ in cfgs}
    events = rx.pop_events()
    assert [e.kind for e in events] == ["acquired"] * 4 and rx.pop_events() == []


def test_gap_resets_and_reacquires():
    cfgs = six_ue_configs()[:3]
    ues = [SceneUe(u, c, snr_db=12, delay=100.0) for u, c in cfgs]
    scene = build_scene(ues, 40, np.random.default_rng(19))
    seen = []
    rx = SrsReceiver([UeSrs(u, c) for u, c in cfgs], FS, 10, on_event=seen.append)
    half = scene.samples.shape[1] // 2
    rx.process(list(scene.samples[:, :half]), 0.0)
    rx.process(list(scene.samples[:, half:]), 5.0)  # not half / FS: a gap
    kinds = [e.kind for e in seen]
    assert kinds.count("gap") == 1 and kinds.count("acquired") == 4
    assert rx.stats["gaps"] == 1


def test_receiver_rejects_bad_input():
    rx = SrsReceiver([UeSrs("a", SrsConfig())], FS, 10)
    with pytest.raises(ValueError, match="non-empty list"):
        rx.process([], 0.0)
    with pytest.raises(ValueError, match="equal length"):
        rx.process([np.zeros(100), np.zeros(99)], 0.0)
    rx.process([np.zeros(100), np.zeros(100)], 0.0)
    with pytest.raises(ValueError, match="antennas"):
        rx.process([np.zeros(100)], 100 / FS)
    with pytest.raises(ValueError, match="antennas"):
        rx.process(np.zeros(100), 200 / FS)  # a bare array is one antenna
    assert rx.process(np.zeros((2, 100)), 300 / FS) == []
    with pytest.raises(ValueError, match="M_th"):
        SrsReceiver([UeSrs("a", SrsConfig())], FS, 10, m_th=1.5)
    with pytest.raises(ValueError, match="whole samples"):
        SrsReceiver([UeSrs("a", SrsConfig())], 3.9e6, 10)


@pytest.mark.slow
def test_no_false_detection_on_noise_only_10k_slots():
    cfgs = six_ue_configs()
    rx = SrsReceiver([UeSrs(u, c) for u, c in cfgs], FS, 10, m_th=0.6)
    rng = np.random.default_rng(21)
    chunk = 1000 * SLOT
    for k in range(10):
        noise = (rng.standard_normal(chunk) + 1j * rng.standard_normal(chunk)) * 20
        assert rx.process([noise], k * chunk / FS) == []
    assert rx.stats["acquisitions"] == 0 and rx.stats["measurements"] == 0
    assert rx.stats["samples"] == 10_000 * SLOT


@pytest.mark.slow
def test_no_false_detection_on_traffic_only_10k_slots():
    cfgs = six_ue_configs()
    ues = [SceneUe(u, c, snr_db=15, srs_on=False, traffic_db=0.0) for u, c in cfgs]
    rx = SrsReceiver([UeSrs(u, c) for u, c in cfgs], FS, 10, m_th=0.6)
    rng = np.random.default_rng(22)
    for k in range(20):
        scene = build_scene(ues, 500, rng.spawn(1)[0], n_antennas=1, start_slot=(500 * k) % 20)
        assert rx.process([scene.samples[0]], k * 500 * SLOT / FS) == []
    assert rx.stats["acquisitions"] == 0 and rx.stats["measurements"] == 0


def test_receiver_cfo_beyond_the_half_symbol_ambiguity():
    """25 ppm at 2.48 GHz is 62 kHz: beyond ±fs/(2L) = ±30 kHz, resolved at acquisition."""
    ues = [SceneUe("a", SrsConfig(**LO, n_cs=2), snr_db=10, delay=733.4),
           SceneUe("b", SrsConfig(**HI, n_cs=5), snr_db=10, delay=729.1)]  # fmt: skip
    scene = build_scene(ues, 60, np.random.default_rng(23), rx_cfo_hz=62_000.0)
    rx, found = run(scene, ues)
    assert all(abs(rx.cfo_hz(a, b) - 62_000) < 600 for a in (0, 1) for b in (0, 1))
    counts = Counter((m.ue_id, m.eta) for _, m in found)
    assert counts[("a", 2)] >= 2 * 57 and counts[("b", 5)] >= 2 * 57


@pytest.mark.parametrize("lead", [0, 90, 150, 1900, 3700, 5500, 5650, 5760, 5800, 13400])
def test_acquisition_across_search_chunks(lead):
    """Noise first, then the SRS: the chunked acquisition search finds the first occasion wherever it falls."""
    ues = [SceneUe("a", SrsConfig(**LO, n_cs=1), snr_db=12, delay=0.0)]
    scene = build_scene(ues, 12, np.random.default_rng(24), n_antennas=1, lead_samples=lead)
    rx, found = run(scene, ues, buffer=10**6)
    arrivals = complete_occasions(scene, "a")
    hits = match(found, "a", 0, arrivals)
    assert all(h is not None for h in hits), [h is not None for h in hits]
    assert rx.stats["acquisitions"] == 1


def test_component_snr_gate_drops_the_noise_reported_for_a_ue_that_is_not_there():
    """Beyond the paper (``component_snr_db``): the receiver is told of UE "b", which does not transmit. The BIC
    alone now and then keeps a noise component at b's cyclic shift; a 12 dB gate on the component's
    post-de-spreading SNR drops those, and UE "a" at 10 dB keeps every occasion."""
    ues = [SceneUe("a", SrsConfig(**LO, n_cs=0), snr_db=10, delay=401.7)]
    told = ues + [SceneUe("b", SrsConfig(**LO, n_cs=4), snr_db=10, delay=401.7)]
    scene = build_scene(ues, 600, np.random.default_rng(31))
    counts = {}
    for gate in (None, 12.0):
        _, found = run(scene, told, component_snr_db=gate)
        counts[gate] = Counter(m.ue_id for _, m in found)
        for a in (0, 1):
            hits = match(found, "a", a, complete_occasions(scene, "a"))
            assert np.mean([h is not None for h in hits]) >= 0.99, (gate, a)
    assert counts[None]["b"] >= 10  # noise measurements for the absent UE without the gate …
    assert counts[12.0]["b"] <= 0.1 * counts[None]["b"]  # … and (nearly) none with it

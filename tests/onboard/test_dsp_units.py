"""Units of onboard.dsp: the sync metric, Matching Pursuit with BIC, shift assignment, the tracker, subbands."""

from __future__ import annotations

import numpy as np
import pytest

from onboard.dsp.channelise import BandFilter, band_mask, build_subbands
from onboard.dsp.identify import assign_shifts, component_snr_db, matching_pursuit
from onboard.dsp.sync import cfo_from_p, detections, find_first, half_correlation, metric, smooth, snr_from_metric
from onboard.dsp.track import Tracker
from onboard.nr import SrsConfig, srs_waveform
from tools.synthetic_scene import SceneUe, build_scene

FS = 3.84e6


# ------------------------------------------------------------------ sync (§IV-A)
def test_half_correlation_matches_direct_sums():
    rng = np.random.default_rng(0)
    z = rng.standard_normal(500) + 1j * rng.standard_normal(500)
    p, r = half_correlation(z, 64)
    assert len(p) == len(r) == 500 - 128 + 1
    for n in (0, 17, 200, 372):
        assert p[n] == pytest.approx(np.sum(z[n : n + 64] * np.conj(z[n + 64 : n + 128])))
        expected_r = 0.5 * (np.sum(np.abs(z[n : n + 64]) ** 2) + np.sum(np.abs(z[n + 64 : n + 128]) ** 2))
        assert r[n] == pytest.approx(expected_r)


def test_metric_plateau_on_clean_srs_and_cfo_from_phase():
    x = np.concatenate([np.zeros(300), srs_waveform(SrsConfig(n_shift=1, n_cs=2), FS), np.zeros(300)])
    f = 5000.0
    x = x * np.exp(2j * np.pi * f * np.arange(len(x)) / FS)
    p, r = half_correlation(x, 64)
    m = metric(p, r)
    useful = 300 + 1920 - 128
    plateau = np.flatnonzero(m > 1 - 1e-9)
    assert plateau.min() == useful - 9 and plateau.max() == useful  # the CP plateau: L_CP + 1 positions
    assert cfo_from_p(p[useful - 4], 64, FS) == pytest.approx(f, abs=1e-6)
    ms = smooth(m, 9)
    peaks = detections(ms, 0.6, 1e-3)
    assert len(peaks) == 1 and abs(peaks[0] + 4 - (useful - 4.5)) <= 1
    det, _ = find_first(x, 64, 9, 0.6, 1e-3)
    assert det is not None and abs(det.index - (useful - 4.5)) <= 1


def test_detection_rule_needs_rise_and_fall():
    ms = np.array([0.1, 0.3, 0.7, 0.9, 0.9, 0.9, 0.6, 0.2, 0.65, 0.66, 0.67])
    assert detections(ms, 0.6, 0.01).tolist() == [3]  # flat top counts once; the final rise never falls
    assert detections(ms, 0.95, 0.01).tolist() == []
    assert detections(np.linspace(0, 1, 50), 0.6, 0.001).tolist() == []


def test_snr_from_metric_inverts_the_model():
    snr = np.array([0.5, 1.0, 3.0, 10.0, 31.6])
    m = (snr / (1 + snr)) ** 2
    np.testing.assert_allclose(snr_from_metric(m), snr)
    assert np.isinf(snr_from_metric(1.0))


def test_find_first_waits_for_the_refinement_window():
    x = np.concatenate([np.zeros(300), srs_waveform(SrsConfig(), FS), np.zeros(300)])
    whole, _ = find_first(x, 64, 9, 0.6, 1e-3)
    det, nxt = find_first(x[: 300 + 1920 - 60], 64, 9, 0.6, 1e-3)  # SRS cut: nothing yet, resume point kept
    assert det is None and nxt < 300 + 1920 - 128 - 9
    det, _ = find_first(x, 64, 9, 0.6, 1e-3, start=nxt)
    assert det is not None and det.index == whole.index


def test_find_first_resumed_after_any_cut_finds_the_same_peak():
    """A search cut anywhere (the receiver searches chunk by chunk) and resumed where find_first says finds the
    peak it finds in one pass, also when the cut falls between the rise of the metric and its fall."""
    rng = np.random.default_rng(4)
    x = np.concatenate([np.zeros(300), srs_waveform(SrsConfig(), FS), np.zeros(300)])
    x = x + 0.05 * (rng.standard_normal(len(x)) + 1j * rng.standard_normal(len(x)))
    whole, _ = find_first(x, 64, 9, 0.6, 1e-3)
    assert whole is not None
    for cut in range(1900, 2400, 3):
        det, nxt = find_first(x[:cut], 64, 9, 0.6, 1e-3)
        if det is None:
            det, _ = find_first(x, 64, 9, 0.6, 1e-3, start=nxt)
        assert det is not None and det.index == whole.index, cut


# ------------------------------------------------------------------ Matching Pursuit + BIC (§IV-B, Algorithm 1)
def test_matching_pursuit_recovers_components():
    m = np.arange(24)
    truth = [(0.13, 3.0), (0.52, 1.5 * np.exp(1j)), (0.76, 0.8j)]
    rng = np.random.default_rng(1)
    c = sum(a * np.exp(2j * np.pi * f * m) for f, a in truth) + 0.05 * (
        rng.standard_normal(24) + 1j * rng.standard_normal(24)
    )
    comp = matching_pursuit(c[None, :], 64, max_components=8)
    assert comp.count[0] >= 3
    for i, (f, a) in enumerate(truth):
        assert comp.freq[0, i] == pytest.approx(f, abs=2e-3)
        assert abs(comp.amp[0, i]) == pytest.approx(abs(a), rel=0.1)
    assert np.all(np.diff(comp.bic[0, : comp.count[0] + 1]) < 0)


def test_bic_rejects_noise():
    rng = np.random.default_rng(2)
    noise = rng.standard_normal((2000, 24)) + 1j * rng.standard_normal((2000, 24))
    comp = matching_pursuit(noise, 64, max_components=8)
    # the BIC alone rejects most pure-noise windows (the metric threshold in front of it makes them rare)
    assert np.mean(comp.count == 0) > 0.8
    tone = noise[:200] + 2.0 * np.exp(2j * np.pi * 0.3 * np.arange(24))  # 6 dB per bin above noise
    assert np.all(matching_pursuit(tone, 64, max_components=8).count >= 1)


def test_component_snr_measures_a_tone_against_the_residual_and_gates_the_noise_the_bic_keeps():
    rng = np.random.default_rng(3)
    m = np.arange(24)
    noise = (rng.standard_normal((2000, 24)) + 1j * rng.standard_normal((2000, 24))) / np.sqrt(2)  # σ² = 1
    for rho_db in (0.0, 10.0, 20.0):  # per-subcarrier SNR ρ: post-de-spreading M·ρ
        tone = noise[:400] + 10 ** (rho_db / 20) * np.exp(2j * np.pi * 0.3 * m)
        comp = matching_pursuit(tone, 64, max_components=4)
        snr = component_snr_db(comp, 24)[:, 0]
        kept = comp.count >= 1
        expected = rho_db + 10 * np.log10(24)
        assert np.median(snr[kept]) == pytest.approx(expected, abs=1.5), rho_db
    comp = matching_pursuit(noise, 64, max_components=4)
    snr = component_snr_db(comp, 24)
    kept = np.arange(4)[None, :] < comp.count[:, None]
    assert kept.sum() > 40  # the BIC keeps some noise components …
    assert np.median(snr[kept]) < 10.0 and np.mean(snr[kept] >= 12.0) < 0.05  # … and few reach a 12 dB gate
    assert np.all(np.isneginf(snr[~kept]))  # padding


def test_assign_shifts_decision_regions():
    # U = 4 uniformly spaced shifts: ε within (−L/(2U), L/(2U)) = (−8, 8) maps back to the right shift
    shifts = np.array([[0.0, 2.0, 4.0, 6.0]])
    for eta in (0, 2, 4, 6):
        for eps in (-7.9, -3.0, 0.0, 5.5, 7.9):
            f = np.array([[(eta / 8 - eps / 64) % 1.0]])
            slot, e = assign_shifts(f, shifts, 8, 64)
            assert shifts[0, slot[0, 0]] == eta
            assert e[0, 0] == pytest.approx(eps)
    f = np.array([[(2 / 8 - 8.5 / 64) % 1.0, np.nan]])  # beyond the bound: taken for the neighbour
    slot, _ = assign_shifts(f, shifts, 8, 64)
    assert shifts[0, slot[0, 0]] == 0 and slot[0, 1] == -1


# ------------------------------------------------------------------ tracker (§IV-C)
def test_tracker_follows_drift_without_lag():
    tr = Tracker(period=1920.0, beta=0.5, beta_rate=0.05)
    drift = 0.3
    tr.start(1000.0)
    for q in range(1, 200):
        true = 1000.0 + q * (1920 + drift)
        assert tr.update(true)
    assert abs(tr.position - (1000.0 + 200 * (1920 + drift))) < 0.01
    # the paper's first-order filter: the prediction error settles at e = (1 − β) e + δ, i.e. δ/β
    tr = Tracker(period=1920.0, beta=0.5, beta_rate=0.0)
    tr.start(0.0)
    for q in range(1, 200):
        tr.update(q * (1920 + drift))
    assert tr.position == pytest.approx(200 * (1920 + drift) - drift / 0.5, abs=1e-6)


def test_tracker_loses_after_misses_and_batch_equals_steps():
    a = Tracker(period=100.0, max_misses=3)
    a.start(0.0)
    assert a.update(None) and a.update(None) and a.update(None)
    assert not a.update(None) and not a.locked
    seq = [100.2, float("nan"), 300.1, 399.7, float("nan"), float("nan"), 700.4]
    b, c = Tracker(period=100.0), Tracker(period=100.0)
    b.start(0.0)
    c.start(0.0)
    assert b.run(seq) == len(seq)
    for v in seq:
        c.update(None if v != v else v)
    assert b.position == pytest.approx(c.position) and b.rate == pytest.approx(c.rate)
    d = Tracker(period=100.0, max_misses=1)
    d.start(0.0)
    assert d.run([float("nan")] * 5) == 2 and not d.locked


def test_tracker_run_stops_where_the_extrapolated_window_leaves_the_track():
    """Occasions measured in windows extrapolated ahead are consumed only while each window stays within the
    tolerance of the one the track, corrected occasion by occasion, predicts."""
    drift = 0.4
    arrivals = [1000.0 + q * (100 + drift) for q in range(1, 30)]
    for tolerance in (0, 1):
        tr = Tracker(period=100.0, beta=0.5, beta_rate=0.0)
        tr.start(1000.0)
        windows = [tr.predicted(k) for k in range(len(arrivals))]  # no drift known: they fall behind
        used = tr.run(arrivals, windows, tolerance)
        assert 1 <= used < len(arrivals) and tr.locked
        # the first occasion left out is the first whose window is off the corrected track
        assert abs(tr.window() - windows[used]) > tolerance
        ref = Tracker(period=100.0, beta=0.5, beta_rate=0.0)
        ref.start(1000.0)
        for q in range(used):
            assert abs(ref.window() - windows[q]) <= tolerance
            ref.update(arrivals[q])
        assert ref.position == pytest.approx(tr.position)
    tr = Tracker(period=100.0)
    tr.start(1000.0)
    steady = [1000.0 + 100 * q for q in range(1, 30)]
    assert tr.run(steady, [tr.predicted(k) for k in range(29)]) == 29  # no drift: all consumed


def test_tracker_validation():
    with pytest.raises(ValueError, match="β"):
        Tracker(period=10.0, beta=1.5)
    with pytest.raises(ValueError, match="period"):
        Tracker(period=0.0)


# ------------------------------------------------------------------ subbands and channelisation
def test_build_subbands_groups_and_orders():
    cfgs = [
        ("hi", SrsConfig(c_srs=1, b_srs=1, n_rrc=1, n_shift=1, k_tc_bar=1, n_cs=4, n_id=5)),
        ("lo2", SrsConfig(c_srs=1, b_srs=1, n_rrc=0, n_shift=1, n_cs=5, n_id=33)),
        ("lo1", SrsConfig(c_srs=1, b_srs=1, n_rrc=0, n_shift=1, n_cs=1, n_id=3)),
    ]
    sbs = build_subbands(cfgs, FS, 10)
    assert [sb.k0 for sb in sbs] == [12, 61]
    assert sbs[0].ue_ids == ("lo1", "lo2") and sbs[0].shifts == (1, 5)
    assert sbs[1].k0_baseband == 1 and sbs[0].cp == 9


@pytest.mark.parametrize(
    "cfgs, match",
    [
        ([("a", SrsConfig(k_tc=4))], "K_TC"),
        ([("a", SrsConfig(c_srs=1, b_srs=1, b_hop=0))], "hopping"),
        ([("a", SrsConfig(hopping="groupHopping"))], "slot number"),
        ([("a", SrsConfig(n_cs=1)), ("b", SrsConfig(n_cs=1))], "share a cyclic shift"),
        ([("a", SrsConfig(n_cs=1, n_id=1)), ("b", SrsConfig(n_cs=2, n_id=2))], "sequence group"),
        ([("a", SrsConfig()), ("b", SrsConfig(k_tc_bar=1, n_shift=0))], "overlap"),
        ([("a", SrsConfig(n_cs=1)), ("b", SrsConfig(n_cs=2, periodicity=2))], "periodicity"),
        ([("a", SrsConfig()), ("a", SrsConfig(n_shift=5))], "twice"),
        ([("a", SrsConfig(n_shift=8))], "beyond"),
    ],
)
def test_build_subbands_rejects(cfgs, match):
    with pytest.raises(ValueError, match=match):
        build_subbands(cfgs, FS, 10)


def test_channelisation_keeps_the_metric_of_subbands_with_odd_and_even_k0():
    """The design note: two subbands whose k0 differ in parity cancel in the unfiltered P[n]."""
    lo = SrsConfig(c_srs=1, b_srs=1, n_rrc=0, n_shift=1, n_id=3)
    hi = SrsConfig(c_srs=1, b_srs=1, n_rrc=1, n_shift=1, k_tc_bar=1, n_id=4)
    scene = build_scene([SceneUe("a", lo, snr_db=40), SceneUe("b", hi, snr_db=40)], 3, np.random.default_rng(3),
                        n_antennas=1)  # fmt: skip
    x = scene.samples[0]
    raw = metric(*half_correlation(x, 64)).max()
    assert raw < 0.3
    for sb in build_subbands([("a", lo), ("b", hi)], FS, 10):
        z = BandFilter(sb, FS, 1).apply(x)
        assert metric(*half_correlation(z, 64)).max() > 0.8


def test_band_mask_keeps_own_comb_and_drops_the_neighbours():
    cfgs = [("lo", SrsConfig(c_srs=1, b_srs=1, n_rrc=0, n_shift=1)),
            ("hi", SrsConfig(c_srs=1, b_srs=1, n_rrc=1, n_shift=1, k_tc_bar=1))]  # fmt: skip
    sbs = build_subbands(cfgs, FS, 10)
    masks = [band_mask(sb, 128) for sb in sbs]
    for mask, (_, cfg) in zip(masks, cfgs):
        assert mask.sum() == 48
        own = (cfg.subcarriers() - 60) % 128
        assert np.all(mask[own] == 1)
    for mask, (_, cfg) in zip(masks, cfgs[::-1]):
        assert np.all(mask[(cfg.subcarriers() - 60) % 128] == 0)

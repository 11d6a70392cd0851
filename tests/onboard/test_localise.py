"""Localisation: Algorithm 2 on hand-computed cases, the path-loss fit on noiseless and noisy data."""

from __future__ import annotations

import math

import numpy as np
import pytest

from onboard.localise import Localiser, fit_path_loss, linear_gamma, mean_shift_localise, weighted_mean_shift
from onboard.mission_config import MissionConfig
from tests.onboard.test_flight_peer import mission_dict


def test_mean_shift_two_points_by_hand():
    # m0 = (0, 0), points (0, 0) and (2, 0), unit weights, h = 1: k = (1, e^-2)
    p = np.array([[0.0, 0.0], [2.0, 0.0]])
    m1, it, ok = weighted_mean_shift(p, np.ones(2), (1.0, 1.0), np.zeros(2), tolerance=1e-12, max_iterations=1)
    k2 = math.exp(-2.0)
    assert it == 1 and not ok
    assert m1 == pytest.approx([2 * k2 / (1 + k2), 0.0], abs=1e-15)
    # second step from m1, by hand
    a, b = math.exp(-0.5 * m1[0] ** 2), math.exp(-0.5 * (2 - m1[0]) ** 2)
    m2, _, _ = weighted_mean_shift(p, np.ones(2), (1.0, 1.0), np.zeros(2), tolerance=1e-12, max_iterations=2)
    assert m2[0] == pytest.approx(2 * b / (a + b), abs=1e-15)


def test_mean_shift_anisotropic_bandwidth_is_diag_h_squared():
    # H = diag(hx², hy²): a point offset (3, 0) with hx = 3 weighs e^-0.5; offset (0, 3) with hy = 1 weighs e^-4.5
    p = np.array([[0.0, 0.0], [3.0, 0.0], [0.0, 3.0]])
    m, _, _ = weighted_mean_shift(p, np.ones(3), (3.0, 1.0), np.zeros(2), max_iterations=1)
    ka, kb = math.exp(-0.5), math.exp(-4.5)
    assert m == pytest.approx([3 * ka / (1 + ka + kb), 3 * kb / (1 + ka + kb)], abs=1e-15)


def test_algorithm2_normalise_select_weight_by_hand():
    # γ (dB, 20 log10 |a|): amplitudes 1, 0.5, 10^(-2/20) = 0.794 → γ_th = 0.6 keeps samples 0 and 2
    g_db = np.array([0.0, -20 * math.log10(2.0), -2.0])
    pos = np.array([[0.0, 0.0, 25.0], [10.0, 0.0, 25.0], [0.0, 10.0, 25.0]])
    res = mean_shift_localise(g_db, pos, gamma_th=0.6, h=(1e6, 1e6), tolerance=1e-9, max_iterations=50)
    w2 = 10 ** (-2 / 20)
    assert res.n_valid == 2
    assert res.position == pytest.approx([0.0, 10 * w2 / (1 + w2)], abs=1e-9)
    assert res.converged and res.n_iter == 2  # the second step moves by 0 with an infinite bandwidth
    # the same samples as power: 0.5² and 0.794² = 0.631 → sample 2 is still in, the weights change
    res_p = mean_shift_localise(g_db, pos, 0.6, (1e6, 1e6), 1e-9, 50, gamma_scale="power")
    assert res_p.position == pytest.approx([0.0, 10 * w2**2 / (1 + w2**2)], abs=1e-9)


def test_linear_gamma_scales():
    assert linear_gamma([-6.0206], "amplitude")[0] == pytest.approx(0.5, rel=1e-4)
    assert linear_gamma([-3.0103], "power")[0] == pytest.approx(0.5, rel=1e-4)
    with pytest.raises(ValueError, match="gamma_scale"):
        linear_gamma([0.0], "volts")


def _flight_path(n=400, seed=0):
    rng = np.random.default_rng(seed)
    t = np.linspace(0, 1, n, endpoint=False)
    # the perimeter of a 100 m × 80 m rectangle, then a hexagon of radius 12 m around (10, -5)
    per = np.concatenate([np.column_stack([-50 + 100 * t[: n // 4] * 4, np.full(n // 4, -40.0)]),
                          np.column_stack([np.full(n // 4, 50.0), -40 + 80 * t[: n // 4] * 4]),
                          np.column_stack([50 - 100 * t[: n // 4] * 4, np.full(n // 4, 40.0)]),
                          np.column_stack([np.full(n // 4, -50.0), 40 - 80 * t[: n // 4] * 4])])  # fmt: skip
    a = np.linspace(0, 2 * np.pi, 120)
    hexp = np.column_stack([10 + 12 * np.cos(a), -5 + 12 * np.sin(a)])
    xy = np.vstack([per, hexp]) + rng.normal(0, 0.3, (len(per) + len(hexp), 2))
    return np.column_stack([xy, 25.0 + rng.normal(0, 0.2, len(xy))])


def _gamma(pos, ue, p0, n_exp, ue_h=1.0):
    d = np.sqrt((pos[:, 0] - ue[0]) ** 2 + (pos[:, 1] - ue[1]) ** 2 + (pos[:, 2] - ue_h) ** 2)
    return p0 - 10 * n_exp * np.log10(d)


@pytest.mark.parametrize("loss", ["linear", "soft_l1", "huber"])
def test_path_loss_fit_exact_on_noiseless_data(loss):
    pos = _flight_path()
    ue, p0, n_exp = (7.0, -12.0), -20.0, 2.7
    g = _gamma(pos, ue, p0, n_exp)
    fit = fit_path_loss(pos, g, start=np.array([-20.0, 15.0]), ue_height=1.0, loss=loss)
    assert fit.success
    assert fit.position == pytest.approx(ue, abs=1e-6)
    assert fit.p0_db == pytest.approx(p0, abs=1e-6)
    assert fit.exponent == pytest.approx(n_exp, abs=1e-7)
    assert fit.sigma_db < 1e-6 and np.all(np.abs(fit.position_cov) < 1e-9)


def test_path_loss_fit_within_its_own_covariance_on_noisy_data():
    rng = np.random.default_rng(42)
    pos = _flight_path(seed=1)
    ue, p0, n_exp = np.array([10.0, -5.0]), -15.0, 2.3
    clean = _gamma(pos, ue, p0, n_exp)
    d2, inside_p0 = [], 0
    trials = 120
    for _ in range(trials):
        g = clean + rng.normal(0, 2.0, clean.size)
        fit = fit_path_loss(pos, g, start=ue + rng.normal(0, 8.0, 2), ue_height=1.0)
        err = fit.position - ue
        d2.append(float(err @ np.linalg.solve(fit.position_cov, err)))
        inside_p0 += abs(fit.p0_db - p0) <= 2.0 * math.sqrt(fit.cov[2, 2])
        assert 1.5 < fit.sigma_db < 2.5
    d2 = np.array(d2)
    # χ²(2): P(d² ≤ 5.991) = 0.95, mean 2
    frac = float(np.mean(d2 <= 5.991))
    assert 0.88 <= frac <= 1.0, frac
    assert 1.4 < d2.mean() < 2.8, d2.mean()
    assert inside_p0 / trials > 0.85


def test_path_loss_fit_is_robust_to_outliers():
    rng = np.random.default_rng(5)
    pos = _flight_path(seed=2)
    ue = np.array([-15.0, 20.0])
    g = _gamma(pos, ue, -10.0, 2.0) + rng.normal(0, 1.0, len(pos))
    bad = rng.choice(len(pos), len(pos) // 10, replace=False)
    g[bad] += rng.uniform(10, 25, bad.size)  # 10 % strong outliers (reflections, false positives)
    robust = fit_path_loss(pos, g, start=np.zeros(2), ue_height=1.0, loss="soft_l1", f_scale_db=2.0)
    plain = fit_path_loss(pos, g, start=np.zeros(2), ue_height=1.0, loss="linear")
    assert np.hypot(*(robust.position - ue)) < 1.5
    assert np.hypot(*(robust.position - ue)) < np.hypot(*(plain.position - ue))


def test_fit_needs_enough_samples():
    with pytest.raises(ValueError, match="at least 5"):
        fit_path_loss(np.zeros((3, 3)), np.zeros(3), np.zeros(2))


def test_localiser_best_antenna_per_occasion_and_estimates():
    cfg = MissionConfig.from_dict(mission_dict(ues={"A": None, "B": None}))
    loc = Localiser(cfg)
    pos = _flight_path(seed=3)
    ue = (12.0, -8.0)
    g = _gamma(pos, ue, -20.0, 2.0)
    rows = []
    for i, (p, gi) in enumerate(zip(pos, g)):
        t = i * 1.0
        # the antennas take turns at being 3 dB weaker; their measurements are 10 µs apart within an occasion
        a0, a1 = (gi, gi - 3.0) if i % 2 == 0 else (gi - 3.0, gi)
        rows += [("A", t, 0, a0, *p), ("A", t + 1e-5, 1, a1, *p)]
    n = loc.add(rows)
    assert n == len(pos) and loc.n_measurements("A") == len(pos)
    _, gb, _ = loc.arrays("A")
    assert gb == pytest.approx(g)
    assert list(loc.samples["A"].antenna[:2]) == [0, 1]
    est = loc.estimate("A")
    assert est.found and est.path_loss == pytest.approx(ue, abs=1e-4)
    assert est.exponent == pytest.approx(2.0, abs=1e-6)
    assert np.hypot(est.mean_shift[0] - ue[0], est.mean_shift[1] - ue[1]) < 15.0
    lat, lon = est.path_loss_latlon
    assert cfg.area.to_enu(lat, lon) == pytest.approx(ue, abs=1e-3)
    b = loc.estimate("B")
    assert not b.found and b.n_measurements == 0 and b.mean_shift is None
    assert loc.estimate("A") is est  # cached until new samples arrive


def test_bin_samples_means_per_window():
    from onboard.localise import bin_samples

    t = np.array([0.0, 0.01, 0.02, 1.0, 1.01])
    g = np.array([1.0, 2.0, 3.0, 10.0, 20.0])
    pos = np.column_stack([t * 10, t * 0, np.full(5, 25.0)])
    tb, gb, pb = bin_samples(t, g, pos, 0.25)
    assert gb == pytest.approx([2.0, 15.0]) and tb == pytest.approx([0.01, 1.005])
    assert pb[:, 0] == pytest.approx([0.1, 10.05])
    assert bin_samples(t, g, pos, 0.0)[1] is g

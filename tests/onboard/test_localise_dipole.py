"""The pattern-aware path-loss fit (UE half-wave dipole of unknown axis) on synthetic data."""

from __future__ import annotations

import numpy as np
import pytest

from onboard.localise import DIPOLE_FLOOR, Localiser, dipole_gain_db, fit_path_loss, fit_path_loss_dipole
from onboard.mission_config import MissionConfig
from tests.onboard.test_flight_peer import mission_dict


def test_dipole_gain_broadside_and_null():
    up = np.array([[0.0, 0.0, 1.0]])
    east = np.array([[1.0, 0.0, 0.0]])
    vertical = (0.0, np.pi / 2)
    assert dipole_gain_db(vertical, east)[0] == pytest.approx(10 * np.log10(1 + DIPOLE_FLOOR), abs=1e-9)
    assert dipole_gain_db(vertical, up)[0] == pytest.approx(10 * np.log10(DIPOLE_FLOOR), abs=1e-6)
    # 60° off the axis: F = cos(π/4)/sin(60°)
    d = np.array([[np.sin(np.pi / 3), 0.0, np.cos(np.pi / 3)]])
    f2 = (np.cos(np.pi / 4) / np.sin(np.pi / 3)) ** 2
    assert dipole_gain_db(vertical, d)[0] == pytest.approx(10 * np.log10(f2 + DIPOLE_FLOOR), abs=1e-9)


def _scene(axis, ue=(7.0, -4.0), p0=-20.0, n=2.2):
    x, y = np.meshgrid(np.arange(-40.0, 41.0, 5.0), np.arange(-30.0, 31.0, 5.0))
    pos = np.column_stack([x.ravel(), y.ravel(), np.full(x.size, 25.0)])
    dv = pos - np.array([ue[0], ue[1], 1.0])
    d = np.linalg.norm(dv, axis=1)
    return pos, p0 - 10 * n * np.log10(d) + dipole_gain_db(axis, dv / d[:, None])


def test_dipole_fit_exact_on_noiseless_data_where_the_plain_fit_is_biased():
    axis = (np.deg2rad(30.0), np.deg2rad(60.0))  # tilted: its null points 30° off the zenith
    pos, g = _scene(axis)
    start = np.array([-3.0, 5.0])
    f = fit_path_loss_dipole(pos, g, start, ue_height=1.0, loss="linear", exponent=None, max_nfev=300)
    assert f.position == pytest.approx([7.0, -4.0], abs=1e-3)
    assert f.p0_db == pytest.approx(-20.0, abs=1e-3) and f.exponent == pytest.approx(2.2, abs=1e-4)
    plain = fit_path_loss(pos, g, start, ue_height=1.0, loss="linear")
    assert np.hypot(*(plain.position - [7.0, -4.0])) > 2.0


def test_dipole_fit_within_its_covariance_on_noisy_data():
    rng = np.random.default_rng(3)
    pos, g0 = _scene((np.deg2rad(-50.0), np.deg2rad(20.0)))
    z = []
    for _ in range(6):
        f = fit_path_loss_dipole(pos, g0 + rng.normal(0, 1.0, g0.size), np.array([0.0, 0.0]), ue_height=1.0,
                                 exponent=None)
        z.append((f.position - [7.0, -4.0]) @ np.linalg.solve(f.position_cov, f.position - [7.0, -4.0]))
    assert np.mean(z) < 2 * 2.0 + 1.0  # χ²(2) has mean 2: the covariance is not far too optimistic


def test_localiser_fit_model_option():
    cfg = MissionConfig.from_dict(mission_dict())
    with pytest.raises(ValueError, match="fit_model"):
        Localiser(cfg, fit_model="nope")
    assert Localiser(cfg).fit_model == "log_distance"
    loc = Localiser(cfg, fit_model="dipole")
    pos, g = _scene((0.3, 1.0), ue=(3.0, 2.0))
    ue = cfg.ues[0].ue_id
    loc.add([(ue, 1.0 * i, 0, float(gi), *p) for i, (gi, p) in enumerate(zip(g, pos))])
    est = loc.estimate(ue)
    assert est.path_loss is not None and np.hypot(est.path_loss[0] - 3.0, est.path_loss[1] - 2.0) < 0.5

"""The polarimetric path-loss fit (the physics estimator) and the onboard antenna model it rests on.

The synthetic links are made with the harness's own antenna physics (``rf_emulator.antenna``, ``UavPose``), not
with the onboard model under test: the fit must recover what the emulator's physics produced.
"""

from __future__ import annotations

from types import SimpleNamespace

import numpy as np
import pytest

from onboard.antennas import LegAntennas, axis_from_angles, body_to_enu, link_gain_db
from onboard.localise import Localiser, fit_path_loss, fit_path_loss_polarimetric
from onboard.mission_config import MissionConfig, MissionConfigError
from onboard.vehicle import Vehicle
from rf_emulator.antenna import UavAntennas, dipole_field
from rf_emulator.pose import UavPose
from tests.onboard.test_flight_peer import mission_dict

UE = np.array([9.0, -6.0, 1.0])


def test_body_to_enu_matches_the_emulator_and_the_leg_antennas_match_the_airframe():
    rng = np.random.default_rng(0)
    att = rng.uniform(-1, 1, (20, 3)) * [0.4, 0.4, 3.1]
    mine = body_to_enu(att)
    for a, r in zip(att, mine):
        assert r == pytest.approx(UavPose(roll=a[0], pitch=a[1], yaw=a[2]).rotation, abs=1e-12)
    # yaw 90°: body forward points east; roll 90°: body right points down
    assert body_to_enu([[0, 0, np.pi / 2]])[0] @ [1, 0, 0] == pytest.approx([1, 0, 0], abs=1e-12)
    assert body_to_enu([[np.pi / 2, 0, 0]])[0] @ [0, 1, 0] == pytest.approx([0, 0, -1], abs=1e-12)
    legs, emu = LegAntennas(), UavAntennas()
    assert np.array(legs.positions_body_m) == pytest.approx(emu.positions_body)
    assert np.array(legs.axes_body) == pytest.approx(np.stack([a.axis for a in emu.antennas]))


def test_link_gain_peak_null_and_cross_polarisation():
    ue = np.zeros(3)
    far_east = np.array([[100.0, 0.0, 0.0]])
    z, x, y = np.array([0.0, 0.0, 1.0]), np.array([[1.0, 0.0, 0.0]]), np.array([[0.0, 1.0, 0.0]])
    g, d = link_gain_db(z, ue, far_east, np.array([[0.0, 0.0, 1.0]]))  # co-polarised broadside: 1.64²
    assert g[0] == pytest.approx(20 * np.log10(1.64), abs=1e-9) and d[0] == pytest.approx(100.0)
    assert link_gain_db(z, ue, far_east, y)[0][0] < -100  # crossed: nothing but the floor (0 here)
    assert link_gain_db(z, ue, np.array([[0.0, 0.0, 50.0]]), x, floor=0.3)[0][0] == pytest.approx(
        10 * np.log10(0.3), abs=1e-6)  # vertical UE, UAV straight above: its null, the floor only
    assert link_gain_db(None, ue, far_east, None)[0][0] == pytest.approx(0.0, abs=1e-9)


def _flight(axis_ue, n=2.3, p0=-30.0, noise_db=0.0, seed=1):  # axis_ue None: an isotropic UE
    """Lawnmower at 25 m with the emulator's leg antennas and attitude; γ per antenna (dB) of the direct path."""
    rng = np.random.default_rng(seed)
    ant = UavAntennas()
    pos, att, g = [], [], []
    for i, yv in enumerate(np.arange(-40.0, 41.0, 10.0)):
        yaw = np.pi / 2 if i % 2 == 0 else -np.pi / 2
        for xv in np.arange(-60.0, 61.0, 6.0):
            a = (rng.normal(0, 0.05), rng.normal(0, 0.05), yaw + rng.normal(0, 0.1))
            pose = UavPose(position_enu=[xv, yv, 25.0], roll=a[0], pitch=a[1], yaw=a[2])
            ap, ax = ant.world(pose.position_enu, pose.rotation)
            row = []
            for k in range(2):
                v = ap[k] - UE
                d = np.linalg.norm(v)
                fa, pa = dipole_field(ax[k], -v / d)
                if axis_ue is None:
                    amp2 = fa**2
                else:
                    fu, pu = dipole_field(axis_ue, v / d)
                    amp2 = (fu * fa * (pu @ pa)) ** 2
                row.append(p0 - 10 * n * np.log10(d) + 10 * np.log10(amp2 + 0.3) + rng.normal(0, noise_db))
            pos.append([xv, yv, 25.0])
            att.append(a)
            g.append(row)
    return np.array(pos), np.array(att), np.array(g)


@pytest.mark.parametrize("az_el", [(0.4, 1.3), (2.0, 0.2), (-1.0, 0.7)])
def test_polarimetric_fit_recovers_the_ue_where_the_plain_fit_is_biased(az_el):
    axis = axis_from_angles(*az_el)
    pos, att, g = _flight(axis, noise_db=0.5)
    start = np.array([-10.0, 10.0])
    f = fit_path_loss_polarimetric(pos, att, g, start, ue_height=1.0)
    assert np.hypot(*(f.position - UE[:2])) < 1.0
    assert f.exponent == pytest.approx(2.3, abs=0.1)
    got = axis_from_angles(*f.ue_axis)
    assert abs(got @ axis) > 0.98  # the axis (up to its sign)
    plain = fit_path_loss(pos, g.max(axis=1), start, ue_height=1.0)
    assert np.hypot(*(plain.position - UE[:2])) > 2 * np.hypot(*(f.position - UE[:2]))
    z = (f.position - UE[:2]) @ np.linalg.solve(f.position_cov, f.position - UE[:2])
    assert z < 20.0  # within its covariance (χ²(2) beyond 20 has probability 5e-5)


def test_polarimetric_fit_input_errors():
    pos, att, g = _flight(axis_from_angles(0.0, 0.5))
    with pytest.raises(ValueError, match=r"\(R, 2\)"):
        fit_path_loss_polarimetric(pos, att, g[:, 0], np.zeros(2))
    with pytest.raises(ValueError, match="at least 8"):
        fit_path_loss_polarimetric(pos[:3], att[:3], g[:3], np.zeros(2))


def test_localiser_polarimetric_uses_every_antenna_and_the_attitude_and_falls_back_without_it():
    cfg = MissionConfig.from_dict(mission_dict(localise={"fit_model": "polarimetric", "fit_bin_s": 0.0}))
    assert cfg.localise.fit_model == "polarimetric"
    ue = cfg.ues[0].ue_id
    axis = axis_from_angles(1.0, 1.2)  # near vertical: strongest away from the zenith
    pos, att, g = _flight(axis)
    loc = Localiser(cfg)
    rows = [(ue, 1.0 * i, k, float(g[i, k]), *pos[i], *att[i]) for i in range(len(pos)) for k in (0, 1)]
    loc.add(rows)
    est = loc.estimate(ue, final=True)
    assert np.hypot(est.path_loss[0] - UE[0], est.path_loss[1] - UE[1]) < 0.5
    # one more sample: the previous fit stands (REFIT_GROWTH); 10 % more: refined from it (one start), stays
    loc.add([(ue, 1e4, 0, float(g[0, 0]), *pos[0], *att[0])])
    assert loc.estimate(ue).path_loss == est.path_loss
    more = len(rows) // 10
    loc.add([(r[0], r[1] + 2e4, *r[2:]) for r in rows[:more]])
    est2 = loc.estimate(ue)
    assert est2.path_loss != est.path_loss
    assert np.hypot(est2.path_loss[0] - UE[0], est2.path_loss[1] - UE[1]) < 0.5
    # no attitude (a log without ATTITUDE): the log-distance fit still gives an estimate
    old = Localiser(cfg)
    old.add([r[:7] for r in rows])
    assert old.estimate(ue).path_loss is not None


def test_mission_keys_for_the_physics_estimator():
    with pytest.raises(MissionConfigError, match="localise.fit_model"):
        MissionConfig.from_dict(mission_dict(localise={"fit_model": "kriging"}))
    with pytest.raises(MissionConfigError, match="antennas.axes_body"):
        MissionConfig.from_dict(mission_dict(antennas={"axes_body": [[0, 0, 1]]}))
    with pytest.raises(MissionConfigError, match="antennas.axes_body: a dipole axis must not be zero"):
        MissionConfig.from_dict(mission_dict(antennas={"axes_body": [[0, 0, 1], [0, 0, 0]]}))
    wide = Localiser(MissionConfig.from_dict(mission_dict())).bounds_xy  # 100 m x 80 m area: ± its size
    assert wide == ((-150.0, 150.0), (-120.0, 120.0))
    near = Localiser(MissionConfig.from_dict(mission_dict(localise={"fit_margin_m": 10.0}))).bounds_xy
    assert near == ((-60.0, 60.0), (-50.0, 50.0))
    c = MissionConfig.from_dict(mission_dict(antennas={"kind": "isotropic"}))
    assert c.antennas.isotropic and MissionConfig.from_dict(mission_dict()).antennas == LegAntennas()


def test_vehicle_attitude_history_interpolates_yaw_the_short_way():
    cfg = MissionConfig.from_dict(mission_dict())
    v = Vehicle(SimpleNamespace(), cfg)
    for tb, yaw in ((1000, 3.0), (1100, -3.0), (1200, -2.9)):  # 3.0 → −3.0 crosses ±π (0.28 rad apart)
        v._handle("ATTITUDE", SimpleNamespace(time_boot_ms=tb, roll=0.1, pitch=-0.05, yaw=yaw))
    a = v.attitudes_at(np.array([1.05, 1.15, 5.0, 0.1]))
    assert abs(abs(a[0, 2]) - np.pi) < 0.01  # halfway between 3.0 and −3.0 is ±π, not 0
    assert a[1, 2] == pytest.approx(-2.95, abs=1e-9) and a[0, 0] == pytest.approx(0.1)
    assert np.all(np.isnan(a[2:]))  # beyond the history by more than the gap


def test_gls_under_correlated_shadowing_beats_independent_residuals():
    """A 38.901-like shadowing field (σ 4 dB, exp(−Δ/37 m) over the UAV's path) on top of the polarimetric
    link: whitening by its covariance (GLS) must give a smaller mean error than treating residuals as independent."""
    axis = axis_from_angles(0.7, 0.9)
    pos, att, g0 = _flight(axis)
    d = np.sqrt(np.sum((pos[:, None, :2] - pos[None, :, :2]) ** 2, axis=-1))
    chol = np.linalg.cholesky(16.0 * np.exp(-d / 37.0) + 1e-9 * np.eye(len(pos)))
    rng = np.random.default_rng(5)
    e_gls, e_ind = [], []
    for _ in range(6):
        sf = chol @ rng.standard_normal(len(pos))
        g = g0 + sf[:, None] + rng.normal(0, 1.0, g0.shape)
        start = UE[:2] + rng.normal(0, 5.0, 2)
        kw = dict(ue_height=1.0, starts=[(0.0, 0.5), (1.5, 1.0)], max_nfev=40)
        gls = fit_path_loss_polarimetric(pos, att, g, start, shadowing_sigma_db=4.0, sigma_db=1.0, **kw)
        ind = fit_path_loss_polarimetric(pos, att, g, start, loss="linear", **kw)
        e_gls.append(np.hypot(*(gls.position - UE[:2])))
        e_ind.append(np.hypot(*(ind.position - UE[:2])))
    assert np.mean(e_gls) < 0.8 * np.mean(e_ind)


def test_isotropic_ue_model_for_handsets():
    """An isotropic UE seen through the leg dipoles: ``ue_dipole=False`` fits position, P₀ and n only."""
    pos, att, g = _flight(None, noise_db=0.5)
    f = fit_path_loss_polarimetric(pos, att, g, np.array([-10.0, 10.0]), ue_height=1.0, ue_dipole=False,
                                   shadowing_sigma_db=4.0, sigma_db=0.5)
    assert np.hypot(*(f.position - UE[:2])) < 0.5 and f.ue_axis is None
    assert f.exponent == pytest.approx(2.3, abs=0.05) and np.all(np.isfinite(f.cov))
    cfg = MissionConfig.from_dict(mission_dict(localise={"fit_model": "polarimetric", "ue_antenna": "isotropic"}))
    loc = Localiser(cfg)
    ue = cfg.ues[0].ue_id
    rows = [(ue, 1.0 * i, k, float(g[i, k]), *pos[i], *att[i]) for i in range(len(pos)) for k in (0, 1)]
    loc.add(rows)
    assert np.hypot(*(np.array(loc.estimate(ue, final=True).path_loss) - UE[:2])) < 0.5
    loc.add([(r[0], r[1] + 1e4, *r[2:]) for r in rows[: len(rows) // 10]])  # a warm update without an axis
    assert np.hypot(*(np.array(loc.estimate(ue).path_loss) - UE[:2])) < 0.5
    with pytest.raises(MissionConfigError, match="localise.ue_antenna"):
        MissionConfig.from_dict(mission_dict(localise={"ue_antenna": "patch"}))


def test_blas_limit_is_found_once_and_reused(monkeypatch):
    """The estimator limits BLAS to one thread without re-scanning the loaded libraries on every fit (issue #18)."""
    from threadpoolctl import ThreadpoolController

    from onboard import localise

    made = []

    class Counting(ThreadpoolController):
        def __init__(self):
            made.append(1)
            super().__init__()

    monkeypatch.setattr(localise, "ThreadpoolController", Counting)
    monkeypatch.setattr(localise, "_THREADPOOLS", [])
    for _ in range(5):
        with localise._blas_one_thread():
            inside = ThreadpoolController().info()
    assert len(made) == 1
    assert all(p["num_threads"] == 1 for p in inside if p["user_api"] == "blas")


@pytest.mark.parametrize("ue_dipole", [False, True])
def test_jacobian_reuses_the_residuals_geometry_and_skips_the_axis_of_an_isotropic_ue(monkeypatch, ue_dipole):
    """Issue #18: per Jacobian, only the stepped points are evaluated (the base point is the residuals' last one),
    and without the UE's dipole the axis steps (which cannot change the model) are not evaluated at all."""
    from onboard import localise

    pos, att, g = _flight(axis_from_angles(0.4, 1.3) if ue_dipole else None, noise_db=0.5)
    ref = fit_path_loss_polarimetric(pos, att, g, np.array([-10.0, 10.0]), ue_height=1.0, ue_dipole=ue_dipole,
                                     starts=[(0.3, 1.0)])  # fmt: skip
    points = []

    def counting(ue_axis, ue_pos, *a, **k):
        points.append(ue_pos.shape[0])
        return link_gain_db(ue_axis, ue_pos, *a, **k)

    monkeypatch.setattr(localise, "link_gain_db", counting)
    f = fit_path_loss_polarimetric(pos, att, g, np.array([-10.0, 10.0]), ue_height=1.0, ue_dipole=ue_dipole,
                                   starts=[(0.3, 1.0)])  # fmt: skip
    assert f.position.tobytes() == ref.position.tobytes()  # counting changes nothing
    batches = [k for k in points if k > 1]
    assert batches and max(batches) == (4 if ue_dipole else 2), points
    assert np.hypot(*(f.position - UE[:2])) < 1.0

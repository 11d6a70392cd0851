"""The AoA and TDoA baselines (paper §V-C) against known geometry, and the 40 MHz array synthesis behind them."""

import numpy as np
import pytest

from onboard.baseline_config import BaselinesConfig
from onboard.baselines import BaselineLocaliser
from onboard.localise_aoa import C, array_positions, direction_body, direction_enu, triangulate
from onboard.localise_tdoa import fit as tdoa_fit
from onboard.mission_config import MissionConfig, MissionConfigError
from onboard.nr import SrsConfig

LAM = C / 2.4e9


def _plane_wave(pos, u):
    return np.exp(2j * np.pi / LAM * (pos @ u))


def test_aoa_of_a_plane_wave_on_the_array_matches_the_formula():
    pos = array_positions("uca", 6, LAM / 2)
    # the formula: element n of a plane wave from body direction u has phase 2π/λ·(p_n·u)
    u = np.array([np.cos(0.3) * np.cos(1.1), np.cos(0.3) * np.sin(1.1), np.sin(0.3)])
    a = _plane_wave(pos, u)
    est = direction_body(a, pos, LAM)
    assert np.degrees(np.arccos(np.clip(est @ u, -1, 1))) < 0.2


def test_aoa_rotation_sensitivity_with_uncalibrated_elements():
    """A phase error of one element biases the bearing by an amount that depends on the UAV's heading."""
    pos = array_positions("uca", 6, LAM / 2)
    cal = np.exp(1j * np.deg2rad([0, 20, 0, -15, 0, 10]))
    ue_dir_enu = np.array([1.0, 0.0, -0.4]) / np.linalg.norm([1.0, 0.0, -0.4])
    errs = []
    for yaw in np.deg2rad([0, 45, 90, 135, 180]):
        rot_ok = direction_enu(np.eye(3), (0, 0, yaw))  # body → ENU columns
        u_body = rot_ok.T @ ue_dir_enu
        est = direction_enu(direction_body(_plane_wave(pos, u_body) * cal, pos, LAM), (0, 0, yaw))
        errs.append(np.degrees(np.arctan2(est[1], est[0]) - np.arctan2(ue_dir_enu[1], ue_dir_enu[0])))
        # calibrated: exact at every heading
        ok = direction_enu(direction_body(_plane_wave(pos, u_body) * cal, pos, LAM, cal), (0, 0, yaw))
        assert np.degrees(np.arccos(np.clip(ok @ ue_dir_enu, -1, 1))) < 0.2
    assert max(np.abs(errs)) > 1.0 and np.ptp(errs) > 1.0


def test_triangulation_noise_free_is_exact():
    x = np.array([12.0, -7.0])
    p = np.array([[-50.0, -30, 25], [40, -35, 25], [30, 40, 25], [-45, 35, 25]])
    d = np.c_[x - p[:, :2], -25 * np.ones(4)]
    assert np.allclose(triangulate(p, d), x, atol=1e-6)


def test_tdoa_with_known_clock_offset_and_drift_is_exact():
    rng = np.random.default_rng(3)
    t = np.sort(rng.uniform(0, 300, 200))
    ang = t / 300 * 4 * np.pi
    p = np.c_[60 * np.cos(ang), 40 * np.sin(ang), np.full_like(t, 25.0)]
    x = np.array([-20.0, 14.0, 1.5])
    offset, slope = 1.7e-6, 2e-9  # s, s/s: the UE's clock offset and a residual drift
    toa = np.linalg.norm(p - x, axis=1) / C + offset + slope * (t - t.mean())
    f = tdoa_fit(t, p, toa, 1.5)
    assert np.hypot(f.east - x[0], f.north - x[1]) < 1e-3
    assert f.slope_m_s == pytest.approx(slope * C, rel=1e-4)
    # a 0.05 ppm drift reset every 0.8 s by TA: fitted when the TA period is known
    saw = -0.05e-6 * np.mod(t - 0.3, 0.8)
    f2 = tdoa_fit(t, p, toa + saw, 1.5, ta_period_s=0.8, phase_steps=16)
    assert np.hypot(f2.east - x[0], f2.north - x[1]) < 0.05
    assert f2.drift_ppm == pytest.approx(0.05, rel=0.02)
    f3 = tdoa_fit(t, p, toa + saw, 1.5)  # left as noise: metres, not millimetres
    assert np.hypot(f3.east - x[0], f3.north - x[1]) > 10 * np.hypot(f2.east - x[0], f2.north - x[1])


def _mission(extra):
    return {"area": {"centre": [45.0, 9.0], "extent_m": [120.0, 80.0]},
            "ue": [{"id": "UE1", "srs": {"n_cs": 0}}], **extra}


def test_mission_baselines_keys_and_errors():
    m = MissionConfig.from_dict(_mission({"baselines": {"methods": ["aoa"], "aoa": {"elements": 4, "spacing_m": 0.05,
                                                                                 "geometry": "ula"}}}))
    assert m.baselines.methods == ("aoa",) and m.baselines.aoa.elements == 4 and m.baselines.aoa.geometry == "ula"
    with pytest.raises(MissionConfigError, match="baselines.methods"):
        MissionConfig.from_dict(_mission({"baselines": {"methods": ["music"]}}))
    with pytest.raises(MissionConfigError, match="baselines.sample_rate_hz"):
        MissionConfig.from_dict(_mission({"baselines": {"sample_rate_hz": 80e6}}))
    with pytest.raises(MissionConfigError, match="baselines.aoa.calibration_deg"):
        MissionConfig.from_dict(_mission({"baselines": {"aoa": {"elements": 3, "calibration_deg": [1, 2]}}}))
    assert (m.baselines.uri, m.baselines.device) == ("", "lawnhil-array")  # the SDR's URI, the harness's device
    m = MissionConfig.from_dict(_mission({"baselines": {"uri": "ip:192.168.2.2", "device": "cf-ad9361-lpc"}}))
    assert (m.baselines.uri, m.baselines.device) == ("ip:192.168.2.2", "cf-ad9361-lpc")
    with pytest.raises(MissionConfigError, match="baselines.device: .*must not be empty"):
        MissionConfig.from_dict(_mission({"baselines": {"device": ""}}))
    with pytest.raises(MissionConfigError, match="baselines.uri: expected a string"):
        MissionConfig.from_dict(_mission({"baselines": {"uri": 5}}))


def test_synthesised_40mhz_array_localises_noise_free_geometry():
    from rf_emulator.antenna import Dipole
    from rf_emulator.array import UavArray
    from rf_emulator.scene import Environment, RfScene, UavPose
    from rf_emulator.ue import Ue
    from rf_emulator.wideband import WidebandArrayReceiver, WidebandSettings

    ues = [Ue(ue_id=f"UE{i}", srs=SrsConfig(n_cs=2 * i, n_id=5, n_shift=3), position_enu=np.array(p),
              tx_power_dbm=0.0, drift_ppm=0.0, antenna=Dipole(isotropic=True))
           for i, p in enumerate([[-38, 21, 1.5], [31, 25, 1.5]])]
    sc = RfScene(ues, np.array([350.0, 250.0, 35.0]), Environment(model="RMa", los="los", shadowing=False,
                                                                   multipath=False), rng=np.random.default_rng(1))
    rx = WidebandArrayReceiver(sc, UavArray.build("uca", 6, 0.0625), WidebandSettings(rx_offset_s=-1.2e-6),
                               rng=np.random.default_rng(2))
    assert rx.nfft == 2048 and rx.cp_samples(13) == 144
    loc = BaselineLocaliser(BaselinesConfig(methods=("aoa", "tdoa")), {u.ue_id: u.srs for u in ues}, 2.4e9)
    for j in range(16):
        a = j / 16 * 2 * np.pi
        pos, yaw = np.array([50 * np.cos(a), 35 * np.sin(a), 25.0]), 1.7 * a
        k = j * 2000
        y, tw = rx.occasion(k, UavPose(position_enu=pos, velocity_enu=np.zeros(3), roll=0.02, pitch=-0.03, yaw=yaw))
        assert y.shape == (6, 2048 + 144)
        if j == 0:  # the synthesised array response against the plane-wave formula e^{j2π/λ·(p_n·u)}
            m = loc.add(y, tw, rx.cp_samples(13), k % 20, k // 20, pos, (0.02, -0.03, yaw))[0]
            rot = direction_enu(np.eye(3), (0.02, -0.03, yaw))
            u = rot.T @ (ues[0].position_enu - pos) / np.linalg.norm(ues[0].position_enu - pos)
            want = _plane_wave(loc.positions_body, u)
            got = m.snapshot / m.snapshot[0] * want[0]
            assert np.max(np.abs(np.angle(got / want))) < np.deg2rad(2)
            loc.rows = {kk: [] for kk in loc.rows}
        loc.add(y, tw, rx.cp_samples(13), k % 20, k // 20, pos, (0.02, -0.03, yaw))
    for u in ues:
        est = loc.estimate(u.ue_id)
        for m in ("aoa", "tdoa"):
            assert np.hypot(*(np.array(est[m]) - u.position_enu[:2])) < 0.2, (u.ue_id, m, est)

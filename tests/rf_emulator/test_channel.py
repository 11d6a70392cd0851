"""TR 38.901 propagation (rf_emulator.channel) and mean received power / shadowing through RfScene's link report."""

from __future__ import annotations

import math

import numpy as np
import pytest

from onboard.nr import SrsConfig
from rf_emulator import channel as ch
from rf_emulator.antenna import Dipole, UavAntennas, dipole_field
from rf_emulator.scene import Environment, RfScene, UavPose
from rf_emulator.ue import Ue

FC = 2.4e9


def test_pathloss_matches_table_7_4_1_1_by_hand():
    # UMa LOS before the breakpoint: 28 + 22 log10(d3D) + 20 log10(fc/GHz)
    d2, h_bs, h_ut = 100.0, 25.0, 1.5
    d3 = math.hypot(d2, h_bs - h_ut)
    assert ch.pathloss_38901("UMa", True, d2, d3, h_bs, h_ut, FC) == pytest.approx(
        28 + 22 * math.log10(d3) + 20 * math.log10(2.4), abs=1e-9)
    # UMa NLOS: max(LOS, 13.54 + 39.08 log10 d3D + 20 log10 fc − 0.6 (h_UT − 1.5))
    nlos = 13.54 + 39.08 * math.log10(d3) + 20 * math.log10(2.4)
    assert ch.pathloss_38901("UMa", False, d2, d3, h_bs, h_ut, FC) == pytest.approx(nlos, abs=1e-9)
    # UMi NLOS: 35.3 log10 d3D + 22.4 + 21.3 log10 fc
    assert ch.pathloss_38901("UMi", False, d2, d3, h_bs, h_ut, FC) == pytest.approx(
        35.3 * math.log10(d3) + 22.4 + 21.3 * math.log10(2.4), abs=1e-9)
    # RMa LOS PL1 at 866 MHz with h = 5 m
    fc = 0.866
    pl1 = (20 * math.log10(40 * math.pi * d3 * fc / 3) + min(0.03 * 5**1.72, 10) * math.log10(d3)
           - min(0.044 * 5**1.72, 14.77) + 0.002 * math.log10(5) * d3)  # fmt: skip
    assert ch.pathloss_38901("RMa", True, d2, d3, h_bs, h_ut, 866e6) == pytest.approx(pl1, abs=1e-9)


@pytest.mark.parametrize("model", ["RMa", "UMa", "UMi"])
def test_pathloss_continuous_at_breakpoint_and_nlos_not_below_los(model):
    h_bs, h_ut = 25.0, 1.5
    d_bp = ch.breakpoint_distance(model, h_bs, h_ut, FC)
    below = ch.pathloss_38901(model, True, d_bp * 0.9999, math.hypot(d_bp * 0.9999, 23.5), h_bs, h_ut, FC)
    above = ch.pathloss_38901(model, True, d_bp * 1.0001, math.hypot(d_bp * 1.0001, 23.5), h_bs, h_ut, FC)
    assert above == pytest.approx(below, abs=0.05)
    for d in (20.0, 80.0, 300.0, 2000.0):
        d3 = math.hypot(d, 23.5)
        assert ch.pathloss_38901(model, False, d, d3, h_bs, h_ut, FC) >= ch.pathloss_38901(
            model, True, d, d3, h_bs, h_ut, FC)
    with pytest.raises(ValueError, match="model"):
        ch.pathloss_38901("SMa", True, 10, 20, 25, 1.5, FC)


def test_los_probability_table_7_4_2_1():
    assert ch.los_probability("UMa", 10.0) == 1.0
    d = 100.0
    assert ch.los_probability("UMa", d) == pytest.approx(18 / d + math.exp(-d / 63) * (1 - 18 / d))
    assert ch.los_probability("UMi", d) == pytest.approx(18 / d + math.exp(-d / 36) * (1 - 18 / d))
    assert ch.los_probability("RMa", d) == pytest.approx(math.exp(-(d - 10) / 1000))


def _ring_scene(model, los, n_ue=1, shadowing=False, multipath=True, seed=0, fc=FC, spacing_m=0.0):
    """``n_ue`` isotropic UEs on a north-south line ``spacing_m`` apart from the origin (all at it by default)."""
    rng = np.random.default_rng(seed)
    ues = [Ue(i, SrsConfig(c_srs=1, b_srs=1, n_rrc=0, n_shift=1), position_enu=[0.0, -i * spacing_m, 1.5],
              drift_ppm=0.0, antenna=Dipole(isotropic=True)) for i in range(n_ue)]  # fmt: skip
    env = Environment(model=model, los="los" if los else "nlos", shadowing=shadowing, multipath=multipath)
    return RfScene(ues, [1000.0, 0, 25], env, carrier_hz=fc, rng=rng, uav_antennas=UavAntennas.isotropic(),
                   noise="off")


@pytest.mark.parametrize("model", ["RMa", "UMa", "UMi"])
@pytest.mark.parametrize("los", [True, False])
def test_mean_received_power_follows_the_model_within_half_a_db(model, los):
    """Mean over many UAV positions (fading averaged) of the received SRS power against P_tx − PL(d)."""
    rng = np.random.default_rng(5)
    for d2 in (40.0, 150.0, 600.0):
        scene = _ring_scene(model, los, n_ue=4, seed=int(d2))
        p = []
        for _ in range(150):
            az = rng.uniform(0, 2 * np.pi)
            pose = UavPose(position_enu=[d2 * np.cos(az), d2 * np.sin(az), 25.0], yaw=rng.uniform(0, 6.28))
            p += [10 ** (lk["rx_power_dbm"] / 10) for lk in scene.link_report(0.0, pose)]
        measured = 10 * np.log10(np.mean(p))
        d3 = math.hypot(d2, 25.0 - 1.5 - 0.15)
        expected = 10.0 - ch.pathloss_38901(model, los, d2, d3, 25.0, 1.5, FC)
        assert measured == pytest.approx(expected, abs=0.5), (model, los, d2)


@pytest.mark.parametrize("model,los", [("UMa", False), ("UMi", True)])
def test_shadowing_sigma_and_decorrelation_distance_recovered(model, los):
    sigma = ch.shadow_sigma_db(model, los)
    d_cor = ch.sf_decorrelation_m(model, los)
    # 40 UEs 40·d_cor apart: independent realisations of the field along the same UAV line
    scene = _ring_scene(model, los, n_ue=40, shadowing=True, multipath=False, seed=3, spacing_m=40 * d_cor)
    step = d_cor / 5
    xs = np.arange(0, 25 * d_cor, step)
    sf = np.array([[lk["shadowing_db"] for lk in scene.link_report(0.0, UavPose(position_enu=[x, 500.0, 25.0]))
                    if lk["antenna"] == 0] for x in xs]).T  # (ue, position)  # fmt: skip
    assert np.std(sf) == pytest.approx(sigma, rel=0.08)
    # autocorrelation exp(−Δ/d_cor): read d_cor off the lag where it falls to 1/e (averaged over UEs)
    z = sf  # zero mean by construction: no per-line mean removal (it biases short lines)
    rho = np.array([np.mean(z[:, : len(xs) - k] * z[:, k:]) for k in range(0, 12)]) / np.mean(z * z)
    k = np.nonzero(rho < np.exp(-1))[0][0]
    frac = (rho[k - 1] - np.exp(-1)) / (rho[k - 1] - rho[k])
    d_est = (k - 1 + frac) * step
    assert d_est == pytest.approx(d_cor, rel=0.2)
    # spatially consistent: coming back to a place gives the same value
    again = scene.link_report(7.0, UavPose(position_enu=[xs[17], 500.0, 25.0]))[0]["shadowing_db"]
    assert again == pytest.approx(sf[0, 17])


def test_o2i_car_loss_statistics():
    rng = np.random.default_rng(1)
    loss = np.array([ch.o2i_car_loss_db(rng) for _ in range(4000)])
    assert np.mean(loss) == pytest.approx(9.0 + 0.0, abs=0.4)  # clipping at 0 dB moves the mean by < 0.1 dB
    assert np.std(loss) == pytest.approx(5.0, abs=0.4)


def test_building_blocks_los_geometry():
    bld = ch.Building(((10, -5), (20, -5), (20, 5), (10, 5)), height_m=15.0)
    ue = np.array([0.0, 0.0, 1.5])
    assert ch.los_blocked(ue, np.array([40.0, 0.0, 25.0]), (bld,))  # through the block at ~8-15 m height
    assert not ch.los_blocked(ue, np.array([40.0, 0.0, 80.0]), (bld,))  # over the roof
    assert not ch.los_blocked(ue, np.array([0.0, 40.0, 25.0]), (bld,))  # beside it


def test_thermal_noise_ktb():
    # −174 dBm/Hz + 10 log10(1.44 MHz) + 7 dB
    p = 10 * math.log10(ch.thermal_noise_w(1.44e6, 7.0)) + 30
    assert p == pytest.approx(-174 + 10 * math.log10(1.44e6) + 7, abs=0.05)


def test_half_wave_dipole_pattern():
    axis = np.array([0.0, 0.0, 1.0])
    f, pol = dipole_field(axis, np.array([[1.0, 0, 0], [0, 0, 1.0], [np.sqrt(0.5), 0, np.sqrt(0.5)]]))
    assert f[0] ** 2 == pytest.approx(1.64)  # 2.15 dBi broadside
    assert f[1] == pytest.approx(0.0, abs=1e-6)  # null along the axis
    assert f[2] ** 2 == pytest.approx(1.64 * math.cos(math.pi / 2 * math.sqrt(0.5)) ** 2 / 0.5)
    assert np.allclose(pol[0], [0, 0, 1])


@pytest.mark.parametrize("model", ["RMa", "UMa", "UMi"])
def test_array_forms_agree_with_the_scalar_functions(model):
    d2 = np.array([5.0, 15.0, 30.0, 120.0, 900.0, 4000.0])
    h_ut = np.array([1.5, 1.5, 14.0, 1.5, 20.0, 1.5])
    for los in (True, False):
        assert np.allclose(ch.los_probability_array(model, d2, h_ut), [ch.los_probability(model, d, h)
                                                                        for d, h in zip(d2, h_ut)])  # fmt: skip
        assert np.allclose(ch.shadow_sigma_array(model, los, d2, 25.0, h_ut, FC),
                           [ch.shadow_sigma_db(model, los, d, 25.0, h, FC) for d, h in zip(d2, h_ut)])  # fmt: skip


def test_scene_takes_los_from_buildings_and_adds_car_loss():
    bld = ch.Building(((10, -5), (20, -5), (20, 5), (10, 5)), height_m=15.0)
    ues = [Ue(1, SrsConfig(c_srs=1, b_srs=1, n_shift=1), position_enu=[0.0, 0.0, 1.5]),
           Ue(2, SrsConfig(c_srs=1, b_srs=1, n_shift=1, n_cs=3), position_enu=[0.0, 0.0, 1.5], in_car=True)]
    scene = RfScene(ues, [500.0, 0, 25], Environment(model="UMi", buildings=(bld,)), rng=np.random.default_rng(0))
    behind = scene.link_report(0.0, UavPose(position_enu=[40.0, 0.0, 25.0]))
    clear = scene.link_report(0.0, UavPose(position_enu=[0.0, 40.0, 25.0]))
    assert not behind[0]["los"] and clear[0]["los"]
    d3 = math.hypot(40.0, 23.5)
    assert behind[0]["pathloss_db"] == pytest.approx(ch.pathloss_38901("UMi", False, 40.0, d3, 25.0, 1.5, 2.4e9))
    assert behind[2]["o2i_db"] > 0 and behind[0]["o2i_db"] == 0  # the UE in the car
    assert behind[2]["mean_rx_power_dbm"] == pytest.approx(
        behind[0]["mean_rx_power_dbm"] - behind[2]["o2i_db"] + behind[0]["shadowing_db"] - behind[2]["shadowing_db"])


def _anchor_scene(anchor, ue_xy, seed, waypoints=None):
    """UMa forced LOS (σ_SF = 4 dB at every distance): shadowing_db is σ times the field value."""
    ues = [Ue(i, SrsConfig(c_srs=1, b_srs=1, n_rrc=0, n_shift=1), drift_ppm=0.0, antenna=Dipole(isotropic=True),
              **({"waypoints": waypoints} if waypoints is not None else {"position_enu": [x, y, 1.5]}))
           for i, (x, y) in enumerate(ue_xy)]  # fmt: skip
    kw = {} if anchor is None else {"shadowing_anchor": anchor}
    env = Environment(model="UMa", los="los", shadowing=True, multipath=False, **kw)
    return RfScene(ues, [1000.0, 0, 25], env, carrier_hz=FC, rng=np.random.default_rng(seed),
                   uav_antennas=UavAntennas.isotropic(), noise="off")  # fmt: skip


def _sf(scene, t, uav_xy):
    return np.array([[lk["shadowing_db"] for lk in scene.link_report(t, UavPose(position_enu=[x, y, 25.0]))
                      if lk["antenna"] == 0] for x, y in uav_xy]).T  # (ue, UAV position)  # fmt: skip


def test_shadowing_anchored_at_the_ue_is_a_per_link_constant_with_the_models_sigma():
    """TR 38.901 §7.6.3.1: with shadowing_anchor="ue" the field is read at the UE, so a static UE keeps its
    shadowing wherever the UAV flies; across UEs and seeds it still has σ_SF (Table 7.5-6: 4 dB UMa LOS)."""
    sigma = ch.shadow_sigma_db("UMa", True)
    g = np.random.default_rng(0)
    uav_xy = g.uniform(-300, 300, (12, 2))
    per_ue = []
    for seed in (1, 2, 3):
        ue_xy = g.uniform(-200, 200, (80, 2))
        sf = _sf(_anchor_scene("ue", ue_xy, seed), 0.0, uav_xy)
        assert np.ptp(sf, axis=1).max() < 1e-9  # the same at every UAV position
        per_ue.append(sf[:, 0])
    assert np.std(np.concatenate(per_ue)) == pytest.approx(sigma, rel=0.15)


def test_link_field_has_unit_variance_and_separable_exponential_correlation():
    """channel.LinkField: E[f²] = 1 and E[f(x, p)·f(x + Δx, p + Δp)] = exp(−|Δx|/d_ue)·exp(−|Δp|/d_uav), over many
    independent fields (one pair of links each); with d_uav None the UAV's position does not matter."""
    rng = np.random.default_rng(8)
    d_ue, d_uav = 37.0, 60.0
    cases = {(0.0, 0.0): 1.0, (37.0, 0.0): math.exp(-1), (0.0, 60.0): math.exp(-1), (37.0, 60.0): math.exp(-2)}
    x0, p0 = np.array([10.0, -5.0]), np.array([-40.0, 25.0])
    for (dx, dp), rho in cases.items():
        fields = [ch.LinkField(g, d_ue, d_uav) for g in rng.spawn(3000)]
        a = np.array([f(x0, p0) for f in fields])
        b = np.array([f(x0 + [dx, 0.0], p0 + [0.0, dp]) for f in fields])
        assert np.mean(a * a) == pytest.approx(1.0, abs=0.08)
        assert np.mean(a * b) == pytest.approx(rho, abs=0.06), (dx, dp)
    static = ch.LinkField(np.random.default_rng(1), d_ue)
    assert static(x0, p0) == static(x0, p0 + [500.0, -300.0])
    with pytest.raises(ValueError, match="d_uav_m"):
        ch.LinkField(rng, d_ue, 0.0)


@pytest.mark.parametrize("anchor", ["uav", "ue"])
def test_shadowing_is_spatially_consistent_across_ues(anchor):
    """TR 38.901 §7.6.3.1: the shadowing of UEs Δ apart correlates as exp(−Δ/d_cor) (both anchors); UEs at one
    spot (phones in one car) are shadowed alike wherever the UAV is."""
    d_cor = ch.sf_decorrelation_m("UMa", True)
    far = 30 * d_cor  # pairs this far from each other are independent
    ue_xy = [(i * far, j * (d_cor if k else 0.0) + k * 0.5 * far) for i in range(30) for k in (0, 1) for j in (0, 1)]
    # UE 4i: a pair's first UE; 4i+1 at the same spot; 4i+2, 4i+3 half a grid away, d_cor apart
    pairs_d, pairs_0 = [], []
    for seed in (1, 2, 3, 4):
        sf = _sf(_anchor_scene(anchor, ue_xy, seed), 0.0, [(40.0, -60.0), (900.0, 300.0)])
        assert np.array_equal(sf[0::4], sf[1::4])  # co-located UEs: equal at every UAV position
        pairs_d.append(sf[2::4]), pairs_0.append(sf[3::4])
    a, b = np.concatenate(pairs_d).ravel(), np.concatenate(pairs_0).ravel()
    rho = np.mean(a * b) / math.sqrt(np.mean(a * a) * np.mean(b * b))
    assert rho == pytest.approx(math.exp(-1), abs=0.15)


def test_los_state_is_a_field_over_links_co_located_ues_share_it():
    """§7.6.3.3 with no buildings: the LOS state is drawn from a spatially consistent field against the LOS
    probability; UEs at one spot see the same state at every UAV position, and it changes as the UAV flies."""
    ues = [Ue(i, SrsConfig(c_srs=1, b_srs=1, n_rrc=0, n_shift=1), position_enu=[x, 0.0, 1.5], drift_ppm=0.0,
              antenna=Dipole(isotropic=True)) for i, x in enumerate((0.0, 0.0))]  # fmt: skip
    env = Environment(model="UMa", los="auto", shadowing=False, multipath=False)
    scene = RfScene(ues, [1000.0, 0, 25], env, carrier_hz=FC, rng=np.random.default_rng(7),
                    uav_antennas=UavAntennas.isotropic(), noise="off")  # fmt: skip
    xs = np.linspace(-400, 400, 81)
    los = np.array([[lk["los"] for lk in scene.link_report(0.0, UavPose(position_enu=[x, 150.0, 25.0]))
                     if lk["antenna"] == 0] for x in xs]).T  # fmt: skip
    assert np.array_equal(los[0], los[1])
    assert 0 < los[0].sum() < len(xs)  # both states along 800 m at 150 m off (P_LOS ≈ 0.2…0.5)


def test_shadowing_anchored_at_the_ue_varies_as_the_ue_moves_and_uav_anchor_is_the_default():
    d_cor = ch.sf_decorrelation_m("UMa", True)
    wp = np.array([[0.0, 0.0, 0.0, 1.5], [100.0, 20 * d_cor, 0.0, 1.5]])  # 20 d_cor in 100 s
    ts = np.linspace(0, 100, 60)
    moving = np.array([_sf(_anchor_scene("ue", [(0, 0)], 4, waypoints=wp), t, [(50.0, 50.0)])[0, 0] for t in ts])
    assert np.std(moving) > 0.5 * ch.shadow_sigma_db("UMa", True)
    # "uav" is the default and unchanged: the shadowing moves with the UAV
    uav_xy = np.stack([np.linspace(0, 20 * d_cor, 40), np.full(40, 500.0)], axis=1)
    default = _sf(_anchor_scene(None, [(0, 0), (10, 5)], 5), 0.0, uav_xy)
    assert np.array_equal(default, _sf(_anchor_scene("uav", [(0, 0), (10, 5)], 5), 0.0, uav_xy))
    assert np.std(default, axis=1).min() > 0.5 * ch.shadow_sigma_db("UMa", True)
    with pytest.raises(ValueError, match="shadowing_anchor"):
        Environment(shadowing_anchor="gnb")

"""RfScene synthesis against geometry and physics: arrival delays and TA, Doppler, antenna correlation, power."""

from __future__ import annotations

import math

import numpy as np
import pytest
from scipy.special import j0

from onboard.nr import SrsConfig, fft_size_for, srs_grid, symbol_layout
from rf_emulator import channel as ch
from rf_emulator.antenna import Dipole, UavAntennas
from rf_emulator.pluto import Ad9361RxModel, StandaloneTimeline, VirtualPluto
from rf_emulator.scene import Environment, RfScene, UavPose
from rf_emulator.ue import Interferer, Traffic, Ue

FS = 3.84e6
FC = 2.4e9
N = fft_size_for(FS, 1)
CFG = SrsConfig(c_srs=1, b_srs=1, n_rrc=0, n_shift=1)


def clean_scene(ues, antennas=None, multipath=False, gnb=(-400.0, 300.0, 25.0), **kw):
    env = Environment(model="UMa", los="los", shadowing=False, multipath=multipath, **kw)
    return RfScene(ues, gnb, env, carrier_hz=FC, rng=np.random.default_rng(2), noise="off",
                   uav_antennas=antennas or UavAntennas.isotropic())


def comb_response(y, slot, shift, cfg=CFG, n_rb=10, first_slot=0):
    """Y/X on the SRS comb of ``slot``'s SRS symbol, window started ``shift`` samples after its nominal start;
    ``y`` starts at slot ``first_slot``."""
    frame, in_frame = divmod(slot, 20)
    starts, cps = symbol_layout(N, 1, in_frame)
    s = (slot - first_slot) * 1920 + starts[13] + cps[13] + shift
    spec = np.fft.fft(y[s : s + N]) / np.sqrt(N)
    k = cfg.subcarriers(in_frame, frame=frame)
    x = srs_grid(cfg, n_rb, in_frame, frame)[k, 13] * np.sqrt(N / cfg.m_sc_b)
    return spec[(k - 60) % N] / x, (k - 60) * 30e3


def delay_from_slope(h, f):
    ph = np.unwrap(np.angle(h))
    return -np.polyfit(f, ph, 1)[0] / (2 * np.pi)


def test_arrival_delay_follows_geometry_and_timing_advance():
    ue_pos = np.array([60.0, 20.0, 1.5])
    gnb = np.array([-400.0, 300.0, 25.0])
    ue = Ue(1, CFG, position_enu=ue_pos, drift_ppm=0.0)
    scene = clean_scene([ue], gnb=gnb)
    pose = UavPose(position_enu=[0.0, 0.0, 25.0])
    y = scene.synthesise(0.0, 4 * 1920, FS, int(FC), lambda t: pose)
    ant, _ = scene.antennas.world(pose.position_enu, pose.rotation)
    for a in range(2):
        expected = (np.linalg.norm(ant[a] - ue_pos) - np.linalg.norm(gnb - ue_pos)) / ch.C  # (d_UAV − d_gNB)/c
        assert expected < -1e-6  # the UAV is much closer than the gNB: the SRS arrives early
        shift = int(math.floor(expected * FS))
        h, f = comb_response(y[a], 2, shift)
        tau = delay_from_slope(h, f) + shift / FS
        assert tau == pytest.approx(expected, abs=1e-9)
        assert scene.link_report(2.5e-3, pose)[a]["delay_s"] == pytest.approx(expected, abs=1e-12)


def test_clock_drift_accumulates_until_the_timing_advance_update():
    ue = Ue(1, CFG, position_enu=[30.0, 0.0, 1.5], drift_ppm=0.05, ta_period_s=0.5, ta_phase_s=0.0)
    scene = clean_scene([ue])
    pose = UavPose(position_enu=[0.0, 0.0, 25.0])
    taus = []
    for t0 in (0.0, 0.4):
        y = scene.synthesise(t0, 4 * 1920, FS, int(FC), lambda t: pose)
        k = int(round(t0 / 0.5e-3))
        h, f = comb_response(y[0], 2 + k, -8, first_slot=k)
        taus.append(delay_from_slope(h, f))
    # 0.05 ppm over 0.4 s: the UE transmits 20 ns early (fast clock) until the next TA update
    assert taus[1] - taus[0] == pytest.approx(-0.05e-6 * 0.4, abs=1e-9)


@pytest.mark.parametrize("held", [False, True])
def test_doppler_follows_the_uav_velocity(held):
    """``held``: the pose is held outside the capture, as the harness's timeline does for the future."""
    ue_pos = np.array([60.0, 10.0, 1.5])
    v = np.array([6.0, 0.0, 0.0])
    n_slots = 60

    def pose_fn(t):
        t = min(max(t, 0.0), n_slots * 0.5e-3) if held else t
        return UavPose(position_enu=np.array([0.0, 0.0, 25.0]) + v * t, velocity_enu=v)

    scene = clean_scene([Ue(1, CFG, position_enu=ue_pos, drift_ppm=0.0)])
    y = scene.synthesise(0.0, n_slots * 1920, FS, int(FC), pose_fn)
    phases = [np.angle(np.mean(comb_response(y[0], s, -8)[0] * np.exp(0j))) for s in range(1, n_slots - 1)]
    slope = np.polyfit(np.arange(len(phases)) * 0.5e-3, np.unwrap(phases), 1)[0] / (2 * np.pi)
    u = (ue_pos - pose_fn(0.015).position_enu) / np.linalg.norm(ue_pos - pose_fn(0.015).position_enu)
    expected = float(v @ u) * FC / ch.C  # ν = v·û/λ, positive when approaching
    assert expected > 30
    assert slope == pytest.approx(expected, abs=0.5)
    assert scene.link_report(0.015, pose_fn(0.015))[0]["doppler_hz"] == pytest.approx(expected, rel=0.01)


@pytest.mark.parametrize("traffic", [None, Traffic()])
def test_cfo_shifts_the_phase_at_its_frequency(traffic):
    scene = clean_scene([Ue(1, CFG, position_enu=[40.0, 0.0, 1.5], drift_ppm=0.0, cfo_hz=250.0, traffic=traffic)])
    pose = UavPose(position_enu=[0.0, 0.0, 25.0])
    y = scene.synthesise(0.0, 40 * 1920, FS, int(FC), lambda t: pose)
    ph = [np.angle(np.mean(comb_response(y[0], s, -8)[0])) for s in range(1, 39)]
    assert np.polyfit(np.arange(38) * 0.5e-3, np.unwrap(ph), 1)[0] / (2 * np.pi) == pytest.approx(250.0, abs=0.5)


@pytest.mark.parametrize("spacing_wl", [0.1, 0.25, 0.383, 0.6, 2.4])
def test_two_antenna_correlation_against_spacing(spacing_wl):
    """Rich scattering arriving from all azimuths near the horizon: the envelope correlation is J0(2πd/λ)."""
    lam = ch.C / FC
    ues = [Ue(i, CFG, position_enu=[0.0, 0.0, 1.5], antenna=Dipole(isotropic=True), drift_ppm=0.0)
           for i in range(250)]  # fmt: skip
    env = Environment(model="UMa", los="nlos", shadowing=False, multipath=True, delay_spread_s=1.5e-6)
    scene = RfScene(ues, [500.0, 0, 25], env, carrier_hz=FC, rng=np.random.default_rng(11), noise="off",
                    uav_antennas=UavAntennas.isotropic(spacing_wl * lam))
    h = np.stack(list(scene.channel_response(0.0, UavPose(position_enu=[0.0, 0.0, 3.0])).values()))  # (U, 2, M)
    h0, h1 = h[:, 0, :].ravel(), h[:, 1, :].ravel()
    rho = np.vdot(h1, h0) / np.sqrt(np.vdot(h0, h0).real * np.vdot(h1, h1).real)
    assert rho.real == pytest.approx(j0(2 * np.pi * spacing_wl), abs=0.12)
    assert abs(rho.imag) < 0.12


def test_synthesised_srs_matches_the_channel_response_and_link_budget():
    rng = np.random.default_rng(4)
    ue = Ue.random(7, CFG, [35.0, -20.0, 1.5], rng, drift_ppm=0.0, cfo_hz=0.0)
    scene = clean_scene([ue], antennas=UavAntennas(), multipath=True)
    pose = UavPose(position_enu=[0.0, 0.0, 25.0], roll=0.1, pitch=-0.05, yaw=1.0)
    y = scene.synthesise(0.0, 4 * 1920, FS, int(FC), lambda t: pose)
    h_true = scene.channel_response(2.25e-3, pose)[7]
    links = scene.link_report(2.25e-3, pose)
    shift = int(math.floor(links[0]["delay_s"] * FS))
    for a in range(2):
        h, _ = comb_response(y[a], 2, shift)
        assert np.allclose(np.abs(h), np.abs(h_true[a]) * np.sqrt(10 ** ((10 - 30) / 10)), rtol=0.02)
        sym = y[a][2 * 1920 + 1783 + 9 + shift : 2 * 1920 + 1783 + 9 + shift + N]
        assert 10 * np.log10(np.mean(np.abs(sym) ** 2)) + 30 == pytest.approx(links[a]["rx_power_dbm"], abs=0.1)


def test_ues_of_different_bandwidths_in_one_scene():
    """A UE with wide traffic next to an SRS-only UE: each SRS is still exactly its channel. The two UEs sit
    symmetrically about the UAV–gNB line, so their SRS arrive aligned (no leakage between misaligned symbols)."""
    wide = Ue(1, SrsConfig(c_srs=1, b_srs=1, n_rrc=1, n_shift=1), position_enu=[30.0, 20.0, 1.5],
              drift_ppm=0.0, traffic=Traffic(rb_start=1, n_rb=8))  # fmt: skip
    odd = SrsConfig(c_srs=1, b_srs=1, n_rrc=0, n_shift=1, k_tc_bar=1)  # its comb reaches the band's last subcarrier
    narrow = Ue(2, odd, position_enu=[30.0, -20.0, 1.5], drift_ppm=0.0, antenna=Dipole(np.array([1.0, 0, 0])))
    scene = clean_scene([wide, narrow], antennas=UavAntennas(), multipath=True, gnb=(-400.0, 0.0, 25.0))
    pose = UavPose(position_enu=[0.0, 0.0, 25.0])
    y = scene.synthesise(0.0, 4 * 1920, FS, int(FC), lambda t: pose)
    h_true = scene.channel_response(2.25e-3, pose)[2]
    shift = int(math.floor(scene.link_report(2.25e-3, pose)[2]["delay_s"] * FS))
    for a in range(2):
        h, _ = comb_response(y[a], 2, shift, cfg=odd)
        assert np.allclose(np.abs(h), np.abs(h_true[a]) * np.sqrt(1e-2), rtol=0.02)
    # and the SRS of the UE with traffic, synthesised slot-wise
    h_wide = scene.channel_response(2.25e-3, pose)[1]
    shift = int(math.floor(scene.link_report(2.25e-3, pose)[0]["delay_s"] * FS))
    for a in range(2):
        h, _ = comb_response(y[a], 2, shift, cfg=wide.srs)
        assert np.allclose(np.abs(h), np.abs(h_wide[a]) * np.sqrt(1e-2), rtol=0.02)


def test_same_seed_same_bytes_and_noise_level():
    def build(seed, noise):
        ues = [Ue.random(i, SrsConfig(c_srs=1, b_srs=1, n_rrc=i % 2, k_tc_bar=i % 2, n_cs=3 * (i // 2)),
                         [20.0 * i, 10.0, 1.5], np.random.default_rng(seed + i)) for i in range(4)]  # fmt: skip
        return RfScene(ues, [300, 0, 25], Environment(model="UMi"), rng=np.random.default_rng(seed), noise=noise)

    pose = UavPose(position_enu=[10.0, 0.0, 25.0], velocity_enu=[3.0, 0, 0])
    a = build(1, "pool").synthesise(0.2, 20000, FS, int(FC), lambda t: pose)
    b = build(1, "pool").synthesise(0.2, 20000, FS, int(FC), lambda t: pose)
    c = build(2, "pool").synthesise(0.2, 20000, FS, int(FC), lambda t: pose)
    assert a.tobytes() == b.tobytes() and a.tobytes() != c.tobytes()
    for noise in ("pool", "exact"):
        quiet = RfScene([], [0, 0, 0], rng=np.random.default_rng(3), noise=noise, noise_figure_db=7.0)
        z = quiet.synthesise(0.0, 200_000, FS, int(FC), lambda t: pose)
        p_dbm = 10 * np.log10(np.mean(np.abs(z) ** 2)) + 30
        assert p_dbm == pytest.approx(-174 + 10 * np.log10(FS) + 7, abs=0.1)


def test_noise_floor_through_the_pluto_in_lsb():
    quiet = RfScene([], [0, 0, 0], rng=np.random.default_rng(3), noise="exact")
    sdr = VirtualPluto(quiet, StandaloneTimeline(0.0), model=Ad9361RxModel(dc_offset_lsb=0.0, full_scale_dbm=0.0),
                       rx_rf_bandwidth=56_000_000, rx_lo=int(FC))  # fmt: skip
    sdr.gain_control_mode_chan0 = "manual"
    sdr.rx_hardwaregain_chan0 = 70
    sdr.rx_buffer_size = 100_000
    x = sdr.rx()[0]
    expected = 2048 * math.sqrt(ch.thermal_noise_w(FS, 7.0) / 10 ** ((0.0 - 70 - 30) / 10))
    assert np.sqrt(np.mean(np.abs(x) ** 2)) == pytest.approx(expected, rel=0.03)


def test_traffic_fills_the_other_symbols_and_interferers_show_at_their_offset():
    pose = UavPose(position_enu=[0.0, 0.0, 25.0])
    plain = clean_scene([Ue(1, CFG, position_enu=[30.0, 0, 1.5], drift_ppm=0.0)], gnb=(30.0, 0, 25))
    busy = clean_scene([Ue(1, CFG, position_enu=[30.0, 0, 1.5], drift_ppm=0.0, traffic=Traffic())], gnb=(30.0, 0, 25))
    y0 = plain.synthesise(0.0, 3 * 1920, FS, int(FC), lambda t: pose)[0]
    y1 = busy.synthesise(0.0, 3 * 1920, FS, int(FC), lambda t: pose)[0]
    mid = slice(1920 + 300, 1920 + 1700)  # symbols 2..12 of slot 1
    assert np.mean(np.abs(y0[mid]) ** 2) == 0.0
    srs_p = np.mean(np.abs(y1[1920 + 1792 : 1920 + 1920]) ** 2)
    assert np.mean(np.abs(y1[mid]) ** 2) == pytest.approx(srs_p, rel=0.5)
    intf = Interferer(position_enu=[50.0, 0, 2.0], offset_hz=200e3, power_dbm=0.0)
    scene = RfScene([], [0, 0, 0], Environment(model="UMa"), carrier_hz=FC, rng=np.random.default_rng(1),
                    noise="off", interferers=[intf])
    z = scene.synthesise(0.0, 38400, FS, int(FC), lambda t: pose)[0]
    spec = np.abs(np.fft.fftshift(np.fft.fft(z))) ** 2
    f = np.fft.fftshift(np.fft.fftfreq(len(z), 1 / FS))
    assert abs(f[np.argmax(spec)] - 200e3) < 2e3
    assert np.sum(spec[np.abs(f - 200e3) < 5e3]) / np.sum(spec) > 0.95


def _field_scene():
    rng = np.random.default_rng(11)
    ues = [Ue.random(f"u{i}", SrsConfig(c_srs=1, b_srs=1, n_rrc=i % 2, k_tc_bar=i % 2, n_cs=3 * (i // 2)),
                     [rng.uniform(-60, 60), rng.uniform(-40, 40), 1.5], rng) for i in range(4)]  # fmt: skip
    env = Environment(model="UMa", multipath=True, shadowing=True)
    return RfScene(ues, [500.0, 200.0, 25.0], env, carrier_hz=FC, rng=np.random.default_rng(5), noise="off")


def _flying(t):
    return UavPose(position_enu=[-50.0 + 5.0 * t, 0.0, 25.0], velocity_enu=[5.0, 0.0, 0.0], yaw=np.pi / 2)


@pytest.mark.parametrize("t0", [0.0, 0.043])
def test_two_contiguous_captures_equal_one_of_twice_the_length(t0):
    """Large scale on the global grid k·LARGE_SCALE_STEP_S: cutting the stream into captures changes only the
    pose sampling of the small-scale geometry (it was ~2 % when large scale was taken at each capture's ends)."""
    n = 38400
    whole = _field_scene().synthesise(t0, 2 * n, FS, int(FC), _flying)
    s = _field_scene()
    parts = np.concatenate([s.synthesise(t0, n, FS, int(FC), _flying),
                            s.synthesise(t0 + n / FS, n, FS, int(FC), _flying)], axis=1)  # fmt: skip
    assert np.linalg.norm(parts - whole) / np.linalg.norm(whole) < 1e-3


def test_cached_large_scale_is_not_reused_for_another_trajectory():
    """A scene that captured [t, t + 10 ms) on one trajectory gives, for the same interval on another, the bytes
    of a fresh scene on that other trajectory (the cached grid points are re-evaluated, not reused)."""
    n = 38400

    def elsewhere(t):
        return UavPose(position_enu=[30.0, 25.0 + 5.0 * t, 40.0], velocity_enu=[0.0, 5.0, 0.0])

    s = _field_scene()
    first = s.synthesise(0.1, n, FS, int(FC), _flying)
    again = s.synthesise(0.1, n, FS, int(FC), elsewhere)
    fresh = _field_scene().synthesise(0.1, n, FS, int(FC), elsewhere)
    assert again.tobytes() == fresh.tobytes() and again.tobytes() != first.tobytes()

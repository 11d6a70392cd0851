"""The car as geometry (rf_emulator.car): its primitives against their closed forms, the rays on fixed geometries
against the formulas, and the displaced power maximum on a straight overflight."""

from __future__ import annotations

import math

import numpy as np
import pytest

from onboard.nr import SrsConfig
from rf_emulator.antenna import UavAntennas
from rf_emulator.car import C, Car, fresnel, knife_edge_db, material_eta, slab_transmission
from rf_emulator.scene import Environment, RfScene, UavPose
from rf_emulator.ue import Ue

F = 866e6
LAM = C / F


def test_glass_and_ground_permittivity_follow_p2040_table_3():
    eta = material_eta("glass", F)
    assert eta.real == pytest.approx(6.31)
    assert -eta.imag == pytest.approx(17.98 * 0.0036 * 0.866**1.3394 / 0.866, rel=1e-9)
    g = material_eta("medium_dry_ground", 2e9)
    assert g.real == pytest.approx(15 * 2**-0.1) and -g.imag == pytest.approx(17.98 * 0.035 * 2**1.63 / 2)
    with pytest.raises(ValueError, match="P.2040"):
        material_eta("plastic", F)


def test_fresnel_limits_pec_and_brewster():
    te, tm = fresnel(1e12 + 0j, np.array([0.3, 0.9]))
    np.testing.assert_allclose(te, -1, atol=1e-5)
    np.testing.assert_allclose(tm, 1, atol=1e-5)
    eps = 6.31
    th_b = math.atan(math.sqrt(eps))  # Brewster: no parallel reflection
    _, tm_b = fresnel(eps + 0j, math.cos(th_b))
    assert abs(tm_b) < 1e-12


@pytest.mark.parametrize("d", [0.002, 0.004, 0.01, 0.03])
def test_slab_transmission_matches_the_lossless_closed_form(d):
    eps = 6.31
    n = math.sqrt(eps)
    q = 2 * math.pi * d / LAM * n
    want = 1 / math.sqrt(1 + 0.25 * (n - 1 / n) ** 2 * math.sin(q) ** 2)  # normal incidence
    te, tm = slab_transmission(eps + 0j, d, F, 1.0)
    assert abs(te) == pytest.approx(want, rel=1e-9) and abs(tm) == pytest.approx(want, rel=1e-9)
    half_wave = LAM / (2 * n)  # a half-wave slab is transparent
    assert abs(slab_transmission(eps + 0j, half_wave, F, 1.0)[0]) == pytest.approx(1.0, abs=1e-9)


def test_knife_edge_values_of_p526():
    assert float(knife_edge_db(0.0)) == pytest.approx(6.03, abs=0.01)  # grazing: ~6 dB
    assert float(knife_edge_db(-1.0)) == 0.0
    v = 2.4
    assert float(knife_edge_db(v)) == pytest.approx(6.9 + 20 * math.log10(math.sqrt((v - 0.1) ** 2 + 1) + v - 0.1))


def test_side_window_link_is_glass_plus_ground_reflection():
    """Receiver level with the UE, straight out of the left side window: the direct ray through the glass at
    normal incidence plus the ground-reflected ray (it leaves through the same window); nothing else."""
    car = Car(centre=(0.0, 0.0), heading_deg=0.0)  # nose north: left is west (−east)
    ue = np.array([0.0, 0.0, 1.2])
    rx = np.array([[-80.0, 0.0, 1.2]])
    g = car.gain(ue, rx, F)
    eta_g, eta_s = material_eta("medium_dry_ground", F), material_eta("glass", F)
    d0 = 80.0
    d_g = math.hypot(80.0, 2.4)
    cos_i = 2.4 / d_g  # angle of incidence on the ground from its normal
    cos_w = 80.0 / d_g  # the ground ray's angle on the window
    k = 2 * math.pi / LAM
    for pol in (0, 1):
        t_dir = slab_transmission(eta_s, 0.004, F, 1.0)[pol]
        t_gr = slab_transmission(eta_s, 0.004, F, cos_w)[pol]
        r = fresnel(eta_g, cos_i)[pol]
        want = t_dir + r * t_gr * (d0 / d_g) * np.exp(-1j * k * (d_g - d0))
        assert g[pol, 0] == pytest.approx(complex(want), rel=1e-6, abs=1e-9)


def test_overhead_link_is_diffraction_over_the_roof_edge_plus_the_floor_image():
    """Receiver straight above: the ray leaves through the metal roof, so the field diffracts over the nearer
    roof edge (P.526 knife edge, then the window's glass); the floor pan's image does the same 0.7 m longer."""
    car = Car(centre=(0.0, 0.0), heading_deg=0.0)
    ue = np.array([0.5, 0.0, 1.0])  # under the roof, 0.4 m from the right-hand (east) side
    rx = np.array([[0.5, 0.0, 31.0]])
    g = car.gain(ue, rx, F)
    eta_s = material_eta("glass", F)
    edge = np.array([0.9, 0.0, 1.45])
    k = 2 * math.pi / LAM
    d0 = 30.0
    for pol, gamma in ((0, -1.0), (1, 1.0)):
        total = 0
        for src, extra, gam in ((ue, 0.0, 1.0), (np.array([0.5, 0.0, 0.3]), 0.7, gamma)):
            d1, d2 = np.linalg.norm(edge - src), np.linalg.norm(rx[0] - edge)
            h = 0.4  # the edge's distance from the vertical ray
            nu = h * math.sqrt(2 / LAM * (1 / d1 + 1 / d2))
            t = slab_transmission(eta_s, 0.004, F, 0.4 / d1)[pol]
            path = extra + d1 + d2
            total += gam * 10 ** (-float(knife_edge_db(nu)) / 20) * t * (d0 / path) * np.exp(-1j * k * (path - d0))
        assert g[pol, 0] == pytest.approx(complex(total), rel=1e-6)
    assert car.loss_db(ue, rx, F)[0] > 10.0  # the roof blocks: more than the glass's ~1 dB


def test_loss_over_directions_is_of_the_order_of_the_measured_vehicle_losses():
    """Not a fit: over the upper hemisphere the geometry gives a spread like TR 38.901's 9 ± 5 dB."""
    car = Car(centre=(0.0, 0.0), heading_deg=0.0)
    ue = np.array([0.2, -0.5, 1.0])  # a rear seat: under the roof
    v = np.random.default_rng(0).normal(size=(2000, 3))
    v /= np.linalg.norm(v, axis=1)[:, None]
    v[:, 2] = np.abs(v[:, 2])
    loss = car.loss_db(ue, ue + 60 * v, F)
    assert 0.5 < loss.mean() < 14.0 and 2.0 < loss.std() < 10.0
    assert loss.min() < 1.0 and loss.max() > 15.0


def _power_along(scene_or_car, ue, xs, y, alt):
    rx = np.column_stack([xs, np.full_like(xs, y), np.full_like(xs, alt)])
    fs = 20 * np.log10(np.linalg.norm(rx - ue, axis=1))
    return -scene_or_car.loss_db(ue, rx, F) - fs


def test_power_maximum_moves_away_from_a_ue_in_a_car_on_a_straight_overflight():
    car = Car(centre=(0.0, 0.0), heading_deg=0.0)
    ue = np.array([0.4, -0.6, 1.0])  # rear seat (0.6 m behind the centre), 0.5 m from the right-hand side
    xs = np.linspace(-60.0, 60.0, 481)  # an east-west pass at 25 m straight over the UE
    p = _power_along(car, ue, xs, ue[1], 25.0)
    x_max = xs[int(np.argmax(p))]
    assert abs(x_max - ue[0]) > 5.0  # free space alone peaks right above the UE
    assert p.max() - p[int(np.argmin(np.abs(xs - ue[0])))] > 6.0  # and directly above it is well below the peak


def test_scene_uses_the_car_geometry_per_link_and_the_constant_otherwise():
    cfg = SrsConfig(c_srs=1, b_srs=1, n_rrc=0, n_shift=1)
    ue = Ue(ue_id="C", srs=cfg, position_enu=np.array([10.4, 19.4, 1.0]), in_car=True)
    car = Car(centre=(10.0, 20.0), heading_deg=0.0)

    def scene(c):
        env = Environment(model="RMa", los="los", shadowing=False, multipath=False, car=c)
        return RfScene([ue], np.array([-400.0, 300.0, 25.0]), env, carrier_hz=F, rng=np.random.default_rng(2),
                       noise="off", uav_antennas=UavAntennas.isotropic())

    geo, const = scene(car), scene(None)
    poses = [UavPose(position_enu=np.array([10.4, 19.4, 25.0])), UavPose(position_enu=np.array([-10.0, 19.4, 25.0]))]
    o_geo = [geo.link_report(0.0, p)[0]["o2i_db"] for p in poses]
    o_const = [const.link_report(0.0, p)[0]["o2i_db"] for p in poses]
    assert o_const[0] == o_const[1]
    for p, o in zip(poses, o_geo):
        assert o == pytest.approx(float(car.loss_db(ue.position_enu, p.position_enu[None], F)[0]), abs=1e-9)
    assert abs(o_geo[0] - o_geo[1]) > 3.0


def test_car_rejects_inconsistent_heights():
    with pytest.raises(ValueError, match="belt_m"):
        Car(centre=(0.0, 0.0), belt_m=1.6)
    with pytest.raises(ValueError, match="rakes too large"):
        Car(centre=(0.0, 0.0), windscreen_rake_deg=80.0, rear_rake_deg=80.0)


def test_windscreen_is_raked_glass_over_the_front_seats():
    """A front-seat UE under the windscreen sees straight up through glass (slab at the rake's angle)."""
    car = Car(centre=(0.0, 0.0), heading_deg=90.0)  # nose east: car x = east
    ue = np.array([0.5, 0.0, 1.0])
    x_top = 0.98 - (1.45 - 0.95) * math.tan(math.radians(60.0))
    assert car.roof_x[1] == pytest.approx(x_top) and x_top < 0.5  # the UE is ahead of the roof
    pt, face, glass = car._exit(car.to_car(ue[None]), car.to_car(np.array([[0.5, 0.0, 30.0]])))
    assert face[0] == 6 and glass[0]
    # a vertical ray meets a pane raked 60° from vertical at 30° from its normal; the floor pan's image
    # (1.4 m longer, Γ = −1 / +1) leaves through the same pane at the same angle
    t = slab_transmission(material_eta("glass", F), 0.004, F, math.cos(math.radians(30.0)))
    g = car.gain(ue, np.array([[0.5, 0.0, 30.0]]), F)
    k, d0 = 2 * math.pi / LAM, 29.0
    for pol, gam in ((0, -1.0), (1, 1.0)):
        want = t[pol] * (1 + gam * d0 / (d0 + 1.4) * np.exp(-1j * k * 1.4))
        assert g[pol, 0] == pytest.approx(complex(want), rel=1e-6)

"""The compiled car kernel (rf_emulator._car_kernel behind Car.gain / Car.loss_db) against the NumPy reference
(Car.gain_reference) on thousands of random geometries: cabins of several shapes, headings and frequencies, UEs
anywhere inside, receivers above and around the car, straight overhead, level with the UE and near the ground."""

from __future__ import annotations

import math

import numpy as np
import pytest

from rf_emulator.car import Car

CARS = [
    (Car(centre=(0.0, 0.0)), 866e6),
    (Car(centre=(12.5, -40.25), heading_deg=37.0, ground="wet_ground"), 2.4e9),
    (Car(centre=(-300.0, 75.0), heading_deg=251.5, length_m=4.9, width_m=1.95, height_m=1.7, floor_m=0.4,
         belt_m=1.05, glass_m=0.006, windscreen_x_m=1.2, windscreen_rake_deg=55.0, rear_x_m=-2.3,
         rear_rake_deg=10.0, ground="very_dry_ground"), 700e6),  # fmt: skip
    (Car(centre=(3.0, 4.0), heading_deg=180.0), 5.8e9),
]


def _cabin_points(car: Car, rng: np.random.Generator, n: int) -> np.ndarray:
    """n ENU points uniformly inside the cabin (rejection from its bounding box)."""
    f, lft = car._axes()
    out = []
    while len(out) < n:
        x = rng.uniform(-car.length_m / 2, car.length_m / 2)
        y = rng.uniform(-car.width_m / 2, car.width_m / 2)
        z = rng.uniform(car.floor_m, car.height_m)
        p = np.array([*(np.asarray(car.centre) + x * f + y * lft), z])
        if car.contains(p):
            out.append(p)
    return np.array(out)


def _receivers(ue: np.ndarray, car: Car, rng: np.random.Generator, n: int) -> np.ndarray:
    """Receivers of every kind: upper hemisphere 2–300 m, low around the car, straight overhead, level, ground."""
    v = rng.normal(size=(n, 3))
    v /= np.linalg.norm(v, axis=1)[:, None]
    v[:, 2] = np.abs(v[:, 2])
    hemi = ue + rng.uniform(2.0, 300.0, (n, 1)) * v
    az = rng.uniform(0, 2 * math.pi, n)
    r = rng.uniform(2.5, 30.0, n)
    around = np.column_stack([car.centre[0] + r * np.cos(az), car.centre[1] + r * np.sin(az),
                              rng.uniform(0.05, 3.0, n)])  # fmt: skip
    overhead = np.column_stack([np.full(8, ue[0]), np.full(8, ue[1]), ue[2] + np.geomspace(0.5, 500.0, 8)])
    level = np.column_stack([ue[0] + 40 * np.cos(az[:8]), ue[1] + 40 * np.sin(az[:8]), np.full(8, ue[2])])
    grazing = ue + 100 * np.column_stack([np.cos(az[:8]), np.sin(az[:8]), np.full(8, 1e-4)])
    ground = np.column_stack([around[:4, :2], np.zeros(4)])
    return np.concatenate([hemi, around, overhead, level, grazing, ground])


@pytest.mark.parametrize("i_car", range(len(CARS)))
def test_kernel_equals_the_numpy_reference_on_random_geometries(i_car):
    car, f_hz = CARS[i_car]
    rng = np.random.default_rng(100 + i_car)
    n_links = worst = 0.0
    losses = []
    for ue in _cabin_points(car, rng, 30):
        rx = _receivers(ue, car, rng, 60)
        got, want = car.gain(ue, rx, f_hz), car.gain_reference(ue, rx, f_hz)
        assert got.shape == want.shape == (2, len(rx))
        # relative 1e-12, with a floor of 1e-13 of the free-space wave (−260 dB) for links in a deep null
        np.testing.assert_allclose(got, want, rtol=1e-12, atol=1e-13)
        worst = max(worst, float(np.max(np.abs(got - want) / np.maximum(np.abs(want), 1e-3))))
        loss = car.loss_db(ue, rx, f_hz)
        np.testing.assert_allclose(loss, car.loss_db_reference(ue, rx, f_hz), rtol=0, atol=1e-9)
        losses.append(loss)
        n_links += len(rx)
    assert n_links > 4000 and worst < 1e-12
    losses = np.concatenate(losses)  # both through glass (a few dB) and diffracted past metal (> 15 dB)
    assert np.mean(losses < 3.0) > 0.1 and np.mean(losses > 15.0) > 0.02


def test_kernel_consts_are_made_once_per_frequency_and_the_car_stays_a_value():
    car = Car(centre=(1.0, 2.0))
    a = car._kernel_consts(866e6)
    assert car._kernel_consts(866e6) is a and car._kernel_consts(2.4e9) is not a
    assert car == Car(centre=(1.0, 2.0)) and hash(car) == hash(Car(centre=(1.0, 2.0)))
    assert "_consts" not in repr(car)


def test_gain_of_one_receiver_and_bad_shapes():
    car, f_hz = CARS[1]
    ue = _cabin_points(car, np.random.default_rng(0), 1)[0]
    rx = ue + np.array([10.0, -20.0, 30.0])
    np.testing.assert_allclose(car.gain(ue, rx, f_hz), car.gain_reference(ue, rx, f_hz), rtol=1e-12)
    assert car.loss_db(ue, rx, f_hz).shape == (1,)
    with pytest.raises(ValueError, match=r"\(N, 3\)"):
        car.gain(ue, np.zeros((4, 2)), f_hz)
    with pytest.raises(ValueError, match="UE position"):
        car.loss_db(ue[:2], rx, f_hz)

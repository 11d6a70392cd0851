"""AoA triangulation baseline (paper §V-C; Scazzoli et al.): an angle of arrival at each UAV position, bearing
lines intersected.

The onboard model of the array is written apart from the emulator's (``rf_emulator.array``), as the antennas are:
body frame x forward, y right, z down; ``"uca"`` (circle in the horizontal plane, neighbours ``spacing_m`` apart)
or ``"ula"`` (along body y; ambiguous about its axis). A far source in the body direction u (unit, from the UAV
toward the UE) gives element n the phase k·(p_n·u), k = 2π/λ; :func:`direction_body` finds u by a beam scan
over the lower hemisphere (a grid of the unit disk (u_x, u_y), u_z = +√(1 − u_x² − u_y²)), refined on finer
grids. The body direction turns into ENU with the attitude at the measurement (``onboard.antennas.
body_to_enu``): the rotation sensitivity the paper cites — an attitude error or an uncalibrated element maps
straight into the bearing, and how much depends on where the UE lies relative to the array, i.e. on the UAV's
heading. :func:`triangulate` intersects the horizontal bearing lines by iteratively reweighted least squares
(weights 1/range² for the angular error, Huber on the miss distance, half-lines only).
"""

from __future__ import annotations

import math

import numpy as np

from onboard.antennas import body_to_enu

C = 299_792_458.0


def array_positions(geometry: str, elements: int, spacing_m: float, height_m: float = 0.10) -> np.ndarray:
    """(N, 3) body-frame element positions (m) of the onboard's nominal array."""
    n = int(elements)
    if geometry == "uca":
        r = spacing_m / (2 * math.sin(math.pi / n))
        a = 2 * np.pi * np.arange(n) / n
        return np.stack([r * np.cos(a), r * np.sin(a), np.full(n, height_m)], axis=1)
    if geometry == "ula":
        return np.stack([np.zeros(n), (np.arange(n) - (n - 1) / 2) * spacing_m, np.full(n, height_m)], axis=1)
    raise ValueError(f"array geometry {geometry!r} not 'uca' or 'ula'")


def steering(positions_body: np.ndarray, u_body: np.ndarray, wavelength_m: float) -> np.ndarray:
    """Plane-wave response e^{j·2π/λ·(p_n·u)} (…, N) for body directions u (…, 3)."""
    return np.exp(2j * np.pi / wavelength_m * (np.asarray(u_body) @ np.asarray(positions_body).T))


def _disk_to_u(x: np.ndarray) -> np.ndarray:
    x = np.asarray(x, float)
    rho2 = np.minimum(np.sum(x**2, axis=-1), 1.0)
    return np.concatenate([x, np.sqrt(1 - rho2)[..., None]], axis=-1)


def directions_body(snapshots: np.ndarray, positions_body: np.ndarray, wavelength_m: float,
                    calibration: np.ndarray | None = None, grid: int = 41, levels: int = 3) -> np.ndarray:
    """Unit body-frame directions (R, 3) toward the sources of ``snapshots`` (R, N), lower hemisphere (z ≥ 0).

    Beam scan P(u) = |a(u)^H·s|² on a grid of the unit disk (``grid`` points a side), then ``levels`` − 1 finer
    grids (10× each) around the best point. ``calibration`` (N,) complex: the onboard's known element factors,
    divided out first."""
    s = np.atleast_2d(np.asarray(snapshots, complex))
    if calibration is not None:
        s = s / np.asarray(calibration, complex)[None]
    g = np.linspace(-1, 1, grid)
    xx, yy = np.meshgrid(g, g)
    pts = np.stack([xx.ravel(), yy.ravel()], axis=1)
    pts = pts[np.sum(pts**2, axis=1) <= 1.0]
    p = np.abs(np.conj(steering(positions_body, _disk_to_u(pts), wavelength_m)) @ s.T) ** 2  # (G, R)
    best = pts[np.argmax(p, axis=0)]  # (R, 2)
    step = g[1] - g[0]
    for _ in range(levels - 1):
        f = np.linspace(-step, step, 21)
        ff = np.stack(np.meshgrid(f, f), axis=-1).reshape(-1, 2)  # (F, 2)
        cand = best[:, None, :] + ff[None]  # (R, F, 2)
        rho = np.linalg.norm(cand, axis=-1, keepdims=True)
        cand = np.where(rho > 1.0, cand / rho, cand)
        a = steering(positions_body, _disk_to_u(cand), wavelength_m)  # (R, F, N)
        q = np.abs(np.einsum("rfn,rn->rf", np.conj(a), s)) ** 2
        best = cand[np.arange(len(s)), np.argmax(q, axis=1)]
        step = f[1] - f[0]
    return _disk_to_u(best)


def direction_body(snapshot: np.ndarray, positions_body: np.ndarray, wavelength_m: float,
                   calibration: np.ndarray | None = None) -> np.ndarray:
    """:func:`directions_body` of one snapshot (N,): the unit body direction (3,)."""
    return directions_body(np.asarray(snapshot)[None], positions_body, wavelength_m, calibration)[0]


def direction_enu(u_body: np.ndarray, attitude) -> np.ndarray:
    """ENU unit vector of a body direction, with attitude (roll, pitch, yaw) rad (MAVLink ATTITUDE)."""
    return body_to_enu(np.asarray(attitude, float).reshape(1, 3))[0] @ np.asarray(u_body, float)


def triangulate(positions_enu: np.ndarray, directions_enu: np.ndarray, weights: np.ndarray | None = None,
                iterations: int = 20, huber_m: float = 5.0) -> np.ndarray:  # fmt: skip
    """Horizontal (east, north) m where the bearing lines from ``positions_enu`` (R, 3) along ``directions_enu``
    (R, 3) meet best: IRLS on the miss distance n_r·(x − p_r), n_r the horizontal normal of bearing r."""
    p = np.asarray(positions_enu, float)[:, :2]
    d = np.asarray(directions_enu, float)[:, :2]
    h = np.linalg.norm(d, axis=1)
    ok = h > 1e-6
    if ok.sum() < 2:
        raise ValueError("triangulate: need at least 2 bearings with a horizontal component")
    p, d = p[ok], d[ok] / h[ok, None]
    w0 = np.ones(len(p)) if weights is None else np.asarray(weights, float)[ok]
    nrm = np.stack([-d[:, 1], d[:, 0]], axis=1)
    b = np.sum(nrm * p, axis=1)
    w = w0.copy()
    x = np.zeros(2)
    for _ in range(iterations):
        sw = np.sqrt(w)
        x_new = np.linalg.lstsq(nrm * sw[:, None], b * sw, rcond=None)[0]
        rng = np.maximum(np.sum((x_new - p) * d, axis=1), 0.0)
        miss = np.abs(nrm @ x_new - b)
        hub = np.where(miss <= huber_m, 1.0, huber_m / np.maximum(miss, 1e-9))
        behind = np.where(np.sum((x_new - p) * d, axis=1) < 0, 0.05, 1.0)
        w = w0 * hub * behind / np.maximum(rng, 5.0) ** 2
        if np.linalg.norm(x_new - x) < 1e-4:
            x = x_new
            break
        x = x_new
    return x

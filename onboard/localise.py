"""UE localisation from SRS power along the UAV's path (paper §IV-E, Algorithm 2), and a path-loss fit.

Two estimators, both computed and logged for every UE:

* :func:`mean_shift_localise` — the paper's reference estimator, exactly Algorithm 2: best antenna per UE per
  measurement (eq. antenna_selection), per-UE normalisation by the maximum, selection of the valid samples
  γ̃ ≥ γ_th, weights w = γ̃, and the weighted mean-shift update (eq. mean_shift_update_final) with the Gaussian
  kernel H = diag(h_x², h_y²), iterated until the step is below δ or i_max iterations.
* :func:`fit_path_loss` — beyond the paper: a robust least-squares fit of the log-distance model
  γ_dB = P₀ − 10·n·log₁₀(d) (unknown P₀, exponent n and UE position; d the 3-D UAV–UE distance with the UE at
  a known height) to all best-antenna samples, started from the mean-shift estimate, with a covariance.

**γ is linearised as an amplitude.** The receiver reports γ̂ = 20·log₁₀|â| (dB, Algorithm 1), so the linear
quantity Algorithm 2 normalises by its maximum is |â| = 10^(γ̂/20): γ_th = 0.6 keeps the samples within
4.4 dB of the strongest. ``gamma_scale="power"`` (10^(γ̂/10), within 2.2 dB) is available as an option.

Positions are (east, north[, up]) metres about the mission origin.
"""

from __future__ import annotations

import math
from collections import defaultdict
from dataclasses import dataclass
from functools import partial

import numpy as np
from scipy.linalg import solve_triangular
from scipy.optimize import least_squares
from threadpoolctl import ThreadpoolController

from onboard.alg2 import select as alg2_select
from onboard.antennas import LegAntennas, axis_from_angles, link_gain_db
from onboard.mission_config import FIT_MODELS

__all__ = [
    "Localiser",
    "bin_samples",
    "MeanShiftResult",
    "PathLossFit",
    "UeEstimate",
    "dipole_gain_db",
    "fit_path_loss",
    "fit_path_loss_dipole",
    "fit_path_loss_polarimetric",
    "bin_antenna_samples",
    "linear_gamma",
    "mean_shift_localise",
    "weighted_mean_shift",
]

_LN10 = np.log(10.0)
_NAN3 = (float("nan"),) * 3


def linear_gamma(gamma_db, scale: str = "amplitude") -> np.ndarray:
    """γ̂ (dB, 20·log₁₀|â|) → the linear quantity of Algorithm 2: |â| (``"amplitude"``) or |â|² (``"power"``)."""
    g = np.asarray(gamma_db, dtype=float)
    if scale == "amplitude":
        return 10.0 ** (g / 20.0)
    if scale == "power":
        return 10.0 ** (g / 10.0)
    raise ValueError(f"gamma_scale must be 'amplitude' or 'power', got {scale!r}")


@dataclass(frozen=True)
class MeanShiftResult:
    """Output of Algorithm 2: ``position`` (east, north) m, iterations run, whether ‖Δ‖ < δ was reached."""

    position: np.ndarray
    n_iter: int
    converged: bool
    n_valid: int


def weighted_mean_shift(
    points: np.ndarray,
    weights: np.ndarray,
    h: tuple[float, float],
    start: np.ndarray,
    tolerance: float = 0.01,
    max_iterations: int = 100,
) -> tuple[np.ndarray, int, bool]:
    """Fixed-point iteration of eq. (mean_shift_update_final) with H = diag(h_x², h_y²).

    Parameters
    ----------
    points : (R, 2) array, m
    weights : (R,) array, w_{u,r} ≥ 0
    h : (h_x, h_y), m — kernel bandwidths east–west and north–south
    start : (2,) array, m — m̂⁽⁰⁾
    tolerance : δ, m;  max_iterations : i_max

    Returns
    -------
    (m̂, iterations, converged)
    """
    p = np.asarray(points, dtype=float)
    w = np.asarray(weights, dtype=float)
    inv_h2 = 1.0 / np.square(np.asarray(h, dtype=float))
    m = np.asarray(start, dtype=float).copy()
    for i in range(1, max_iterations + 1):
        d = p - m
        k = w * np.exp(-0.5 * (d[:, 0] ** 2 * inv_h2[0] + d[:, 1] ** 2 * inv_h2[1]))
        s = k.sum()
        if not s > 0.0:  # every kernel value underflowed: no support near m
            return m, i, False
        m_new = (k[:, None] * p).sum(axis=0) / s
        step = float(np.hypot(*(m_new - m)))
        m = m_new
        if step < tolerance:
            return m, i, True
    return m, max_iterations, False


def mean_shift_localise(
    gamma_db: np.ndarray,
    positions: np.ndarray,
    gamma_th: float = 0.6,
    h: tuple[float, float] = (60.0, 40.0),
    tolerance: float = 0.01,
    max_iterations: int = 100,
    gamma_scale: str = "amplitude",
    start: np.ndarray | None = None,
) -> MeanShiftResult:
    """Algorithm 2 from the best-antenna sequence γ_SRS^(u)[r] (dB) and the UAV positions p_{u,r}.

    Steps 3–6: normalise by the maximum, keep γ̃ ≥ γ_th, weights w = γ̃, m̂⁽⁰⁾ = the position of the strongest
    sample (the paper leaves m̂⁽⁰⁾ open; the strongest sample is the natural start of a mode search), then the
    weighted mean-shift iteration. ``positions`` may be (R, 2) or (R, 3); only east/north are used.
    """
    g = linear_gamma(gamma_db, gamma_scale)
    if g.size == 0:
        raise ValueError("mean_shift_localise needs at least one measurement")
    p = np.asarray(positions, dtype=float)[:, :2]
    g_norm = g / g.max()
    valid = g_norm >= gamma_th
    pv, wv = p[valid], g_norm[valid]
    m0 = p[int(np.argmax(g_norm))] if start is None else np.asarray(start, dtype=float)
    m, n_iter, ok = weighted_mean_shift(pv, wv, h, m0, tolerance, max_iterations)
    return MeanShiftResult(m, n_iter, ok, int(valid.sum()))


@dataclass(frozen=True)
class PathLossFit:
    """Result of :func:`fit_path_loss`.

    Attributes
    ----------
    position : (east, north) m
    p0_db : γ (dB) at 1 m — the unknown transmit power plus every gain of the chain
    exponent : path-loss exponent n
    cov : (4, 4) covariance of (east, north, p0_db, exponent); ``cov[:2, :2]`` is the position's, m²
    sigma_db : robust scale of the residuals (1.4826·MAD), dB
    n : samples fitted
    success : a convergence criterion was met (False when stopped by ``max_nfev``)
    ue_axis : (azimuth, elevation) rad of the UE dipole's axis (pattern-aware fit), or None
    """

    position: np.ndarray
    p0_db: float
    exponent: float
    cov: np.ndarray
    sigma_db: float
    n: int
    success: bool
    ue_axis: tuple[float, float] | None = None

    @property
    def position_cov(self) -> np.ndarray:
        return self.cov[:2, :2]


def _model(theta, pos, ue_z):
    dx = pos[:, 0] - theta[0]
    dy = pos[:, 1] - theta[1]
    dz = pos[:, 2] - ue_z
    d2 = np.maximum(dx * dx + dy * dy + dz * dz, 1e-6)
    return theta[2] - 5.0 * theta[3] * np.log10(d2), dx, dy, d2


#: Floor of the UE dipole's power pattern in the pattern-aware fit (−15 dB below the 2.15 dBi peak): a null is
#: filled by the other UAV antenna's polarisation, the scattered paths and the pattern of a real handset.
DIPOLE_FLOOR = 10 ** (-15 / 10)


def dipole_gain_db(axis_az_el: np.ndarray, directions: np.ndarray) -> np.ndarray:
    """Power pattern (dB, 0 at broadside) of a half-wave dipole with axis (azimuth, elevation) rad toward the unit
    ``directions`` (R, 3): 10·log₁₀(F² + floor), F = cos(π/2·cos θ)/sin θ (the UE's random dipole, §V-A)."""
    az, el = axis_az_el
    a = np.array([np.cos(el) * np.cos(az), np.cos(el) * np.sin(az), np.sin(el)])
    c = np.clip(directions @ a, -1.0, 1.0)
    s2 = np.maximum(1.0 - c * c, 1e-12)
    f2 = np.cos(0.5 * np.pi * c) ** 2 / s2
    return 10.0 * np.log10(f2 + DIPOLE_FLOOR)


def _dipole_starts() -> list[tuple[float, float]]:
    """Axis (azimuth, elevation) starts of the pattern-aware fit: vertical, horizontal ×3, tilted 45° ×4."""
    out = [(0.0, 0.5 * np.pi)]
    out += [(k * np.pi / 3, 0.0) for k in range(3)]
    out += [(k * np.pi / 2, 0.25 * np.pi) for k in range(4)]
    return out


def fit_path_loss(
    positions: np.ndarray,
    gamma_db: np.ndarray,
    start: np.ndarray,
    ue_height: float = 0.0,
    loss: str = "soft_l1",
    f_scale_db: float = 3.0,
    bounds_xy: tuple[tuple[float, float], tuple[float, float]] | None = None,
    exponent_bounds: tuple[float, float] = (1.0, 8.0),
    max_nfev: int = 60,
) -> PathLossFit:
    """Robust fit of γ_dB[r] = P₀ − 10·n·log₁₀‖p_r − m‖ with m = (x, y, ue_height) unknown in x, y.

    Started from ``start`` (the mean-shift estimate), P₀ from the strongest sample and n = 2. The covariance is
    the robust sandwich σ̂²·(JᵀWJ)⁻¹(JᵀW²J)(JᵀWJ)⁻¹·N/(N−4) with W the loss's IRLS weights at the solution and
    σ̂ = 1.4826·median|r| — so outliers neither bias the estimate much nor inflate its covariance.

    Parameters
    ----------
    positions : (R, 3) UAV (east, north, up) m, up relative to the same datum as ``ue_height``
    gamma_db : (R,) γ of the best antenna, dB
    start : (2,) initial (east, north) m
    loss, f_scale_db : scipy ``least_squares`` robust loss and its scale (dB)
    bounds_xy : ((e_min, e_max), (n_min, n_max)) m, or None
    max_nfev : cap on model evaluations (keeps the per-turn work bounded on data the model does not fit)
    """
    pos = np.asarray(positions, dtype=float)
    g = np.asarray(gamma_db, dtype=float)
    n = g.size
    if pos.shape != (n, 3):
        raise ValueError(f"positions must be ({n}, 3), got {pos.shape}")
    if n < 5:
        raise ValueError(f"the path-loss fit has 4 unknowns and needs at least 5 samples, got {n}")
    start = np.asarray(start, dtype=float)
    n0 = 2.0
    d_start = np.sqrt(np.sum((pos[:, :2] - start) ** 2, axis=1) + (pos[:, 2] - ue_height) ** 2)
    p0 = float(np.median(g + 10 * n0 * np.log10(d_start)))
    theta0 = np.array([start[0], start[1], p0, n0])
    lo = np.array([-np.inf, -np.inf, -np.inf, exponent_bounds[0]])
    hi = np.array([np.inf, np.inf, np.inf, exponent_bounds[1]])
    if bounds_xy is not None:
        (lo[0], hi[0]), (lo[1], hi[1]) = bounds_xy
    with np.errstate(invalid="ignore"):
        margin = np.where(np.isfinite(hi - lo), 1e-6 * (hi - lo), 0.0)
    theta0 = np.clip(theta0, lo + margin, hi - margin)

    def resid(theta):
        return g - _model(theta, pos, ue_height)[0]

    def jac(theta):
        _, dx, dy, d2 = _model(theta, pos, ue_height)
        c = 10.0 * theta[3] / _LN10 / d2
        return np.column_stack([-c * dx, -c * dy, -np.ones(n), 5.0 * np.log10(d2)])

    res = least_squares(
        resid, theta0, jac=jac, bounds=(lo, hi), loss=loss, f_scale=f_scale_db, x_scale="jac",
        xtol=1e-10, ftol=1e-10, gtol=1e-10, max_nfev=max_nfev,
    )  # fmt: skip
    theta = res.x
    r = res.fun
    J = jac(theta)
    cov, sigma = _robust_cov(J, r, loss, f_scale_db)
    if not np.all(np.isfinite(cov)):
        cov = np.full((4, 4), np.inf)
    return PathLossFit(theta[:2].copy(), float(theta[2]), float(theta[3]), cov, sigma, n, bool(res.success))


def _irls_weights(r: np.ndarray, loss: str, f_scale: float) -> np.ndarray:
    z = (r / f_scale) ** 2
    if loss == "linear":
        return np.ones(r.size)
    if loss == "soft_l1":
        return 1.0 / np.sqrt(1.0 + z)
    if loss == "huber":
        return np.where(z <= 1.0, 1.0, 1.0 / np.sqrt(np.maximum(z, 1e-300)))
    if loss == "cauchy":
        return 1.0 / (1.0 + z)
    return 1.0 / (1.0 + z * z)  # arctan


def _robust_cov(J: np.ndarray, r: np.ndarray, loss: str, f_scale: float) -> tuple[np.ndarray, float]:
    """Robust sandwich covariance of a least-squares solution and its residual scale.

    σ̂²·(JᵀWJ)⁻¹(JᵀW²J)(JᵀWJ)⁻¹·N/(N−k) with W the loss's IRLS weights at the residuals r (N,) and
    σ̂ = 1.4826·median|r|; J is (N, k). A singular normal matrix gives an all-inf covariance.
    """
    n, k = J.shape
    w = _irls_weights(r, loss, f_scale)
    sigma = 1.4826 * float(np.median(np.abs(r)))
    try:
        Ai = np.linalg.inv(J.T @ (w[:, None] * J))
        full = sigma**2 * (Ai @ (J.T @ ((w * w)[:, None] * J)) @ Ai) * (n / max(n - k, 1))
    except np.linalg.LinAlgError:
        full = np.full((k, k), np.inf)
    return full, sigma


def fit_path_loss_dipole(
    positions: np.ndarray,
    gamma_db: np.ndarray,
    start: np.ndarray,
    ue_height: float = 0.0,
    loss: str = "soft_l1",
    f_scale_db: float = 3.0,
    bounds_xy: tuple[tuple[float, float], tuple[float, float]] | None = None,
    exponent: float | None = 2.0,
    max_nfev: int = 80,
) -> PathLossFit:
    """Pattern-aware path-loss fit: γ_dB[r] = P₀ − 10·n·log₁₀ d_r + G_dip(a; u_r), beyond the paper.

    The UE's antenna is a half-wave dipole of unknown axis a (§V-A: random orientation), so the power the UAV sees
    is the path loss *times the dipole's pattern toward the UAV* (:func:`dipole_gain_db`, u_r the unit vector
    UE → UAV): a vertical dipole has its null straight up, where the plain fit expects the maximum. Unknowns:
    east, north, P₀, the axis (azimuth, elevation) and — when ``exponent`` is None — n (otherwise fixed: 2 is free
    space, the LOS picture at 25 m over an open field). The best of the UAV's two orthogonal leg dipoles is taken
    as polarisation-blind. Started from ``start`` with every axis of :func:`_dipole_starts`; the lowest robust
    cost wins. Covariance as :func:`fit_path_loss` (sandwich, σ̂ = 1.4826·MAD), over (east, north, P₀, n); the
    n row/column is zero when n is fixed.
    """
    pos = np.asarray(positions, dtype=float)
    g = np.asarray(gamma_db, dtype=float)
    n = g.size
    if pos.shape != (n, 3):
        raise ValueError(f"positions must be ({n}, 3), got {pos.shape}")
    free_n = exponent is None
    k = 6 if free_n else 5
    if n < k + 1:
        raise ValueError(f"the pattern-aware fit has {k} unknowns and needs at least {k + 1} samples, got {n}")
    start = np.asarray(start, dtype=float)

    def unpack(th):
        return th[0], th[1], th[2], (th[5] if free_n else exponent), th[3:5]

    def model(th):
        x, y, p0, ne, ax = unpack(th)
        dv = pos - np.array([x, y, ue_height])
        d = np.maximum(np.linalg.norm(dv, axis=1), 1e-3)
        return p0 - 10.0 * ne * np.log10(d) + dipole_gain_db(ax, dv / d[:, None])

    lo = [-np.inf, -np.inf, -np.inf, -4 * np.pi, -np.pi]
    hi = [np.inf, np.inf, np.inf, 4 * np.pi, np.pi]
    if free_n:
        lo.append(1.0)
        hi.append(8.0)
    lo, hi = np.array(lo), np.array(hi)
    if bounds_xy is not None:
        (lo[0], hi[0]), (lo[1], hi[1]) = bounds_xy
    xy0 = np.clip(start, lo[:2] + 1e-6, hi[:2] - 1e-6)
    best = None
    for az, el in _dipole_starts():
        th0 = np.array([xy0[0], xy0[1], 0.0, az, el] + ([2.0] if free_n else []))
        th0[2] = float(np.median(g - (model(th0) - th0[2])))
        res = least_squares(lambda th: g - model(th), th0, bounds=(lo, hi), loss=loss, f_scale=f_scale_db,
                            x_scale=np.array([5.0, 5.0, 3.0, 0.5, 0.5] + ([0.3] if free_n else [])),
                            max_nfev=max_nfev)
        if best is None or res.cost < best.cost:
            best = res
    th, r, J = best.x, best.fun, -best.jac
    full, sigma = _robust_cov(J, r, loss, f_scale_db)
    idx = [0, 1, 2] + ([5] if free_n else [])
    cov = np.zeros((4, 4))
    cov[np.ix_(range(len(idx)), range(len(idx)))] = full[np.ix_(idx, idx)]
    if not np.all(np.isfinite(cov)):
        cov = np.full((4, 4), np.inf)
    x, y, p0, ne, ax = unpack(th)
    return PathLossFit(np.array([x, y]), float(p0), float(ne), cov, sigma, n, bool(best.success),
                       (float(ax[0]), float(ax[1])))


#: Floor of the direct path's antenna power gain in the polarimetric fit, relative to the 1.64² (4.3 dBi)
#: dipole–dipole peak: ≈ −9.5 dB, the scattered power of a Rician K ≈ 7–9 dB LOS link (TR 38.901 Table 7.5-6,
#: RMa/UMa LOS) that fills the patterns' nulls and the polarisation mismatch.
POLARIMETRIC_FLOOR = 0.3

#: The Localiser refits a UE's polarimetric model once its samples have grown by this fraction (and always for
#: the final estimates): a few per cent more data moves the solution by far less than its uncertainty.
REFIT_GROWTH = 0.05

_THREADPOOLS: list[ThreadpoolController] = []


def _blas_one_thread():
    """A context limiting BLAS/OpenMP pools to one thread. The pools are found once (a ``threadpool_limits`` scans
    every loaded library, ~4 ms in a mission's process: a tenth of the estimator's time) and reused."""
    if not _THREADPOOLS:
        _THREADPOOLS.append(ThreadpoolController())
    return _THREADPOOLS[0].limit(limits=1)


def _axis_starts() -> list[tuple[float, float]]:
    """UE axis (azimuth, elevation) starts of the polarimetric fit: 4 azimuths × elevations 10°, 50°, 85°."""
    return [(az, el) for az in np.radians([0.0, 45.0, 90.0, 135.0]) for el in np.radians([10.0, 50.0, 85.0])]


def fit_path_loss_polarimetric(
    positions: np.ndarray,
    attitudes: np.ndarray,
    gamma_db: np.ndarray,
    start: np.ndarray,
    antennas=None,
    ue_height: float = 0.0,
    loss: str = "soft_l1",
    f_scale_db: float = 3.0,
    bounds_xy: tuple[tuple[float, float], tuple[float, float]] | None = None,
    exponent_bounds: tuple[float, float] = (1.0, 6.0),
    floor: float = POLARIMETRIC_FLOOR,
    starts: list[tuple[float, float]] | None = None,
    max_nfev: int = 60,
    shadowing_sigma_db: float = 0.0,
    decorrelation_m: float = 37.0,
    sigma_db: float = 3.0,
    ue_dipole: bool = True,
) -> PathLossFit:
    """The physics estimator (beyond the paper): the log-distance fit with both ends' antennas modelled.

    γ_dB[r, ℓ] = P₀ − 10·n·log₁₀ d_{r,ℓ} + 10·log₁₀(|F_UE·F_ℓ·(p_UE·p_ℓ)|² + floor) for *each* UAV antenna ℓ
    (not only the best one): the UE's half-wave dipole of unknown axis (§V-A: random orientation), the UAV's two
    orthogonal leg dipoles (§III-A) turned by the attitude at each sample, and the polarisation match of the two
    (:func:`onboard.antennas.link_gain_db`). The two antennas' ratio tells the UE's polarisation, which the
    best-antenna picture of Algorithm 2 throws away; the pattern explains why a vertical handset is weakest
    straight above it. Unknowns: east, north, P₀, n, axis azimuth and elevation. Started from ``start`` with
    every axis of ``starts`` (default :func:`_axis_starts`); the lowest cost wins.

    **Spatially correlated shadowing** (``shadowing_sigma_db`` > 0): the residuals are not independent — the
    shadow fading the UAV flies through is a field of σ_SF and decorrelation distance d_corr (TR 38.901 §7.4.4 and
    Table 7.5-6: exp(−Δ/d_corr) over the UAV's horizontal displacement Δ, the same for both antennas), plus
    independent fading and estimation noise ``sigma_db``. The fit is then generalised least squares: residuals
    whitened by the Cholesky factor of C = σ_SF²·exp(−D/d_corr) + σ²·I (computed on the bins' antenna means,
    the antennas' differences being free of the common shadowing: exact, at half the size), linear loss (a robust
    loss would undo the whitening), covariance (J̃ᵀJ̃)⁻¹ scaled by max(1, χ²/(N−6)). This stops a patch of strong
    shadowing seen by many samples from outvoting the path-loss trend: in recorded rural_4ue flights it halves the
    error. Otherwise: ``loss`` as given, covariance as :func:`fit_path_loss` (robust sandwich, σ̂ = 1.4826·MAD).

    Parameters
    ----------
    positions : (R, 3) UAV (east, north, up) m; attitudes : (R, 3) roll, pitch, yaw rad (MAVLink ATTITUDE)
    gamma_db : (R, 2) γ per antenna, dB (NaN where an antenna saw nothing)
    antennas : onboard.antennas.LegAntennas (default: the sensing UAV's leg dipoles)
    floor : see :data:`POLARIMETRIC_FLOOR`
    ue_dipole : False models the UE as isotropic and polarisation-blind (a handset whose antenna is no clean
        dipole): only the UAV's antennas and their attitude shape the pattern; four unknowns, ``ue_axis`` None.
    """
    pos = np.asarray(positions, dtype=float)
    att = np.asarray(attitudes, dtype=float)
    g = np.asarray(gamma_db, dtype=float)
    if g.ndim != 2 or g.shape[1] != 2 or pos.shape != (g.shape[0], 3) or att.shape != (g.shape[0], 3):
        raise ValueError(f"positions/attitudes must be (R, 3) and gamma_db (R, 2), got {pos.shape}, {att.shape}, "
                         f"{g.shape}")  # fmt: skip
    ok = np.isfinite(g)
    n = int(ok.sum())
    if n < 8:
        raise ValueError(f"the polarimetric fit has 6 unknowns and needs at least 8 samples, got {n}")
    antennas = antennas if antennas is not None else LegAntennas()
    ant_pos, ant_axes = antennas.world(pos, att)
    if antennas.isotropic:
        ant_axes = None
    start = np.asarray(start, dtype=float)

    def geometry(th4):
        """(K, 4) rows of (east, north, axis azimuth, elevation) → 10·log₁₀ d and the antenna gain, (K, R, 2) dB."""
        th4 = np.atleast_2d(th4)
        ue = np.stack([th4[:, 0], th4[:, 1], np.full(th4.shape[0], ue_height)], axis=-1)[:, None, None, :]
        axis = axis_from_angles(th4[:, 2], th4[:, 3])[:, None, None, :] if ue_dipole else None
        gain, d = link_gain_db(axis, ue, ant_pos[None], None if ant_axes is None else ant_axes[None], floor)
        return 10.0 * np.log10(np.maximum(d, 1e-3)), gain

    last = {}  # the geometry of the point the residuals were last evaluated at: the Jacobian's base point

    def model_full(th):
        base = th[[0, 1, 4, 5]]
        ld, gain = geometry(base)
        last["key"], last["value"] = base.tobytes(), (ld, gain)
        return th[2] - th[3] * ld[0] + gain[0]  # (R, 2)

    def model(th):
        return model_full(th)[ok]

    lo = np.array([-np.inf, -np.inf, -np.inf, exponent_bounds[0], -4 * np.pi, -np.pi / 2])
    hi = np.array([np.inf, np.inf, np.inf, exponent_bounds[1], 4 * np.pi, np.pi / 2])
    if bounds_xy is not None:
        (lo[0], hi[0]), (lo[1], hi[1]) = bounds_xy
    gv = g[ok]
    gls = shadowing_sigma_db > 0
    if gls:
        # Exact GLS at half the size: the shadowing is common to a bin's two antennas, so per bin the mean of its
        # residuals carries it (covariance C_SF + σ²/c_i, c_i antennas) and the half-difference does not (σ²,
        # independent of the means): whiten the R bin means by an R×R Cholesky factor, scale the differences.
        cnt = ok.sum(axis=1)
        keep = cnt > 0
        both = cnt == 2
        xy = pos[keep, :2]
        dist = np.sqrt(np.sum((xy[:, None, :] - xy[None, :, :]) ** 2, axis=-1))
        cov_m = shadowing_sigma_db**2 * np.exp(-dist / decorrelation_m) + np.diag(sigma_db**2 / cnt[keep])
        whiten = solve_triangular(np.linalg.cholesky(cov_m), np.eye(int(keep.sum())), lower=True)

        def transform(x):  # (..., R, 2) per-entry values → (..., n) whitened
            x = np.where(ok, x, 0.0)
            mean = x.sum(axis=-1)[..., keep] / cnt[keep]
            half = (x[..., both, 0] - x[..., both, 1]) / (np.sqrt(2.0) * sigma_db)
            return np.concatenate([mean @ whiten.T, half], axis=-1)

        loss_used, f_scale = "linear", 1.0
    else:

        def transform(x):
            return x[..., ok]

        loss_used, f_scale = loss, f_scale_db
    g0 = np.where(ok, g, 0.0)
    steps = np.array([1e-4, 1e-4, 1e-5, 1e-5])  # m, m, rad, rad

    def resid(th):
        return transform(g0 - model_full(th))

    def jac(th):
        """Forward differences for the geometry (one batched evaluation of the stepped points; the base point's
        geometry is the residuals' when least_squares asks at the point it just evaluated), exact for P₀ and n.
        Without the UE's dipole the axis does not enter the model: its columns are exactly zero, not evaluated."""
        base = th[[0, 1, 4, 5]]
        n_var = 4 if ue_dipole else 2
        stepped = base + np.diag(steps)[:n_var]
        if last.get("key") == base.tobytes():
            (ld0, gain0), (lds, gains) = last["value"], geometry(stepped)
            ld, gain = np.concatenate([ld0, lds]), np.concatenate([gain0, gains])
        else:
            ld, gain = geometry(np.vstack([base, stepped]))
        dm = np.empty((6,) + ld.shape[1:])
        m = -th[3] * ld + gain
        cols = [0, 1, 4, 5][:n_var]
        dm[cols] = (m[1:] - m[0]) / steps[:n_var, None, None]
        if not ue_dipole:
            dm[[4, 5]] = 0.0
        dm[2] = 1.0
        dm[3] = -ld[0]
        return -transform(dm).T  # (n, 6)

    best = None
    if not ue_dipole:
        starts = [(0.0, 0.0)]  # the axis is not a parameter: one start
    for az, el in starts if starts is not None else _axis_starts():
        th0 = np.clip(np.array([start[0], start[1], 0.0, 2.0, az, el]), lo + 1e-6, hi - 1e-6)
        th0[2] = float(np.median(gv - (model(th0) - th0[2])))
        res = least_squares(resid, th0, jac=jac, bounds=(lo, hi), loss=loss_used, f_scale=f_scale,
                            x_scale=np.array([5.0, 5.0, 3.0, 0.3, 0.5, 0.5]), max_nfev=max_nfev, ftol=1e-6,
                            xtol=1e-6)  # fmt: skip
        if best is None or res.cost < best.cost:
            best = res
    th, r, J = best.x, best.fun, -best.jac
    plain = gv - model(th)
    sigma = 1.4826 * float(np.median(np.abs(plain)))
    k = 6 if ue_dipole else 4  # without the UE's dipole the axis columns of J are zero
    J = J[:, :k]
    if gls:
        try:
            full = np.linalg.inv(J.T @ J) * max(1.0, float(r @ r) / max(n - k, 1))
        except np.linalg.LinAlgError:
            full = np.full((k, k), np.inf)
    else:
        full, _ = _robust_cov(J, r, loss, f_scale_db)
    cov = full[:4, :4].copy()
    if not np.all(np.isfinite(cov)):
        cov = np.full((4, 4), np.inf)
    az = float((th[4] + np.pi) % (2 * np.pi) - np.pi)
    return PathLossFit(np.array([th[0], th[1]]), float(th[2]), float(th[3]), cov, sigma, n, bool(best.success),
                       (az, float(th[5])) if ue_dipole else None)


def bin_antenna_samples(t: np.ndarray, antenna: np.ndarray, gamma_db: np.ndarray, pos: np.ndarray,
                        att: np.ndarray, bin_s: float):
    """Per-antenna means over windows of ``bin_s`` s: (t (B,), γ (B, 2) dB with NaN where an antenna has no
    sample, positions (B, 3), attitudes (B, 3); yaw averaged on the circle). ``bin_s`` = 0: one window per
    distinct time (one SRS occasion)."""
    t = np.asarray(t, float)
    inv, cnt, m = _windows(t, bin_s)
    nb = cnt.size
    g = np.full((nb, 2), np.nan)
    for a in (0, 1):
        sel = antenna == a
        c = np.bincount(inv[sel], minlength=nb)
        s_ = np.bincount(inv[sel], weights=gamma_db[sel], minlength=nb)
        g[:, a] = np.where(c > 0, s_ / np.maximum(c, 1), np.nan)
    yaw = np.arctan2(m(np.sin(att[:, 2])), m(np.cos(att[:, 2])))
    return (m(t), g, np.column_stack([m(pos[:, 0]), m(pos[:, 1]), m(pos[:, 2])]),
            np.column_stack([m(att[:, 0]), m(att[:, 1]), yaw]))


def bin_samples(t: np.ndarray, gamma_db: np.ndarray, pos: np.ndarray, bin_s: float):
    """Means of (t, γ dB, position) over windows of ``bin_s`` seconds (0: unchanged).

    The SRS occasions of one capture (tens within 10 ms) see the same channel: fitted one by one they would make
    the path-loss fit's covariance far too optimistic and cost proportionally more. Binned, each sample is one
    look at the channel.
    """
    if bin_s <= 0 or len(t) == 0:
        return t, gamma_db, pos
    _, _, m = _windows(np.asarray(t, float), bin_s)
    return m(t), m(gamma_db), np.column_stack([m(pos[:, 0]), m(pos[:, 1]), m(pos[:, 2])])


def _windows(t: np.ndarray, bin_s: float):
    """The windows of ``bin_s`` s that times t fall in (0: one per distinct time): each sample's window index,
    the windows' sample counts, and the per-window mean of a per-sample array."""
    k = np.floor(t / bin_s).astype(np.int64) if bin_s > 0 else t
    _, inv, cnt = np.unique(k, return_inverse=True, return_counts=True)
    return inv, cnt, lambda x: np.bincount(inv, weights=x, minlength=cnt.size) / cnt


# ---------------------------------------------------------------------------------------------------------------
@dataclass
class UeEstimate:
    """Everything known about one UE (what FlightResult, the GCS and flight.mcap report).

    ``mean_shift`` and ``path_loss`` are (east, north) m about the mission origin, or None; ``*_latlon`` the
    same as (lat, lon) degrees; ``cov`` the path-loss fit's 2×2 position covariance (m²), or None.
    ``n_measurements`` counts best-antenna samples (one per SRS occasion), ``n_valid`` those with γ̃ ≥ γ_th.
    """

    ue_id: str
    found: bool = False
    n_measurements: int = 0
    n_valid: int = 0
    mean_shift: tuple[float, float] | None = None
    mean_shift_latlon: tuple[float, float] | None = None
    path_loss: tuple[float, float] | None = None
    path_loss_latlon: tuple[float, float] | None = None
    cov: list[list[float]] | None = None
    p0_db: float | None = None
    exponent: float | None = None
    sigma_db: float | None = None
    steer: str = "mean_shift"
    t: float | None = None
    mean_shift_initial: tuple[float, float] | None = None
    mean_shift_stage: str = "all"

    @property
    def position(self) -> tuple[float, float] | None:
        """The estimate that steers the mission (``steer``), falling back to the mean-shift one."""
        if self.steer == "path_loss" and self.path_loss is not None:
            return self.path_loss
        return self.mean_shift

    def to_dict(self) -> dict:
        return {
            "ue_id": self.ue_id,
            "found": self.found,
            "n_measurements": self.n_measurements,
            "n_valid": self.n_valid,
            "mean_shift": _en(self.mean_shift, self.mean_shift_latlon),
            "path_loss": _en(self.path_loss, self.path_loss_latlon),
            "cov": self.cov,
            "p0_db": self.p0_db,
            "exponent": self.exponent,
            "sigma_db": self.sigma_db,
            "steer": self.steer,
            "t": self.t,
            "mean_shift_initial": None if self.mean_shift_initial is None else
            {"east": self.mean_shift_initial[0], "north": self.mean_shift_initial[1]},
            "mean_shift_stage": self.mean_shift_stage,
        }

    @classmethod
    def from_dict(cls, d: dict) -> UeEstimate:
        def back(x):
            if x is None:
                return None, None
            return (x["east"], x["north"]), (x["lat"], x["lon"])

        ms, ms_ll = back(d.get("mean_shift"))
        pl, pl_ll = back(d.get("path_loss"))
        ini = d.get("mean_shift_initial")
        return cls(
            d["ue_id"], d["found"], d["n_measurements"], d["n_valid"], ms, ms_ll, pl, pl_ll, d.get("cov"),
            d.get("p0_db"), d.get("exponent"), d.get("sigma_db"), d.get("steer", "mean_shift"), d.get("t"),
            None if ini is None else (ini["east"], ini["north"]), d.get("mean_shift_stage", "all"),
        )  # fmt: skip


def _en(xy, ll):
    if xy is None:
        return None
    return {"east": float(xy[0]), "north": float(xy[1]), "lat": float(ll[0]), "lon": float(ll[1])}


class _UeSamples:
    """Samples of one UE in growing arrays (amortised O(1) append, O(1) array views): the best-antenna sequence
    of Algorithm 2 and, for the polarimetric fit, every antenna's measurement with the UAV's attitude."""

    def __init__(self):
        self.n = 0
        self.n_raw = 0
        self._a = np.empty((64, 6))  # t, gamma_db, antenna, east, north, up
        self._r = np.empty((128, 9))  # t, antenna, gamma_db, east, north, up, roll, pitch, yaw

    def append(self, t, gamma_db, antenna, pos) -> None:
        if self.n == self._a.shape[0]:
            self._a = np.concatenate([self._a, np.empty_like(self._a)])
        self._a[self.n] = (t, gamma_db, antenna, pos[0], pos[1], pos[2])
        self.n += 1

    def append_raw(self, rows: list[tuple]) -> None:
        while self.n_raw + len(rows) > self._r.shape[0]:
            self._r = np.concatenate([self._r, np.empty_like(self._r)])
        self._r[self.n_raw : self.n_raw + len(rows)] = rows
        self.n_raw += len(rows)

    @property
    def raw(self) -> np.ndarray:
        """(N, 9) every antenna's measurement: t, antenna, γ dB, east, north, up, roll, pitch, yaw (NaN unknown)."""
        return self._r[: self.n_raw]

    @property
    def t(self) -> np.ndarray:
        return self._a[: self.n, 0]

    @property
    def gamma_db(self) -> np.ndarray:
        return self._a[: self.n, 1]

    @property
    def antenna(self) -> np.ndarray:
        return self._a[: self.n, 2].astype(int)

    @property
    def pos(self) -> np.ndarray:
        return self._a[: self.n, 3:6]


class Localiser:
    """Accumulates tagged measurements per UE and runs both estimators (Algorithm 2 and the path-loss fit).

    Parameters
    ----------
    config : onboard.mission_config.MissionConfig
        Uses ``detection`` (γ_th, gamma_scale), ``localise`` and ``area`` (bounds of the fit, lat/lon).
    fit_model : the physics estimator behind ``path_loss``: ``"log_distance"`` (:func:`fit_path_loss`),
        ``"dipole"`` (:func:`fit_path_loss_dipole`, free exponent) or ``"polarimetric"``
        (:func:`fit_path_loss_polarimetric`: both antennas, the attitude and ``config.antennas``); None reads
        ``config.localise.fit_model``.
    """

    def __init__(self, config, fit_model: str | None = None):
        self.config = config
        fm = fit_model if fit_model is not None else getattr(config.localise, "fit_model", "log_distance")
        if fm not in FIT_MODELS:
            raise ValueError(f"localise.fit_model must be one of {FIT_MODELS}, got {fm!r}")
        self.fit_model = fm
        self.antennas = getattr(config, "antennas", None)
        # UE → (bins at the last multistart, the last fit, raw samples at the last fit)
        self._pol_last: dict[str, tuple[int, PathLossFit, int]] = {}
        self.samples: dict[str, _UeSamples] = defaultdict(_UeSamples)
        self._cache: dict[str, tuple[int, UeEstimate, bool]] = {}
        # Algorithm 2 by stage (onboard.alg2): end of the perimeter scan, per-UE refinement windows, initial estimates
        self.alg2 = getattr(config.localise, "alg2", "all")
        self.t_initial: float | None = None
        self.refine_windows: dict[str, tuple[float, float, float]] = {}
        self.initial_ms: dict[str, tuple[float, float]] = {}
        a = config.area
        e = [p[0] for p in a.polygon_enu]
        n = [p[1] for p in a.polygon_enu]
        margin = getattr(config.localise, "fit_margin_m", None)
        mx, my = (max(a.width_m, 10.0), max(a.height_m, 10.0)) if margin is None else (margin, margin)
        self.bounds_xy = ((min(e) - mx, max(e) + mx), (min(n) - my, max(n) + my))

    def add(self, tagged: list[tuple]) -> int:
        """Add one turn's measurements: tuples (ue_id, t_s, antenna, gamma_db, east, north, up[, roll, pitch,
        yaw]) — the attitude (rad) is used by the polarimetric fit; NaN or absent when unknown.

        Step 1–2 of Algorithm 2: the measurements of one UE whose times lie within
        ``localise.occasion_tolerance_s`` of each other belong to one SRS occasion r (one per antenna); the
        antenna with the largest γ is kept. Returns the number of occasions added.
        """
        tol = self.config.localise.occasion_tolerance_s
        by_ue: dict[str, list[tuple]] = defaultdict(list)
        for m in tagged:
            by_ue[m[0]].append(m)
        added = 0
        for ue, ms in by_ue.items():
            ms.sort(key=lambda m: m[1])
            s = self.samples[ue]
            s.append_raw([(m[1], m[2], m[3], m[4], m[5], m[6], *(m[7:10] if len(m) >= 10 else _NAN3)) for m in ms])
            group = [ms[0]]
            for m in ms[1:] + [None]:
                if m is not None and m[1] - group[0][1] <= tol:
                    group.append(m)
                    continue
                best = max(group, key=lambda x: x[3])
                s.append(best[1], best[3], best[2], best[4:7])
                added += 1
                group = [m]
        return added

    def mark_initial(self, t: float) -> None:
        """The perimeter scan ended at vehicle time ``t`` (s): the initial stage of Algorithm 2 (onboard.alg2)."""
        self.t_initial = float(t)
        for u in self.config.ues:
            est = self.estimate(u.ue_id, t, fit=False)
            if est.mean_shift is not None:
                self.initial_ms[u.ue_id] = est.mean_shift

    def mark_refine(self, ue_id: str, t_start: float, t_end: float | None, radius_m: float) -> None:
        """The UE's refinement runs from ``t_start`` to ``t_end`` (s; None: still flying it) on a hexagon of
        ``radius_m``: its refined stage of Algorithm 2 uses these measurements (onboard.alg2)."""
        self.refine_windows[ue_id] = (float(t_start), math.inf if t_end is None else float(t_end), float(radius_m))

    def _alg2_state(self, ue_id: str) -> tuple:
        return (self.t_initial, self.refine_windows.get(ue_id), self.initial_ms.get(ue_id))

    def n_measurements(self, ue_id: str) -> int:
        return self.samples[ue_id].n if ue_id in self.samples else 0

    def arrays(self, ue_id: str) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
        """(t, gamma_db, positions (R, 3)) of the best-antenna sequence of one UE (views: do not modify)."""
        s = self.samples.get(ue_id) or _UeSamples()
        return s.t, s.gamma_db, s.pos

    def estimate(self, ue_id: str, t: float | None = None, fit: bool = True, final: bool = False) -> UeEstimate:
        """Both estimates of one UE from everything collected so far (cached until new samples arrive).

        ``fit=False`` runs only Algorithm 2 (cheap) and carries the last path-loss fit over unchanged.
        ``final=True`` (the estimates reported at the end) makes the polarimetric fit search every start again
        instead of refining its previous solution.
        """
        cfg = self.config
        n = self.n_measurements(ue_id)
        cached = self._cache.get(ue_id)
        key = (n, self._alg2_state(ue_id))
        if cached is not None and cached[0] == key and (cached[2] or not fit) and (cached[3] or not final):
            return cached[1]
        est = UeEstimate(ue_id, steer=cfg.localise.steer, n_measurements=n, t=t)
        if n >= cfg.localise.min_measurements:
            ts, g, pos = self.arrays(ue_id)
            lc = cfg.localise
            sel = alg2_select(self.alg2, ts, (lc.h_x_m, lc.h_y_m), self.t_initial, self.refine_windows.get(ue_id),
                              self.initial_ms.get(ue_id), lc.min_measurements)  # fmt: skip
            if not sel.mask.any():
                sel = alg2_select("all", ts, (lc.h_x_m, lc.h_y_m), None, None, None, lc.min_measurements)
            ms = mean_shift_localise(
                g[sel.mask], pos[sel.mask], cfg.detection.gamma_th, sel.h, lc.tolerance_m, lc.max_iterations,
                cfg.detection.gamma_scale, None if sel.start is None else np.asarray(sel.start),
            )  # fmt: skip
            est.mean_shift_stage = sel.stage
            est.mean_shift_initial = self.initial_ms.get(ue_id)
            est.found = True
            est.n_valid = ms.n_valid
            est.mean_shift = (float(ms.position[0]), float(ms.position[1]))
            est.mean_shift_latlon = tuple(float(x) for x in cfg.area.to_geodetic(*est.mean_shift))
            if not fit and cached is not None:
                old = cached[1]
                est.path_loss, est.path_loss_latlon, est.cov = old.path_loss, old.path_loss_latlon, old.cov
                est.p0_db, est.exponent, est.sigma_db = old.p0_db, old.exponent, old.sigma_db
            elif fit and n >= max(8, lc.min_measurements):
                fit = None
                if self.fit_model == "polarimetric":
                    fit = self._polarimetric(ue_id, ms.position, final)
                if fit is None:  # log-distance or dipole; also the polarimetric fit's fallback with no attitude
                    tb, gb, pb = bin_samples(self.arrays(ue_id)[0], g, pos, lc.fit_bin_s)
                    dip = self.fit_model == "dipole"
                    fitter = partial(fit_path_loss_dipole, exponent=None) if dip else fit_path_loss
                    try:
                        fit = fitter(
                            pb, gb, ms.position, lc.ue_height_m, lc.fit_loss, lc.fit_f_scale_db, self.bounds_xy
                        ) if len(gb) >= (7 if dip else 5) else None
                    except (ValueError, np.linalg.LinAlgError):
                        fit = None
                # a fit stopped by max_nfev is kept (its best point so far): it still carries a covariance
                if fit is not None and np.all(np.isfinite(fit.position)) and np.all(np.isfinite(fit.position_cov)):
                    est.path_loss = (float(fit.position[0]), float(fit.position[1]))
                    est.path_loss_latlon = tuple(float(x) for x in cfg.area.to_geodetic(*est.path_loss))
                    est.cov = fit.position_cov.tolist()
                    est.p0_db, est.exponent, est.sigma_db = fit.p0_db, fit.exponent, fit.sigma_db
        self._cache[ue_id] = (key, est, fit, final)
        return est

    def _polarimetric(self, ue_id: str, start_xy: np.ndarray, final: bool) -> PathLossFit | None:
        """:func:`fit_path_loss_polarimetric` on the binned per-antenna samples with a known attitude.

        Every start (:func:`_axis_starts`, from the mean-shift estimate) for the first and the final fit; four
        (the previous axis and three others) whenever the samples have doubled since the last such search;
        otherwise one start from the previous solution (position and axis), which keeps steering updates cheap.
        Between those, the previous fit stands until the samples have grown by :data:`REFIT_GROWTH`.
        None when fewer than 8 samples have an attitude (logs without ATTITUDE): the caller falls back to the
        log-distance fit.
        """
        lc = self.config.localise
        raw = self.samples[ue_id].raw
        raw = raw[np.all(np.isfinite(raw[:, 6:9]), axis=1)]
        if raw.shape[0] < 8:
            return None
        last = self._pol_last.get(ue_id)
        if not final and last is not None and raw.shape[0] < (1.0 + REFIT_GROWTH) * last[2]:
            return last[1]
        tb, gb, pb, ab = bin_antenna_samples(raw[:, 0], raw[:, 1].astype(int), raw[:, 2], raw[:, 3:6], raw[:, 6:9],
                                             lc.fit_bin_s)  # fmt: skip
        if int(np.isfinite(gb).sum()) < 8:
            return None
        grown = last is None or len(tb) >= 2 * last[0]
        if final or last is None:
            start, starts = start_xy, None  # every start of _axis_starts
        elif grown:  # a wider search now and then, from the mean-shift estimate: the previous axis and three more
            start, starts = start_xy, [last[1].ue_axis or (0.0, 0.0), *_axis_starts()[1::4]]
        else:
            start, starts = last[1].position, [last[1].ue_axis or (0.0, 0.0)]
        try:
            with _blas_one_thread():  # small matrices: BLAS threads only contend with the receiver
                fit = fit_path_loss_polarimetric(
                    pb, ab, gb, start, self.antennas, lc.ue_height_m, lc.fit_loss, lc.fit_f_scale_db,
                    self.bounds_xy, starts=starts, shadowing_sigma_db=lc.shadowing_sigma_db,
                    decorrelation_m=lc.shadowing_decorrelation_m, sigma_db=lc.fit_sigma_db,
                    ue_dipole=lc.ue_antenna == "dipole",
                )  # fmt: skip
        except (ValueError, np.linalg.LinAlgError):
            return None
        full = final or grown
        self._pol_last[ue_id] = (len(tb) if full else last[0], fit, raw.shape[0])
        return fit

    def estimates(self, t: float | None = None, final: bool = False) -> dict[str, UeEstimate]:
        """Fresh estimates of every UE of the mission (recomputed where new samples arrived); ``final``: see
        :meth:`estimate`."""
        return {u.ue_id: self.estimate(u.ue_id, t, final=final) for u in self.config.ues}

    def latest(self) -> dict[str, UeEstimate]:
        """The estimates as last computed (no new computation; UEs never estimated appear not found)."""
        out = {}
        for u in self.config.ues:
            c = self._cache.get(u.ue_id)
            out[u.ue_id] = c[1] if c is not None else UeEstimate(
                u.ue_id, steer=self.config.localise.steer, n_measurements=self.n_measurements(u.ue_id)
            )
        return out

"""Propagation between a UE and the UAV: TR 38.901 path loss, LOS, shadowing, multipath, thermal noise.

The UAV flies at a few tens of metres and plays the base station's role in the TR 38.901 formulas (paper §V-A:
"3GPP_38.901_UMa/RMa" at up to 25 m); the UE is the UT. References are to TR 38.901 V17:

- Table 7.4.1-1: path loss for RMa, UMa, UMi-Street Canyon, LOS and NLOS, with breakpoint distances;
- Table 7.4.2-1: LOS probability;
- §7.4.3.2: O2I car penetration loss (μ = 9 dB, σ = 5 dB);
- Table 7.5-6 (and 7.6.3.1 for the LOS state): shadow-fading σ, decorrelation distances, delay spread,
  K-factor, number of clusters, delay scaling r_τ, per-cluster shadowing ζ;
- §7.6.3: spatial consistency — shadowing and the LOS state are Gaussian random fields over the UAV position with
  the exponential autocorrelation exp(−Δd/d_cor), drawn here by the sum-of-sinusoids method (wave vectors sampled
  from the field's spectral density, a bivariate Cauchy law for the exponential kernel), so the same place gives the
  same value when the UAV comes back;
- small-scale fading: single-bounce scatterers around the UE whose excess delays and powers follow §7.5 steps
  5–6 (exponential delays with r_τ·DS, powers exp(−τ(r_τ−1)/(r_τ DS))·10^(−ζZ/10), K-factor for LOS); each path's
  length is evaluated at each UAV antenna's actual position, so antenna decorrelation, delays and Doppler follow
  geometry.
"""

from __future__ import annotations

import math
from dataclasses import dataclass

import numpy as np

C = 299_792_458.0
BOLTZMANN = 1.380649e-23
T0_K = 290.0
MODELS = ("RMa", "UMa", "UMi")

# TR 38.901 defaults where the formulas need more parameters (Table 7.4.1-1 notes)
RMA_BUILDING_HEIGHT_M = 5.0
RMA_STREET_WIDTH_M = 20.0


def _check_model(model: str) -> None:
    if model not in MODELS:
        raise ValueError(f"38.901 model {model!r} not one of {MODELS}")


def breakpoint_distance(model: str, h_bs: float, h_ut: float, fc_hz: float) -> float:
    """Breakpoint distance (m): 2π h_BS h_UT f_c/c for RMa, 4 h'_BS h'_UT f_c/c (h_E = 1 m) for UMa/UMi."""
    _check_model(model)
    if model == "RMa":
        return 2 * math.pi * h_bs * h_ut * fc_hz / C
    h_e = 1.0  # UMa: h_E = 1 m with probability 1/(1 + C(d2D, h_UT)); C = 0 for h_UT <= 13 m
    return 4 * max(h_bs - h_e, 0.1) * max(h_ut - h_e, 0.1) * fc_hz / C


def pathloss_38901(model: str, los: bool, d_2d: float, d_3d: float, h_bs: float, h_ut: float, fc_hz: float) -> float:
    """Mean path loss (dB, no shadowing) of TR 38.901 Table 7.4.1-1.

    Parameters
    ----------
    model : "RMa", "UMa" or "UMi" (UMi-Street Canyon).
    los : bool — LOS formula, or NLOS (max of the LOS and NLOS formulas, as the table specifies).
    d_2d, d_3d : m — ground and direct distances between the UAV (BS side) and the UE.
    h_bs : m — UAV height above ground (BS side of the formulas); h_ut : m — UE height.
    fc_hz : Hz — carrier frequency.

    Notes
    -----
    RMa uses the defaults h = 5 m (building height) and W = 20 m (street width). The formulas are evaluated as
    written below their 10 m minimum distance (the UAV at 25 m is always more than 10 m away in 3-D).
    """
    _check_model(model)
    if not (d_3d > 0 and d_2d >= 0 and h_bs > 0 and h_ut > 0 and fc_hz > 0):
        raise ValueError(f"pathloss_38901: bad geometry d_2d={d_2d}, d_3d={d_3d}, h_bs={h_bs}, h_ut={h_ut}, fc={fc_hz}")
    return float(pathloss_array(model, np.asarray(bool(los)), np.asarray(float(d_2d)), np.asarray(float(d_3d)),
                                np.asarray(float(h_bs)), np.asarray(float(h_ut)), fc_hz))  # fmt: skip


def pathloss_array(model: str, los, d_2d, d_3d, h_bs, h_ut, fc_hz: float) -> np.ndarray:
    """``pathloss_38901`` element-wise over broadcastable arrays (no input checks)."""
    fc = fc_hz / 1e9
    lg = np.log10
    los, d_2d, d_3d, h_bs, h_ut = np.broadcast_arrays(los, d_2d, d_3d, h_bs, h_ut)
    if model == "RMa":
        h, w = RMA_BUILDING_HEIGHT_M, RMA_STREET_WIDTH_M
        d_bp = 2 * np.pi * h_bs * h_ut * fc_hz / C

        def pl1(d):
            return (20 * lg(40 * np.pi * d * fc / 3) + min(0.03 * h**1.72, 10) * lg(d) - min(0.044 * h**1.72, 14.77)
                    + 0.002 * math.log10(h) * d)  # fmt: skip

        d_bp3 = np.hypot(d_bp, h_bs - h_ut)
        pl_los = np.where(d_2d <= d_bp, pl1(d_3d), pl1(d_bp3) + 40 * lg(d_3d / d_bp3))
        pl_nlos = (161.04 - 7.1 * math.log10(w) + 7.5 * math.log10(h) - (24.37 - 3.7 * (h / h_bs) ** 2) * lg(h_bs)
                   + (43.42 - 3.1 * lg(h_bs)) * (lg(d_3d) - 3) + 20 * math.log10(fc)
                   - (3.2 * lg(11.75 * h_ut) ** 2 - 4.97))  # fmt: skip
    else:
        h_e = 1.0  # UMa: h_E = 1 m with probability 1/(1 + C(d2D, h_UT)); C = 0 for h_UT <= 13 m
        d_bp = 4 * np.maximum(h_bs - h_e, 0.1) * np.maximum(h_ut - h_e, 0.1) * fc_hz / C
        if model == "UMa":
            pl_los = np.where(d_2d <= d_bp, 28.0 + 22 * lg(d_3d) + 20 * math.log10(fc),
                              28.0 + 40 * lg(d_3d) + 20 * math.log10(fc) - 9 * lg(d_bp**2 + (h_bs - h_ut) ** 2))
            pl_nlos = 13.54 + 39.08 * lg(d_3d) + 20 * math.log10(fc) - 0.6 * (h_ut - 1.5)
        else:  # UMi-Street Canyon
            pl_los = np.where(d_2d <= d_bp, 32.4 + 21 * lg(d_3d) + 20 * math.log10(fc),
                              32.4 + 40 * lg(d_3d) + 20 * math.log10(fc) - 9.5 * lg(d_bp**2 + (h_bs - h_ut) ** 2))
            pl_nlos = 35.3 * lg(d_3d) + 22.4 + 21.3 * math.log10(fc) - 0.3 * (h_ut - 1.5)
    return np.where(los, pl_los, np.maximum(pl_los, pl_nlos))


def los_probability(model: str, d_2d: float, h_ut: float = 1.5) -> float:
    """LOS probability of TR 38.901 Table 7.4.2-1 (outdoor UE)."""
    _check_model(model)
    if model == "RMa":
        return 1.0 if d_2d <= 10 else math.exp(-(d_2d - 10) / 1000)
    if d_2d <= 18:
        return 1.0
    if model == "UMi":
        return 18 / d_2d + math.exp(-d_2d / 36) * (1 - 18 / d_2d)
    c = 0.0 if h_ut <= 13 else ((h_ut - 13) / 10) ** 1.5
    p = 18 / d_2d + math.exp(-d_2d / 63) * (1 - 18 / d_2d)
    return p * (1 + c * 1.25 * (d_2d / 100) ** 3 * math.exp(-d_2d / 150))


def los_probability_array(model: str, d_2d, h_ut) -> np.ndarray:
    """``los_probability`` element-wise over arrays."""
    d = np.maximum(np.asarray(d_2d, float), 1e-9)
    if model == "RMa":
        return np.where(d <= 10, 1.0, np.exp(-(d - 10) / 1000))
    if model == "UMi":
        return np.where(d <= 18, 1.0, 18 / d + np.exp(-d / 36) * (1 - 18 / d))
    c = np.where(np.asarray(h_ut) <= 13, 0.0, ((np.maximum(h_ut, 13) - 13) / 10) ** 1.5)
    p = 18 / d + np.exp(-d / 63) * (1 - 18 / d)
    return np.where(d <= 18, 1.0, p * (1 + c * 1.25 * (d / 100) ** 3 * np.exp(-d / 150)))


def shadow_sigma_array(model: str, los, d_2d, h_bs, h_ut, fc_hz: float) -> np.ndarray:
    """``shadow_sigma_db`` element-wise over arrays."""
    if model == "RMa":
        d_bp = 2 * np.pi * np.asarray(h_bs) * np.asarray(h_ut) * fc_hz / C
        return np.where(los, np.where(np.asarray(d_2d) <= d_bp, 4.0, 6.0), 8.0)
    return np.where(los, 4.0, 6.0 if model == "UMa" else 7.82)


def shadow_sigma_db(model: str, los: bool, d_2d: float = 0.0, h_bs: float = 25.0, h_ut: float = 1.5, fc_hz=2.4e9):
    """Shadow-fading standard deviation σ_SF (dB) of Table 7.4.1-1 (RMa LOS: 4 dB before, 6 dB after d_BP)."""
    _check_model(model)
    if model == "RMa":
        if not los:
            return 8.0
        return 4.0 if d_2d <= breakpoint_distance(model, h_bs, h_ut, fc_hz) else 6.0
    if model == "UMa":
        return 4.0 if los else 6.0
    return 4.0 if los else 7.82


def sf_decorrelation_m(model: str, los: bool) -> float:
    """Shadow-fading decorrelation distance (m), Table 7.5-6 (Part 1 and 2)."""
    _check_model(model)
    return {("RMa", True): 37.0, ("RMa", False): 120.0, ("UMa", True): 37.0, ("UMa", False): 50.0,
            ("UMi", True): 10.0, ("UMi", False): 13.0}[(model, bool(los))]  # fmt: skip


def los_decorrelation_m(model: str) -> float:
    """Correlation distance of the LOS state (m), TR 38.901 Table 7.6.3.1-2."""
    _check_model(model)
    return {"RMa": 60.0, "UMa": 50.0, "UMi": 50.0}[model]


@dataclass(frozen=True)
class SmallScaleParams:
    """Per-state multipath parameters of Table 7.5-6: median delay spread, r_τ, clusters, K-factor, ζ."""

    delay_spread_s: float
    r_tau: float
    n_clusters: int
    k_factor_db: float | None
    k_sigma_db: float
    zeta_db: float = 3.0


def small_scale_params(model: str, los: bool, fc_hz: float) -> SmallScaleParams:
    """Median delay spread (10^μ_lgDS), r_τ, number of clusters, K-factor μ/σ (Table 7.5-6)."""
    _check_model(model)
    fc = fc_hz / 1e9
    if model == "UMa":
        f = max(fc, 6.0)  # Table 7.5-6 note: below 6 GHz use fc = 6 for UMa
        if los:
            return SmallScaleParams(10 ** (-6.955 - 0.0963 * math.log10(f)), 2.5, 12, 9.0, 3.5)
        return SmallScaleParams(10 ** (-6.28 - 0.204 * math.log10(f)), 2.3, 20, None, 0.0)
    if model == "UMi":
        f = max(fc, 2.0)  # note: below 2 GHz use fc = 2 for UMi
        if los:
            return SmallScaleParams(10 ** (-0.24 * math.log10(1 + f) - 7.14), 3.0, 12, 9.0, 5.0)
        return SmallScaleParams(10 ** (-0.24 * math.log10(1 + f) - 6.83), 2.1, 19, None, 0.0)
    if los:
        return SmallScaleParams(10**-7.49, 3.8, 11, 7.0, 4.0)
    return SmallScaleParams(10**-7.43, 1.7, 10, None, 0.0)


def o2i_car_loss_db(rng: np.random.Generator) -> float:
    """O2I car penetration loss (dB), TR 38.901 §7.4.3.2: normal, μ = 9 dB, σ = 5 dB (clipped at 0)."""
    return max(0.0, float(rng.normal(9.0, 5.0)))


def thermal_noise_w(bandwidth_hz: float, noise_figure_db: float) -> float:
    """Receiver noise power k·T0·B·F (W) referred to the antenna port."""
    return BOLTZMANN * T0_K * bandwidth_hz * 10 ** (noise_figure_db / 10)


class LinkField:
    """Zero-mean, unit-variance random field over links: f(x, p) of the UE's horizontal position x and the UAV's p.

    Separable autocorrelation exp(−|Δx|/d_ue)·exp(−|Δp|/d_uav): links of nearby UEs are alike (TR 38.901 §7.6.3.1
    spatial consistency over the UT's positions), and a link changes as the UAV moves over d_uav. ``d_uav_m`` None
    makes it a field over x alone (the link of a static UE keeps one value). Sum of ``n`` sinusoids
    f = √(2/n) Σ cos(k_i·x + q_i·p + φ_i), k_i and q_i independent draws from the 2-D exponential kernel's
    spectral density (k = z/(d·|w|), z ~ N(0, I₂), w ~ N(0, 1)); the same link always gives the same value.
    """

    def __init__(self, rng: np.random.Generator, d_ue_m: float, d_uav_m: float | None = None, n: int = 256):
        for name, d in (("d_ue_m", d_ue_m), ("d_uav_m", d_uav_m)):
            if d is not None and not d > 0:
                raise ValueError(f"LinkField: decorrelation distance {name} must be > 0, got {d}")
        self.k_ue = rng.standard_normal((n, 2)) / (d_ue_m * (np.abs(rng.standard_normal(n)) + 1e-12)[:, None])
        q = rng.standard_normal((n, 2)) / (np.abs(rng.standard_normal(n)) + 1e-12)[:, None]  # drawn either way
        self.k_uav = q / d_uav_m if d_uav_m is not None else np.zeros((n, 2))
        self.phi = rng.uniform(0, 2 * np.pi, n)
        self.scale = math.sqrt(2.0 / n)

    def __call__(self, ue_xy: np.ndarray, uav_xy: np.ndarray) -> np.ndarray:
        """Field values at links (…): UE and UAV positions (…, ≥2) m broadcast against each other."""
        x = np.asarray(ue_xy, dtype=float)[..., :2]
        p = np.asarray(uav_xy, dtype=float)[..., :2]
        return self.scale * np.cos(x @ self.k_ue.T + p @ self.k_uav.T + self.phi).sum(axis=-1)


@dataclass(frozen=True)
class Building:
    """An obstacle: a vertical prism over a polygon (ENU x-y vertices, m) from the ground to ``height_m``."""

    footprint: tuple[tuple[float, float], ...]
    height_m: float

    def __post_init__(self):
        fp = tuple((float(x), float(y)) for x, y in self.footprint)
        if len(fp) < 3:
            raise ValueError(f"Building: footprint needs at least 3 vertices, got {len(fp)}")
        if not self.height_m > 0:
            raise ValueError(f"Building: height_m must be > 0, got {self.height_m}")
        object.__setattr__(self, "footprint", fp)

    def blocks(self, a: np.ndarray, b: np.ndarray) -> bool:
        """Whether the segment a→b (3-D, m) passes through the prism."""
        poly = np.asarray(self.footprint)
        p0, p1 = poly, np.roll(poly, -1, axis=0)
        d = b[:2] - a[:2]
        e = p1 - p0
        denom = d[0] * e[:, 1] - d[1] * e[:, 0]
        ok = np.abs(denom) > 1e-12
        diff = p0 - a[:2]
        with np.errstate(divide="ignore", invalid="ignore"):
            s = (diff[:, 0] * e[:, 1] - diff[:, 1] * e[:, 0]) / denom  # along the segment
            u = (diff[:, 0] * d[1] - diff[:, 1] * d[0]) / denom  # along the edge
        hit = ok & (s >= 0) & (s <= 1) & (u >= 0) & (u <= 1)
        if not np.any(hit):
            return False
        z = a[2] + s[hit] * (b[2] - a[2])
        return bool(np.any(z < self.height_m))


def los_blocked(ue_pos: np.ndarray, uav_pos: np.ndarray, buildings: tuple[Building, ...]) -> bool:
    """Whether any building blocks the straight line between the UE and the UAV."""
    return any(bld.blocks(np.asarray(ue_pos, float), np.asarray(uav_pos, float)) for bld in buildings)


@dataclass(frozen=True)
class Scatterers:
    """Single-bounce scatterers of one UE in one propagation state.

    positions : (P, 3) m ENU; powers : (P,) linear, sum 1 − (LOS power); phases : (P,) rad (scattering phase);
    pol_angle : (P,) rad — polarisation of the scattered wave in its transverse plane; los_power : float (K/(K+1)).
    """

    positions: np.ndarray
    powers: np.ndarray
    phases: np.ndarray
    pol_angle: np.ndarray
    los_power: float


def draw_scatterers(
    rng: np.random.Generator,
    ue_pos: np.ndarray,
    params: SmallScaleParams,
    los: bool,
    delay_spread_s: float | None = None,
    k_factor_db: float | None = None,
) -> Scatterers:
    """Scatterers whose excess delays and powers follow TR 38.901 §7.5 steps 5–6 for this UE and state.

    A cluster with excess delay τ_n sits at distance c·τ_n from the UE (horizontal direction uniform, height
    0…10 m), so that its excess delay seen from the UAV is ~τ_n·(1 − cos ψ) with ψ the angle at the UE; powers are
    P_n ∝ exp(−τ_n (r_τ − 1)/(r_τ DS))·10^(−ζ Z_n/10) and, under LOS, the direct path carries K/(K+1).
    """
    ds = params.delay_spread_s if delay_spread_s is None else delay_spread_s
    n = params.n_clusters
    x = rng.uniform(1e-6, 1.0, n)
    tau = -params.r_tau * ds * np.log(x)
    tau = np.sort(tau - tau.min()) + 0.05 * ds * rng.uniform(0.2, 1.0, n)  # no scatterer on top of the UE
    p = np.exp(-tau * (params.r_tau - 1) / (params.r_tau * ds)) * 10 ** (-params.zeta_db * rng.standard_normal(n) / 10)
    p = p / p.sum()
    if los:
        k_db = (params.k_factor_db if params.k_factor_db is not None else 9.0) if k_factor_db is None else k_factor_db
        if k_factor_db is None:
            k_db += params.k_sigma_db * rng.standard_normal()
        k = 10 ** (k_db / 10)
        los_power = k / (k + 1)
    else:
        los_power = 0.0
    p = p * (1 - los_power)
    az = rng.uniform(0, 2 * np.pi, n)
    r = C * tau
    pos = np.asarray(ue_pos, float)[None, :] + np.stack([r * np.cos(az), r * np.sin(az), np.zeros(n)], axis=1)
    pos[:, 2] = rng.uniform(0.0, 10.0, n)
    return Scatterers(pos, p, rng.uniform(0, 2 * np.pi, n), rng.uniform(0, 2 * np.pi, n), float(los_power))

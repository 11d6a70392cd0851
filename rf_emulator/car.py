"""A car as geometry: what its body, windows and floor do to the link of a UE inside it (narrowband, per link).

The car is a box on the ground (a C-segment hatchback by default: 4.26 m × 1.80 m × 1.45 m, the VW Golf VII's
length, width and height) with a metal floor pan at ``floor_m``, metal doors and panels up to the belt line
``belt_m``, a glass band (side windows, windscreen, rear window) from the belt line to the roof, and a metal roof.
The pillars are not modelled (they cover ~15–20 % of the glass band). For a UE inside it and a receiver outside,
:meth:`Car.gain` sums, per polarisation, the rays the geometry allows, each relative to the free-space direct wave:

- the direct ray and its images in the metal floor and in the metal parts of the four side walls (image sources
  in perfectly conducting planes: Γ = −1 for the field perpendicular to the plane of incidence, +1 parallel);
- the ray reflected off the ground outside (image in z = 0, Fresnel coefficients of ITU-R P.2040-1 Table 3
  "medium dry ground", ε' = 15·f^−0.1, σ = 0.035·f^1.63 S/m, f in GHz; the table's range starts at 1 GHz, below
  it the values are extrapolated);
- where a ray leaves the car: through glass, the transmission coefficient of a single dielectric slab (ITU-R
  P.2040-1 §3.4: T = (1 − R′²)e^{−jq}/(1 − R′²e^{−j2q}), q = 2πd/λ·√(η − sin²θ); glass ε' = 6.31,
  σ = 0.0036·f^1.3394 S/m of Table 3, η = ε' − j17.98σ/f; 4 mm thick, tempered side glass); through metal (the
  roof, a door below the belt line, the floor) no ray passes and the wave reaches the outside by diffraction over
  the window's nearest edge in the ray's vertical plane (roof edge or belt line): single knife edge of ITU-R
  P.526-15 §4.1, ν = h·√(2/λ·(1/d₁ + 1/d₂)), J(ν) = 6.9 + 20·log₁₀(√((ν − 0.1)² + 1) + ν − 0.1) dB for
  ν > −0.78, times the glass slab's transmission at the edge.

The two polarisations (each kept perpendicular, resp. parallel, at every interface) are averaged in power: a
handset's polarisation is unknown. Over directions this gives losses from about −3 dB (in phase with the floor
image, through glass) to 25 dB (straight up through the roof), against TR 38.901 §7.4.3.2's car penetration loss
of μ = 9 dB, σ = 5 dB and the 3.2–23.8 dB measured at 600–2400 MHz depending on the illuminated side (Tanghe et
al., "Evaluation of vehicle penetration loss at wireless communication frequencies", IEEE Trans. Veh. Technol.
57(4), 2008). Spreading of the longer paths: 1/L relative to the direct ray. Path-length differences of metres are
nanoseconds, negligible against a 1.4 MHz subband, so the car acts as one complex gain per link.
"""

from __future__ import annotations

import math
from dataclasses import dataclass

import numpy as np

__all__ = ["C", "Car", "fresnel", "knife_edge_db", "material_eta", "slab_transmission"]

C = 299_792_458.0

# ITU-R P.2040-1 Table 3: ε' = a·f^b, σ = c·f^d (f in GHz, σ in S/m)
MATERIALS = {
    "glass": (6.31, 0.0, 0.0036, 1.3394),
    "medium_dry_ground": (15.0, -0.1, 0.035, 1.63),
    "very_dry_ground": (3.0, 0.0, 0.00015, 2.52),
    "wet_ground": (30.0, -0.4, 0.15, 1.30),
}


def material_eta(material: str, f_hz: float) -> complex:
    """Complex relative permittivity η = ε' − j·17.98·σ/f (ITU-R P.2040-1 eq. (9b), Table 3), f in GHz there."""
    try:
        a, b, c, d = MATERIALS[material]
    except KeyError:
        raise ValueError(f"material {material!r} not one of {sorted(MATERIALS)} (ITU-R P.2040-1 Table 3)") from None
    f = f_hz / 1e9
    return complex(a * f**b, -17.98 * c * f**d / f)


def fresnel(eta: complex, cos_theta) -> tuple[np.ndarray, np.ndarray]:
    """Fresnel reflection coefficients (perpendicular/TE, parallel/TM) of a half-space of permittivity η at the
    angle of incidence θ from the normal (ITU-R P.2040-1 eqs. (31a), (31b))."""
    c = np.asarray(cos_theta, dtype=complex)
    s = np.sqrt(eta - (1.0 - c * c))
    return (c - s) / (c + s), (eta * c - s) / (eta * c + s)


def slab_transmission(eta: complex, thickness_m: float, f_hz: float, cos_theta) -> tuple[np.ndarray, np.ndarray]:
    """Field transmission coefficient (TE, TM) of a single slab (ITU-R P.2040-1 §3.4, eqs. (37)–(38)):
    T = (1 − R′²)·e^{−jq} / (1 − R′²·e^{−j2q}), q = (2π·d/λ)·√(η − sin²θ)."""
    c = np.asarray(cos_theta, dtype=complex)
    q = 2 * math.pi * f_hz / C * thickness_m * np.sqrt(eta - (1.0 - c * c))
    out = []
    for r in fresnel(eta, c):
        out.append((1 - r * r) * np.exp(-1j * q) / (1 - r * r * np.exp(-2j * q)))
    return out[0], out[1]


def knife_edge_db(nu) -> np.ndarray:
    """Single knife-edge diffraction loss J(ν), dB (ITU-R P.526-15 eq. (31)); 0 for ν ≤ −0.78."""
    v = np.asarray(nu, dtype=float)
    j = 6.9 + 20 * np.log10(np.sqrt((v - 0.1) ** 2 + 1) + v - 0.1)
    return np.where(v > -0.78, j, 0.0)


@dataclass(frozen=True)
class Car:
    """A parked car: ground centre (east, north) m, heading (nose direction, degrees clockwise from north), size (m),
    floor-pan and belt-line heights (m above ground), glass thickness (m), ground material (P.2040-1 Table 3)."""

    centre: tuple[float, float]
    heading_deg: float = 0.0
    length_m: float = 4.26
    width_m: float = 1.80
    height_m: float = 1.45
    floor_m: float = 0.30
    belt_m: float = 0.95
    glass_m: float = 0.004
    ground: str = "medium_dry_ground"

    def __post_init__(self):
        if not (0 < self.floor_m < self.belt_m < self.height_m):
            raise ValueError(f"Car: need 0 < floor_m < belt_m < height_m, got {self.floor_m}, {self.belt_m}, "
                             f"{self.height_m}")  # fmt: skip
        if self.length_m <= 0 or self.width_m <= 0 or not 0 < self.glass_m < 0.05:
            raise ValueError("Car: length_m and width_m must be > 0 and glass_m in (0, 0.05) m")
        material_eta(self.ground, 1e9)

    # ------------------------------------------------------------------ frames
    def _axes(self) -> tuple[np.ndarray, np.ndarray]:
        h = math.radians(self.heading_deg)
        return np.array([math.sin(h), math.cos(h)]), np.array([-math.cos(h), math.sin(h)])  # forward, left (E, N)

    def to_car(self, p_enu) -> np.ndarray:
        """ENU (…, 3) → car frame (…, 3): x forward, y left, z up from the ground."""
        p = np.asarray(p_enu, dtype=float)
        f, lft = self._axes()
        d = p[..., :2] - np.asarray(self.centre, float)
        return np.stack([d @ f, d @ lft, p[..., 2]], axis=-1)

    def contains(self, p_enu) -> bool:
        x, y, z = self.to_car(p_enu)
        return abs(x) < self.length_m / 2 and abs(y) < self.width_m / 2 and self.floor_m < z < self.height_m

    # ------------------------------------------------------------------ rays
    def _exit(self, src: np.ndarray, dst: np.ndarray):
        """Where the segments src → dst (car frame, (N, 3)) leave the box: (point (N, 3), face, on_glass).

        face: 0/1 the ±x walls, 2/3 the ±y walls, 4 the roof, 5 the floor."""
        d = dst - src
        half = np.array([self.length_m / 2, self.width_m / 2])
        with np.errstate(divide="ignore", invalid="ignore"):
            tx = np.where(d[:, 0] > 0, (half[0] - src[:, 0]) / d[:, 0], np.where(d[:, 0] < 0, (-half[0] - src[:, 0])
                          / d[:, 0], np.inf))  # fmt: skip
            ty = np.where(d[:, 1] > 0, (half[1] - src[:, 1]) / d[:, 1], np.where(d[:, 1] < 0, (-half[1] - src[:, 1])
                          / d[:, 1], np.inf))  # fmt: skip
            tz = np.where(d[:, 2] > 0, (self.height_m - src[:, 2]) / d[:, 2],
                          np.where(d[:, 2] < 0, (self.floor_m - src[:, 2]) / d[:, 2], np.inf))  # fmt: skip
        t = np.stack([tx, ty, tz], axis=1)
        k = np.argmin(t, axis=1)
        tmin = t[np.arange(len(t)), k]
        pt = src + tmin[:, None] * d
        face = np.where(k == 0, np.where(d[:, 0] > 0, 0, 1), np.where(k == 1, np.where(d[:, 1] > 0, 2, 3),
                        np.where(d[:, 2] > 0, 4, 5)))  # fmt: skip
        glass = (k != 2) & (pt[:, 2] >= self.belt_m)
        return pt, face, glass

    def _wall_point(self, src: np.ndarray, dst: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
        """Where the horizontal projection of src → dst crosses the side walls: (point (N, 2), wall normal (N, 2))."""
        d = dst[:, :2] - src[:, :2]
        flat = np.hypot(d[:, 0], d[:, 1]) < 1e-9
        d = np.where(flat[:, None], np.array([0.0, 1.0]), d)  # straight up: towards the nearer long side
        d[:, 1] = np.where(flat, np.where(src[:, 1] >= 0, 1.0, -1.0), d[:, 1])
        half = np.array([self.length_m / 2, self.width_m / 2])
        with np.errstate(divide="ignore", invalid="ignore"):
            ts = np.where(d > 0, (half - src[:, :2]) / d, np.where(d < 0, (-half - src[:, :2]) / d, np.inf))
        k = np.argmin(ts, axis=1)
        t = ts[np.arange(len(ts)), k]
        pt = src[:, :2] + t[:, None] * d
        nrm = np.zeros_like(pt)
        nrm[np.arange(len(pt)), k] = np.sign(d[np.arange(len(pt)), k])
        return pt, nrm

    def _leave(self, src: np.ndarray, dst: np.ndarray, f_hz: float):
        """Per segment src → dst (car frame): (amplitude TE, amplitude TM, path length) of how it gets out."""
        lam = C / f_hz
        glass = material_eta("glass", f_hz)
        pt, face, on_glass = self._exit(src, dst)
        v = dst - src
        dist = np.linalg.norm(v, axis=1)
        # through glass: slab transmission at the angle to the wall's normal
        nrm = np.zeros_like(v)
        idx = np.arange(len(v))
        ax = np.where(face < 2, 0, np.where(face < 4, 1, 2))
        nrm[idx, ax] = 1.0
        cos_t = np.abs(np.einsum("ij,ij->i", v, nrm)) / np.maximum(dist, 1e-12)
        t_te, t_tm = slab_transmission(glass, self.glass_m, f_hz, cos_t)
        # through metal: diffraction over the window's nearest edge in the vertical plane of the ray
        wp, wn = self._wall_point(src, dst)
        s_w = np.hypot(*(wp - src[:, :2]).T)
        s_d = np.hypot(*(dst[:, :2] - src[:, :2]).T)
        rise = dst[:, 2] - src[:, 2]
        z_line = np.where(s_d > 1e-9, src[:, 2] + rise * s_w / np.maximum(s_d, 1e-9), np.where(rise >= 0, np.inf, -np.inf))
        z_e = np.clip(z_line, self.belt_m, self.height_m)
        edge = np.column_stack([wp, z_e])
        d1 = np.linalg.norm(edge - src, axis=1)
        d2 = np.linalg.norm(dst - edge, axis=1)
        u = v / np.maximum(dist, 1e-12)[:, None]
        w = edge - src
        h = np.linalg.norm(w - np.einsum("ij,ij->i", w, u)[:, None] * u, axis=1)  # the edge's distance to the ray
        nu = h * np.sqrt(2 / lam * (1 / np.maximum(d1, 1e-6) + 1 / np.maximum(d2, 1e-6)))
        j = 10 ** (-knife_edge_db(nu) / 20)
        cos_e = np.abs(np.einsum("ij,ij->i", w[:, :2], wn)) / np.maximum(d1, 1e-12)
        e_te, e_tm = slab_transmission(glass, self.glass_m, f_hz, cos_e)
        a_te = np.where(on_glass, t_te, j * e_te)
        a_tm = np.where(on_glass, t_tm, j * e_tm)
        length = np.where(on_glass, dist, d1 + d2)
        return a_te, a_tm, length

    def gain(self, ue_enu, rx_enu, f_hz: float) -> np.ndarray:
        """Complex field gain per polarisation (2, N) of the car on the links UE → each receiver position,
        relative to the free-space direct wave (phase and 1/L spreading of every path included)."""
        ue = self.to_car(np.asarray(ue_enu, float).reshape(1, 3))[0]
        rx = self.to_car(np.atleast_2d(np.asarray(rx_enu, float)))
        n = len(rx)
        k = 2 * math.pi * f_hz / C
        d0 = np.linalg.norm(rx - ue, axis=1)
        total = np.zeros((2, n), complex)
        srcs = [(ue, None)]  # (image source, (plane axis, plane coordinate, extent check))
        srcs.append((np.array([ue[0], ue[1], 2 * self.floor_m - ue[2]]), (2, self.floor_m)))
        for axis, c in ((0, self.length_m / 2), (0, -self.length_m / 2), (1, self.width_m / 2),
                        (1, -self.width_m / 2)):  # fmt: skip
            im = ue.copy()
            im[axis] = 2 * c - ue[axis]
            srcs.append((im, (axis, c)))
        for im, plane in srcs:
            src = np.broadcast_to(ue, (n, 3)).copy()
            gam_te = gam_tm = 1.0
            extra = np.zeros(n)
            ok = np.ones(n, bool)
            if plane is not None:  # the reflection point: where image → rx crosses the plane; on metal, in the box
                axis, c = plane
                dv = rx - im
                with np.errstate(divide="ignore", invalid="ignore"):
                    t = (c - im[axis]) / dv[:, axis]
                ok = (t > 0) & (t < 1)
                rp = im + np.where(ok, t, 0.0)[:, None] * dv
                half = np.array([self.length_m / 2, self.width_m / 2, 0.0])
                for a in (0, 1):
                    if a != axis:
                        ok &= np.abs(rp[:, a]) <= half[a]
                if axis != 2:
                    ok &= (rp[:, 2] >= self.floor_m) & (rp[:, 2] < self.belt_m)  # a door's metal, not its window
                gam_te, gam_tm = -1.0, 1.0
                extra = np.linalg.norm(rp - ue, axis=1)
                src = rp
            a_te, a_tm, length = self._leave(src, rx, f_hz)
            path = extra + length
            ph = np.exp(-1j * k * (path - d0)) * (d0 / path)
            total[0] += np.where(ok, gam_te * a_te * ph, 0)
            total[1] += np.where(ok, gam_tm * a_tm * ph, 0)
        total += self._ground(ue, rx, d0, f_hz)
        return total

    def _ground(self, ue: np.ndarray, rx: np.ndarray, d0: np.ndarray, f_hz: float) -> np.ndarray:
        """The ray reflected off the ground outside the car (image of the UE in z = 0)."""
        n = len(rx)
        im = np.array([ue[0], ue[1], -ue[2]])
        dv = rx - im
        t = ue[2] / np.maximum(dv[:, 2], 1e-9)  # where image → rx crosses z = 0
        gp = im + t[:, None] * dv
        outside = (np.abs(gp[:, 0]) > self.length_m / 2) | (np.abs(gp[:, 1]) > self.width_m / 2)
        ok = (rx[:, 2] > 0) & outside
        a_te, a_tm, length = self._leave(np.broadcast_to(ue, (n, 3)).copy(), gp, f_hz)
        out_len = np.linalg.norm(rx - gp, axis=1)
        cos_i = np.clip(rx[:, 2] + ue[2], 0, None) / np.maximum(np.linalg.norm(dv, axis=1), 1e-12)
        r_te, r_tm = fresnel(material_eta(self.ground, f_hz), cos_i)
        k = 2 * math.pi * f_hz / C
        path = length + out_len
        ph = np.exp(-1j * k * (path - d0)) * (d0 / path)
        return np.stack([np.where(ok, r_te * a_te * ph, 0), np.where(ok, r_tm * a_tm * ph, 0)])

    def loss_db(self, ue_enu, rx_enu, f_hz: float) -> np.ndarray:
        """The car's loss on each link (N,), dB: −10·log₁₀ of the power gain averaged over the two polarisations."""
        g = self.gain(ue_enu, rx_enu, f_hz)
        p = 0.5 * (np.abs(g[0]) ** 2 + np.abs(g[1]) ** 2)
        return -10 * np.log10(np.maximum(p, 1e-12))

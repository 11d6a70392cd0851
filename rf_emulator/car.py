"""A car as geometry: what its body, windows and floor do to the link of a UE inside it (narrowband, per link).

The car (a C-segment hatchback by default: 4.26 m × 1.80 m × 1.45 m, the VW Golf VII's length, width and height)
has a metal floor pan at ``floor_m``, metal doors up to the belt line ``belt_m``, a glass band above it (side
windows, a raked windscreen and rear window) and a metal roof between the two panes' tops; the UE sits in the
cabin, the convex region those faces bound (:meth:`Car._planes`). The pillars are not modelled (they cover ~15–20 %
of the glass band), nor seats and occupants. For a UE inside it and a receiver outside, :meth:`Car.gain` sums, per
polarisation, the rays the geometry allows, each relative to the free-space direct wave:

- the direct ray and its images in the metal floor pan and in the metal parts of the two doors (image sources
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
handset's polarisation is unknown. Over the upper hemisphere, for a rear-seat UE, this gives a mean of ~3 dB with a
spread of ~5 dB, from about −3 dB (in phase with the floor image, through glass) to 20 dB (up through the roof);
compare TR 38.901 §7.4.3.2's car penetration loss, μ = 9 dB, σ = 5 dB, and the 3.2–23.8 dB measured at 600–2400 MHz
depending on the illuminated side (Tanghe et al., "Evaluation of vehicle penetration loss at wireless communication
frequencies", IEEE Trans. Veh. Technol. 57(4), 2008). Spreading of the longer paths: 1/L relative to the direct
ray. Path-length differences of metres are nanoseconds, negligible against a 1.4 MHz subband, so the car acts as
one complex gain per link.

:meth:`Car.gain` and :meth:`Car.loss_db` run the compiled kernel of ``rf_emulator._car_kernel`` (the same rays link by
link); :meth:`Car.gain_reference` is this model in NumPy over the links, the kernel's reference.
"""

from __future__ import annotations

import math
from dataclasses import dataclass

import numpy as np

from . import _car_kernel as _ck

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
    floor-pan and belt-line heights (m above ground), glass thickness (m), ground material (P.2040-1 Table 3).

    The cabin is the convex region inside the side walls (glass above the belt line, doors below), under the roof
    and above the floor pan, behind the raked windscreen and ahead of the rear window: the windscreen meets the
    belt line ``windscreen_x_m`` ahead of the centre, raked ``windscreen_rake_deg`` from vertical; the rear window
    ``rear_x_m`` behind it (negative), raked ``rear_rake_deg``. Defaults: a C-segment hatchback (VW Golf VII:
    4.26 × 1.80 × 1.45 m, windscreen base 1.15 m behind the nose, ~60° rake; a hatch's rear glass ~35°)."""

    centre: tuple[float, float]
    heading_deg: float = 0.0
    length_m: float = 4.26
    width_m: float = 1.80
    height_m: float = 1.45
    floor_m: float = 0.30
    belt_m: float = 0.95
    glass_m: float = 0.004
    ground: str = "medium_dry_ground"
    windscreen_x_m: float = 0.98
    windscreen_rake_deg: float = 60.0
    rear_x_m: float = -1.90
    rear_rake_deg: float = 35.0

    def __post_init__(self):
        if not (0 < self.floor_m < self.belt_m < self.height_m):
            raise ValueError(f"Car: need 0 < floor_m < belt_m < height_m, got {self.floor_m}, {self.belt_m}, "
                             f"{self.height_m}")  # fmt: skip
        if self.length_m <= 0 or self.width_m <= 0 or not 0 < self.glass_m < 0.05:
            raise ValueError("Car: length_m and width_m must be > 0 and glass_m in (0, 0.05) m")
        if not -self.length_m / 2 <= self.rear_x_m < self.windscreen_x_m <= self.length_m / 2:
            raise ValueError("Car: need -length_m/2 <= rear_x_m < windscreen_x_m <= length_m/2")
        if not (0 <= self.windscreen_rake_deg < 85 and 0 <= self.rear_rake_deg < 85):
            raise ValueError("Car: rakes must be in [0, 85) degrees from vertical")
        if self.roof_x[0] >= self.roof_x[1]:
            raise ValueError("Car: the windscreen and rear window meet below the roof (rakes too large)")
        material_eta(self.ground, 1e9)

    # ------------------------------------------------------------------ geometry
    @property
    def roof_x(self) -> tuple[float, float]:
        """(rear, front) x of the roof (m): where the rear window and the windscreen reach it."""
        dz = self.height_m - self.belt_m
        return (self.rear_x_m + dz * math.tan(math.radians(self.rear_rake_deg)),
                self.windscreen_x_m - dz * math.tan(math.radians(self.windscreen_rake_deg)))  # fmt: skip

    def _planes(self) -> tuple[np.ndarray, np.ndarray]:
        """The cabin's faces n·p ≤ c (outward unit normals (8, 3), offsets (8,)): ±x ends, ±y sides, roof, floor,
        windscreen, rear window."""
        a, b = math.radians(self.windscreen_rake_deg), math.radians(self.rear_rake_deg)
        n = np.array([[1, 0, 0], [-1, 0, 0], [0, 1, 0], [0, -1, 0], [0, 0, 1], [0, 0, -1],
                      [math.cos(a), 0, math.sin(a)], [-math.cos(b), 0, math.sin(b)]], float)  # fmt: skip
        c = np.array([self.length_m / 2, self.length_m / 2, self.width_m / 2, self.width_m / 2, self.height_m,
                      -self.floor_m, math.cos(a) * self.windscreen_x_m + math.sin(a) * self.belt_m,
                      -math.cos(b) * self.rear_x_m + math.sin(b) * self.belt_m])  # fmt: skip
        return n, c

    # faces that are glass above the belt line: the sides, the windscreen, the rear window
    _GLASS_FACES = (2, 3, 6, 7)

    def _axes(self) -> tuple[np.ndarray, np.ndarray]:
        h = math.radians(self.heading_deg)
        return np.array([math.sin(h), math.cos(h)]), np.array([-math.cos(h), math.sin(h)])  # forward, left (E, N)

    def to_car(self, p_enu) -> np.ndarray:
        """ENU (…, 3) → car frame (…, 3): x forward, y left, z up from the ground. Element by element (not a
        matmul, whose BLAS rounding depends on the batch): equal ENU coordinates give equal car coordinates, so a
        receiver straight above the UE is exactly overhead (the kernel computes it the same way)."""
        p = np.asarray(p_enu, dtype=float)
        f, lft = self._axes()
        d = p[..., :2] - np.asarray(self.centre, float)
        return np.stack([d[..., 0] * f[0] + d[..., 1] * f[1], d[..., 0] * lft[0] + d[..., 1] * lft[1], p[..., 2]],
                        axis=-1)  # fmt: skip

    def contains(self, p_enu) -> bool:
        """Whether an ENU point lies inside the cabin."""
        n, c = self._planes()
        return bool(np.all(n @ self.to_car(p_enu) < c))

    # ------------------------------------------------------------------ rays
    def _exit(self, src: np.ndarray, dst: np.ndarray):
        """Where the segments src → dst (car frame, (N, 3)) leave the cabin: (point (N, 3), face (N,), on_glass)."""
        n, c = self._planes()
        d = dst - src
        nd = d @ n.T  # (N, 8)
        with np.errstate(divide="ignore", invalid="ignore"):
            t = np.where(nd > 1e-12, (c[None] - src @ n.T) / nd, np.inf)
        face = np.argmin(t, axis=1)
        tmin = t[np.arange(len(t)), face]
        pt = src + tmin[:, None] * d
        on_glass = np.isin(face, self._GLASS_FACES) & (pt[:, 2] >= self.belt_m)
        return pt, face, on_glass

    def _edge(self, src: np.ndarray, dst: np.ndarray, roof: np.ndarray):
        """The window edge a ray through metal diffracts over, in its vertical plane: where its horizontal
        projection leaves the roof's rectangle (``roof`` True: roof exits, edge at roof height) or the cabin's
        belt-line rectangle (edge at the belt line). Returns (edge (N, 3), normal of the glass below/above it)."""
        d = dst[:, :2] - src[:, :2]
        flat = np.hypot(d[:, 0], d[:, 1]) < 1e-9
        d = np.where(flat[:, None], 0.0, d)
        d[:, 1] = np.where(flat, np.where(src[:, 1] >= 0, 1.0, -1.0), d[:, 1])  # straight up: the nearer side
        rx0, rx1 = self.roof_x
        lo = np.where(roof[:, None], [rx0, -self.width_m / 2], [self.rear_x_m, -self.width_m / 2])
        hi = np.where(roof[:, None], [rx1, self.width_m / 2], [self.windscreen_x_m, self.width_m / 2])
        with np.errstate(divide="ignore", invalid="ignore"):
            ts = np.where(d > 0, (hi - src[:, :2]) / d, np.where(d < 0, (lo - src[:, :2]) / d, np.inf))
        ts = np.maximum(ts, 0.0)
        k = np.argmin(ts, axis=1)
        idx = np.arange(len(ts))
        pt = src[:, :2] + ts[idx, k][:, None] * d
        z = np.where(roof, self.height_m, self.belt_m)
        n, _ = self._planes()
        side = np.where(d[idx, k] > 0, 0, 1)  # leaving through the high (+) or low (−) end of that axis
        glass_face = np.where(k == 1, np.where(side == 0, 2, 3), np.where(side == 0, 6, 7))
        return np.column_stack([pt, z]), n[glass_face]

    def _leave(self, src: np.ndarray, dst: np.ndarray, f_hz: float):
        """Per segment src → dst (car frame): (amplitude TE, amplitude TM, path length) of how it gets out."""
        lam = C / f_hz
        glass = material_eta("glass", f_hz)
        n, _ = self._planes()
        pt, face, on_glass = self._exit(src, dst)
        v = dst - src
        dist = np.linalg.norm(v, axis=1)
        # through glass: slab transmission at the angle to the face's normal
        cos_t = np.abs(np.einsum("ij,ij->i", v, n[face])) / np.maximum(dist, 1e-12)
        t_te, t_tm = slab_transmission(glass, self.glass_m, f_hz, cos_t)
        # through metal: diffraction over the window's nearest edge in the vertical plane of the ray
        edge, en = self._edge(src, dst, face == 4)
        d1 = np.linalg.norm(edge - src, axis=1)
        d2 = np.linalg.norm(dst - edge, axis=1)
        u = v / np.maximum(dist, 1e-12)[:, None]
        w = edge - src
        h = np.linalg.norm(w - np.einsum("ij,ij->i", w, u)[:, None] * u, axis=1)  # the edge's distance to the ray
        nu = h * np.sqrt(2 / lam * (1 / np.maximum(d1, 1e-6) + 1 / np.maximum(d2, 1e-6)))
        j = 10 ** (-knife_edge_db(nu) / 20)
        cos_e = np.abs(np.einsum("ij,ij->i", w, en)) / np.maximum(d1, 1e-12)
        e_te, e_tm = slab_transmission(glass, self.glass_m, f_hz, cos_e)
        a_te = np.where(on_glass, t_te, j * e_te)
        a_tm = np.where(on_glass, t_tm, j * e_tm)
        length = np.where(on_glass, dist, d1 + d2)
        return a_te, a_tm, length

    def _kernel_consts(self, f_hz: float) -> tuple:
        """What the compiled kernel needs of this car at f_hz (planes, geometry, k, 2/λ, η of glass and ground),
        computed once per frequency (``rf_emulator._car_kernel``)."""
        cache = self.__dict__.setdefault("_consts", {})
        got = cache.get(f_hz)
        if got is None:
            pn, pc = self._planes()
            f, lft = self._axes()
            rx0, rx1 = self.roof_x
            geo = np.empty(_ck.N_GEO)
            geo[[_ck.G_HALF_LEN, _ck.G_HALF_WID, _ck.G_HEIGHT, _ck.G_BELT, _ck.G_REAR, _ck.G_WIND]] = (
                self.length_m / 2, self.width_m / 2, self.height_m, self.belt_m, self.rear_x_m, self.windscreen_x_m)
            geo[[_ck.G_ROOF0, _ck.G_ROOF1]] = rx0, rx1
            geo[_ck.G_KQ] = 2 * math.pi * f_hz / C * self.glass_m
            geo[_ck.G_TWO_OVER_LAM] = 2 / (C / f_hz)
            geo[_ck.G_K] = 2 * math.pi * f_hz / C
            geo[[_ck.G_CX, _ck.G_CY]] = self.centre
            geo[[_ck.G_FX, _ck.G_FY, _ck.G_LX, _ck.G_LY]] = *f, *lft
            got = (np.ascontiguousarray(pn), np.ascontiguousarray(pc), geo, material_eta("glass", f_hz),
                   material_eta(self.ground, f_hz))  # fmt: skip
            cache[f_hz] = got
        return got

    def _kernel_args(self, ue_enu, rx_enu, f_hz: float):
        ue = np.ascontiguousarray(np.asarray(ue_enu, float).ravel())
        if ue.shape != (3,):
            raise ValueError(f"Car: the UE position must be 3 ENU coordinates (m), got shape {np.shape(ue_enu)}")
        rx = np.ascontiguousarray(np.atleast_2d(np.asarray(rx_enu, float)))
        if rx.ndim != 2 or rx.shape[1] != 3:
            raise ValueError(f"Car: receiver positions must be (N, 3) ENU m, got shape {np.shape(rx_enu)}")
        return ue, rx, self._kernel_consts(float(f_hz))

    def gain(self, ue_enu, rx_enu, f_hz: float) -> np.ndarray:
        """Complex field gain per polarisation (2, N) of the car on the links UE → each receiver position,
        relative to the free-space direct wave (phase and 1/L spreading of every path included); the compiled
        kernel (``rf_emulator._car_kernel``) of :meth:`gain_reference`, equal to it to rounding."""
        ue, rx, k = self._kernel_args(ue_enu, rx_enu, f_hz)
        out = np.empty((2, len(rx)), complex)
        _ck.gain(ue, rx, *k, out)
        return out

    def gain_reference(self, ue_enu, rx_enu, f_hz: float) -> np.ndarray:
        """:meth:`gain` in NumPy over the links: the readable statement of the model (and the kernel's test)."""
        ue = self.to_car(np.asarray(ue_enu, float).reshape(1, 3))[0]
        rx = self.to_car(np.atleast_2d(np.asarray(rx_enu, float)))
        n = len(rx)
        k = 2 * math.pi * f_hz / C
        pn, pc = self._planes()
        d0 = np.linalg.norm(rx - ue, axis=1)
        total = np.zeros((2, n), complex)
        for face in (None, 5, 2, 3):  # direct; images in the floor pan and in the two doors (metal below the belt)
            src = np.broadcast_to(ue, (n, 3)).copy()
            gam_te = gam_tm = 1.0
            extra = np.zeros(n)
            ok = np.ones(n, bool)
            if face is not None:  # the reflection point: where image → rx crosses the plane, on its metal part
                im = ue - 2 * (pn[face] @ ue - pc[face]) * pn[face]
                dv = rx - im
                with np.errstate(divide="ignore", invalid="ignore"):
                    t = (pc[face] - im @ pn[face]) / (dv @ pn[face])
                ok = (t > 0) & (t < 1)
                rp = im + np.where(ok, t, 0.0)[:, None] * dv
                others = [i for i in range(len(pc)) if i != face]
                ok &= np.all(rp @ pn[others].T <= pc[others] + 1e-9, axis=1)
                if face != 5:
                    ok &= rp[:, 2] < self.belt_m  # a door's metal, not its window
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
        ue, rx, k = self._kernel_args(ue_enu, rx_enu, f_hz)
        out = np.empty(len(rx))
        _ck.loss_db(ue, rx, *k, out)
        return out

    def loss_db_reference(self, ue_enu, rx_enu, f_hz: float) -> np.ndarray:
        """:meth:`loss_db` from :meth:`gain_reference`."""
        g = self.gain_reference(ue_enu, rx_enu, f_hz)
        p = 0.5 * (np.abs(g[0]) ** 2 + np.abs(g[1]) ** 2)
        return -10 * np.log10(np.maximum(p, 1e-12))

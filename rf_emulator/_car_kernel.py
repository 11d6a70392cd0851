"""Compiled ``Car.gain`` (numba, ``cache=True``, fastmath off): the car's rays for one UE and N receiver positions.

``rf_emulator.car`` is the readable reference (``Car.gain_reference``, NumPy over the N links) and states the model;
this module evaluates the very same rays link by link with scalar loops, because a scene asks for a few dozen
links at a time and the NumPy form spent ~2.5 ms per call in small-array overhead. Per link, in the car frame:

- the direct ray, its images in the floor pan (face 5) and in the two doors' metal (faces 2, 3), each kept when the
  reflection point lies on the face's metal part (Γ = −1 TE, +1 TM), and the ground image (z = 0, P.2040-1 Fresnel
  coefficients), kept when it reflects outside the car's footprint;
- each leaves the cabin where the segment first meets a face (``_exit``): through glass (faces 2, 3, 6, 7 above the
  belt line) the P.2040-1 §3.4 slab transmission at the angle to that face's normal; through metal, the P.526-15
  §4.1 knife edge over the window's nearest edge in the ray's vertical plane (``_edge``) times the slab
  transmission of the glass below/above it;
- phase e^{−jk(L − d₀)} and spreading d₀/L relative to the direct free-space wave.

``consts`` (``Car._kernel_consts``) holds what depends only on the car and the frequency: the cabin's 8 planes,
the glass and ground permittivities η, k, 2/λ and the glass phase factor 2π·f/c·d. The operations mirror the NumPy
reference's order, so the two agree to rounding (≲ 1e-13 relative in the gain, tests/rf_emulator/test_car_kernel.py).
``error_model="numpy"``: a division by zero gives ±inf/NaN as in NumPy (a ray parallel to a face), not an error.
"""

from __future__ import annotations

import cmath
import math

from numba import njit

# geo (float64 vector) layout
G_HALF_LEN, G_HALF_WID, G_HEIGHT, G_BELT, G_REAR, G_WIND, G_ROOF0, G_ROOF1 = 0, 1, 2, 3, 4, 5, 6, 7
G_KQ, G_TWO_OVER_LAM, G_K, G_CX, G_CY, G_FX, G_FY, G_LX, G_LY = 8, 9, 10, 11, 12, 13, 14, 15, 16
N_GEO = 17


@njit(cache=True, inline="always", error_model="numpy")
def _fresnel(eta, c):
    """P.2040-1 eqs. (31a), (31b) at complex cos θ ``c``: (R_TE, R_TM, √(η − sin²θ))."""
    s = cmath.sqrt(eta - (1.0 - c * c))
    return (c - s) / (c + s), (eta * c - s) / (eta * c + s), s


@njit(cache=True, inline="always", error_model="numpy")
def _slab(eta, kq, cos_t):
    """P.2040-1 §3.4 single-slab field transmission (TE, TM); kq = 2π·f/c·thickness."""
    c = complex(cos_t, 0.0)
    r_te, r_tm, s = _fresnel(eta, c)
    q = kq * s
    e1 = cmath.exp(-1j * q)
    e2 = cmath.exp(-2j * q)
    r2 = r_te * r_te
    t_te = (1 - r2) * e1 / (1 - r2 * e2)
    r2 = r_tm * r_tm
    t_tm = (1 - r2) * e1 / (1 - r2 * e2)
    return t_te, t_tm


@njit(cache=True, inline="always", error_model="numpy")
def _dot(n, f, x0, x1, x2):
    return x0 * n[f, 0] + x1 * n[f, 1] + x2 * n[f, 2]


@njit(cache=True, inline="always", error_model="numpy")
def _norm(x0, x1, x2):
    return math.sqrt(x0 * x0 + x1 * x1 + x2 * x2)


@njit(cache=True, error_model="numpy")
def _leave(s0, s1, s2, t0, t1, t2, pn, pc, geo, eta_glass):
    """How the segment s → t (car frame, m) gets out of the cabin: (amplitude TE, amplitude TM, path length m)."""
    v0, v1, v2 = t0 - s0, t1 - s1, t2 - s2
    # _exit: the first face the segment meets going out (argmin of the exit parameters; face 0 if none)
    best = math.inf
    face = 0
    for f in range(8):
        nd = _dot(pn, f, v0, v1, v2)
        if nd > 1e-12:
            tf = (pc[f] - _dot(pn, f, s0, s1, s2)) / nd
            if tf < best:
                best = tf
                face = f
    pz = s2 + best * v2
    on_glass = (face == 2 or face == 3 or face == 6 or face == 7) and pz >= geo[G_BELT]
    dist = _norm(v0, v1, v2)
    kq = geo[G_KQ]
    if on_glass:
        cos_t = abs(_dot(pn, face, v0, v1, v2)) / max(dist, 1e-12)
        a_te, a_tm = _slab(eta_glass, kq, cos_t)
        return a_te, a_tm, dist
    # _edge: where the ray's horizontal projection leaves the roof's (exit through the roof) or the belt line's
    # rectangle; straight up (no horizontal extent): towards the nearer side
    dx, dy = v0, v1
    if math.hypot(dx, dy) < 1e-9:
        dx = 0.0
        dy = 1.0 if s1 >= 0 else -1.0
    roof = face == 4
    lo0 = geo[G_ROOF0] if roof else geo[G_REAR]
    hi0 = geo[G_ROOF1] if roof else geo[G_WIND]
    hw = geo[G_HALF_WID]
    if dx > 0:
        ts0 = (hi0 - s0) / dx
    elif dx < 0:
        ts0 = (lo0 - s0) / dx
    else:
        ts0 = math.inf
    if dy > 0:
        ts1 = (hw - s1) / dy
    elif dy < 0:
        ts1 = (-hw - s1) / dy
    else:
        ts1 = math.inf
    ts0 = max(ts0, 0.0)
    ts1 = max(ts1, 0.0)
    if ts0 <= ts1:
        ts, dk = ts0, dx
        gf = 6 if dk > 0 else 7
    else:
        ts, dk = ts1, dy
        gf = 2 if dk > 0 else 3
    e0 = s0 + ts * dx
    e1 = s1 + ts * dy
    e2 = geo[G_HEIGHT] if roof else geo[G_BELT]
    w0, w1, w2 = e0 - s0, e1 - s1, e2 - s2
    d1 = _norm(w0, w1, w2)
    d2 = _norm(t0 - e0, t1 - e1, t2 - e2)
    dd = max(dist, 1e-12)
    u0, u1, u2 = v0 / dd, v1 / dd, v2 / dd
    wu = w0 * u0 + w1 * u1 + w2 * u2
    h = _norm(w0 - wu * u0, w1 - wu * u1, w2 - wu * u2)  # the edge's distance to the ray
    nu = h * math.sqrt(geo[G_TWO_OVER_LAM] * (1 / max(d1, 1e-6) + 1 / max(d2, 1e-6)))
    if nu > -0.78:  # P.526-15 eq. (31)
        jdb = 6.9 + 20 * math.log10(math.sqrt((nu - 0.1) * (nu - 0.1) + 1) + nu - 0.1)
    else:
        jdb = 0.0
    j = 10 ** (-jdb / 20)
    cos_e = abs(_dot(pn, gf, w0, w1, w2)) / max(d1, 1e-12)
    e_te, e_tm = _slab(eta_glass, kq, cos_e)
    return j * e_te, j * e_tm, d1 + d2


@njit(cache=True, inline="always", error_model="numpy")
def _phasor(k, path, d0):
    """e^{−jk(path − d₀)}·d₀/path (the path relative to the direct free-space wave)."""
    th = -k * (path - d0)
    a = d0 / path
    return complex(math.cos(th) * a, math.sin(th) * a)


@njit(cache=True, error_model="numpy")
def _link(u0, u1, u2, r0, r1, r2, pn, pc, geo, eta_glass, eta_ground):
    """The car's complex field gain (TE, TM) on one link UE u → receiver r (car frame, m)."""
    k = geo[G_K]
    d0 = _norm(r0 - u0, r1 - u1, r2 - u2)
    a_te, a_tm, length = _leave(u0, u1, u2, r0, r1, r2, pn, pc, geo, eta_glass)
    ph = _phasor(k, length, d0)
    g_te = 1.0 * a_te * ph
    g_tm = 1.0 * a_tm * ph
    for face in (5, 2, 3):  # images in the floor pan and the two doors' metal
        m = 2 * (_dot(pn, face, u0, u1, u2) - pc[face])
        i0, i1, i2 = u0 - m * pn[face, 0], u1 - m * pn[face, 1], u2 - m * pn[face, 2]
        dv0, dv1, dv2 = r0 - i0, r1 - i1, r2 - i2
        t = (pc[face] - _dot(pn, face, i0, i1, i2)) / _dot(pn, face, dv0, dv1, dv2)
        if not (t > 0 and t < 1):
            continue
        p0, p1, p2 = i0 + t * dv0, i1 + t * dv1, i2 + t * dv2
        ok = True
        for o in range(8):
            if o != face and not (_dot(pn, o, p0, p1, p2) <= pc[o] + 1e-9):
                ok = False
        if not ok or (face != 5 and not p2 < geo[G_BELT]):
            continue
        extra = _norm(p0 - u0, p1 - u1, p2 - u2)
        a_te, a_tm, length = _leave(p0, p1, p2, r0, r1, r2, pn, pc, geo, eta_glass)
        ph = _phasor(k, extra + length, d0)
        g_te += -1.0 * a_te * ph
        g_tm += 1.0 * a_tm * ph
    # the ground outside the car (image of the UE in z = 0)
    dv0, dv1, dv2 = r0 - u0, r1 - u1, r2 + u2
    t = u2 / max(dv2, 1e-9)
    q0, q1, q2 = u0 + t * dv0, u1 + t * dv1, -u2 + t * dv2
    outside = abs(q0) > geo[G_HALF_LEN] or abs(q1) > geo[G_HALF_WID]
    if r2 > 0 and outside:
        a_te, a_tm, length = _leave(u0, u1, u2, q0, q1, q2, pn, pc, geo, eta_glass)
        out_len = _norm(r0 - q0, r1 - q1, r2 - q2)
        cos_i = max(r2 + u2, 0.0) / max(_norm(dv0, dv1, dv2), 1e-12)
        rg_te, rg_tm, _ = _fresnel(eta_ground, complex(cos_i, 0.0))
        ph = _phasor(k, length + out_len, d0)
        g_te += rg_te * a_te * ph
        g_tm += rg_tm * a_tm * ph
    return g_te, g_tm


@njit(cache=True, inline="always", error_model="numpy")
def _to_car(geo, e, n):
    dx, dy = e - geo[G_CX], n - geo[G_CY]
    return dx * geo[G_FX] + dy * geo[G_FY], dx * geo[G_LX] + dy * geo[G_LY]


@njit(cache=True, error_model="numpy")
def gain(ue_enu, rx_enu, pn, pc, geo, eta_glass, eta_ground, out):
    """``Car.gain``: ue_enu (3,), rx_enu (N, 3) ENU m; pn (8, 3), pc (8,) the cabin's planes; writes out (2, N)."""
    u0, u1 = _to_car(geo, ue_enu[0], ue_enu[1])
    u2 = ue_enu[2]
    for i in range(rx_enu.shape[0]):
        r0, r1 = _to_car(geo, rx_enu[i, 0], rx_enu[i, 1])
        g_te, g_tm = _link(u0, u1, u2, r0, r1, rx_enu[i, 2], pn, pc, geo, eta_glass, eta_ground)
        out[0, i] = g_te
        out[1, i] = g_tm


@njit(cache=True, error_model="numpy")
def loss_db(ue_enu, rx_enu, pn, pc, geo, eta_glass, eta_ground, out):
    """``Car.loss_db``: −10·log₁₀ of the power gain averaged over the two polarisations (floor 1e-12); out (N,)."""
    u0, u1 = _to_car(geo, ue_enu[0], ue_enu[1])
    u2 = ue_enu[2]
    for i in range(rx_enu.shape[0]):
        r0, r1 = _to_car(geo, rx_enu[i, 0], rx_enu[i, 1])
        g_te, g_tm = _link(u0, u1, u2, r0, r1, rx_enu[i, 2], pn, pc, geo, eta_glass, eta_ground)
        a, b = abs(g_te), abs(g_tm)
        out[i] = -10 * math.log10(max(0.5 * (a * a + b * b), 1e-12))

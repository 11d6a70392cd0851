"""The radio scene: UEs, gNB, channel and the UAV's two antennas → complex baseband at the antenna ports (√W).

Paper §III-C, eq. (Rx_signal): y_ℓ(t) = Σ_u Σ_p a_{p,u,ℓ} z_u(t − τ_{p,u,ℓ}) e^{j2π(ν_{p,u,ℓ} + ν_cfo,u)t}, with
τ = τ' − TA_u. Here:

- each UE transmits slot k of the gNB's frame at k·T_slot − d_gNB/c (timing advance toward the gNB) plus its
  drift error since the last TA update, so at the UAV its SRS arrives (d_UAV − d_gNB)/c off the gNB's grid;
- each path's length is evaluated at each antenna's position at mid-slot; its carrier phase −2π f_u L/c moves with
  the UAV (that is the Doppler, ν = v·u/λ per path) and its excess delay enters as e^{−j2πfδ} per subcarrier;
- the channel is applied per slot in the frequency domain of the OFDM grid (subcarrier k at (k − 6·n_rb_grid)·Δf,
  docs/architecture.md), so fractional delays are exact for delays within the cyclic prefix (a path beyond it
  wraps cyclically instead of spilling into the next symbol); the sub-sample part of the slot's arrival time goes
  into the same phase ramp, the integer part into where the slot lands;
- CFO and LO offset are one frequency offset f_u − f_LO applied sample by sample;
- thermal noise k·T0·f_s·F over the sampled band. By default it comes from a pool (``noise="pool"``): a 2^20-sample
  bank of complex Gaussians drawn once from the scene's generator, read in 16384-sample blocks at random offsets
  and rotations (the technique of GNU Radio's fastnoise source; it keeps noise from dominating the run time).
  ``noise="exact"`` draws every sample; ``noise="off"`` disables noise.
- the receiver's analog low-pass, when the caller gives it (``rx_filter``, as ``VirtualPluto`` does), multiplies
  each subcarrier by its response at the subcarrier's baseband frequency, and filters the noise pool once: per
  OFDM symbol this is a cyclic filtering, equal to the linear one within the FFT windows (to about −45 dB: the
  response is cut at ±f_s/2 in both) but without the few-sample ramps at the first CP samples and after the
  symbol's end.

Large-scale quantities (path loss, LOS state, shadowing) are evaluated on the global time grid
k·``LARGE_SCALE_STEP_S`` (50 ms; each slot takes the point nearest its middle; a point is cached and reused by
later captures while the UAV's position there agrees to 0.25 m) for the link from the UE to the UAV's centre: the
shadowing and LOS-state fields are fields over links, shared by every UE (nearby UEs see alike values, TR 38.901
§7.6.3.1), that change with the UAV's position too (the shadowing not, with ``Environment.shadowing_anchor="ue"``);
the geometry of every path (lengths, antenna patterns, polarisation) on poses every ``pose_step_s`` (default 5 ms),
interpolated to each slot's middle;
small-scale quantities per slot per antenna. Arithmetic: geometry in float64, per-slot phasors and the signal in
complex64 (phases reduced modulo 2π in float64 first).

Speed: the per-capture work on small arrays (path geometry, slot timing, per-slot path phasors, the SRS rows onto
the FFT grid and the symbols into the buffer) runs in compiled loops (``_kernels``, numba), the band matmul and
the IFFTs in BLAS/pocketfft: a 10 ms two-antenna capture of the 6-UE bench scene takes ~0.6 ms on one core
(``hil bench rf``). UEs with traffic take the NumPy path of ``_with_traffic`` (whole slots).
"""

from __future__ import annotations

import math
from collections.abc import Callable, Sequence
from dataclasses import dataclass

import numpy as np
import scipy.fft
from scipy.special import ndtr

from onboard.nr import N_SC_RB, SYMBOLS_PER_SLOT, slot_duration, slots_per_frame, subcarrier_spacing, symbol_layout
from onboard.nr.srs import DEFAULT_N_RB_GRID

from . import _kernels as _k
from . import channel as ch
from .antenna import UavAntennas
from .car import Car
from .pose import UavPose, body_to_enu
from .ue import Interferer, Ue

__all__ = ["SHADOWING_ANCHORS", "Environment", "RfScene", "UavPose", "body_to_enu"]

_NOISE_POOL = 1 << 20
_NOISE_BLOCK = 1 << 14
_CHUNK_SLOTS = 100
LARGE_SCALE_STEP_S = 0.05  # path loss, LOS state and shadowing: evaluated on the global grid k·LARGE_SCALE_STEP_S
_LS_REUSE_M = 0.25  # a cached large-scale grid point is reused while the UAV's position there agrees to this
SHADOWING_ANCHORS = ("uav", "ue")  # Environment.shadowing_anchor: where the shadow-fading field is evaluated


@dataclass(frozen=True)
class Environment:
    """Propagation environment of a scene.

    Parameters
    ----------
    model : "RMa", "UMa" or "UMi" (TR 38.901).
    buildings : obstacles; when given, LOS comes from geometry instead of the LOS probability.
    los : "auto" (geometry or Table 7.4.2-1), "los" or "nlos" (forced, for checks).
    shadowing, multipath : switch shadow fading / the scattered paths off (the direct path stays).
    delay_spread_s : scattered-path delay spread; None: the Table 7.5-6 median for the model and state.
    k_factor_db : Rician K under LOS; None: drawn per UE from Table 7.5-6.
    shadowing_anchor : what the spatially consistent shadow fading depends on. It is one field over links
        (``channel.LinkField``), correlated over the UEs' positions with the decorrelation distance of Table 7.5-6
        (e.g. 37 m in RMa LOS) as TR 38.901 §7.6.3.1 defines spatial consistency, so UEs close together are
        shadowed alike. "uav" (default): it also decorrelates as the UAV moves, over the same distance, so a
        static UE's shadowing changes along the flight. "ue": it does not (the UAV stands on the BS side of the
        formulas, h_BS = UAV altitude), so a static UE's link keeps one value. The LOS-state field (§7.6.3.3) is
        a field over links in both, decorrelating over the UE's and the UAV's positions (Table 7.6.3.1-2).
    car : the car of the UEs placed in one (``Ue.in_car``) as geometry (``rf_emulator.car.Car``): their O2I loss is
        then the car's loss on each link, from the UAV's position; None: a constant per UE drawn from TR 38.901
        §7.4.3.2 (μ = 9 dB, σ = 5 dB).
    """

    model: str = "UMa"
    buildings: tuple[ch.Building, ...] = ()
    los: str = "auto"
    shadowing: bool = True
    multipath: bool = True
    delay_spread_s: float | None = None
    k_factor_db: float | None = None
    shadowing_anchor: str = "uav"
    car: Car | None = None

    def __post_init__(self):
        if self.model not in ch.MODELS:
            raise ValueError(f"Environment.model {self.model!r} not one of {ch.MODELS}")
        if self.los not in ("auto", "los", "nlos"):
            raise ValueError(f"Environment.los {self.los!r} not auto, los or nlos")
        if self.shadowing_anchor not in SHADOWING_ANCHORS:
            raise ValueError(f"Environment.shadowing_anchor {self.shadowing_anchor!r} not one of {SHADOWING_ANCHORS}"
                             " (TR 38.901 §7.6.3.1: the field over the UT's positions is 'ue')")  # fmt: skip
        if self.delay_spread_s is not None and not 0 < self.delay_spread_s < 5e-6:
            raise ValueError(f"Environment.delay_spread_s {self.delay_spread_s} outside (0, 5 µs)")
        object.__setattr__(self, "buildings", tuple(self.buildings))


def _norm3(v: np.ndarray) -> np.ndarray:
    """Euclidean norm over the last axis (length 3), without np.linalg.norm's overhead."""
    return np.sqrt(np.einsum("...i,...i->...", v, v))


def _lay_out_symbols(td: np.ndarray, cps, sig: np.ndarray) -> None:
    """sig[..., :] = the slot's symbols td[..., q, :] (IFFT outputs) each preceded by its last cps[q] samples."""
    nfft = td.shape[-1]
    cps = [int(c) for c in cps]
    o, q = 0, 0
    while q < len(cps):
        c = cps[q]
        e = q
        while e + 1 < len(cps) and cps[e + 1] == c:
            e += 1
        run = e - q + 1  # symbols q..e share one CP length: one strided copy for all of them
        v = sig[..., o : o + run * (c + nfft)].reshape(sig.shape[:-1] + (run, c + nfft))
        v[..., :c] = td[..., q : e + 1, nfft - c :]
        v[..., c:] = td[..., q : e + 1, :]
        o += run * (c + nfft)
        q = e + 1


class _UeState:
    """What the scene keeps per UE: scatterers, O2I loss, precomputed frequency-domain content."""

    def __init__(self, ue: Ue, env: Environment, fc: float, n_rb_grid: int, rng: np.random.Generator):
        r = rng.spawn(7)  # r[0:3] unused: the large-scale fields are the scene's, shared by every UE
        self.ue = ue
        self.scat = {}
        for los, rr in ((True, r[3]), (False, r[4])):
            params = ch.small_scale_params(env.model, los, fc)
            self.scat[los] = ch.draw_scatterers(rr, ue.position(0.0), params, los, env.delay_spread_s, env.k_factor_db)
        self.o2i_db = ch.o2i_car_loss_db(r[5]) if ue.in_car else 0.0
        self.traffic_rng = r[6]
        cfg = ue.srs
        self.cfg = cfg
        self.n_sc = n_rb_grid * N_SC_RB
        if cfg.highest_subcarrier() >= self.n_sc:
            raise ValueError(f"Ue {ue.ue_id}: SRS reaches subcarrier {cfg.highest_subcarrier()}, beyond the "
                             f"{n_rb_grid}-RB grid")  # fmt: skip
        self.static_srs = (not cfg.frequency_hopping) and cfg.hopping == "neither"
        lo = int(cfg.subcarriers(0)[0]) if self.static_srs else cfg.n_shift * N_SC_RB
        hi = int(cfg.subcarriers(0)[-1]) + 1 if self.static_srs else cfg.highest_subcarrier() + 1
        tr = ue.traffic
        if tr is not None:
            rb0 = tr.rb_start if tr.rb_start is not None else (int(cfg.subcarriers(0)[0]) // N_SC_RB)
            nrb = tr.n_rb if tr.n_rb is not None else cfg.m_srs_b
            if (rb0 + nrb) * N_SC_RB > self.n_sc:
                raise ValueError(f"Ue {ue.ue_id}: traffic RBs {rb0}…{rb0 + nrb - 1} outside the {n_rb_grid}-RB grid")
            self.traffic_sc = (rb0 * N_SC_RB, (rb0 + nrb) * N_SC_RB)
            lo, hi = min(lo, self.traffic_sc[0]), max(hi, self.traffic_sc[1])
        self.band = np.arange(lo, hi)  # grid subcarriers this UE can occupy
        self._srs_cache: dict = {}
        self._traffic_bank: np.ndarray | None = None

    def srs_symbols(self, frame: int, slot: int, fft_size: int) -> list[tuple[int, np.ndarray]]:
        """[(symbol, values on self.band)] of the SRS in this slot (β = √(N/M): unit mean power per symbol)."""
        cfg = self.cfg
        if not cfg.occasion(frame, slot):
            return []
        key = (0, 0, fft_size) if self.static_srs else (frame, slot, fft_size)
        hit = self._srs_cache.get(key)
        if hit is None:
            beta = math.sqrt(fft_size / cfg.m_sc_b)
            hit = []
            for sym in cfg.symbols:
                v = np.zeros(len(self.band), complex)
                v[cfg.subcarriers(slot, sym, frame) - self.band[0]] = beta * cfg.sequence(slot, sym)
                hit.append((sym, v.astype(np.complex64)))
            if len(self._srs_cache) > 4096:
                self._srs_cache.clear()
            self._srs_cache[key] = hit
        return hit

    def traffic_slot(self, k: int, fft_size: int) -> np.ndarray | None:
        """(14, len(band)) PUSCH-like content of absolute slot k (zeros on SRS symbols), or None without traffic."""
        tr = self.ue.traffic
        if tr is None:
            return None
        if self._traffic_bank is None or self._traffic_bank.shape[0] != 17 or self._bank_fft != fft_size:
            rng = np.random.default_rng(self.traffic_rng.integers(2**63))
            n_re = self.traffic_sc[1] - self.traffic_sc[0]
            scale = math.sqrt(fft_size / n_re * 10 ** (tr.power_offset_db / 10))
            bank = np.zeros((16, SYMBOLS_PER_SLOT, len(self.band)), complex)
            sl = slice(self.traffic_sc[0] - self.band[0], self.traffic_sc[1] - self.band[0])
            if tr.modulation == "QPSK":
                data = (rng.choice([-1, 1], (16, 14, n_re)) + 1j * rng.choice([-1, 1], (16, 14, n_re))) / math.sqrt(2)
            else:
                lv = np.array([-3, -1, 1, 3])
                data = (rng.choice(lv, (16, 14, n_re)) + 1j * rng.choice(lv, (16, 14, n_re))) / math.sqrt(10)
            dmrs = (rng.choice([-1, 1], (16, 14, n_re)) + 1j * rng.choice([-1, 1], (16, 14, n_re))) / math.sqrt(2)
            is_dmrs = np.zeros(14, bool)
            is_dmrs[list(tr.dmrs_symbols)] = True
            bank[:, :, sl] = np.where(is_dmrs[None, :, None], dmrs, data) * scale
            bank[:, list(self.cfg.symbols), :] = 0.0
            # the 17th entry flags slots without traffic (duty < 1)
            self._traffic_bank = np.concatenate([bank, np.zeros((1,) + bank.shape[1:])]).astype(np.complex64)
            self._bank_fft = fft_size
            self._duty_seed = int(rng.integers(2**31))
        if tr.duty < 1.0:
            u = ((k * 2654435761 + self._duty_seed) % 2**32) / 2**32
            if u >= tr.duty:
                return self._traffic_bank[16]
        return self._traffic_bank[k % 16]

    def traffic_slots(self, ks: np.ndarray, fft_size: int) -> np.ndarray | None:
        """``traffic_slot`` for every absolute slot of ``ks`` at once: (S, 14, len(band)), or None."""
        tr = self.ue.traffic
        if tr is None:
            return None
        self.traffic_slot(int(ks[0]), fft_size)  # builds the bank
        idx = ks % 16
        if tr.duty < 1.0:  # the same hash as traffic_slot, in uint64 (exact modulo 2^32)
            h = (ks.astype(np.uint64) * np.uint64(2654435761) + np.uint64(self._duty_seed)) % np.uint64(2**32)
            idx = np.where(h.astype(np.float64) / 2**32 >= tr.duty, 16, idx)
        return self._traffic_bank[idx]


class RfScene:
    """UEs, a gNB and the propagation environment, seen by the UAV's two antennas.

    Parameters
    ----------
    ues : the UEs (``rf_emulator.ue.Ue``).
    gnb_position_enu : (3,) m — the serving gNB (timing-advance reference).
    environment : ``Environment`` (TR 38.901 model, buildings, switches).
    carrier_hz : Hz — the UEs' carrier (the SRS grid centre).
    rng : numpy Generator — every random draw of the scene (children spawned in a fixed order).
    noise_figure_db : receiver noise figure (7 dB in the paper, §V-A).
    uav_antennas : ``UavAntennas`` (default: the two ±45° leg dipoles 30 cm apart).
    interferers : narrowband interferers.
    n_rb_grid : width of the resource grid (RBs) centred on the carrier.
    noise : "pool" (default), "exact" or "off".
    pose_step_s : s — spacing of the pose samples and large-scale evaluations along a capture.
    """

    def __init__(
        self,
        ues: Sequence[Ue],
        gnb_position_enu,
        environment: Environment | None = None,
        carrier_hz: float = 2.4e9,
        rng: np.random.Generator | None = None,
        noise_figure_db: float = 7.0,
        uav_antennas: UavAntennas | None = None,
        interferers: Sequence[Interferer] = (),
        n_rb_grid: int = DEFAULT_N_RB_GRID,
        noise: str = "pool",
        pose_step_s: float = 0.005,
    ):
        self.env = environment if environment is not None else Environment()
        if not 70e6 <= carrier_hz <= 6e9:
            raise ValueError(f"RfScene.carrier_hz {carrier_hz} outside 70 MHz…6 GHz (the AD9361's range)")
        if noise not in ("pool", "exact", "off"):
            raise ValueError(f"RfScene.noise {noise!r} not pool, exact or off")
        if not 0 <= noise_figure_db <= 30:
            raise ValueError(f"RfScene.noise_figure_db {noise_figure_db} outside 0…30 dB")
        ids = [u.ue_id for u in ues]
        if len(set(ids)) != len(ids):
            raise ValueError(f"RfScene: duplicate UE ids in {ids}")
        self.ues = list(ues)
        self.gnb = np.asarray(gnb_position_enu, float).reshape(3)
        self.carrier_hz = float(carrier_hz)
        self.noise_figure_db = float(noise_figure_db)
        self.antennas = uav_antennas if uav_antennas is not None else UavAntennas()
        self.interferers = list(interferers)
        self.n_rb_grid = int(n_rb_grid)
        self.noise = noise
        self.pose_step_s = float(pose_step_s)
        rng = rng if rng is not None else np.random.default_rng(0)
        kids = rng.spawn(1 + len(self.ues) + len(self.interferers))
        self._noise_rng = kids[0]
        self._states = [_UeState(u, self.env, self.carrier_hz, self.n_rb_grid, r) for u, r in zip(self.ues, kids[1:])]
        # the large-scale fields over links (§7.6.3): SF under LOS, SF under NLOS, the LOS state; one set for every UE,
        # so UEs close together see alike shadowing and LOS (a later child: the other streams are unchanged)
        f_rng = rng.spawn(1)[0].spawn(3)
        d_sf = {los: ch.sf_decorrelation_m(self.env.model, los) for los in (True, False)}
        ue_anchor = self.env.shadowing_anchor == "ue"
        d_los = ch.los_decorrelation_m(self.env.model)
        self._link_fields = (ch.LinkField(f_rng[0], d_sf[True], None if ue_anchor else d_sf[True]),
                             ch.LinkField(f_rng[1], d_sf[False], None if ue_anchor else d_sf[False]),
                             ch.LinkField(f_rng[2], d_los, d_los))  # fmt: skip
        self._k_ue = np.stack([f.k_ue for f in self._link_fields])  # (3, N, 2)
        self._k_uav = np.stack([f.k_uav for f in self._link_fields])
        self._phi = np.stack([f.phi for f in self._link_fields])  # (3, N)
        self._intf_params = []
        for intf, r in zip(self.interferers, kids[1 + len(self.ues) :]):
            f = r.uniform(0.1, 1.0, (2, 3)) / intf.coherence_s
            self._intf_params.append((f, r.uniform(0, 2 * np.pi, (2, 3)), r.uniform(0, 2 * np.pi)))
        self._mutes: dict[int, list[tuple[float, bool]]] = {}  # UE index → (t, transmitting) switches (faults)
        self._pool = None
        if noise == "pool":
            z = self._noise_rng.standard_normal((2, _NOISE_POOL + _NOISE_BLOCK), dtype=np.float32)
            self._pool = ((z[0] + 1j * z[1]) / np.sqrt(2)).astype(np.complex64)

    # ------------------------------------------------------------------ a UE going silent (harness fault)
    def set_ue_active(self, ue_id, active: bool, t_s: float | None = None) -> None:
        """Let UE ``ue_id`` transmit (``active``) or fall silent — SRS and traffic alike — from sim time ``t_s``
        on (None: at every time, forgetting earlier switches). Synthesis honours it slot by slot (a slot is silent
        when its start lies where the UE is silent) and ``link_report`` reports it; nothing random is drawn, so the
        other UEs' signals and every random stream are unchanged (a run without it keeps its bytes)."""
        i = self._ue_index(ue_id)
        if t_s is None:
            sw = [(-math.inf, bool(active))]
        else:  # a new list (the real-time clock's thread switches while synthesis reads)
            sw = [x for x in self._mutes.get(i, ()) if x[0] < t_s] + [(float(t_s), bool(active))]
        if all(a for _, a in sw):
            self._mutes.pop(i, None)
        else:
            self._mutes[i] = sw

    def ue_active(self, ue_id, t_s: float) -> bool:
        """Whether UE ``ue_id`` transmits at sim time ``t_s`` (see :meth:`set_ue_active`)."""
        return self._active_at(self._ue_index(ue_id), t_s)

    def _ue_index(self, ue_id) -> int:
        for i, st in enumerate(self._states):
            if st.ue.ue_id == ue_id or str(st.ue.ue_id) == str(ue_id):
                return i
        raise KeyError(f"RfScene: no UE {ue_id!r} (UEs: {', '.join(str(st.ue.ue_id) for st in self._states)})")

    def _active_at(self, i: int, t_s: float) -> bool:
        state = True
        for t0, a in self._mutes.get(i, ()):
            if t0 <= t_s:
                state = a
        return state

    def _active_mask(self, group: tuple[int, ...], t: np.ndarray) -> np.ndarray | None:
        """(U, S) whether each UE of ``group`` transmits at the times ``t``, or None when all always do."""
        if not any(i in self._mutes for i in group):
            return None
        out = np.ones((len(group), len(t)), bool)
        for r, i in enumerate(group):
            for t0, a in self._mutes.get(i, ()):
                out[r, t >= t0] = a
        return out

    # ------------------------------------------------------------------ large scale
    def _ue_positions(self, group: tuple[int, ...], t: np.ndarray) -> np.ndarray:
        """UE positions (U, m, 3) at times t (m,), m; static UEs from one cached table."""
        sts = [self._states[i] for i in group]
        if all(st.ue.waypoints is None for st in sts):
            cache = self.__dict__.setdefault("_static_pos", {})
            if group not in cache:
                cache[group] = np.stack([np.asarray(st.ue.position_enu, float) for st in sts])
            return np.broadcast_to(cache[group][:, None, :], (len(sts), len(t), 3))
        return np.stack([np.broadcast_to(st.ue.position_enu, (len(t), 3)) if st.ue.waypoints is None else
                         np.stack([st.ue.position(float(ti)) for ti in t]) for st in sts]).astype(float)  # fmt: skip

    def _large_scale_all(self, group: tuple[int, ...], t: np.ndarray, uav_pos: np.ndarray) -> dict[str, np.ndarray]:
        """Large scale of a group of UEs over time samples: (U, m) arrays and ue_pos (U, m, 3)."""
        env = self.env
        sts = [self._states[i] for i in group]
        ue_pos = self._ue_positions(group, t)
        d_vec = uav_pos[None] - ue_pos
        d2 = np.hypot(d_vec[..., 0], d_vec[..., 1])
        d3 = np.linalg.norm(d_vec, axis=-1)
        h_bs = np.broadcast_to(np.maximum(uav_pos[:, 2], 1.0)[None], d2.shape)
        h_ut = np.maximum(ue_pos[..., 2], 0.5)
        need_fields = env.shadowing or (env.los == "auto" and not env.buildings)
        if need_fields:  # the three link fields (SF LOS, SF NLOS, LOS state) at every UE's links, one evaluation
            ph = np.einsum("umd,fnd->ufmn", ue_pos[..., :2], self._k_ue)
            ph += np.einsum("md,fnd->fmn", uav_pos[:, :2], self._k_uav)[None]
            ph += self._phi[None, :, None, :]
            f = self._link_fields[0].scale * np.cos(ph).sum(axis=-1)  # (U, 3, m)
        if env.los == "los":
            los = np.ones(d2.shape, bool)
        elif env.los == "nlos":
            los = np.zeros(d2.shape, bool)
        elif env.buildings:
            los = np.array([[not ch.los_blocked(ue_pos[u, i], uav_pos[i], env.buildings) for i in range(len(t))]
                            for u in range(len(sts))]).reshape(d2.shape)  # fmt: skip
        else:  # spatially consistent uniform variable against the LOS probability (§7.6.3.3)
            los = ndtr(f[:, 2]) < ch.los_probability_array(env.model, d2, h_ut)
        pl = ch.pathloss_array(env.model, los, d2, d3, h_bs, h_ut, self.carrier_hz)
        if env.shadowing:
            sig = ch.shadow_sigma_array(env.model, los, d2, h_bs, h_ut, self.carrier_hz)
            sf = sig * np.where(los, f[:, 0], f[:, 1])
        else:
            sf = np.zeros(d2.shape)
        o2i = np.broadcast_to(np.array([st.o2i_db for st in sts])[:, None], d2.shape)
        if env.car is not None and any(st.ue.in_car for st in sts):  # the car's geometry, link by link
            o2i = np.array(o2i)
            for u, st in enumerate(sts):
                if st.ue.in_car:
                    o2i[u] = env.car.loss_db(ue_pos[u, 0], uav_pos, self.carrier_hz)
        return {"los": los, "pathloss_db": pl, "shadowing_db": sf, "o2i_db": o2i, "ue_pos": ue_pos, "d_3d": d3}

    # ------------------------------------------------------------------ poses
    def _pose_grid(self, t_start: float, t_end: float, pose_fn: Callable[[float], UavPose], t_lo: float, t_hi: float):
        """Poses every pose_step_s over [t_start, t_end]; pose_fn is asked only inside the capture [t_lo, t_hi]
        (the harness knows the past, not the future) and positions are extrapolated with the velocity outside."""
        m = max(2, int(math.ceil((t_end - t_start) / self.pose_step_s)) + 1)
        tp = t_start + np.arange(m) * self.pose_step_s
        tq = [min(max(t, t_lo), t_hi) for t in tp.tolist()]
        poses = [pose_fn(t) for t in tq]
        vel = np.array([p.velocity_enu for p in poses])
        pos = np.array([p.position_enu for p in poses]) + vel * (tp - np.array(tq))[:, None]
        rc = self.__dict__.setdefault("_rot_cache", {})
        if len(rc) > 256:
            rc.clear()
        keys = [(p.roll, p.pitch, p.yaw) for p in poses]
        for key, p in zip(keys, poses):
            if key not in rc:
                rc[key] = p.rotation
        rot = np.array([rc[key] for key in keys])
        return tp, pos, vel, rot

    def _antenna_world(self, pos, rot):
        axes = self.__dict__.get("_ant_axes_body")
        if axes is None:
            axes = self._ant_axes_body = np.stack([a.axis for a in self.antennas.antennas])
        ant_pos = pos[:, None, :] + np.einsum("nij,aj->nai", rot, self.antennas.positions_body)
        ant_axes = np.einsum("nij,aj->nai", rot, axes)
        return ant_pos, ant_axes

    # ------------------------------------------------------------------ synthesis
    supports_reuse = True  # synthesise(..., reuse_buffer=True) is understood (VirtualPluto uses it)

    supports_rx_filter = True  # synthesise(..., rx_filter=H) applies the receiver's analog response (VirtualPluto)

    def synthesise(self, t0_s: float, n_samples: int, sample_rate: float, lo_hz: float,
                   pose_fn: Callable[[float], UavPose], reuse_buffer: bool = False,
                   rx_filter: Callable[[np.ndarray], np.ndarray] | None = None) -> np.ndarray:  # fmt: skip
        """Baseband at the two antenna ports over [t0, t0 + n/fs), complex64 (2, n) in √W.

        Parameters
        ----------
        t0_s : s — sim time of the first sample; n_samples : samples per antenna; sample_rate : S/s (a whole
        multiple of every UE's subcarrier spacing, to within 0.1 %); lo_hz : the receiver LO (Hz);
        pose_fn : t → UavPose of the UAV during the capture.
        reuse_buffer : return a view into a work buffer that the next call overwrites (saves the page faults of
        fresh memory on every capture); default False: a fresh array.
        rx_filter : optional receiver analog response, a hashable callable f (Hz, baseband, array) → complex gain.
            When given, the output is the band after that filter, applied where the signal is made: on each UE's
            subcarriers at their baseband frequency (CFO and LO offset included) before the IFFT — a cyclic
            filtering of each OFDM symbol, equal to the linear one wherever the filter's memory fits in the CP
            (the AD9361's Butterworth rings down in a few samples, the CP is 9) —, on each interferer at its
            offset, and on the noise pool once (``noise="exact"``: over the capture by FFT).
        """
        n = int(n_samples)
        fs = float(sample_rate)
        if n <= 0 or not fs > 0:
            raise ValueError(f"synthesise: need n_samples > 0 and sample_rate > 0, got {n_samples}, {sample_rate}")
        t1 = t0_s + n / fs
        margin = 4096
        # noise is written first, into fresh memory: the sparse SRS adds then land on touched pages
        shape = (2, n + 2 * margin)
        work = getattr(self, "_work", None)
        if reuse_buffer and work is not None and work.shape == shape:
            out = work
        else:
            out = np.empty(shape, np.complex64)
            if reuse_buffer:
                self._work = out
        out[:, :margin] = 0
        out[:, margin + n :] = 0
        y = out[:, margin : margin + n]
        self._write_noise(y, fs, rx_filter)
        tp, pos, vel, rot = self._pose_grid(t0_s - 2e-3, t1 + 2e-3, pose_fn, t0_s, t1)
        if self._states:
            self._add_ues(out, margin, t0_s, n, fs, lo_hz, tp, pos, vel, rot, rx_filter)
        for intf, prm in zip(self.interferers, self._intf_params):
            self._add_interferer(y, intf, prm, t0_s, fs, lo_hz, tp, pos, rot, rx_filter)
        return y

    # ------------------------------------------------------------------ vectorised synthesis (all UEs at once)
    def _stack(self, group: tuple[int, ...]):
        """Per-UE path tables of a group of UEs, padded to common sizes (cached): LOS-state and NLOS-state
        scatterers side by side; path 0 is the direct path."""
        cache = self.__dict__.setdefault("_stacks", {})
        if group in cache:
            return cache[group]
        sts = [self._states[i] for i in group]
        mp = self.env.multipath
        n_l = max(len(st.scat[True].powers) for st in sts) if mp else 0
        n_n = max(len(st.scat[False].powers) for st in sts) if mp else 0
        u, p = len(sts), n_l + n_n
        s_pos = np.zeros((u, p, 3))
        pw = np.zeros((2, u, 1 + p))  # [state: 0 = NLOS, 1 = LOS]
        ph0 = np.zeros((u, 1 + p))
        pol = np.zeros((u, p))
        for i, st in enumerate(sts):
            if not mp:
                pw[:, i, 0] = 1.0
                continue
            for los, off, n_max in ((True, 0, n_l), (False, n_l, n_n)):
                sc = st.scat[los]
                k = len(sc.powers)
                s_pos[i, off : off + k] = sc.positions
                s_pos[i, off + k : off + n_max] = sc.positions[-1] if k else 0.0  # padding: zero power
                pw[int(los), i, 1 + off : 1 + off + k] = sc.powers
                ph0[i, 1 + off : 1 + off + k] = sc.phases
                pol[i, off : off + k] = sc.pol_angle
            pw[1, i, 0] = st.scat[True].los_power
        axes = np.stack([st.ue.antenna.axis for st in sts])
        iso = np.array([st.ue.antenna.isotropic for st in sts])
        cache[group] = (s_pos, pw, ph0, pol, axes, iso)
        return cache[group]

    def _paths_all(self, group, ue_pos, ant_pos, ant_axes):
        """Path lengths L and amplitude factors g (U, m, 2, 1 + P) of a UE group, without path powers.

        ue_pos (U, m, 3); ant_pos, ant_axes (m, 2, 3). Per path: F_t·F_r·(p_t·p_r) of the two dipoles
        (``antenna.dipole_field``; an isotropic end has factor 1), the scattered paths with the scatterer's
        polarisation angle (single bounce, TR 38.901 §7.5 steps 5–6); compiled (``_kernels.paths``)."""
        s_pos, _, _, pol, axes, iso = self._stack(group)
        n_u, n_m = ue_pos.shape[0], ue_pos.shape[1]
        length = np.empty((n_u, n_m, 2, 1 + s_pos.shape[1]))
        g = np.empty_like(length)
        iso_a = self.__dict__.get("_iso_a")
        if iso_a is None:
            iso_a = self._iso_a = np.array([dip.isotropic for dip in self.antennas.antennas])
        cs = self.__dict__.setdefault("_pol_cs", {})
        if group not in cs:
            cs[group] = (np.cos(pol), np.sin(pol))
        ant_pos, ant_axes = np.ascontiguousarray(ant_pos, float), np.ascontiguousarray(ant_axes, float)
        _k.paths(np.ascontiguousarray(ue_pos, float), s_pos, *cs[group], axes, iso, ant_pos, ant_axes, iso_a, length, g)
        return length, g

    def _add_ues(self, out, margin, t0, n, fs, lo_hz, tp, pos, vel, rot, rx_filter=None):
        """Add every UE's uplink to ``out`` (2, n + 2·margin): channel per slot in the frequency domain, one IFFT
        batch per numerology group, slice adds where the symbols land."""
        groups: dict[int, list[int]] = {}
        for i, st in enumerate(self._states):
            groups.setdefault(st.cfg.mu, []).append(i)
        ant_pos_g, ant_axes_g = self._antenna_world(pos, rot)
        last = len(tp) - 1
        for mu, idx in groups.items():
            group = tuple(idx)
            sts = [self._states[i] for i in group]
            df = subcarrier_spacing(mu)
            nfft = int(round(fs / df))
            if abs(fs / df - nfft) > 1e-3 * nfft:
                raise ValueError(f"sample rate {fs} S/s is not a multiple of the {df:.0f} Hz subcarrier spacing")
            if sts[0].n_sc >= nfft:
                raise ValueError(f"a {self.n_rb_grid}-RB grid does not fit the {nfft}-point FFT at {fs} S/s")
            t_slot = slot_duration(mu)
            spf = slots_per_frame(mu)
            ks = np.arange(int(math.floor((t0 - 2e-5) / t_slot)) - 1, int(math.ceil((t0 + n / fs + 2e-5) / t_slot)) + 1)
            s_n = len(ks)
            cst = self._group_constants(group, nfft, df, lo_hz, rx_filter)
            traffic, n_b, f_band, bins, f_u, d_off = (cst[k] for k in ("traffic", "n_b", "f_band", "bins", "f_u",
                                                                          "d_off"))  # fmt: skip
            occ = (ks[None, :] - cst["srs_offset"]) % cst["srs_period"] == 0  # (U, S) §6.4.1.4.4
            if not (occ.any() or traffic.any()):
                continue
            # large scale on the global grid k·LARGE_SCALE_STEP_S (it varies over metres, not millimetres): each
            # slot takes the grid point nearest its middle; grid points are cached across captures
            t_k = ks * t_slot
            k_slot = np.rint((t_k + 0.5 * t_slot) / LARGE_SCALE_STEP_S).astype(np.int64)  # non-decreasing,
            k_lo = int(k_slot[0])  # in steps of at most one (a slot is shorter than the grid step)
            to_ls = k_slot - k_lo
            los_ls, amp_ls = self._large_scale_grid(group, k_lo, int(k_slot[-1]), tp, pos, vel, t0, t0 + n / fs)
            los = los_ls[:, to_ls]  # (U, S)
            amp_s = amp_ls[:, to_ls]
            ue_g = self._ue_positions(group, tp)
            length_g, g_g = self._paths_all(group, ue_g, ant_pos_g, ant_axes_g)
            tau_c_g = _norm3(pos[None] - ue_g) / ch.C  # (U, m)
            d_gnb_g = _norm3(self.gnb - ue_g)
            _, pw, ph0, _, _, _ = self._stack(group)
            sq_pw = self.__dict__.setdefault("_sqrt_pw", {}).get(group)
            if sq_pw is None:
                sq_pw = self._sqrt_pw[group] = np.sqrt(pw)
            # per slot (middle), interpolated between pose samples; the transmit-timing error from clock drift
            # since the last TA update (Ue.timing_error_s, for all UEs); compiled (_kernels.slot_timing)
            n_u = len(group)
            i0, w = np.empty(s_n, np.int64), np.empty(s_n)
            tau_c, frac = np.empty((n_u, s_n)), np.empty((n_u, s_n))
            n_k = np.empty((n_u, s_n), np.int64)
            s_lo, s_hi = _k.slot_timing(t_k, t_slot, float(tp[0]), self.pose_step_s, last, tau_c_g, d_gnb_g,
                                        cst["drift_u"], cst["ta_phase_u"], cst["ta_period_u"], float(t0), fs, n,
                                        int(math.ceil(t_slot * fs)), i0, w, tau_c, n_k, frac)  # fmt: skip
            # only slots that reach into the returned samples [0, n) (the margins are never returned)
            if s_lo > 0 or s_hi < s_n:
                if s_hi <= s_lo:
                    continue
                sl = slice(s_lo, s_hi)
                ks, occ, i0, w, tau_c = ks[sl], occ[:, sl], i0[sl], w[sl], tau_c[:, sl]
                los, amp_s, n_k, frac = los[:, sl], amp_s[:, sl], n_k[:, sl], frac[:, sl]
                s_n = len(ks)
            # per slot and path (compiled, _kernels.slot_channel): lengths and antenna factors interpolated to the
            # slot's middle, amplitude √(P_path)·10^(−(PL + SF + O2I)/20), excess delay δ = L/c − τ_c; the carrier
            # phase φ0 − 2π f_u L/c of each path (its motion is the Doppler) with the excess-delay change across the
            # capture folded in at the band centre, −2π(δ − δ_mid)·f_mean; then e^{−j2πfδ_mid} on the band's
            # subcarriers and e^{−j2πf·frac/fs} of the sub-sample arrival
            n_p1 = length_g.shape[-1]
            a = np.empty((len(group), 2, s_n, n_p1), np.complex64)
            wm = np.empty((len(group), 2, n_p1, n_b), np.complex64)
            ramp = np.empty((len(group), s_n, n_b), np.complex64)
            _k.slot_channel(length_g, g_g, i0, w, np.ascontiguousarray(los), np.ascontiguousarray(amp_s, float), sq_pw,
                            np.ascontiguousarray(tau_c), ph0, f_u, cst["f_mean_u"], s_n // 2, cst["f_band0"], df,
                            frac / fs, a, wm, ramp)  # fmt: skip
            h = np.matmul(a, wm)  # (U, 2, S, n_b): Σ_p a_p e^{−j2πf_kδ_p}
            h *= ramp[:, None]  # the sub-sample arrival
            if rx_filter is not None:  # the receiver's analog response at each subcarrier's baseband frequency
                h *= cst["rx_response"]
            scale = cst["scale"]
            act = self._active_mask(group, ks * t_slot)  # a silent UE (fault): its slots carry nothing
            if act is not None:
                occ = occ & act
            tab = self._layout_table(nfft, mu)
            if cst["rows_srs"]:
                self._srs_only(out, margin, cst["rows_srs"], sts, ks, occ, h, n_k, bins,
                               nfft, spf, tab, d_off, scale, t0, fs)  # fmt: skip
            if cst["rows_traffic"]:
                self._with_traffic(out, margin, cst["rows_traffic"], sts, ks, occ, h, n_k, bins,
                                   nfft, spf, tab, d_off, scale, t0, fs, act)  # fmt: skip

    def _large_scale_grid(self, group, k_lo, k_hi, tp, pos, vel, t_lo, t_hi):
        """LOS state and amplitude (U, K) at the global large-scale grid points k·LARGE_SCALE_STEP_S, k_lo ≤ k ≤ k_hi.

        The UAV's position at a grid point comes from the capture's poses (linear between pose samples,
        extrapolated with the velocity outside the capture). A grid point is evaluated once and reused by later
        captures while the UAV's position there agrees to within ``_LS_REUSE_M`` (contiguous captures share it);
        otherwise (another trajectory, a jump in time) it is evaluated anew. (One or two points per capture: plain
        Python floats, cheaper here than array calls.)"""
        cache = self.__dict__.setdefault("_ls_grid", {}).setdefault(group, {})
        tp0, last = float(tp[0]), len(tp) - 1
        pos_l, vel_l = pos.tolist(), vel.tolist()
        hits, miss, p_miss = [], [], []
        for k in range(k_lo, k_hi + 1):
            t_g = k * LARGE_SCALE_STEP_S
            tq = min(max(t_g, t_lo), t_hi)
            x = (tq - tp0) / self.pose_step_s
            i = min(max(int(math.floor(x)), 0), last - 1)
            f = min(max(x - i, 0.0), 1.0)
            j = min(max(round(x), 0), last)
            dt = t_g - tq
            p_g = [a + (b - a) * f + v * dt for a, b, v in zip(pos_l[i], pos_l[i + 1], vel_l[j])]
            h = cache.get(k)
            if h is None or sum((c - d) ** 2 for c, d in zip(h[0], p_g)) > _LS_REUSE_M**2:
                miss.append(len(hits))
                p_miss.append(p_g)
                h = None
            hits.append(h)
        if miss:
            t_m = np.array([(k_lo + i) * LARGE_SCALE_STEP_S for i in miss])
            p_m = np.array(p_miss)
            ls = self._large_scale_all(group, t_m, p_m)
            amp = 10 ** (-(ls["pathloss_db"] + ls["shadowing_db"] + ls["o2i_db"]) / 20)
            if len(cache) > 64:
                cache.clear()
            for c, i in enumerate(miss):
                hits[i] = (p_miss[c], ls["los"][:, c], amp[:, c])
                cache[k_lo + i] = hits[i]
        if len(hits) == 1:
            return hits[0][1][:, None], hits[0][2][:, None]
        return np.stack([h[1] for h in hits], axis=1), np.stack([h[2] for h in hits], axis=1)

    def _group_constants(self, group: tuple[int, ...], nfft: int, df: float, lo_hz: float, rx_filter) -> dict:
        """What a numerology group's synthesis needs that does not change between captures (cached)."""
        cache = self.__dict__.setdefault("_group_const", {})
        key = (group, nfft, df, lo_hz, rx_filter)
        hit = cache.get(key)
        if hit is not None:
            return hit
        sts = [self._states[i] for i in group]
        traffic = np.array([st.ue.traffic is not None for st in sts])
        n_b = max(len(st.band) for st in sts)  # band of each UE, padded to a common width
        band = np.stack([st.band[0] + np.arange(n_b) for st in sts])  # padding carries no content
        f_band = (band - sts[0].n_sc // 2) * df  # (U, n_b)
        f_u = self.carrier_hz + np.array([st.ue.cfo_hz for st in sts])
        d_off = f_u - lo_hz  # CFO and LO offset at baseband
        hit = {
            "traffic": traffic, "n_b": n_b, "f_band": f_band, "bins": (band - sts[0].n_sc // 2) % nfft,
            "f_mean_u": f_band.mean(axis=1), "f_band0": np.ascontiguousarray(f_band[:, 0]), "f_u": f_u,
            "d_off": d_off,
            "srs_offset": np.array([st.cfg.offset for st in sts])[:, None],
            "srs_period": np.array([st.cfg.periodicity for st in sts])[:, None],
            "drift_u": np.array([st.ue.drift_ppm * 1e-6 for st in sts], float),
            "ta_phase_u": np.array([st.ue.ta_phase_s for st in sts], float),
            "ta_period_u": np.array([st.ue.ta_period_s for st in sts], float),
            "scale": np.array([self._tx_scale(st) for st in sts], np.float32) * np.float32(math.sqrt(nfft)),
            "rows_srs": [i for i in range(len(sts)) if not traffic[i]],
            "rows_traffic": [i for i in range(len(sts)) if traffic[i]],
            "rx_response": None if rx_filter is None else
            rx_filter(f_band + d_off[:, None])[:, None, None, :],
        }  # fmt: skip
        if len(cache) > 8:
            cache.clear()
        cache[key] = hit
        return hit

    def _slot_map(self, nfft: int, spf: int, sis: int, tab) -> np.ndarray:
        """Indices into a slot's 14 IFFT outputs that lay them out with their cyclic prefixes (shared objects for
        slots with the same layout)."""
        cache = self.__dict__.setdefault("_slot_maps", {})
        key = (nfft, tuple(tab[sis][1]))
        if key not in cache:
            cp = tab[sis][1]
            cache[key] = np.concatenate([q * nfft + np.r_[nfft - c : nfft, 0:nfft] for q, c in enumerate(cp)])
        return cache[key]

    def _ramps(self, d_off: np.ndarray, fs: float, length: int) -> np.ndarray:
        key = (tuple(d_off.tolist()), fs, length)
        cache = self.__dict__.setdefault("_ramp_cache", {})
        if key not in cache:
            if len(cache) > 8:
                cache.clear()
            cache[key] = np.exp(2j * np.pi * d_off[:, None] * np.arange(length)[None, :] / fs).astype(np.complex64)
        return cache[key]

    def _static_srs(self, st: _UeState, nfft: int, n_b: int):
        key = ("static_srs", nfft, n_b)
        hit = st.__dict__.get(key)
        if hit is None:
            spf = slots_per_frame(st.cfg.mu)
            content = st.srs_symbols(st.cfg.offset // spf, st.cfg.offset % spf, nfft)
            hit = [(sym, np.pad(v, (0, n_b - len(v)))) for sym, v in content]
            st.__dict__[key] = hit
        return hit

    def _layout_arrays(self, nfft, _unused, spf, tab):
        key = (nfft, spf)
        cache = self.__dict__.setdefault("_layout_arr", {})
        if key not in cache:
            cps = np.array([t[1] for t in tab])
            cache[key] = (np.array([t[0] for t in tab]), cps, int(cps.max()))
        return cache[key]

    def _srs_contents(self, st: _UeState, k: int, nfft: int, spf: int, n_b: int):
        srs = st.srs_symbols((k // spf) % 1024, k % spf, nfft)
        return [(sym, np.pad(v, (0, n_b - len(v)))) for sym, v in srs]

    def _srs_only(self, out, margin, rows_u, sts, ks, occ, h, n_k, bins, nfft, spf, tab, d_off, scale, t0, fs):
        """UEs without traffic: only their SRS symbols are synthesised."""
        n_b = h.shape[-1]
        static = all(sts[u].static_srs for u in rows_u)
        key = (tuple(rows_u), occ.tobytes(), occ.shape, nfft, n_b)
        rows_cache = self.__dict__.setdefault("_srs_rows", {})
        hit = rows_cache.get(key) if static else None
        if hit is None:
            hit = self._srs_rows_for(rows_u, sts, ks, occ, nfft, spf, n_b)
            if static and hit is not None:
                if len(rows_cache) > 16:
                    rows_cache.clear()
                rows_cache[key] = hit
        if hit is None:
            return
        ru, rs, rsym, rx = hit
        self._srs_place(out, margin, ru, rs, rsym, rx, h, n_k, bins, ks, nfft, spf, tab, d_off, scale, t0, fs)

    def _srs_rows_for(self, rows_u, sts, ks, occ, nfft, spf, n_b):
        """Rows (UE, slot, symbol, frequency-domain content on the band) of the SRS symbols in a capture."""
        ru, rs, rsym, rx = [], [], [], []
        for u in rows_u:
            st = sts[u]
            occ_s = np.nonzero(occ[u])[0]
            if st.static_srs:  # the same symbols on every occasion: one table, numpy rows
                content = self._static_srs(st, nfft, n_b)
                for sym, v in content:
                    ru.append(np.full(len(occ_s), u))
                    rs.append(occ_s)
                    rsym.append(np.full(len(occ_s), sym))
                    rx.append(np.broadcast_to(v, (len(occ_s), n_b)))
                continue
            for s in occ_s:
                for sym, v in self._srs_contents(st, int(ks[s]), nfft, spf, n_b):
                    ru.append(np.array([u]))
                    rs.append(np.array([s]))
                    rsym.append(np.array([sym]))
                    rx.append(v[None])
        if not ru or sum(len(r) for r in ru) == 0:
            return None
        ru, rs, rsym = np.concatenate(ru), np.concatenate(rs), np.concatenate(rsym)
        order = np.argsort(ru, kind="stable")  # rows grouped by UE (one add per UE below)
        return ru[order], rs[order], rsym[order], np.concatenate(rx)[order]

    def _srs_place(self, out, margin, ru, rs, rsym, rx, h, n_k, bins, ks, nfft, spf, tab, d_off, scale, t0, fs):
        """The SRS rows (sorted by UE) through the channel onto the FFT grid, one IFFT batch, then each symbol with
        its CP, power scale and CFO (phase at its first sample, ramp within it) added where it lands (compiled:
        ``_kernels.srs_spectra``, ``_kernels.place_symbols``)."""
        spec = np.zeros((2, len(ru), nfft), np.complex64)
        _k.srs_spectra(rx, h, ru, rs, bins, spec)
        td = scipy.fft.ifft(spec, axis=-1, overwrite_x=True)
        lay = self._layout_arrays(nfft, 0, spf, tab)
        ramps = self._ramps(d_off, fs, nfft + lay[2])  # per-UE CFO ramp over the longest symbol, complex64
        _k.place_symbols(td, ru, rs, rsym, ks, spf, lay[0], lay[1], np.ascontiguousarray(n_k), d_off, scale,
                         float(t0), margin, float(fs), ramps, out)  # fmt: skip

    def _with_traffic(self, out, margin, rows_u, sts, ks, occ, h, n_k, bins, nfft, spf, tab, d_off, scale, t0, fs,
                      active=None):
        """UEs with traffic: whole slots (14 symbols) synthesised, runs of back-to-back slots added at once;
        ``active`` (U, S) or None: slots where a UE is silent carry nothing."""
        n_b = h.shape[-1]
        s_n = len(ks)
        x = np.zeros((len(rows_u), s_n, SYMBOLS_PER_SLOT, n_b), np.complex64)
        for r, u in enumerate(rows_u):
            st = sts[u]
            tr = st.traffic_slots(ks, nfft)
            x[r, :, :, : tr.shape[-1]] = tr
            occ_s = np.nonzero(occ[u])[0]
            if st.static_srs:
                for sym, v in self._static_srs(st, nfft, n_b):
                    x[r, occ_s, sym] = v
            else:
                for s in occ_s:
                    for sym, v in self._srs_contents(st, int(ks[s]), nfft, spf, n_b):
                        x[r, s, sym] = v
            if active is not None:
                x[r, ~active[u]] = 0
        ru = np.array(rows_u)
        spec = np.zeros((2, len(ru), s_n, SYMBOLS_PER_SLOT, nfft), np.complex64)
        # the power scale and each slot's CFO phase at its first sample go in with the channel
        ph = np.exp(2j * np.pi * d_off[ru, None] * (t0 + n_k[ru] / fs)) * scale[ru, None]  # (U', S)
        hh = (h[ru] * ph[:, None, :, None].astype(np.complex64)).transpose(1, 0, 2, 3)[:, :, :, None, :]
        for r in range(len(ru)):  # the band as (at most two, around bin 0) slices of the FFT grid
            b = bins[ru[r]]  # content × channel (2, S, 14, n_b) written straight into the FFT grid
            w = np.flatnonzero(np.diff(b) < 0)
            k = int(w[0]) + 1 if len(w) else len(b)
            np.multiply(x[None, r, ..., :k], hh[:, r, ..., :k], out=spec[:, r, :, :, b[0] : b[0] + k])
            if k < len(b):
                np.multiply(x[None, r, ..., k:], hh[:, r, ..., k:], out=spec[:, r, :, :, b[k] : b[k] + len(b) - k])
        td = scipy.fft.ifft(spec, axis=-1, overwrite_x=True).reshape(2, len(ru), s_n, SYMBOLS_PER_SLOT * nfft)
        maps = [self._slot_map(nfft, spf, k % spf, tab) for k in ks.tolist()]
        lens = np.array([len(m) for m in maps])
        slot_len = int(lens.max())
        same = all(m is maps[0] for m in maps)
        sig = np.empty((2, len(ru), s_n, slot_len), np.complex64) if same else \
            np.zeros((2, len(ru), s_n, slot_len), np.complex64)  # fmt: skip
        ramps = self._ramps(d_off[ru], fs, slot_len)  # CFO within the slot (complex64)
        if same:  # every slot laid out alike: CPs and bodies by strided slice copies, then the CFO ramp
            _lay_out_symbols(td.reshape(2, len(ru), s_n, SYMBOLS_PER_SLOT, nfft), tab[int(ks[0]) % spf][1], sig)
            np.multiply(sig, ramps[None, :, None, :], out=sig)
        else:
            for r in range(len(ru)):
                for s, gm in enumerate(maps):
                    sig[:, r, s, : len(gm)] = td[:, r, s, gm] * ramps[r, : len(gm)]
        for r, u in enumerate(rows_u):
            start = n_k[u] + margin
            j = 0
            while j < s_n:  # runs of back-to-back slots: one slice add each
                e = j
                while e + 1 < s_n and start[e + 1] == start[e] + lens[e] and lens[e] == slot_len:
                    e += 1
                if np.all(lens[j : e + 1] == slot_len):
                    seg = sig[:, r, j : e + 1].reshape(2, -1)
                    a0 = int(start[j])
                    lo, hi = max(a0, 0), min(a0 + seg.shape[1], out.shape[1])
                    if hi > lo:
                        out[:, lo:hi] += seg[:, lo - a0 : hi - a0]
                else:
                    for q in range(j, e + 1):
                        a0 = int(start[q])
                        lo, hi = max(a0, 0), min(a0 + int(lens[q]), out.shape[1])
                        if hi > lo:
                            out[:, lo:hi] += sig[:, r, q, lo - a0 : hi - a0]
                j = e + 1

    def _layout_table(self, nfft: int, mu: int) -> list[tuple[list[int], list[int]]]:
        key = (nfft, mu)
        cache = self.__dict__.setdefault("_layouts", {})
        if key not in cache:
            cache[key] = [tuple(map(list, map(np.ndarray.tolist, symbol_layout(nfft, mu, s))))
                          for s in range(slots_per_frame(mu))]  # fmt: skip
        return cache[key]

    def _tx_scale(self, st: _UeState) -> float:
        return math.sqrt(10 ** ((st.ue.tx_power_dbm - 30) / 10))

    def _add_interferer(self, y, intf: Interferer, prm, t0, fs, lo_hz, tp, pos, rot, rx_filter=None):
        f, ph, theta0 = prm
        n = y.shape[1]
        t_c = t0 + 0.5 * n / fs
        i = int(np.clip(np.rint((t_c - tp[0]) / self.pose_step_s), 0, len(tp) - 1))
        ant_pos, _ = self._antenna_world(pos[i : i + 1], rot[i : i + 1])
        d = np.linalg.norm(ant_pos[0] - intf.position_enu[None, :], axis=1)
        d2 = float(np.hypot(*(pos[i, :2] - intf.position_enu[:2])))
        pl = ch.pathloss_38901(self.env.model, True, d2, float(d.mean()), max(float(pos[i, 2]), 1.0),
                               max(float(intf.position_enu[2]), 0.5), self.carrier_hz)  # fmt: skip
        amp = math.sqrt(10 ** ((intf.power_dbm - 30 - pl) / 10))
        if rx_filter is not None:  # a narrowband tone: the response at its offset (its envelope varies over ms)
            amp = amp * complex(rx_filter(np.array([self.carrier_hz + intf.offset_hz - lo_hz]))[0])
        tc = t0 + np.arange(0, n + 4096, 4096) / fs
        env_c = 1 + intf.depth * np.sum(np.sin(2 * np.pi * f[0][None, :] * tc[:, None] + ph[0]), axis=1) / 3
        wander = theta0 + np.sum(np.sin(2 * np.pi * f[1][None, :] * tc[:, None] + ph[1]), axis=1)
        t = t0 + np.arange(n) / fs
        envelope = np.interp(t, tc, env_c) * np.exp(1j * np.interp(t, tc, wander))
        tone = envelope * np.exp(2j * np.pi * (self.carrier_hz + intf.offset_hz - lo_hz) * (t - t0))
        for a in range(2):
            y[a] += (amp * np.exp(-2j * np.pi * self.carrier_hz * d[a] / ch.C) * tone).astype(np.complex64)

    def noise_power_w(self, bandwidth_hz: float) -> float:
        """Thermal noise (W) in ``bandwidth_hz`` at the antenna port: k·T0·B·F."""
        return ch.thermal_noise_w(bandwidth_hz, self.noise_figure_db)

    def _filtered_pool(self, rx_filter, fs: float) -> np.ndarray:
        """The noise pool through ``rx_filter`` (cyclic, by one FFT of the pool; cached per filter and rate)."""
        if rx_filter is None:
            return self._pool
        cache = self.__dict__.setdefault("_pool_cache", {})
        key = (rx_filter, round(fs, 3))
        if key not in cache:
            if len(cache) >= 2:
                cache.pop(next(iter(cache)))
            m = _NOISE_POOL  # filtered cyclically over the pool proper; its tail continues it cyclically
            resp = rx_filter(np.fft.fftfreq(m, 1 / fs)).astype(np.complex64)
            y = np.empty_like(self._pool)
            y[:m] = scipy.fft.ifft(scipy.fft.fft(self._pool[:m]) * resp)
            y[m:] = y[: len(y) - m]
            cache[key] = y
        return cache[key]

    def _write_noise(self, y, fs, rx_filter=None):
        """Fill y (2, n) with the thermal noise of the sampled band (zeros with noise="off"), through rx_filter."""
        if self.noise == "off":
            y[...] = 0
            return
        sigma = np.float32(math.sqrt(self.noise_power_w(fs)))
        n = y.shape[1]
        if self.noise == "exact":
            z = self._noise_rng.standard_normal((2, 2, n), dtype=np.float32)
            y[...] = sigma * np.sqrt(np.float32(0.5)) * (z[:, 0] + 1j * z[:, 1])
            if rx_filter is not None:
                resp = rx_filter(np.fft.fftfreq(n, 1 / fs)).astype(np.complex64)
                y[...] = scipy.fft.ifft(scipy.fft.fft(y, axis=-1) * resp, axis=-1)
            return
        pool = self._filtered_pool(rx_filter, fs)
        rng = self._noise_rng
        n_blk = (n + _NOISE_BLOCK - 1) // _NOISE_BLOCK
        offs = rng.integers(0, _NOISE_POOL, (2, n_blk))
        turns = np.array([1, 1j, -1, -1j], np.complex64)[rng.integers(0, 4, (2, n_blk))] * sigma
        for a in range(2):
            for b in range(n_blk):
                s = b * _NOISE_BLOCK
                e = min(n, s + _NOISE_BLOCK)
                np.multiply(pool[offs[a, b] : offs[a, b] + (e - s)], turns[a, b], out=y[a, s:e])

    # ------------------------------------------------------------------ report
    def channel_response(self, t_s: float, pose: UavPose) -> dict:
        """Per UE id: (2, M) complex channel on its SRS subcarriers at ``t_s`` (amplitude ratio rx/tx, √W per √W),
        with large-scale loss, antennas and multipath; the phase reference is the UE's transmitted symbol and the
        delay reference its direct path to the UAV centre (the common arrival delay is excluded)."""
        h = self._responses(t_s, pose)[0]
        return {st.ue.ue_id: hu for st, hu in zip(self._states, h)}

    def _responses(self, t_s: float, pose: UavPose):
        """Every UE's channel on its SRS subcarriers at one instant, geometry vectorised over UEs.

        Returns h (list of (2, M_u) complex), the large-scale dict of ``_large_scale_all`` (U, 1), path lengths
        (U, 2, 1 + P) m, UE positions (U, 3), the antenna positions (2, 3) and the direct path's antenna factor
        F_t·F_r·(p_t·p_r) (U, 2)."""
        pos = pose.position_enu[None, :]
        ant_pos, ant_axes = self._antenna_world(pos, pose.rotation[None])
        group = tuple(range(len(self._states)))
        if not group:
            return [], {}, np.zeros((0, 2, 1)), np.zeros((0, 3)), ant_pos[0], np.zeros((0, 2))
        ls = self._large_scale_all(group, np.array([t_s]), pos)
        ue_pos = ls["ue_pos"]  # (U, 1, 3)
        length, g = self._paths_all(group, ue_pos, ant_pos, ant_axes)  # (U, 1, 2, 1 + P)
        length, g = length[:, 0], g[:, 0]
        _, pw, ph0, _, _, _ = self._stack(group)
        los = ls["los"][:, 0]
        power = np.where(los[:, None], pw[1], pw[0])  # (U, 1 + P)
        amp_ls = 10 ** (-(ls["pathloss_db"][:, 0] + ls["shadowing_db"][:, 0] + ls["o2i_db"][:, 0]) / 20)
        f_u = self.carrier_hz + np.array([st.ue.cfo_hz for st in self._states])
        a = (amp_ls[:, None] * np.sqrt(power))[:, None, :] * g \
            * np.exp(1j * (ph0[:, None, :] - 2 * np.pi * f_u[:, None, None] * length / ch.C))  # (U, 2, 1 + P)
        tau_c = np.linalg.norm(pos[0][None] - ue_pos[:, 0], axis=-1) / ch.C  # (U,)
        excess = length / ch.C - tau_c[:, None, None]
        h = []
        for u, st in enumerate(self._states):
            f_sc = (st.cfg.subcarriers(0) - st.n_sc // 2) * subcarrier_spacing(st.cfg.mu)
            h.append(np.einsum("ap,apk->ak", a[u], np.exp(-2j * np.pi * excess[u][:, :, None] * f_sc)))  # (2, M)
        return h, ls, length, ue_pos[:, 0], ant_pos[0], g[:, :, 0]

    def link_report(self, t_s: float, pose: UavPose) -> list[dict]:
        """Per UE per antenna: propagation truth at ``t_s`` for the world log and checks.

        Keys: ue_id, antenna, los, pathloss_db (also as path_loss_db, the world log's name), shadowing_db,
        o2i_db, distance_m, delay_s (arrival of the direct path relative to the gNB's slot grid: (d_UAV − d_gNB)/c
        plus the drift error), doppler_hz (direct path), mean_rx_power_dbm (P_tx − PL − SF − O2I: isotropic
        antennas, no fading), rx_power_dbm (SRS power actually received: P_tx · mean |H|² over its subcarriers,
        antennas and fading included), snr_db (rx_power over the noise k·T0·F in the SRS subband 12·m_SRS·Δf —
        the receiver's √M/(1−√M) convention), antenna_gain_db (the direct path's 20·log₁₀|F_t·F_r·(p_t·p_r)|: both
        dipole patterns and their polarisation match, 0 between isotropic ends; at most −300 dB at a null).
        A UE silent at ``t_s`` (:meth:`set_ue_active`) has ``transmitting`` False and −inf received powers and SNR.
        """
        out = []
        h_all, ls, length_all, ue_all, ant_pos, g_dir = self._responses(t_s, pose)
        for u, st in enumerate(self._states):
            h, length, ue_pos = h_all[u], length_all[u], ue_all[u]
            los = bool(ls["los"][u, 0])
            f_u = self.carrier_hz + st.ue.cfo_hz
            df = subcarrier_spacing(st.cfg.mu)
            d_gnb = float(np.linalg.norm(self.gnb - ue_pos))
            b_sub = N_SC_RB * st.cfg.m_srs_b * df
            noise_dbm = 10 * math.log10(self.noise_power_w(b_sub)) + 30
            p_tx = st.ue.tx_power_dbm
            pl, sf, o2i = (float(ls[k][u, 0]) for k in ("pathloss_db", "shadowing_db", "o2i_db"))
            p_h = np.mean(h.real**2 + h.imag**2, axis=-1)  # (2,)
            for ant in range(2):
                p_rx = p_tx + 10 * math.log10(float(p_h[ant]) + 1e-30)
                u_dir = (ant_pos[ant] - ue_pos) / length[ant, 0]
                out.append({
                    "ue_id": st.ue.ue_id, "antenna": ant, "los": los,
                    "pathloss_db": pl, "path_loss_db": pl, "shadowing_db": sf, "o2i_db": o2i,
                    "distance_m": float(length[ant, 0]),
                    "delay_s": float(length[ant, 0] / ch.C - d_gnb / ch.C + st.ue.timing_error_s(t_s)),
                    "doppler_hz": float(-np.dot(pose.velocity_enu - st.ue.velocity(t_s), u_dir) * f_u / ch.C),
                    "mean_rx_power_dbm": p_tx - pl - sf - o2i,
                    "rx_power_dbm": float(p_rx), "snr_db": float(p_rx - noise_dbm),
                    "antenna_gain_db": 20 * math.log10(max(abs(float(g_dir[u, ant])), 1e-15)),
                })  # fmt: skip
                if not self._active_at(u, t_s):  # silent (a fault): nothing received from it
                    out[-1].update(transmitting=False, rx_power_dbm=-math.inf, snr_db=-math.inf,
                                   mean_rx_power_dbm=-math.inf)
        return out

"""Link-level trials of the paper's §V-B: U_b UEs on one SRS subband, one capture, the onboard receiver, truth.

A trial synthesises ``n_slots`` slots of U_b UEs sharing one 4-RB subband (cyclic shifts spread evenly over the 8
of K_TC = 2, one SRS symbol per slot) with :mod:`tools.synthetic_scene`, feeds them to
:class:`onboard.dsp.receiver.SrsReceiver` as one rx() buffer of one antenna, and labels every measurement of the
first accepted occasion with the UE that really sent it (:func:`truth_labels`). Two geometries:

- ``spread`` (Fig. "misidentification vs power disparity and delay spread"): the UEs' received powers and arrival
  delays drawn uniformly and stretched to span exactly ``disparity_db`` and ``spread_us`` (U_b = 2: one UE at
  (0 dB, 0 µs), the other at (−disparity, +spread), which one on which cyclic shift at random); one path each.
- ``diameter`` (Figs. "misidentification / M[n0] vs network diameter"): UEs dropped uniformly over a disc of that
  diameter, equal transmit power, timing advance toward a gNB at its centre (height ``gnb_height_m``), the UAV at
  a uniformly drawn point of the disc at ``uav_height_m``: UE u arrives (d_UAV,u − d_gNB,u)/c late. TR 38.901
  channel (:mod:`rf_emulator.channel`): LOS drawn with Table 7.4.2-1, path loss of Table 7.4.1-1, log-normal
  shadowing, and single-bounce multipath (§7.5 steps 5–6: the strongest clusters above −20 dB, each its own
  delayed, independently phased copy of the UE's SRS).

Noise (``noise``): ``relative`` puts the strongest UE at subband SNR ``snr_db`` whatever its distance (the noise
scales with the received power), ``physical`` takes a ``tx_dbm`` UE and k·T0·B·F with B = the comb span M·K_TC·Δf
(1.44 MHz) and F = ``noise_figure_db`` (paper §V-A: 7 dB).

Seeds: trial t of point p of a configuration draws from ``SeedSequence(seed, spawn_key=(digest, p, t))`` with
``digest`` from the configuration and the point, so a curve does not depend on how its trials are chunked or which
engine ran them.
"""

from __future__ import annotations

import hashlib
import json
import math
from dataclasses import asdict, dataclass, field
from pathlib import Path
from typing import Any

import numpy as np

from onboard.dsp.channelise import BandFilter, build_subbands
from onboard.dsp.receiver import Measurement, SrsReceiver, UeSrs
from onboard.dsp.sync import half_correlation, metric, smooth
from onboard.nr import SrsConfig
from rf_emulator import channel
from tools.synthetic_scene import SceneUe, build_scene

SAMPLE_RATE = 3.84e6  # 128-point FFT at 30 kHz: L = 64
N_RB_GRID = 10
BIG_L = 64
N_CS_MAX = 8
NOISE_RMS = 20.0  # counts: the scene's noise; UE powers follow from their SNR
NOISE_MODES = ("relative", "physical")
GEOMETRIES = ("spread", "diameter")
SUBBAND_HZ = 24 * 2 * 30e3  # M·K_TC·Δf


def shifts_for(u_b: int) -> tuple[int, ...]:
    """Cyclic shifts of U_b UEs, evenly spaced over n_cs^max = 8 (U_b ∈ {1, 2, 4, 8})."""
    if u_b not in (1, 2, 4, 8):
        raise ValueError(f"u_b = {u_b}: must be 1, 2, 4 or 8 (UEs evenly spaced over the 8 cyclic shifts)")
    return tuple(range(0, N_CS_MAX, N_CS_MAX // u_b))


def srs_configs(u_b: int) -> list[tuple[str, SrsConfig]]:
    """The U_b UEs of the subband: ``ue0`` … on shifts :func:`shifts_for` (C_SRS = 1, B_SRS = 1, period 1 slot)."""
    return [(f"ue{i}", SrsConfig(c_srs=1, b_srs=1, n_rrc=0, n_shift=1, k_tc_bar=0, n_cs=s, n_id=10, periodicity=1))
            for i, s in enumerate(shifts_for(u_b))]


@dataclass(frozen=True)
class LinkConfig:
    """What a curve holds fixed. ``geometry`` "spread" or "diameter"; see the module docstring for the rest."""

    geometry: str
    u_b: int
    noise: str = "relative"
    snr_db: float = 20.0
    tx_dbm: float = 23.0
    noise_figure_db: float = 7.0
    model: str = "RMa"
    fc_hz: float = 2.4e9
    uav_height_m: float = 25.0
    ue_height_m: float = 1.5
    gnb_height_m: float = 35.0
    multipath: bool = True
    n_slots: int = 3
    seed: int = 0

    def __post_init__(self):
        if self.geometry not in GEOMETRIES:
            raise ValueError(f"LinkConfig.geometry = {self.geometry!r}: not one of {GEOMETRIES}")
        if self.noise not in NOISE_MODES:
            raise ValueError(f"LinkConfig.noise = {self.noise!r}: not one of {NOISE_MODES}")
        shifts_for(self.u_b)
        channel._check_model(self.model)
        if self.n_slots < 3:
            raise ValueError(f"LinkConfig.n_slots = {self.n_slots}: acquisition needs 3 slots (find, confirm)")


@dataclass(frozen=True)
class Trial:
    """One trial's outcome: ``labels`` (ue_id reported, ue_id that really sent it or None) of the first accepted
    occasion; ``m_n0`` the receiver's M[n0] there (NaN if nothing was acquired); ``m_peak`` the largest smoothed
    band-filtered metric of the capture (what acquisition compares with M_th)."""

    acquired: bool
    labels: tuple[tuple[str, str | None], ...]
    m_n0: float
    m_peak: float

    @property
    def n_misid(self) -> int:
        return sum(1 for said, truth in self.labels if said != truth)

    def to_dict(self) -> dict[str, Any]:
        return {"acquired": self.acquired, "labels": [list(x) for x in self.labels], "m_n0": self.m_n0,
                "m_peak": self.m_peak}

    @classmethod
    def from_dict(cls, d: dict[str, Any]) -> Trial:
        return cls(bool(d["acquired"]), tuple((a, b) for a, b in d["labels"]), float(d["m_n0"]), float(d["m_peak"]))


@dataclass(frozen=True)
class Drawn:
    """The UEs of one trial: every path a SceneUe (id ``ueK`` or ``ueK/pJ``), ``owner`` of each path."""

    paths: list[SceneUe]
    owner: dict[str, str] = field(default_factory=dict)


#: The code a trial's outcome depends on (relative to the code root): its digest keys the figures' trial cache.
TRIAL_CODE = ("tools/linklevel.py", "tools/synthetic_scene.py", "rf_emulator/channel.py", "onboard/dsp", "onboard/nr")


def trial_code_digest() -> str:
    """SHA-256 (16 hex) of the files in :data:`TRIAL_CODE`: equal digests give equal trials."""
    root = Path(__file__).resolve().parent.parent
    h = hashlib.sha256()
    for entry in TRIAL_CODE:
        path = root / entry
        for f in sorted(path.rglob("*.py")) if path.is_dir() else [path]:
            h.update(f.relative_to(root).as_posix().encode() + b"\0" + f.read_bytes())
    return h.hexdigest()[:16]


def point_digest(cfg: LinkConfig, point: dict[str, float]) -> int:
    """A 63-bit integer of the configuration and the point (the seed's spawn key)."""
    text = json.dumps({"cfg": asdict(cfg), "point": point}, sort_keys=True)
    return int(hashlib.sha256(text.encode()).hexdigest()[:15], 16)


def trial_rng(cfg: LinkConfig, point: dict[str, float], index: int, trial: int) -> np.random.Generator:
    """The generator of trial ``trial`` of point ``index``: independent of chunking and engine."""
    return np.random.default_rng(np.random.SeedSequence(cfg.seed, spawn_key=(point_digest(cfg, point), index, trial)))


def _snr(cfg: LinkConfig, rx_dbm: np.ndarray) -> np.ndarray:
    """Subband SNR (dB) of UEs received at ``rx_dbm`` under the configuration's noise mode."""
    if cfg.noise == "relative":
        return cfg.snr_db + rx_dbm - rx_dbm.max()
    noise_dbm = 10 * math.log10(channel.thermal_noise_w(SUBBAND_HZ, cfg.noise_figure_db)) + 30
    return rx_dbm - noise_dbm


def draw_spread(cfg: LinkConfig, point: dict[str, float], rng: np.random.Generator) -> Drawn:
    """UEs whose powers span ``disparity_db`` and delays ``spread_us`` exactly (stretched uniform draws)."""
    u = cfg.u_b
    dis, spread = float(point["disparity_db"]), float(point["spread_us"])
    p, d = rng.uniform(0, 1, u), rng.uniform(0, 1, u)
    if u > 1:
        p, d = (p - p.min()) / np.ptp(p), (d - d.min()) / np.ptp(d)
    rx_dbm = -dis * p
    delays = 2.0 + rng.uniform(0, 1) + spread * 1e-6 * SAMPLE_RATE * d  # common offset: whole + fraction
    snr = _snr(cfg, rx_dbm)
    paths = [SceneUe(uid, srs, snr_db=float(snr[i]), delay=float(delays[i]))
             for i, (uid, srs) in enumerate(srs_configs(u))]
    return Drawn(paths, {q.ue_id: q.ue_id for q in paths})


def draw_diameter(cfg: LinkConfig, point: dict[str, float], rng: np.random.Generator) -> Drawn:
    """UEs uniform over a disc of ``diameter_m``, TA toward a central gNB, the UAV at a uniform point; 38.901."""
    radius = 0.5 * float(point["diameter_m"])

    def drop(n: int) -> np.ndarray:
        r, a = radius * np.sqrt(rng.uniform(0, 1, n)), rng.uniform(0, 2 * np.pi, n)
        return np.stack([r * np.cos(a), r * np.sin(a)], axis=1)

    ues, uav = drop(cfg.u_b), drop(1)[0]
    d2 = np.linalg.norm(ues - uav, axis=1)
    d3 = np.hypot(d2, cfg.uav_height_m - cfg.ue_height_m)
    d_gnb = np.hypot(np.linalg.norm(ues, axis=1), cfg.gnb_height_m - cfg.ue_height_m)
    los = rng.uniform(0, 1, cfg.u_b) < channel.los_probability_array(cfg.model, d2, cfg.ue_height_m)
    pl = channel.pathloss_array(cfg.model, los, d2, d3, cfg.uav_height_m, cfg.ue_height_m, cfg.fc_hz)
    sigma = channel.shadow_sigma_array(cfg.model, los, d2, cfg.uav_height_m, cfg.ue_height_m, cfg.fc_hz)
    rx_dbm = cfg.tx_dbm - pl - sigma * rng.standard_normal(cfg.u_b)
    snr = _snr(cfg, rx_dbm)
    delays = 2.0 + rng.uniform(0, 1) + (d3 - d_gnb - (d3 - d_gnb).min()) / channel.C * SAMPLE_RATE
    paths: list[SceneUe] = []
    owner: dict[str, str] = {}
    uav3 = np.array([uav[0], uav[1], cfg.uav_height_m])
    for i, (uid, srs) in enumerate(srs_configs(cfg.u_b)):
        ue3 = np.array([ues[i, 0], ues[i, 1], cfg.ue_height_m])
        share, extra = [1.0], [0.0]
        if cfg.multipath:
            sc = channel.draw_scatterers(rng, ue3, channel.small_scale_params(cfg.model, bool(los[i]), cfg.fc_hz),
                                         bool(los[i]))
            direct = float(np.linalg.norm(uav3 - ue3))
            excess = (np.linalg.norm(sc.positions - ue3, axis=1) + np.linalg.norm(uav3 - sc.positions, axis=1)
                      - direct) / channel.C * SAMPLE_RATE  # fmt: skip
            pw, ex = list(sc.powers), list(excess)
            if sc.los_power > 0:
                pw.append(sc.los_power)
                ex.append(0.0)
            order = np.argsort(pw)[::-1][:4]
            top = max(pw)
            share = [pw[j] for j in order if pw[j] >= top * 0.01]
            extra = [ex[j] for j in order if pw[j] >= top * 0.01]
        for j, (s, e) in enumerate(zip(share, extra)):
            pid = uid if j == 0 else f"{uid}/p{j}"
            paths.append(SceneUe(pid, srs, snr_db=float(snr[i] + 10 * math.log10(s)), delay=float(delays[i] + e)))
            owner[pid] = uid
    return Drawn(paths, owner)


def truth_labels(measurements: list[Measurement], arrivals: dict[str, tuple[np.ndarray, np.ndarray]],
                 owner: dict[str, str], shifts: dict[str, int], buffer_start: int = 0) -> list[str | None]:
    """The UE that really sent each measurement's component (paper §IV-B: f = η/8 − ε/L).

    The component the receiver reported sits at f̂ = η̂/8 − ε̂/L (mod 1) of the de-spread channel; a path of UE v
    arriving at a (``arrivals``: the useful part, samples from the stream start) puts its energy at
    f_v = η_v/8 − (a − w)/L with w the measurement's window. The label is the owner of the path whose f_v is
    nearest f̂ (circularly), among the paths whose SRS starts within L/2 of the window; None if none does.
    ``owner`` maps path ids to UE ids and ``shifts`` UE ids to their n_cs.
    """
    w = np.array([m.sample_index + buffer_start for m in measurements], dtype=np.int64)
    f_hat = np.array([(m.eta / N_CS_MAX - m.epsilon / BIG_L) % 1.0 for m in measurements], dtype=float)
    paths = [(times, owner[pid], shifts[owner[pid]]) for pid, (_, times) in arrivals.items()]
    return label_components(w, f_hat, paths)


def label_components(w: np.ndarray, f_hat: np.ndarray, paths: list[tuple[np.ndarray, str, int]]) -> list[str | None]:
    """:func:`truth_labels` for many components at once: windows ``w`` (samples), reported f̂ = η̂/8 − ε̂/L (mod 1),
    and the candidate ``paths`` as (SRS arrival times (samples), owner UE id, its n_cs), in order; a path beats the
    best so far when nearer by more than 1e-12 (ties go to the earlier path)."""
    w = np.asarray(w)
    best = np.full(len(w), -1)
    best_d = np.full(len(w), np.inf)
    owners: list[str] = []
    for times, uid, n_cs in paths:
        times = np.asarray(times, dtype=float)
        if times.size == 0 or len(w) == 0:
            continue
        a = times[np.argmin(np.abs(times[None, :] - w[:, None]), axis=1)]
        f_v = (n_cs / N_CS_MAX - (a - w) / BIG_L) % 1.0
        d = np.abs((f_hat - f_v + 0.5) % 1.0 - 0.5)
        better = (np.abs(a - w) <= BIG_L / 2) & (d < best_d - 1e-12)
        best = np.where(better, len(owners), best)
        best_d = np.where(better, d, best_d)
        owners.append(uid)
    return [owners[k] if k >= 0 else None for k in best.tolist()]


def peak_metric(samples: np.ndarray, srs: SrsConfig) -> float:
    """Largest smoothed M[n] of the band-filtered capture (onboard.dsp.sync, as acquisition computes it)."""
    sb = build_subbands([("x", srs)], SAMPLE_RATE, N_RB_GRID)[0]
    z = BandFilter(sb, SAMPLE_RATE, srs.mu, 2 * round(0.19 * 128) + 1).apply(samples)  # the receiver's filter
    ms = smooth(metric(*half_correlation(z, BIG_L)), sb.cp)
    return float(ms.max()) if ms.size else 0.0


def run_trial(cfg: LinkConfig, point: dict[str, float], index: int, trial: int) -> Trial:
    """One seeded trial of ``point`` (``disparity_db``/``spread_us`` or ``diameter_m``): scene, receiver, labels."""
    rng = trial_rng(cfg, point, index, trial)
    drawn = (draw_spread if cfg.geometry == "spread" else draw_diameter)(cfg, point, rng)
    scene = build_scene(drawn.paths, cfg.n_slots, rng.spawn(1)[0], sample_rate=SAMPLE_RATE, n_rb_grid=N_RB_GRID,
                        n_antennas=1, noise_rms=NOISE_RMS)  # fmt: skip
    configs = srs_configs(cfg.u_b)
    rx = SrsReceiver([UeSrs(u, c) for u, c in configs], SAMPLE_RATE, N_RB_GRID)
    ms = rx.process([scene.samples[0]], 0.0)
    m_peak = peak_metric(scene.samples[0], configs[0][1])
    if not ms:
        return Trial(False, (), float("nan"), m_peak)
    first = min(m.sample_index for m in ms)
    occ = [m for m in ms if m.sample_index == first]
    labels = truth_labels(occ, scene.arrivals, drawn.owner, {u: c.n_cs for u, c in configs})
    return Trial(True, tuple((m.ue_id, t) for m, t in zip(occ, labels)), float(occ[0].metric), m_peak)


@dataclass(frozen=True)
class Chunk:
    """A campaign task: trials [first, first + count) of point ``index`` of a configuration."""

    cfg: LinkConfig
    point: dict[str, float]
    index: int
    first: int
    count: int

    @property
    def key(self) -> str:
        text = json.dumps({"cfg": asdict(self.cfg), "point": self.point, "index": self.index, "first": self.first,
                           "count": self.count}, sort_keys=True)  # fmt: skip
        return hashlib.sha256(text.encode()).hexdigest()[:20]


def run_chunk(chunk: Chunk) -> list[dict[str, Any]]:
    """The chunk's trials as ``Trial.to_dict()`` rows, in trial order (the campaign engine's task function)."""
    return [run_trial(chunk.cfg, chunk.point, chunk.index, t).to_dict()
            for t in range(chunk.first, chunk.first + chunk.count)]


def chunks_of(cfg: LinkConfig, points: list[dict[str, float]], trials: int, chunk: int) -> list[Chunk]:
    """Split ``trials`` per point into chunks of ``chunk`` trials (the last may be shorter)."""
    if trials < 1 or chunk < 1:
        raise ValueError(f"trials = {trials}, chunk = {chunk}: both must be >= 1")
    return [Chunk(cfg, p, i, a, min(chunk, trials - a)) for i, p in enumerate(points) for a in range(0, trials, chunk)]

"""`SrsReceiver`: rx() buffers in, per-UE per-antenna per-occasion `Measurement`s out (paper §IV-A to §IV-D).

Per antenna and per subband (a *lane*) the receiver is either *acquiring* — the streaming metric M[n] on the
band-filtered subband (:mod:`.channelise`, :mod:`.sync`) until a peak passes M_th, the BIC supports the
identification of that occasion and the next occasion confirms it — or *tracking* — only the predicted SRS
windows are examined (:mod:`.track`): the subband's bins of the N-point DFT over the window centred in the CP give
the band-limited halves, hence the subband metric (SNR) and the phase of P (the frequency offset, removed before
identification); the half-symbol window then gives c[m] and Matching Pursuit identifies the UEs
(:mod:`.identify`). The windows of all lanes are processed in batches.

Stream continuity: consecutive ``process`` calls whose ``capture_time`` continues the previous buffer (within
half a sample) form one stream and an SRS straddling two buffers is still found; any jump is a gap after which
every track re-acquires.

Logging hooks: ``receiver.events`` collects :class:`SyncEvent` records (``acquired``, ``rejected``, ``lost``,
``gap``) — drain them with :meth:`SrsReceiver.pop_events` — and ``on_event`` (constructor argument) is called with
each one as it happens; ``receiver.stats`` counts buffers, samples, occasions, detections, rejections,
acquisitions, losses, gaps and measurements.
"""

from __future__ import annotations

import math
import operator
from collections import deque
from collections.abc import Callable, Sequence
from dataclasses import dataclass, field, replace
from itertools import repeat
from typing import NamedTuple

import numpy as np
import scipy.fft

from onboard.nr import SrsConfig, fft_size_for, samples_per_slot

from . import _kernels as _k
from .channelise import BandFilter, Subband, band_mask, build_subbands
from .identify import _ATOM_GRID, _atom_spectra, _atoms
from .sync import find_first
from .track import Tracker

_ORDER = operator.attrgetter("sample_index", "antenna", "subband", "ue_id")


@dataclass(frozen=True)
class UeSrs:
    """A UE the mission listens for: its id and its SRS resource."""

    ue_id: str
    srs: SrsConfig


class Measurement(NamedTuple):
    """One UE seen on one antenna at one SRS occasion (an immutable named tuple: ~24 000 a second are made from a
    continuous stream, and a tuple is built in C; change a field with ``m._replace(...)``).

    Attributes
    ----------
    capture_time : float
        Vehicle time (s) of the SRS occasion: the buffer's capture time + sample_index / sample_rate.
    sample_index : int
        Window start (the tracked reference arrival of the SRS symbol's useful part) relative to the first sample
        of the buffer of this ``process`` call; negative if the SRS began in the previous buffer.
    antenna, subband : int
        Antenna (buffer) index and subband number (ascending frequency).
    ue_id : str
    eta : int
        Estimated cyclic shift η̂ (equals the UE's n_cs when identified correctly).
    gamma_db : float
        γ̂ = 20 log10 |â| of the UE's strongest component; |â|² is its received SRS mean power in sample units²
        (12-bit counts²), so γ̂ is comparable across occasions and antennas (paper §IV-B, §IV-D).
    epsilon : float
        ε̂ in samples: arrival of that component relative to ``sample_index`` (positive = later).
    snr_db : float
        Subband SNR estimate √M/(1−√M) at this occasion (paper §IV-A), in dB; shared by the subband's UEs.
    metric : float
        M[n0] = |P|²/R² of the subband at this occasion's window (paper §IV-A, eq. M), the synchronisation metric
        the SNR is derived from (in [0, 1]; NaN when built by hand without it).
    """

    capture_time: float
    sample_index: int
    antenna: int
    subband: int
    ue_id: str
    eta: int
    gamma_db: float
    epsilon: float
    snr_db: float
    metric: float = float("nan")


_tuple_new = tuple.__new__  # Measurement from the ten fields in order, called from C: map(_tuple_new, repeat(...))


@dataclass(frozen=True)
class SyncEvent:
    """A synchronisation event for the flight log.

    ``kind`` is ``acquired`` (coarse sync confirmed by identification), ``rejected`` (a metric peak the BIC did
    not support), ``lost`` (track lost after too many missed occasions) or ``gap`` (discontinuous capture time:
    all tracks reset; antenna and subband are −1). ``metric`` is the smoothed M at the peak (acquired/rejected).
    """

    kind: str
    capture_time: float
    antenna: int
    subband: int
    sample_index: int
    metric: float = float("nan")
    snr_db: float = float("nan")
    cfo_hz: float = float("nan")


@dataclass
class _Lane:
    """State of one (antenna, subband)."""

    tracker: Tracker
    acq_pos: int = 0  # absolute window position from which acquisition resumes
    cfo_hz: float = 0.0
    tentative: bool = False  # acquired, waiting for the next occasion to confirm
    resume: int = 0  # where acquisition resumes if the confirmation fails
    pending: list = field(default_factory=list)  # (absolute window, Measurement) of the acquisition occasion
    pending_event: SyncEvent | None = None


class _Ext:
    """The samples held for one ``process`` call: the kept history followed by the new buffers, without copying
    the buffers (absolute sample indices from ``start`` to ``end``)."""

    def __init__(self, history: list[np.ndarray], buffers: list[np.ndarray], start: int) -> None:
        self.hist, self.bufs, self.start = history, buffers, start
        self.h = len(history[0])
        self.end = start + self.h + len(buffers[0])
        self._views: dict[tuple[int, int], np.ndarray] = {}

    def tail(self, a: int, first: int) -> np.ndarray:
        """Contiguous samples of antenna ``a`` from absolute index ``first`` to the end."""
        p = first - self.start
        if p >= self.h:
            return self.bufs[a][p - self.h :]
        return np.concatenate((self.hist[a][p:], self.bufs[a]))

    def span(self, a: int, first: int, stop: int) -> np.ndarray:
        """Samples [first, stop) of antenna ``a`` (a view unless they straddle history and buffer)."""
        p, q = first - self.start, stop - self.start
        if p >= self.h:
            return self.bufs[a][p - self.h : q - self.h]
        if q <= self.h:
            return self.hist[a][p:q]
        return np.concatenate((self.hist[a][p:], self.bufs[a][: q - self.h]))

    def gather(self, ant: np.ndarray, first: np.ndarray, width: int, rot: np.ndarray, key: np.ndarray
               ) -> np.ndarray:  # fmt: skip
        """(B, width) windows: row r holds antenna ant[r] from absolute index first[r], times rot[key[r]] (the
        per-group rotation (G, width) removing a prior frequency offset)."""
        out = np.empty((len(first), width), dtype=complex)
        for a in range(len(self.bufs)):
            _k.gather_rows(out, ant, a, first, self.start, self.bufs[a], self.hist[a], rot, key)
        return out


@dataclass
class _Batch:
    """Per-row results of :meth:`SrsReceiver._process_windows`."""

    count: np.ndarray  # components the BIC supports (0: rejected)
    eps_ref: np.ndarray  # ε̂ of the strongest component (fine-sync reference)
    cfo: np.ndarray  # Hz
    snr_db: np.ndarray
    metric: np.ndarray
    best: np.ndarray  # (B, U): strongest component index per assigned shift, −1 if none
    gamma: np.ndarray  # (B, I) dB
    eps: np.ndarray  # (B, I) samples

    def take(self, rows: np.ndarray) -> _Batch:
        """The batch of the given rows."""
        return _Batch(**{k: v[rows] for k, v in vars(self).items()})

    @staticmethod
    def concat(batches: Sequence[_Batch]) -> _Batch:
        """Rows of the batches one after the other."""
        return _Batch(**{k: np.concatenate([vars(b)[k] for b in batches]) for k in vars(batches[0])})


class SrsReceiver:
    """The onboard SRS chain: channelise → sync → identify → track.

    Parameters
    ----------
    ues : sequence of UeSrs
        The mission's UEs and their SRS configurations (K_TC = 2, no hopping; see
        :func:`~onboard.dsp.channelise.build_subbands` for what is accepted).
    sample_rate : float
        Samples per second of the buffers (3.84 MS/s: 128-point FFT at 30 kHz).
    n_rb_grid : int
        Grid width in RBs, centred on the LO: subcarrier k at (k − 6·n_rb_grid)·Δf.
    m_th : float
        Detection threshold M_th on the smoothed metric (paper: 0.6).
    delta : float
        Derivative margin δ of the detection rule.
    beta, beta_rate : float
        Fine-synchronisation gains (:class:`~onboard.dsp.track.Tracker`).
    max_misses : int
        Missed occasions before a track is lost.
    max_components : int | None
        Matching Pursuit components per window (default U_b + 1 for the largest subband).
    oversample : int
        Dictionary oversampling of the L-point DFT before the parabolic peak fit (1 suffices for M = 24: the fit
        alone is within ~0.03 samples rms of the truth at 20 dB).
    numtaps : int | None
        Length of the acquisition band filter (default ≈ 0.38·N, odd).
    on_event : callable | None
        Called with each :class:`SyncEvent`.
    component_snr_db : float | None
        Beyond the paper: components whose post-de-spreading SNR (:func:`~onboard.dsp.identify.component_snr_db`)
        is below this (dB) are not reported as a UE's measurement; None (default) reports every one the BIC keeps.
    """

    YOUNG_TRACK = 32
    """Occasions after acquisition during which a track has not learnt its drift yet: of the occasions predicted
    and processed together, only those are kept whose window is within YOUNG_TOLERANCE samples of the one the
    filter, updated occasion by occasion, would have chosen; the rest is examined again from the corrected track."""
    YOUNG_TOLERANCE = 1
    ACQ_CHUNK_SLOTS = 16
    """Most slots of samples filtered and searched at a time during acquisition: a search starts with one SRS
    period and one symbol (where the first complete occasion of a capture lies) and doubles the chunk while it
    finds nothing."""
    MAX_BATCH = 40
    """Most occasions of one track predicted ahead and processed together before its filter is updated."""

    def __init__(
        self,
        ues: Sequence[UeSrs],
        sample_rate: float,
        n_rb_grid: int,
        m_th: float = 0.6,
        delta: float = 1e-3,
        beta: float = 0.5,
        beta_rate: float = 0.05,
        max_misses: int = 8,
        max_components: int | None = None,
        oversample: int = 1,
        numtaps: int | None = None,
        on_event: Callable[[SyncEvent], None] | None = None,
        component_snr_db: float | None = None,
    ) -> None:
        if not 0.0 < m_th < 1.0:
            raise ValueError(f"m_th = {m_th}: the threshold M_th must be in (0, 1) (paper §IV-A)")
        if delta < 0:
            raise ValueError(f"delta = {delta}: δ must be >= 0 (paper §IV-A)")
        if oversample < 1:
            raise ValueError(f"oversample = {oversample}: must be >= 1")
        ues = list(ues)
        self.ues = ues
        self.sample_rate = float(sample_rate)
        self.n_rb_grid = int(n_rb_grid)
        self.m_th = float(m_th)
        self.delta = float(delta)
        self.oversample = int(oversample)
        self.component_snr_db = None if component_snr_db is None else float(component_snr_db)
        self.mu = ues[0].srs.mu if ues else 1
        self.subbands: list[Subband] = build_subbands([(u.ue_id, u.srs) for u in ues], sample_rate, n_rb_grid)
        self.fft_size = fft_size_for(sample_rate, self.mu)
        if 12 * self.n_rb_grid >= self.fft_size:
            raise ValueError(f"n_rb_grid = {n_rb_grid} does not fit the {self.fft_size}-point FFT")
        self.half = self.fft_size // 2  # L
        self.slot_samples = samples_per_slot(self.fft_size, self.mu)
        self._cp_half = self.subbands[0].cp // 2  # a window starts this far into the CP of its symbol
        if numtaps is None:
            numtaps = 2 * round(0.19 * self.fft_size) + 1
        self.filters = [BandFilter(sb, sample_rate, self.mu, numtaps) for sb in self.subbands]
        u_max = max(len(sb.shifts) for sb in self.subbands)
        self.max_components = int(max_components) if max_components is not None else u_max + 1
        self._beta, self._beta_rate, self._max_misses = beta, beta_rate, max_misses
        Tracker(period=1.0, beta=beta, beta_rate=beta_rate, max_misses=max_misses)  # validate the gains now
        self._shift_table = np.full((len(self.subbands), u_max), np.nan)
        self._slots = np.arange(u_max)
        self._ue_table = np.full((len(self.subbands), u_max), None, dtype=object)  # UE id of (subband, slot)
        self._eta_table = np.zeros((len(self.subbands), u_max), dtype=np.int64)
        for sb in self.subbands:
            self._shift_table[sb.index, : len(sb.shifts)] = sb.shifts
            self._eta_table[sb.index, : len(sb.shifts)] = sb.shifts
            self._ue_table[sb.index, : len(sb.shifts)] = sb.ue_ids
        self._ue_flat = self._ue_table.ravel()
        ranks = {u: i for i, u in enumerate(sorted(u.ue_id for u in ues))}
        self._ue_rank = np.array([[ranks.get(u, -1) for u in row] for row in self._ue_table], dtype=np.int64)
        n = np.arange(self.half)
        self._mix = np.stack([np.exp(-2j * np.pi * sb.k0_baseband * n / self.fft_size) for sb in self.subbands])
        self._band_mask = np.stack([band_mask(sb, self.fft_size) for sb in self.subbands])
        self._half_sign = np.array([(-1.0) ** (sb.k0_baseband % 2) for sb in self.subbands])
        self._despread = np.stack([np.conj(sb.base) * (np.sqrt(sb.m_sc) / self.half) for sb in self.subbands])
        self.on_event = on_event
        self.events: deque[SyncEvent] = deque(maxlen=100_000)
        self.stats: dict[str, int] = dict.fromkeys(
            ("buffers", "samples", "occasions", "detections", "rejections", "acquisitions", "losses", "gaps",
             "measurements"), 0)  # fmt: skip
        self._n_ant: int | None = None
        self._buf_start, self._buf_time = 0, 0.0  # stream index and vehicle time of the current buffer
        self._unsorted = False  # measurements of this process() call appended out of order
        self._next_time: float | None = None
        self._reset_stream(0.0)
        self._warm_up()

    # ------------------------------------------------------------------ public
    def pop_events(self) -> list[SyncEvent]:
        """Return and clear the collected sync events."""
        out = list(self.events)
        self.events.clear()
        return out

    def locked(self, antenna: int, subband: int) -> bool:
        """Whether (antenna, subband) is currently tracking."""
        return self._lanes[antenna][subband].tracker.locked if self._lanes else False

    def cfo_hz(self, antenna: int, subband: int) -> float:
        """Last frequency-offset estimate (Hz) of (antenna, subband)."""
        return self._lanes[antenna][subband].cfo_hz

    def process(self, buffers: list[np.ndarray], capture_time: float) -> list[Measurement]:
        """Feed one rx() result: one complex array per antenna, all of equal length (a bare 1-D array, as rx()
        returns with one channel enabled, is one antenna; a 2-D array is one row per antenna); ``capture_time`` is
        the vehicle time (s) of their first sample. Returns the measurements of every SRS occasion completed."""
        if isinstance(buffers, np.ndarray):  # rx() with one channel enabled returns a bare array
            buffers = [buffers] if buffers.ndim == 1 else list(buffers)
        if not isinstance(buffers, (list, tuple)) or not buffers:
            raise ValueError("buffers must be a non-empty list of per-antenna complex arrays")
        arrays = [np.asarray(b, dtype=complex) for b in buffers]
        n = len(arrays[0])
        if any(a.ndim != 1 or len(a) != n for a in arrays):
            raise ValueError(f"all buffers must be 1-D of equal length, got shapes {[a.shape for a in arrays]}")
        if self._n_ant is None:
            self._n_ant = len(arrays)
        elif len(arrays) != self._n_ant:
            raise ValueError(f"got {len(arrays)} antennas, the stream started with {self._n_ant}")
        self.stats["buffers"] += 1
        self.stats["samples"] += n
        capture_time = float(capture_time)
        if self._next_time is None or abs(capture_time - self._next_time) > 0.5 / self.sample_rate:
            if self._next_time is not None:
                self._emit(SyncEvent("gap", capture_time, -1, -1, 0))
                self.stats["gaps"] += 1
            self._reset_stream(capture_time)
        buf_start = self._stream_pos
        self._buf_start, self._buf_time = buf_start, capture_time
        ext_start = buf_start - len(self._history[0])
        ext = _Ext(self._history, arrays, ext_start)
        self._unsorted = False
        out = self._run(ext, ext_start)
        self._stream_pos = buf_start + n
        self._next_time = capture_time + n / self.sample_rate
        self._trim_history(ext, ext_start)
        self.stats["measurements"] += len(out)
        if self._unsorted:  # else one batch's measurements, already in this order
            out.sort(key=_ORDER)
        return out

    # ------------------------------------------------------------------ internals
    def _warm_up(self) -> None:
        """Run the compiled window batch once on a silent window, so that numba loads its cache (or, in a fresh
        checkout, compiles the kernels: ~8 s) when the receiver is made rather than at the first buffer of a
        stream that must keep up in real time."""
        one, zero = np.ones(1, dtype=np.int64), np.zeros(1, dtype=np.int64)
        ext = _Ext([np.zeros(0, dtype=complex)], [np.zeros(4 * self.fft_size, dtype=complex)], 0)
        win = one * self.fft_size
        res = self._process_windows(ext, 0, zero, zero, win, prior=np.zeros(1), group=zero)
        saved = self._n_ant, self._buf_start, self._buf_time, self._unsorted
        self._n_ant, self._buf_start, self._buf_time = 1, 0, 0.0
        try:
            self._measurements_rows(zero, zero, win, zero, res, [])
        finally:
            self._n_ant, self._buf_start, self._buf_time, self._unsorted = saved

    def _reset_stream(self, capture_time: float) -> None:
        self._stream_pos = 0
        n_ant = self._n_ant or 0
        self._history = [np.zeros(0, dtype=complex) for _ in range(max(n_ant, 1))]
        self._lanes = [
            [
                _Lane(Tracker(period=sb.periodicity * self.slot_samples, beta=self._beta, beta_rate=self._beta_rate,
                              max_misses=self._max_misses))  # fmt: skip
                for sb in self.subbands
            ]
            for _ in range(n_ant)
        ]

    def _emit(self, event: SyncEvent) -> None:
        self.events.append(event)
        if self.on_event is not None:
            self.on_event(event)

    def _time_of(self, index: int) -> float:
        return self._buf_time + (index - self._buf_start) / self.sample_rate

    def _segment_bounds(self, window: int) -> tuple[int, int]:
        """Absolute [lo, hi) samples needed to process the occasion whose reference window starts at ``window``."""
        lo = window - self._cp_half
        return lo, lo + 2 * self.half

    def _run(self, ext: _Ext, ext_start: int) -> list[Measurement]:
        ext_end, cp_half = ext.end, self._cp_half
        out: list[Measurement] = []
        for _round in range(4096):  # bounded: each round finishes, changes a lane's mode or advances a young track
            # acquisition on every lane that is not tracking: search each, then identify the detections together
            searching = [(a, sb) for a in range(self._n_ant) for sb in self.subbands
                         if not self._lanes[a][sb.index].tracker.locked]  # fmt: skip
            while searching:
                found = []
                for a, sb in searching:
                    window = self._search(a, sb, self._lanes[a][sb.index], ext, ext_start)
                    if window is not None:
                        found.append((a, sb, *window))
                searching = self._acquire(found, ext, ext_start) if found else []
            # tracking: every predicted window that fits, all lanes in one batch
            lanes, wins = [], []
            capped = False
            for a in range(self._n_ant):
                for sb in self.subbands:
                    tr = self._lanes[a][sb.index].tracker
                    lane = self._lanes[a][sb.index]
                    while tr.locked and round(tr.position) - cp_half < ext_start:  # _segment_bounds(window)[0]
                        if lane.tentative:
                            self._confirm(lane, a, sb.index, False, out)
                        else:
                            self._miss(a, sb.index, tr.window())  # samples no longer held: count as missed
                    if not tr.locked:
                        continue
                    step = tr.period + tr.rate
                    last_lo = ext_end - 2 * self.half + cp_half  # latest window whose samples are all held
                    count = math.floor((last_lo - tr.position + 0.5) / step) + 1
                    if count <= 0:
                        continue
                    w = np.rint(tr.position + step * np.arange(count)).astype(np.int64)
                    w = w[w - cp_half + 2 * self.half <= ext_end]
                    # extrapolate a track only so far before correcting it; a tentative one waits for its
                    # confirmation; a young one (no drift learnt yet) keeps only the occasions whose extrapolated
                    # window is the one its filter, updated occasion by occasion, would have chosen
                    most = 1 if lane.tentative else self.MAX_BATCH
                    if w.size > most:
                        w, capped = w[:most], True
                    if w.size:
                        young = not lane.tentative and tr.occasions < self.YOUNG_TRACK
                        lanes.append((a, sb.index, w.size, young))
                        wins.append(w)
            if not wins:
                return out
            win = np.concatenate(wins)
            sizes = [n for _, _, n, _ in lanes]
            ant = np.repeat(np.array([a for a, _, _, _ in lanes], dtype=np.int64), sizes)
            sbi = np.repeat(np.array([b for _, b, _, _ in lanes], dtype=np.int64), sizes)
            res = self._process_windows(ext, ext_start, ant, sbi, win)
            accepted_rows = res.count > 0
            accepted_all = accepted_rows.tolist()
            arrivals_all = np.where(accepted_rows, win + res.eps_ref, np.nan).tolist()
            emit = np.zeros(len(win), dtype=bool)  # rows whose measurements are released
            lost_any = False
            first = 0
            for a, b, n, young in lanes:
                lane = self._lanes[a][b]
                start, first = first, first + n
                if lane.tentative and not self._confirm(lane, a, b, accepted_all[start], out):
                    lost_any = True  # a false lock: acquisition resumes after the rejected detection
                    continue
                windows = win[start:first].tolist() if young else None
                used = lane.tracker.run(arrivals_all[start:first], windows, self.YOUNG_TOLERANCE)
                if used < n and lane.tracker.locked:
                    capped = True  # a young track's window moved: the rest is examined again from there
                self.stats["occasions"] += used
                detected = sum(accepted_all[start : start + used])
                self.stats["detections"] += detected
                if not lane.tracker.locked:
                    w_lost = int(win[start + used - 1])
                    self.stats["losses"] += 1
                    self._emit(SyncEvent("lost", self._time_of(w_lost), a, b, w_lost - self._buf_start))
                    lane.acq_pos = w_lost + self.half
                    lost_any = True
                if detected:
                    lane.cfo_hz = float(res.cfo[start])
                emit[start : start + used] = accepted_rows[start : start + used]
            self._measurements_rows(ant, sbi, win, np.flatnonzero(emit), res, out)
            if not lost_any and not capped:
                return out
        return out

    def _confirm(self, lane: _Lane, a: int, b: int, accepted: bool, out: list) -> bool:
        """Settle a tentative acquisition on its next occasion: release its measurements and the 'acquired' event,
        or drop it as a false lock (a 'rejected' event) and resume the search after it."""
        lane.tentative = False
        event, pending = lane.pending_event, lane.pending
        lane.pending, lane.pending_event = [], None
        if accepted:
            self.stats["acquisitions"] += 1
            if event is not None:
                self._emit(replace(event, sample_index=int(lane.resume - self.half - self._buf_start)))
            self._unsorted = True  # one occasion's UEs, in the order of their shifts
            out.extend(m._replace(sample_index=int(w - self._buf_start)) for w, m in pending)
            return True
        lane.tracker.locked = False
        lane.acq_pos = lane.resume
        self.stats["rejections"] += 1
        if event is not None:
            self._emit(replace(event, kind="rejected", sample_index=int(lane.resume - self.half - self._buf_start)))
        return False

    def _miss(self, a: int, b: int, w: int) -> bool:
        """An occasion of a tracked lane without accepted detection; False if the track is now lost."""
        lane = self._lanes[a][b]
        self.stats["occasions"] += 1
        if lane.tracker.update(None):
            return True
        self.stats["losses"] += 1
        self._emit(SyncEvent("lost", self._time_of(w), a, b, w - self._buf_start))
        lane.acq_pos = w + self.half
        return False

    def _search(self, a: int, sb: Subband, lane: _Lane, ext: _Ext, ext_start: int) -> tuple[int, float] | None:
        """Search lane (a, sb) from its resume position for the next metric peak whose occasion is held entirely;
        returns (window start, smoothed metric) or None (resume position kept for the next call)."""
        filt = self.filters[sb.index]
        most = self.ACQ_CHUNK_SLOTS * self.slot_samples
        # one period and one symbol: a capture's first complete occasion, also when the capture began inside an SRS
        chunk = min(sb.periodicity, self.ACQ_CHUNK_SLOTS) * self.slot_samples + self.fft_size + 2 * sb.cp
        while True:  # search chunk by chunk: the cost follows the samples up to the detection
            lo = max(lane.acq_pos - filt.delay, ext_start)  # raw sample feeding the first window position
            hi = min(ext.end, lo + chunk + filt.numtaps + 2 * self.half + 4 * sb.cp)
            z = filt.apply(ext.span(a, lo, hi))  # z[i] ↔ raw lo + i + delay
            if len(z) == 0:
                return None
            base = lo + filt.delay
            det, nxt = find_first(z, self.half, sb.cp, self.m_th, self.delta, start=max(lane.acq_pos - base, 0))
            progress = base + nxt > lane.acq_pos
            lane.acq_pos = max(lane.acq_pos, base + nxt)
            if det is not None:
                break
            if hi >= ext.end:
                return None
            # a longer chunk next (always when a peak at the chunk's end waits for its refinement window)
            chunk = 2 * chunk if not progress else min(2 * chunk, most)
        window = int(base + det.index + (sb.cp + 1) // 2)  # plateau centre + CP/2 → useful-part start
        lo_w, hi_w = self._segment_bounds(window)
        if hi_w > ext.end or lo_w < ext_start:  # not all samples yet: resume at this peak next time
            lane.acq_pos = base + det.index - sb.cp
            return None
        return window, det.metric

    def _acquire(self, found: list, ext: _Ext, ext_start: int) -> list:
        """Identify the detections ``found`` = [(antenna, subband, window, metric)] of searching lanes, all in a
        few batches; start a (tentative) track on each one the BIC supports. Returns the lanes to search again
        (those whose detection was rejected)."""
        n = len(found)
        ant = np.array([f[0] for f in found], dtype=np.int64)
        sbi = np.array([f[1].index for f in found], dtype=np.int64)
        win = np.array([f[2] for f in found], dtype=np.int64)
        res = self._acquisition_cfo(ext, ext_start, ant, sbi, win)
        again_search = []
        refine = []
        for i, (a, sb, window, metric_) in enumerate(found):
            lane = self._lanes[a][sb.index]
            if res.count[i] == 0:
                self.stats["rejections"] += 1
                self._emit(SyncEvent("rejected", self._time_of(window), a, sb.index, window - self._buf_start,
                                     metric=metric_))  # fmt: skip
                lane.acq_pos = window + self.half
                again_search.append((a, sb))
                continue
            lane.cfo_hz = float(res.cfo[i])
            refined = int(round(window + float(res.eps_ref[i])))
            lo_r, hi_r = self._segment_bounds(refined)
            if refined != window and lo_r >= ext_start and hi_r <= ext.end:
                refine.append((i, refined))
        rows = np.arange(n)
        windows = win.copy()
        if refine:
            # fine sync on the strongest component, then identify this occasion again from there (§IV-C)
            idx = np.array([i for i, _ in refine], dtype=np.int64)
            ref = np.array([w for _, w in refine], dtype=np.int64)
            again = self._process_windows(ext, ext_start, ant[idx], sbi[idx], ref, prior=res.cfo[idx],
                                          group=np.arange(len(idx)))
            ok = again.count > 0
            rows[idx[ok]] = n + np.flatnonzero(ok)
            windows[idx[ok]] = ref[ok]
            res = _Batch.concat([res, again])
        for i, (a, sb, _, metric_) in enumerate(found):
            if res.count[i] == 0:
                continue
            lane = self._lanes[a][sb.index]
            r, window = int(rows[i]), int(windows[i])
            self.stats["detections"] += 1
            self.stats["occasions"] += 1
            lane.cfo_hz = float(res.cfo[r])
            lane.tracker.start(window + float(res.eps_ref[r]))
            # tentative until the next occasion confirms it (a noise peak that passed the BIC rarely passes twice)
            lane.tentative, lane.resume = True, window + self.half
            lane.pending_event = SyncEvent("acquired", self._time_of(window), a, sb.index, window - self._buf_start,
                                           metric=metric_, snr_db=float(res.snr_db[r]), cfo_hz=lane.cfo_hz)  # fmt: skip
            pending: list[Measurement] = []
            self._measurements_rows(ant[i : i + 1], sbi[i : i + 1], windows[i : i + 1], np.zeros(1, dtype=np.int64),
                                    res.take([r]), pending)  # fmt: skip
            lane.pending = [(window, m) for m in pending]
        return again_search

    def _acquisition_cfo(self, ext: _Ext, ext_start: int, ant: np.ndarray, sbi: np.ndarray, win: np.ndarray
                         ) -> _Batch:  # fmt: skip
        """Identify acquisition windows (one row per lane) without a prior offset. ∠P gives the offset only modulo
        fs/L (60 kHz at 3.84 MS/s); the whole multiples (a crystal tens of ppm off at 2.4 GHz) are found by trying
        the neighbouring ones and keeping the one whose de-spread channel has the strongest component (3 dB
        better than the best so far). The offset without prior comes from P alone; then all rows and hypotheses
        are identified in one batch."""
        n = len(win)
        rows = np.arange(n)
        zero = np.zeros(n)
        _, p, _ = self._band_windows(ext, ant, win, sbi, zero, rows)
        base = zero + self._residual(p, rows, n)  # the offset found with no prior
        span = self.sample_rate / self.half
        ks = (0, -1, 1, -2, 2)  # hypothesis 0 first: the window as found, without prior
        res = self._process_windows(
            ext, ext_start, np.tile(ant, len(ks)), np.tile(sbi, len(ks)), np.tile(win, len(ks)),
            prior=np.concatenate([zero] + [base + k * span for k in ks[1:]]), group=np.arange(n * len(ks)),
        )  # fmt: skip
        choice = rows.copy()
        best_gamma = np.where(res.count[:n] > 0, res.gamma[:n, 0], -np.inf)
        for j in range(1, len(ks)):  # in this order, as one lane at a time would try them
            t = j * n + rows
            better = (res.count[t] > 0) & (res.gamma[t, 0] > best_gamma + 3.0)
            choice = np.where(better, t, choice)
            best_gamma = np.where(better, res.gamma[t, 0], best_gamma)
        return res.take(choice)

    def _band_windows(self, ext: _Ext, ant: np.ndarray, win: np.ndarray, sbi: np.ndarray, prior: np.ndarray,
                      lane_key: np.ndarray) -> tuple[np.ndarray, np.ndarray, np.ndarray]:  # fmt: skip
        """The (B, 2L) CP-centred windows of rows (antenna, window start) with each group's ``prior`` offset (Hz)
        removed and channelised to their subband, and their P and R."""
        big_l = self.half
        # remove each lane's previous frequency-offset estimate first, so the subcarriers sit on their bins
        rot = _k.rotations(np.asarray(prior, dtype=float), 2 * big_l, self.sample_rate)
        seg = ext.gather(ant, win - self._cp_half, 2 * big_l, rot, lane_key)
        # channelise: keep the subband's 2M bins of the N-point DFT over the CP-centred window (exact separation
        # from the other subbands' subcarriers, which an L-point DFT of a half symbol would leak into ours)
        spec = scipy.fft.fft(seg, axis=1, overwrite_x=True)
        _k.mask_bins(spec, self._band_mask, sbi)
        seg = scipy.fft.ifft(spec, axis=1, overwrite_x=True)
        # P (with the comb's half-symbol sign: −1 for odd k0) and R over the two halves
        p = np.empty(len(seg), dtype=complex)
        r = np.empty(len(seg))
        _k.half_correlation_rows(seg, self._half_sign, sbi, p, r)
        return seg, p, r

    def _residual(self, p: np.ndarray, lane_key: np.ndarray, n_lanes: int) -> np.ndarray:
        """Residual offset (Hz) per group: the phase of its summed P over the batch."""
        return _k.lane_residual(p, lane_key, n_lanes, self.half, self.sample_rate)

    def _process_windows(
        self, ext: _Ext, ext_start: int, ant: np.ndarray, sbi: np.ndarray, win: np.ndarray,
        prior: np.ndarray | None = None, group: np.ndarray | None = None,
    ) -> _Batch:  # fmt: skip
        """Metric, CFO, de-spreading, Matching Pursuit and UE assignment for a batch of rows (antenna, subband,
        window start); rows of one group share a frequency-offset estimate (the phase of their summed P).

        By default a group is a lane, with the lane's running estimate as ``prior``; acquisition passes one group
        per row (``group``: the group of each row, 0 … G−1) and ``prior`` (G,) its own hypotheses in Hz. The
        per-row loops run compiled (:mod:`._kernels`), the FFTs batched in pocketfft."""
        big_l, h = self.half, self._cp_half
        m_sc = self.subbands[0].m_sc
        if group is None:
            lane_key = ant * len(self.subbands) + sbi
            n_lanes = self._n_ant * len(self.subbands)
            prior = np.array([lane.cfo_hz for lanes in self._lanes for lane in lanes])
            lane_sb = np.arange(n_lanes) % len(self.subbands)
        else:
            lane_key, n_lanes = group, len(prior)
            lane_sb = np.zeros(n_lanes, dtype=np.int64)
            lane_sb[group] = sbi
        seg, p, r = self._band_windows(ext, ant, win, sbi, prior, lane_key)
        residual = self._residual(p, lane_key, n_lanes)
        b = len(win)
        ident = np.empty((b, big_l), dtype=complex)
        metric, snr_db = np.empty(b), np.empty(b)
        # identification window [w, w + L): comb bins of the half-symbol DFT (mix k0 to DC, bins κ[m] = m)
        _k.ident_rows(seg, h, self._mix, lane_sb, residual, lane_key, self.sample_rate, p, r, ident, metric, snr_db)
        cfo = (prior + residual)[lane_key]
        x = scipy.fft.fft(ident, axis=1, overwrite_x=True)
        c, pad = _k.despread_rows(x, self._despread, sbi, big_l * self.oversample)  # de-spread c[m] (§IV-B)
        spec = scipy.fft.fft(pad, axis=1, overwrite_x=True)
        gate = np.nan if self.component_snr_db is None else self.component_snr_db
        # Matching Pursuit, BIC, and the strongest component of each UE (paper §IV-D) among those heard (above
        # the component SNR gate)
        count, eps, gamma, best = _k.identify_rows(
            c, spec, _atoms(m_sc), _atom_spectra(m_sc, big_l * self.oversample), self.max_components, _ATOM_GRID,
            self._shift_table, sbi, self.subbands[0].n_cs_max, big_l, gate)  # fmt: skip
        return _Batch(count=count, eps_ref=eps[:, 0], cfo=cfo, snr_db=snr_db, metric=metric, best=best,
                      gamma=gamma, eps=eps)  # fmt: skip

    def _measurements_rows(
        self, ant: np.ndarray, sbi: np.ndarray, win: np.ndarray, rows: np.ndarray, res: _Batch, out: list
    ) -> None:
        """Append a Measurement per identified UE for each of the batch's ``rows`` (accepted occasions): ``ant``,
        ``sbi`` and ``win`` give antenna, subband and window start of every row of ``res``."""
        if rows.size == 0:
            return
        cols = _k.select_measurements(rows, res.best, ant, sbi, win, res.gamma, res.eps, res.snr_db, res.metric,
                                      self._ue_rank, self._eta_table, self._buf_start, self._buf_time,
                                      self.sample_rate, self._n_ant, len(self.subbands))  # fmt: skip
        if cols[0].size == 0:
            return
        self._unsorted |= bool(out)
        t, rel, a, sb, flat, eta, gamma, eps, snr, metric = cols
        fields = zip(t.tolist(), rel.tolist(), a.tolist(), sb.tolist(), self._ue_flat[flat].tolist(), eta.tolist(),
                     gamma.tolist(), eps.tolist(), snr.tolist(), metric.tolist())  # fmt: skip
        out.extend(map(_tuple_new, repeat(Measurement), fields))

    def _trim_history(self, ext: _Ext, ext_start: int) -> None:
        """Keep the samples a pending window or the acquisition search still needs."""
        ext_end = ext.end
        keep_from = ext_end - (2 * self.half + self.subbands[0].cp + 4)
        for a in range(self._n_ant):
            for sb in self.subbands:
                lane = self._lanes[a][sb.index]
                if lane.tracker.locked:
                    lo, _ = self._segment_bounds(lane.tracker.window())
                    keep_from = min(keep_from, lo)
                    if lane.tentative:
                        keep_from = min(keep_from, lane.resume - self.filters[sb.index].delay)
                else:
                    keep_from = min(keep_from, lane.acq_pos - self.filters[sb.index].delay)
        keep_from = max(keep_from, ext_start, ext_end - 4 * self.slot_samples * 64)
        self._history = [ext.tail(a, keep_from).copy() for a in range(self._n_ant)]

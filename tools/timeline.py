"""The harness clock (design.md, Time): the UAV's truth history and pose, the lockstep timeline that moves the
world only when the onboard stack asks for its next buffer, and the real-time one paced to the wall clock
(rehearsal), with their lateness figures (``hil bench realtime``)."""

from __future__ import annotations

import bisect
import collections
import gc
import math
import sys
import threading
import time
from collections.abc import Callable
from dataclasses import dataclass
from typing import Any

import numpy as np

#: Child generators of the scenario seed, in spawn order. Append only.
from tools.frames import geodetic_to_enu
from tools.scenario import Scenario

TRUTH_RATE_HZ = 10.0  # truth history / world-log rate of the UAV between captures (sim time)
SWITCH_INTERVAL_S = 0.0005  # the interpreter's thread switch interval while a real-time clock runs


class SimulationOver(BaseException):  # noqa: N818 - a control-flow signal like KeyboardInterrupt, not an error
    """Raised from inside ``rx()`` when the scenario's time limit is reached.

    A ``BaseException`` so that the onboard stack's ``except Exception`` around its SDR port (lost buffers are
    survivable) does not swallow the end of the simulation.
    """


# ------------------------------------------------------------------------------------------------------------
# truth history and pose


_freezes = 0  # freeze_heap() calls not yet thawed
_freeze_lock = threading.Lock()


def freeze_heap() -> None:
    """Leave everything built so far out of the cyclic garbage collector's full passes (``gc.freeze``: each pass
    over the SITL, the scene, numba and scipy — ~10⁶ objects — stops every thread ~0.2 s and costs ~3 % of a
    lockstep mission's CPU). Nested calls (the run, then its real-time clock) freeze once; the last
    :func:`thaw_heap` unfreezes."""
    global _freezes
    with _freeze_lock:
        _freezes += 1
        if _freezes == 1:
            gc.collect()
            gc.freeze()


def thaw_heap() -> None:
    """Undo one :func:`freeze_heap`."""
    global _freezes
    with _freeze_lock:
        if _freezes == 0:
            return
        _freezes -= 1
        if _freezes == 0:
            gc.unfreeze()


@dataclass(frozen=True)
class TruthSample:
    """The UAV's true state at sim time ``t``: ENU position (m), ENU velocity (m/s), attitude (rad, NED
    aerospace convention), geodetic position and battery."""

    t: float
    enu: tuple[float, float, float]
    vel_enu: tuple[float, float, float]
    roll: float
    pitch: float
    yaw: float
    lat: float
    lon: float
    alt: float
    battery_voltage: float
    battery_remaining: float
    on_ground: bool


def truth_sample(scenario: Scenario, state: Any) -> TruthSample:
    """A :class:`TruthSample` from the vehicle's ``truth()`` (``sitl.vehicle.VehicleTruth``: t, lat, lon, alt_amsl,
    velocity_ned, roll, pitch, yaw, battery_voltage, battery_remaining, on_ground)."""
    lat, lon, alt = float(state.lat), float(state.lon), float(state.alt_amsl)
    enu = geodetic_to_enu(scenario, lat, lon, alt)
    vn, ve, vd = (float(v) for v in state.velocity_ned)
    return TruthSample(t=float(state.t), enu=enu, vel_enu=(ve, vn, -vd), roll=float(state.roll),
                       pitch=float(state.pitch), yaw=float(state.yaw), lat=lat, lon=lon, alt=alt,
                       battery_voltage=float(state.battery_voltage), battery_remaining=float(state.battery_remaining),
                       on_ground=bool(state.on_ground))


def _wrap(a: float) -> float:
    return (a + math.pi) % (2 * math.pi) - math.pi


def interpolate(history: list[TruthSample], times: list[float], t: float) -> tuple[np.ndarray, np.ndarray,
                                                                                 tuple[float, float, float]]:
    """Position, velocity (ENU) and (roll, pitch, yaw) at ``t``, linear between the two samples around it
    (angles along the short way), held outside the history."""
    if not history:
        raise ValueError("no truth recorded yet")
    i = bisect.bisect_right(times, t)
    if i <= 0:
        s = history[0]
        return np.array(s.enu), np.array(s.vel_enu), (s.roll, s.pitch, s.yaw)
    if i >= len(history):
        s = history[-1]
        return np.array(s.enu), np.array(s.vel_enu), (s.roll, s.pitch, s.yaw)
    a, b = history[i - 1], history[i]
    f = 0.0 if b.t == a.t else (t - a.t) / (b.t - a.t)
    pos = np.array(a.enu) + f * (np.array(b.enu) - np.array(a.enu))
    vel = np.array(a.vel_enu) + f * (np.array(b.vel_enu) - np.array(a.vel_enu))
    att = tuple(_wrap(x + f * _wrap(y - x)) for x, y in ((a.roll, b.roll), (a.pitch, b.pitch), (a.yaw, b.yaw)))
    return pos, vel, att  # type: ignore[return-value]


# ------------------------------------------------------------------------------------------------------------
# the lockstep clock


@dataclass(frozen=True)
class Capture:
    """One capture the virtual Pluto took: index, window start (s), duration (s), buffers skipped before it."""

    index: int
    t_start: float
    duration_s: float
    lost_before: int


class LockstepTimeline:
    """The harness clock in lockstep: the world moves only when the onboard stack asks for its next buffer.

    Parameters
    ----------
    scenario : the run's scenario (origin for NED → ENU, capture interval, time limit, buffer-loss fault)
    vehicle : object with ``advance_to(t)`` (apply received MAVLink, step to ``t``, send telemetry) and
        ``truth()`` (``FlightState``-like); ``sitl.vehicle.SitlVehicle``
    rng : generator for the buffer-loss fault (the ``faults`` stream)
    on_truth : called with each :class:`TruthSample` recorded (world log)
    on_capture : called with each :class:`Capture` once the world stands at its end (world log, progress)
    faults : ``tools.fault_scheduler.FaultScheduler`` or None: its ``due(t)`` is applied before every step and
        a step stops at its ``next_time()``, so a fault starts and ends at its exact sim time

    Captures start every ``radio.capture_interval_s`` (never sooner than the previous one ended: 0 means
    continuous). With ``faults.sdr_buffer_loss`` = p, each capture is lost with probability p: the world moves on
    by one more interval and the onboard stack sees the gap, as when the Pluto's USB link drops a buffer.
    """

    def __init__(self, scenario: Scenario, vehicle: Any, rng: np.random.Generator | None = None,
                 on_truth: Callable[[TruthSample], None] | None = None,
                 on_capture: Callable[[Capture], None] | None = None, truth_rate_hz: float = TRUTH_RATE_HZ,
                 faults: Any = None):
        self.scenario = scenario
        self.faults = faults
        self.vehicle = vehicle
        self.rng = rng if rng is not None else np.random.default_rng(0)
        self.on_truth = on_truth
        self.on_capture = on_capture
        self.interval = scenario.radio.capture_interval_s
        self.loss = scenario.faults.sdr_buffer_loss
        self.truth_dt = 1.0 / truth_rate_hz
        self.history: list[TruthSample] = []
        self.times: list[float] = []
        self.captures: list[Capture] = []
        self._next_start = 0.0
        self._last_end = 0.0
        self.t = 0.0
        self.over: str | None = None  # why the simulation ended (time limit), once it has
        self._record()

    def _record(self) -> None:
        s = truth_sample(self.scenario, self.vehicle.truth())
        if self.times and s.t <= self.times[-1]:
            self.history[-1], self.times[-1] = s, s.t
        else:
            self.history.append(s)
            self.times.append(s.t)
        if self.on_truth is not None:
            self.on_truth(s)

    def advance_to(self, t: float, record_end: bool = True) -> None:
        """Step the world to sim time ``t``, recording the truth every ``1/truth_rate_hz`` s and (``record_end``)
        at ``t``."""
        if t > self.scenario.time_limit_s:
            self.over = (f"sim time {t:.1f} s passed the scenario's time_limit_s {self.scenario.time_limit_s:g} s "
                         "before the mission ended")
            raise SimulationOver(self.over)
        faults = self.faults
        while self.t < t - 1e-9:
            k = math.floor(self.t / self.truth_dt + 1e-9) + 1
            step = min(t, k * self.truth_dt)
            cut = False
            if faults is not None:  # faults due now are applied before the world moves; a step ends at the next
                faults.due(self.t)
                nxt = faults.next_time()
                if self.t < nxt < step:
                    step, cut = nxt, True
            self.vehicle.advance_to(step)
            self.t = step
            if not cut and (record_end or step == k * self.truth_dt):
                self._record()
        if faults is not None:
            faults.due(self.t)

    def next_capture(self, duration_s: float, lost: int = 0) -> float:
        """Advance the world over the next capture window and return its start (s); ``lost`` captures are skipped
        first (the virtual Pluto's overflow burst, ``sdr_overflow``), as the random ``sdr_buffer_loss`` does."""
        start = max(self._next_start, self._last_end) + lost * max(self.interval, duration_s)
        while self.loss > 0 and self.rng.random() < self.loss:
            lost += 1
            start += max(self.interval, duration_s)
        self.advance_to(start)
        self.advance_to(start + duration_s)
        return self._booked(start, duration_s, lost)

    def _booked(self, start: float, duration_s: float, lost: int) -> float:
        """The capture [start, start + duration) has been flown: book it, tell ``on_capture``, return its start."""
        self._last_end = start + duration_s
        self._next_start = start + max(self.interval, duration_s)
        cap = Capture(len(self.captures), start, duration_s, lost)
        self.captures.append(cap)
        if self.on_capture is not None:
            self.on_capture(cap)
        return start

    def pose(self, t: float):
        """The UAV's pose at ``t`` as ``rf_emulator.scene.UavPose`` (ENU about the origin)."""
        from rf_emulator.pose import UavPose

        pos, vel, (roll, pitch, yaw) = interpolate(self.history, self.times, t)
        return UavPose(position_enu=pos, velocity_enu=vel, roll=roll, pitch=pitch, yaw=yaw)


class Lateness:
    """Lateness against the wall clock (s): how long after its due wall time a piece of sim time was reached.

    Bounded: keeps the last ``maxlen`` samples (enough for 120 s of 400 Hz steps) and the running maximum.
    """

    def __init__(self, maxlen: int = 1 << 16):
        self.samples: collections.deque = collections.deque(maxlen=maxlen)
        self.max = 0.0
        self.n = 0

    def add(self, late_s: float) -> None:
        self.samples.append(late_s)
        self.n += 1
        if late_s > self.max:
            self.max = late_s

    def stats_ms(self) -> dict:
        """{n, p50, p99, max} in milliseconds (None when empty)."""
        if not self.samples:
            return {"n": 0, "p50": None, "p99": None, "max": None}
        a = np.asarray(self.samples) * 1e3
        return {"n": self.n, "p50": round(float(np.percentile(a, 50)), 3),
                "p99": round(float(np.percentile(a, 99)), 3), "max": round(self.max * 1e3, 3)}


class RealtimeTimeline(LockstepTimeline):
    """The harness clock paced to the wall clock (rehearsal): sim time = ``speedup`` × wall time since start.

    A background thread steps the vehicle continuously (whether or not the onboard stack reads the radio), so
    telemetry and the autopilot run as on the real UAV: it wakes at the wall time each autopilot step
    (``step_s``, the SITL's 400 Hz) is due and steps the world to the sim time of that moment. ``next_capture``
    starts the capture now — but not before ``capture_interval_s`` after the previous start (the modelled USB
    gap) nor before the previous capture ended — waits (on a condition the clock thread signals, not by polling)
    until the world has reached its end and returns its start; samples between captures are lost.

    ``step_lateness`` records, per wake-up, how late the earliest autopilot step of that batch was reached
    against its due wall time; ``capture_lateness`` how late each capture was handed over against the wall time
    of its end (``hil bench realtime``).
    """

    def __init__(self, scenario: Scenario, vehicle: Any, rng: np.random.Generator | None = None,
                 speedup: float = 1.0, step_s: float = 1.0 / 400.0, start: bool = True, **kw):
        if not speedup > 0:
            raise ValueError(f"speedup must be > 0, got {speedup}")
        self.speedup = float(speedup)
        self.step_s = float(step_s)
        self._lock = threading.RLock()
        self._reached = threading.Condition()
        self._stop = threading.Event()
        self.step_lateness = Lateness()
        self.capture_lateness = Lateness()
        super().__init__(scenario, vehicle, rng, **kw)
        # the clock thread shares the interpreter with onboard's DSP in-process: a thread waiting for the GIL gets
        # it only after the switch interval (5 ms by default), which would be the clock's lateness floor
        self._switch_interval = sys.getswitchinterval()
        self._wall0 = time.monotonic()
        self._thread = threading.Thread(target=self._run, name="hil-realtime-clock", daemon=True)
        if start:
            self.start()

    def start(self) -> None:
        """Start the clock: sim time 0 is now (``start=False`` at construction leaves it to the caller, who
        may first warm up what the first capture needs)."""
        if self._thread.is_alive():
            return
        # what was built so far (the SITL, the scene, numba, scipy: ~10⁶ objects) is left out of the cyclic
        # garbage collector's full passes, each of which would stop every thread ~0.2 s; unfrozen at stop()
        freeze_heap()
        self._frozen = True
        sys.setswitchinterval(min(self._switch_interval, SWITCH_INTERVAL_S))
        self._wall0 = time.monotonic()
        self._thread.start()

    def sim_now(self) -> float:
        return (time.monotonic() - self._wall0) * self.speedup

    def due_wall(self, t: float) -> float:
        """The wall time (time.monotonic) at which sim time ``t`` is due."""
        return self._wall0 + t / self.speedup

    def _run(self) -> None:
        try:
            while not self._stop.is_set():
                target = self.sim_now()
                first_step = self.t + self.step_s
                if target >= first_step - 1e-9:
                    with self._lock:  # truth at its 10 Hz only: captures record their own end (next_capture)
                        LockstepTimeline.advance_to(self, target, record_end=False)
                    self.step_lateness.add(time.monotonic() - self.due_wall(first_step))
                    with self._reached:
                        self._reached.notify_all()
                self._stop.wait(max(0.0, self.due_wall(self.t + self.step_s) - time.monotonic()))
        except SimulationOver:
            pass
        finally:
            with self._reached:
                self._reached.notify_all()

    def advance_to(self, t: float) -> None:
        """Wait (wall clock) until the world has reached sim time ``t``."""
        with self._reached:
            while self.t < t - 1e-9:
                if self.over is not None:
                    raise SimulationOver(self.over)
                if not self._thread.is_alive():
                    raise SimulationOver(self.over or "the real-time clock stopped")
                self._reached.wait(timeout=0.05)

    def next_capture(self, duration_s: float, lost: int = 0) -> float:
        start = max(self.sim_now(), self._next_start, self._last_end) + lost * max(self.interval, duration_s)
        while self.loss > 0 and self.rng.random() < self.loss:
            lost += 1
            start += max(self.interval, duration_s)
        self.advance_to(start + duration_s)
        self.capture_lateness.add(time.monotonic() - self.due_wall(start + duration_s))
        with self._lock:  # a truth sample at or past the window's end, so that pose() interpolates across it
            self._record()
        return self._booked(start, duration_s, lost)

    def pose(self, t: float):
        with self._lock:
            return super().pose(t)

    def stop(self) -> None:
        self._stop.set()
        if self._thread.is_alive():
            self._thread.join(timeout=5)
        sys.setswitchinterval(self._switch_interval)
        if getattr(self, "_frozen", False):
            self._frozen = False
            thaw_heap()

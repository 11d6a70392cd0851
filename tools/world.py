"""The world of a harness run, built from a :class:`tools.scenario.Scenario`: vehicle, RF scene, virtual Pluto, clock.

One ``numpy.random.Generator`` is made from the scenario seed and split with ``rng.spawn`` into one child per
component, always in the order of :data:`STREAMS` (docs/architecture.md, Conventions): adding a consumer at the
end never changes another's stream, and the same seed gives the same bytes.

The lockstep clock (design.md, Time) is :class:`LockstepTimeline`, the ``timeline`` of
``rf_emulator.pluto.VirtualPluto``: each ``rx()`` asks ``next_capture(duration_s)``; the timeline advances the
vehicle (which first applies every MAVLink message already received, then steps the flight model and sends the
telemetry due) to the capture's start and on to its end, recording the vehicle's truth, and returns the start.
``pose(t)`` interpolates that truth history, NED → ENU about the scenario origin (pymap3d).
"""

from __future__ import annotations

import bisect
import math
import threading
import time
from collections.abc import Callable
from dataclasses import dataclass
from typing import Any

import numpy as np
import pymap3d

from tools.scenario import Scenario

#: Child generators of the scenario seed, in spawn order. Append only.
STREAMS = ("scene", "vehicle", "pluto", "faults", "onboard")

TRUTH_RATE_HZ = 10.0  # truth history / world-log rate of the UAV between captures (sim time)


class SimulationOver(BaseException):  # noqa: N818 - a control-flow signal like KeyboardInterrupt, not an error
    """Raised from inside ``rx()`` when the scenario's time limit is reached.

    A ``BaseException`` so that the onboard stack's ``except Exception`` around its SDR port (lost buffers are
    survivable) does not swallow the end of the simulation.
    """


def streams(scenario: Scenario) -> dict[str, np.random.Generator]:
    """The run's child generators by name (see :data:`STREAMS`)."""
    root = np.random.default_rng(scenario.seed)
    return dict(zip(STREAMS, root.spawn(len(STREAMS))))


# ------------------------------------------------------------------------------------------------------------
# geodesy


def enu_to_geodetic(scenario: Scenario, east: float, north: float, up: float) -> tuple[float, float, float]:
    """Scenario ENU (m) → (lat °, lon °, alt m)."""
    o = scenario.origin
    lat, lon, alt = pymap3d.enu2geodetic(east, north, up, o.lat_deg, o.lon_deg, o.alt_m)
    return float(lat), float(lon), float(alt)


def geodetic_to_enu(scenario: Scenario, lat: float, lon: float, alt: float) -> tuple[float, float, float]:
    """(lat °, lon °, alt m) → scenario ENU (m)."""
    o = scenario.origin
    e, n, u = pymap3d.geodetic2enu(lat, lon, alt, o.lat_deg, o.lon_deg, o.alt_m)
    return float(e), float(n), float(u)


def home_geodetic(scenario: Scenario) -> tuple[float, float, float]:
    """The UAV's home (lat °, lon °, alt m) from ``[uav].home``."""
    return enu_to_geodetic(scenario, *scenario.uav.home)


def wind_ned(scenario: Scenario) -> tuple[float, float]:
    """Steady wind as the velocity it blows toward, (north, east) m/s, from the scenario's meteorological
    convention (speed, direction it blows FROM, clockwise from north)."""
    w = scenario.wind
    d = math.radians(w.direction_deg)
    return -w.speed_ms * math.cos(d), -w.speed_ms * math.sin(d)


# ------------------------------------------------------------------------------------------------------------
# truth history and pose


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
    """A :class:`TruthSample` from the vehicle's ``truth()`` (``sitl.flight_model.FlightState``-like: t, lat_deg,
    lon_deg, alt_amsl_m, velocity_ned, euler)."""
    lat, lon, alt = float(state.lat_deg), float(state.lon_deg), float(state.alt_amsl_m)
    enu = geodetic_to_enu(scenario, lat, lon, alt)
    vn, ve, vd = (float(v) for v in state.velocity_ned)
    roll, pitch, yaw = (float(a) for a in state.euler)
    return TruthSample(t=float(state.t), enu=enu, vel_enu=(ve, vn, -vd), roll=roll, pitch=pitch, yaw=yaw,
                       lat=lat, lon=lon, alt=alt,
                       battery_voltage=float(getattr(state, "battery_voltage", float("nan"))),
                       battery_remaining=float(getattr(state, "battery_remaining", float("nan"))),
                       on_ground=bool(getattr(state, "on_ground", False)))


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

    Captures start every ``radio.capture_interval_s`` (never sooner than the previous one ended: 0 means
    continuous). With ``faults.sdr_buffer_loss`` = p, each capture is lost with probability p: the world moves on
    by one more interval and the onboard stack sees the gap, as when the Pluto's USB link drops a buffer.
    """

    def __init__(self, scenario: Scenario, vehicle: Any, rng: np.random.Generator | None = None,
                 on_truth: Callable[[TruthSample], None] | None = None,
                 on_capture: Callable[[Capture], None] | None = None, truth_rate_hz: float = TRUTH_RATE_HZ):
        self.scenario = scenario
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

    def advance_to(self, t: float) -> None:
        """Step the world to sim time ``t``, recording the truth every ``1/truth_rate_hz`` s and at ``t``."""
        if t > self.scenario.time_limit_s:
            self.over = (f"sim time {t:.1f} s passed the scenario's time_limit_s {self.scenario.time_limit_s:g} s "
                         "before the mission ended")
            raise SimulationOver(self.over)
        while self.t < t - 1e-9:
            k = math.floor(self.t / self.truth_dt + 1e-9) + 1
            step = min(t, k * self.truth_dt)
            self.vehicle.advance_to(step)
            self.t = step
            self._record()

    def next_capture(self, duration_s: float) -> float:
        """Advance the world over the next capture window and return its start (s)."""
        start = max(self._next_start, self._last_end)
        lost = 0
        while self.loss > 0 and self.rng.random() < self.loss:
            lost += 1
            start += max(self.interval, duration_s)
        self.advance_to(start)
        end = start + duration_s
        self.advance_to(end)
        self._last_end = end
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


class RealtimeTimeline(LockstepTimeline):
    """The harness clock paced to the wall clock (rehearsal): sim time = ``speedup`` × wall time since start.

    A background thread steps the vehicle continuously (whether or not the onboard stack reads the radio), so
    telemetry and the autopilot run as on the real UAV. ``next_capture`` starts the capture now — but not before
    ``capture_interval_s`` after the previous start (the modelled USB gap) nor before the previous capture ended —
    waits until the world has reached its end and returns its start; samples between captures are lost.
    """

    def __init__(self, scenario: Scenario, vehicle: Any, rng: np.random.Generator | None = None,
                 speedup: float = 1.0, **kw):
        if not speedup > 0:
            raise ValueError(f"speedup must be > 0, got {speedup}")
        self.speedup = float(speedup)
        self._lock = threading.RLock()
        self._stop = threading.Event()
        super().__init__(scenario, vehicle, rng, **kw)
        self._wall0 = time.monotonic()
        self._thread = threading.Thread(target=self._run, name="hil-realtime-clock", daemon=True)
        self._thread.start()

    def sim_now(self) -> float:
        return (time.monotonic() - self._wall0) * self.speedup

    def _run(self) -> None:
        while not self._stop.is_set():
            target = self.sim_now()
            try:
                with self._lock:
                    LockstepTimeline.advance_to(self, target)
            except SimulationOver:
                return
            self._stop.wait(max(0.0, self.truth_dt / self.speedup / 2))

    def advance_to(self, t: float) -> None:
        """Wait (wall clock) until the world has reached sim time ``t``."""
        while self.t < t - 1e-9:
            if self.over is not None:
                raise SimulationOver(self.over)
            if not self._thread.is_alive():
                raise SimulationOver(self.over or "the real-time clock stopped")
            time.sleep(min(0.01, max(0.0, (t - self.t) / self.speedup)))

    def next_capture(self, duration_s: float) -> float:
        start = max(self.sim_now(), self._next_start, self._last_end)
        while self.loss > 0 and self.rng.random() < self.loss:
            start += max(self.interval, duration_s)
        self.advance_to(start + duration_s)
        self._last_end = start + duration_s
        self._next_start = start + max(self.interval, duration_s)
        cap = Capture(len(self.captures), start, duration_s, 0)
        self.captures.append(cap)
        if self.on_capture is not None:
            self.on_capture(cap)
        return start

    def pose(self, t: float):
        with self._lock:
            return super().pose(t)

    def stop(self) -> None:
        self._stop.set()
        self._thread.join(timeout=5)

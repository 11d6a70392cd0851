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
import collections
import gc
import math
import sys
import threading
import time
from collections.abc import Callable, Sequence
from dataclasses import dataclass
from typing import Any

import numpy as np
import pymap3d

from tools.scenario import Scenario
from tools.worldlog import add_link_rows

#: Child generators of the scenario seed, in spawn order. Append only.
STREAMS = ("scene", "vehicle", "pluto", "faults", "onboard")

TRUTH_RATE_HZ = 10.0  # truth history / world-log rate of the UAV between captures (sim time)
SWITCH_INTERVAL_S = 0.0005  # the interpreter's thread switch interval while a real-time clock runs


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
        gc.collect()
        gc.freeze()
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
        self._last_end = start + duration_s
        self._next_start = start + max(self.interval, duration_s)
        cap = Capture(len(self.captures), start, duration_s, lost)
        self.captures.append(cap)
        if self.on_capture is not None:
            self.on_capture(cap)
        return start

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
            gc.unfreeze()


# ------------------------------------------------------------------------------------------------------------
# building the parts


def _dipole_axis(azimuth_deg: float, elevation_deg: float) -> np.ndarray:
    """ENU unit vector of a dipole axis at ``azimuth_deg`` (from north, clockwise) and ``elevation_deg``."""
    az, el = math.radians(azimuth_deg), math.radians(elevation_deg)
    return np.array([math.cos(el) * math.sin(az), math.cos(el) * math.cos(az), math.sin(el)])


def _car(spec):
    """The scene's car geometry of ``[environment.car]`` (None: the constant TR 38.901 loss)."""
    if spec is None or spec.model == "constant":
        return None
    from rf_emulator.car import Car
    from tools.scenario import car_geometry

    return Car(**car_geometry(spec))


def build_rf_scene(scenario: Scenario, rng: np.random.Generator):
    """The ``rf_emulator.scene.RfScene`` of a scenario: its UEs, gNB, environment, interferers, noise figure.

    ``rng`` is the scene's generator (the ``scene`` stream of :func:`streams`). It is split in two: the first
    child draws each UE's unspecified parameters (CFO uniform in ±300 Hz, dipole orientation uniform on the
    sphere, timing-advance phase), always all three for every UE in scenario order so that giving one value in
    the scenario changes no other draw; the second is the scene's own generator (shadowing, scatterers, noise).
    """
    from onboard.nr import SrsConfig
    from rf_emulator.antenna import Dipole, random_dipole
    from rf_emulator.channel import Building
    from rf_emulator.scene import Environment, RfScene
    from rf_emulator.ue import Interferer, Traffic, Ue

    r_ues, r_scene = rng.spawn(2)
    ues = []
    for spec in scenario.ues:
        cfo = float(r_ues.uniform(-300.0, 300.0))
        dipole = random_dipole(r_ues)
        ta_phase = float(r_ues.uniform(0.0, 0.5))
        if spec.cfo_hz is not None:
            cfo = spec.cfo_hz
        if spec.antenna.kind == "isotropic":
            dipole = Dipole(isotropic=True)
        elif spec.antenna.orientation_deg is not None:
            dipole = Dipole(_dipole_axis(*spec.antenna.orientation_deg))
        where = {"position_enu": np.array(spec.path[0][1:])} if spec.is_static else {"waypoints": np.array(spec.path)}
        ues.append(Ue(ue_id=spec.id, srs=SrsConfig(**dict(spec.srs)), tx_power_dbm=spec.power_dbm, cfo_hz=cfo,
                      drift_ppm=spec.drift_ppm, ta_period_s=0.5, ta_phase_s=ta_phase, antenna=dipole,
                      in_car=spec.placement == "car", traffic=Traffic() if spec.traffic else None, **where))
    env = scenario.environment
    environment = Environment(model=env.model, los=env.los, shadowing=env.shadowing,
                              delay_spread_s=env.delay_spread_s, k_factor_db=env.k_factor_db,
                              buildings=tuple(Building(o.polygon, o.height_m) for o in env.obstacles),
                              shadowing_anchor=env.shadowing_anchor, car=_car(env.car))
    interferers = [Interferer(position_enu=np.array(i.position), offset_hz=i.offset_hz, power_dbm=i.power_dbm,
                              depth=i.depth, coherence_s=i.coherence_s) for i in scenario.interferers]
    return RfScene(ues, np.array(scenario.gnb.position), environment, carrier_hz=scenario.gnb.carrier_hz,
                   rng=r_scene, noise_figure_db=scenario.radio.noise_figure_db, interferers=interferers,
                   n_rb_grid=scenario.gnb.n_rb)


def build_vehicle(scenario: Scenario, rng: np.random.Generator, *, tcp_port: int | None = 0,
                  on_mavlink: Callable[[float, str, bytes], None] | None = None, gcs: Sequence[str] = (),
                  realtime: bool = False, signing_key: bytes | None = None):
    """The vehicle of a scenario: home, wind, battery; its MAVLink links.

    ``tcp_port`` is the onboard computer's own TCP port on 127.0.0.1 (role ``onboard``, like a companion computer
    on TELEM2; 0 = a free port, None = none); ``gcs`` the ground-station link URLs (role ``gcs``: ``tcpin:``,
    ``tcp:``, ``udpin:``, ``udp:``, see ``sitl.mavlink_transport``). ``[uav] autopilot = "builtin"`` gives
    ``sitl.vehicle.SitlVehicle``; ``"ardupilot"`` a real arducopter flying the same JSBSim F450 through the
    SIM_JSON bridge (``sitl.ardupilot.vehicle.ArduPilotVehicle``, same interface), with the binary from
    ``[uav] arducopter`` or the ``ARDUCOPTER`` environment variable; it has no ground-station links of ours
    (``gcs`` must be empty: a ground station talks to arducopter's own ports). ``[uav] params`` are set on the
    built-in autopilot; with ``realtime`` its ground-station link timeout (FS_GCS_TIMEOUT) counts wall seconds, as a
    ground station's 1 Hz heartbeat does, whatever the speed-up. ``signing_key`` (32 bytes): MAVLink 2 signing on
    every link of the built-in vehicle (``sitl.mavlink_signing``); arducopter takes its key by SETUP_SIGNING.
    """
    from sitl.flight_model import BatteryConfig, Wind

    vn, ve = wind_ned(scenario)
    w = scenario.wind
    wind = Wind(north_mps=vn, east_mps=ve, turbulence=w.turbulence, turbulence_wind_20ft_mps=w.speed_ms)
    b = scenario.uav.battery
    battery = BatteryConfig(cells=b.cells, capacity_mah=b.capacity_mah, initial_remaining=b.charge)
    if scenario.uav.autopilot == "ardupilot":
        from sitl.ardupilot.vehicle import ArduPilotVehicle

        if signing_key is not None:
            raise ValueError("a signing key needs [uav] autopilot = \"builtin\"; give arducopter its key by "
                             "SETUP_SIGNING (MAVProxy: signing setup PASSPHRASE; docs/ardupilot.md)")
        if gcs:
            raise ValueError(f"ground-station links {list(gcs)} need [uav] autopilot = \"builtin\"; with arducopter "
                             "connect the ground station to arducopter's own ports (docs/ardupilot.md)")
        return ArduPilotVehicle(home_geodetic(scenario), rng, wind=wind, battery=battery,
                                binary=scenario.uav.arducopter, on_mavlink=on_mavlink)
    from sitl.vehicle import SitlVehicle

    links = [(f"tcpin:127.0.0.1:{int(tcp_port)}", "onboard")] if tcp_port is not None else []
    links += [(url, "gcs") for url in gcs]
    return SitlVehicle(home_geodetic(scenario), rng, wind=wind, battery=battery, tcp_port=None, links=links,
                       on_mavlink=on_mavlink, params=dict(scenario.uav.params),
                       link_clock=time.monotonic if realtime else None, signing_key=signing_key)


def build_pluto(scenario: Scenario, scene: Any, timeline: Any, rng: np.random.Generator):
    """The ``rf_emulator.pluto.VirtualPluto`` of a scenario over ``scene``, asking ``timeline`` for captures.

    The crystal error is the scenario's ``radio.lo_error_ppm``, or drawn uniformly in ±25 ppm (a Pluto's TCXO
    before calibration) from the first draw of ``rng`` (always made, so giving it changes no other draw).
    """
    from rf_emulator.pluto import Ad9361RxModel, VirtualPluto

    r_ppm, r_dev = rng.spawn(2)
    ppm = float(r_ppm.uniform(-25.0, 25.0))
    radio = scenario.radio
    if radio.lo_error_ppm is not None:
        ppm = radio.lo_error_ppm
    kw: dict[str, Any] = {"lo_ppm": ppm}
    if radio.dc_offset is not None:
        kw["dc_offset_lsb"] = radio.dc_offset * 2048.0
    if radio.full_scale_dbm is not None:
        kw["full_scale_dbm"] = radio.full_scale_dbm
    return VirtualPluto(scene, timeline, r_dev, Ad9361RxModel(**kw), rx_lo=int(round(scenario.gnb.carrier_hz)))


class World:
    """A running world: vehicle, scene, virtual Pluto and the clock, with the world log wired in.

    Attributes
    ----------
    scenario, streams, scene, vehicle, timeline, pluto, log (``tools.worldlog.WorldLog`` or None)
    mavlink_url : where onboard connects (``tcp:127.0.0.1:PORT``: the vehicle's own port for the onboard computer,
        role ``onboard``)
    gcs_addresses : (url, (host, port)) of every ground-station link (role ``gcs``): where it listens (``tcpin``,
        ``udpin``, port 0 resolved) or what it talks to (``tcp``, ``udp``)
    link_tracks : per UE id, per antenna, (capture start s, SNR dB, received SRS power dBm, mean received power
        dBm (P_tx − PL − SF − O2I), path loss dB, direct-path antenna gain dB) of every capture, from the scene's
        link reports (identification errors, the oracle and its error budget)
    capture_positions : (capture start s, east, north, up) of the UAV's true position at every capture
    realtime : whether the clock is paced to the wall clock
    events : the run's event stream (``tools.events.EventBus``; given, or a new one), logged on ``/events``
    faults : ``tools.fault_scheduler.FaultScheduler`` holding the scenario's fault timeline; live faults go to
        ``faults.inject(name, params, duration_s)``
    """

    def __init__(self, scenario: Scenario, log_path=None, *, realtime: bool = False, speedup: float = 1.0,
                 on_capture: Callable[[Capture], None] | None = None, events: Any = None,
                 gcs: Sequence[str] = (), signing_key: bytes | None = None, log_tee: Any = None):
        from tools.events import EventBus, log_to_world
        from tools.fault_scheduler import FaultScheduler, WorldSinks, watch_sim_params
        from tools.worldlog import WorldLog, map_scene

        self.scenario = scenario
        self.realtime = realtime
        self.streams = streams(scenario)
        # real time: records are serialised, decoded and compressed on the log's own thread, off the clock's
        self.log = WorldLog(log_path, background=realtime, tee=log_tee) if log_path is not None else None
        self.link_tracks: dict[str, dict[int, list[tuple[float, ...]]]] = {u.id: {} for u in scenario.ues}
        self.capture_positions: list[tuple[float, float, float, float]] = []
        self._static_geo: dict[str, tuple[float, float, float]] = {}
        self._user_on_capture = on_capture
        self._parser = None
        self.mavlink_counts = {"in": 0, "out": 0}
        if self.log is not None:
            from tools.runner import version

            self.log.metadata("scenario", {"name": scenario.name, "seed": str(scenario.seed),
                                           "source": scenario.source.rsplit("/", 1)[-1],
                                           "lawn_hil_version": version(), "scenario": scenario.to_dict()})
            ues = [(u.id, u.position, u.placement) for u in scenario.ues]
            self.log.write("/map", map_scene(self.area_polygon(), scenario.environment.obstacles,
                                             scenario.gnb.position, ues), 0.0)
        self.events = events if events is not None else EventBus()
        if self.log is not None:
            log_to_world(self.events, self.log)
        self.scene = build_rf_scene(scenario, self.streams["scene"])
        if scenario.faults.mavlink_outages and scenario.uav.autopilot != "builtin":
            if self.log is not None:
                self.log.close()
            raise ValueError(f"{scenario.source}: faults.mavlink_outages need [uav] autopilot = \"builtin\" (the "
                             "links are the built-in vehicle's)")
        try:
            self.vehicle = build_vehicle(scenario, self.streams["vehicle"], tcp_port=0, on_mavlink=self._on_mavlink,
                                         gcs=gcs, realtime=realtime, signing_key=signing_key)
        except BaseException:  # a ground-station port in use, …: leave no half-written log behind
            if self.log is not None:
                self.log.close()
            raise
        host, port = self.vehicle.addresses["tcp"]
        self.mavlink_url = f"tcp:{host}:{port}"
        endpoint = getattr(self.vehicle, "endpoint", None)
        self.gcs_addresses: list[tuple[str, tuple[str, int]]] = (
            [(url, addr) for url, role, addr in endpoint.link_addresses if role == "gcs"] if endpoint else [])
        if endpoint is not None:
            endpoint.on_link_state = self._on_link_state
            from sitl.operator_actions import OperatorTap
            from tools.events import Event

            endpoint.on_operator = OperatorTap(
                lambda t, action, detail: self.events.publish(Event(t, "operator", action, "gcs", detail)))
        # one fault mechanism: the scenario's mavlink_outages are onboard_link_down events (tools.scenario_faults),
        # applied by the scheduler through the router (endpoint.set_link_down) at their exact sim times
        self.fault_sinks = WorldSinks(self)
        self.faults = FaultScheduler(self.events, self.fault_sinks, lambda: self.timeline.t,
                                     tuple(u.id for u in scenario.ues))
        for req in scenario.faults.events:
            self.faults.schedule(req)
        watch_sim_params(self.events, self.vehicle, self.fault_sinks)
        kw = {"on_truth": self._on_truth, "on_capture": self._on_capture, "faults": self.faults}
        if realtime:
            self.timeline: LockstepTimeline = RealtimeTimeline(scenario, self.vehicle, self.streams["faults"],
                                                               speedup=speedup, start=False, **kw)
        else:
            self.timeline = LockstepTimeline(scenario, self.vehicle, self.streams["faults"], **kw)
        self.pluto = build_pluto(scenario, self.scene, self.timeline, self.streams["pluto"])
        if realtime:  # the first capture's kernels loaded before the clock runs, then sim time 0 is now
            if self.scene is not None:
                self.pluto.warm_up()
            self.timeline.start()

    def area_polygon(self) -> list[tuple[float, float]]:
        """The mission's search area in the scenario's ENU frame (for the map)."""
        try:
            from onboard.mission_config import MissionConfig

            cfg = MissionConfig.from_dict(self.scenario.mission_dict(), source=self.scenario.source)
        except (ImportError, ValueError):
            return []
        out = []
        for e, n in cfg.area.polygon_enu:
            lat, lon = cfg.area.to_geodetic(e, n)
            x, y, _ = geodetic_to_enu(self.scenario, float(lat), float(lon), cfg.area.ground_alt_m)
            out.append((x, y))
        return out

    # -- world-log hooks ----------------------------------------------------------------------------------------
    def _on_truth(self, s: TruthSample) -> None:
        if self.log is None:
            return
        self.log.fix("/uav/truth", "uav", s.lat, s.lon, s.alt, s.t)
        self.log.write("/uav/state", {"t": s.t, "east": s.enu[0], "north": s.enu[1], "up": s.enu[2],
                                      "v_east": s.vel_enu[0], "v_north": s.vel_enu[1], "v_up": s.vel_enu[2],
                                      "roll": s.roll, "pitch": s.pitch, "yaw": s.yaw,
                                      "battery_voltage": s.battery_voltage,
                                      "battery_remaining": s.battery_remaining, "on_ground": s.on_ground}, s.t)

    def _on_capture(self, cap: Capture) -> None:
        t = cap.t_start
        pose = self.timeline.pose(t)
        links = self.scene.link_report(t, pose)
        add_link_rows(self.link_tracks, t, links)
        p = pose.position_enu
        self.capture_positions.append((t, float(p[0]), float(p[1]), float(p[2])))
        if self.log is not None:
            self.log.write("/captures", {"index": cap.index, "t_start": t, "duration_s": cap.duration_s,
                                         "east": p[0], "north": p[1], "up": p[2],
                                         "lost_before": cap.lost_before}, t)
            for ue in self.scenario.ues:
                geo = self._static_geo.get(ue.id)
                if geo is None:
                    geo = enu_to_geodetic(self.scenario, *ue.position_at(t))
                    if ue.is_static:
                        self._static_geo[ue.id] = geo
                self.log.fix("/ue/truth", ue.id, *geo, t)
            self.log.write("/links", {"t": t, "links": [{**lk, "ue_id": str(lk["ue_id"])} for lk in links]}, t)
        if self._user_on_capture is not None:
            self._user_on_capture(cap)

    def _on_mavlink(self, t: float, direction: str, raw: bytes) -> None:
        if self.log is None:
            return
        self.mavlink_counts[direction] = self.mavlink_counts.get(direction, 0) + 1
        self.log.defer(lambda: self._log_mavlink(t, direction, raw))

    def _log_mavlink(self, t: float, direction: str, raw: bytes) -> None:
        """Decode one packet and write it to the world log (on the log's writer thread in real time)."""
        if self._parser is None:
            from pymavlink.dialects.v20 import ardupilotmega as mav

            self._parser = {"in": mav.MAVLink(None), "out": mav.MAVLink(None)}
            for p in self._parser.values():
                p.robust_parsing = True
        to_vehicle = direction == "in"
        msgs = None
        n = len(raw)
        if n >= 8 and (raw[0] == 0xFD and n == 12 + raw[1] + (13 if raw[2] & 1 else 0)
                       or raw[0] == 0xFE and n == 8 + raw[1]):
            try:  # exactly one frame (what the built-in endpoint reports): decoded without the byte framing
                msgs = [self._parser[direction].decode(bytearray(raw))]
            except Exception:  # noqa: BLE001 - bad CRC, unknown id: the framing parser below decides
                msgs = None
        if msgs is None:
            try:
                msgs = self._parser[direction].parse_buffer(bytes(raw)) or []
            except Exception:  # noqa: BLE001 - a garbled packet is logged raw, never fatal
                msgs = []
        if not msgs:
            self.log.mavlink(to_vehicle, t, "UNKNOWN", {}, raw)
            return
        for m in msgs:
            d = m.to_dict()
            mtype = d.pop("mavpackettype", m.get_type())
            self.log.mavlink(to_vehicle, t, mtype, d, m.get_msgbuf() if len(msgs) > 1 else raw)

    # -- links -------------------------------------------------------------------------------------------------
    def set_link_down(self, role: str, down: bool) -> None:
        """Take the vehicle's MAVLink links of ``role`` down or up: "onboard" (the onboard computer's link, as a
        dropped TELEM2 radio) or "gcs" (every ground station). Every byte to and from them is dropped and counted
        (``sitl.mavlink_endpoint.MavlinkEndpoint.set_link_down``); each change is written to the world log."""
        endpoint = getattr(self.vehicle, "endpoint", None)
        if endpoint is None:
            raise ValueError("set_link_down needs [uav] autopilot = \"builtin\" (the links are the built-in vehicle's)")
        endpoint.set_link_down(role, down)

    def _on_link_state(self, t: float, role: str, down: bool) -> None:
        if self.log is not None:
            self.log.log(f"MAVLink {role} link {'down' if down else 'up'}", t)

    def close(self) -> None:
        if isinstance(self.timeline, RealtimeTimeline):
            self.timeline.stop()
        endpoint = getattr(self.vehicle, "endpoint", None)
        if endpoint is not None and endpoint.link_events and self.log is not None:
            self.log.log(f"MAVLink links: dropped while down {endpoint.dropped} (bytes), forwarded "
                         f"{endpoint.stats['forwarded']} messages", self.timeline.t)
        if endpoint is not None and self.gcs_addresses and self.log is not None:
            gcs = [s for s in endpoint.link_stats() if s["role"] == "gcs"]
            self.log.log("MAVLink ground-station links: " + "; ".join(
                f"{s['url']} in {s['in_bytes']} B, discarded {s['discarded']} datagrams, refused {s['refused']}"
                for s in gcs) + f"; {endpoint.stats['forwarded']} messages forwarded", self.timeline.t)
        signing = getattr(endpoint, "signing", None)
        if signing is not None and signing.enabled and self.log is not None:  # sitl.mavlink_signing counts
            self.log.log("MAVLink signing: " + ", ".join(f"{k} {v}" for k, v in signing.stats.items()), self.timeline.t)
        self.vehicle.close()
        if self.log is not None:
            self.log.log(f"world closed at t = {self.timeline.t:.3f} s", self.timeline.t)
            self.log.close()


def build_world(scenario: Scenario, log_path=None, *, realtime: bool = False, speedup: float = 1.0,
                on_capture: Callable[[Capture], None] | None = None, events: Any = None,
                gcs: Sequence[str] = (), signing_key: bytes | None = None, log_tee: Any = None) -> World:
    """Build the whole world of ``scenario`` (see :class:`World`); ``gcs``: ground-station link URLs; ``signing_key``:
    the vehicle's MAVLink 2 signing key (:func:`build_vehicle`); ``log_tee``: the world log's tee
    (``tools.worldlog.WorldLog``), e.g. ``tools.foxglove_live.FoxgloveLive``."""
    return World(scenario, log_path, realtime=realtime, speedup=speedup, on_capture=on_capture, events=events,
                 gcs=gcs, signing_key=signing_key, log_tee=log_tee)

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

import math
import time
from collections.abc import Callable, Sequence
from typing import Any

import numpy as np

#: Child generators of the scenario seed, in spawn order. Append only.
from tools.frames import enu_to_geodetic, geodetic_to_enu, home_geodetic, wind_ned
from tools.scenario import Scenario
from tools.timeline import (
    SWITCH_INTERVAL_S,
    TRUTH_RATE_HZ,
    Capture,
    Lateness,
    LockstepTimeline,
    RealtimeTimeline,
    SimulationOver,
    TruthSample,
    interpolate,
    truth_sample,
)
from tools.worldlog import add_link_rows

#: tools.world stays the public name of the frames (tools.frames) and the clocks (tools.timeline)
__all__ = ["STREAMS", "SWITCH_INTERVAL_S", "TRUTH_RATE_HZ", "Capture", "Lateness", "LockstepTimeline",
           "RealtimeTimeline", "SimulationOver", "TruthSample", "World", "build_pluto", "build_rf_scene",
           "build_vehicle", "build_world", "enu_to_geodetic", "geodetic_to_enu", "home_geodetic", "interpolate",
           "streams", "truth_sample", "wind_ned"]

STREAMS = ("scene", "vehicle", "pluto", "faults", "onboard")


def streams(scenario: Scenario) -> dict[str, np.random.Generator]:
    """The run's child generators by name (see :data:`STREAMS`)."""
    root = np.random.default_rng(scenario.seed)
    return dict(zip(STREAMS, root.spawn(len(STREAMS))))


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
    from tools.scenario_car import car_geometry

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
    array : ``tools.world_baselines.WorldArray`` (the baselines' array device's queue) or None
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
        #: per capture, where each UE's SRS arrived (rf_emulator.srs_paths; world.mcap /srs_paths): truth labels
        self.srs_paths: list[dict] = []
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
        #: the baselines' wideband array (tools.world_baselines) when the mission has [baselines] methods
        self.array = None
        from tools.world_baselines import WorldArray, baselines_of

        b = baselines_of(scenario) if self.scene is not None else None
        if b is not None:
            self.array = WorldArray(scenario, self.scene, b, realtime=realtime)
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
        paths = self._srs_paths(cap)
        if paths is not None:
            self.srs_paths.append(paths)
        if self.log is not None:
            if paths is not None:
                self.log.write("/srs_paths", paths, t)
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
        if getattr(self, "array", None) is not None:
            self.array.on_capture(cap, self.timeline, self.log)
        if self._user_on_capture is not None:
            self._user_on_capture(cap)

    def _srs_paths(self, cap: Capture) -> dict | None:
        """The capture's SRS arrivals and paths per UE (``rf_emulator.srs_paths``), at the Pluto's sample rate with
        its crystal error; None without a scene or a Pluto."""
        pluto = getattr(self, "pluto", None)
        if self.scene is None or pluto is None:
            return None
        from rf_emulator.srs_paths import srs_paths

        fs_nom = float(pluto.sample_rate)
        fs = fs_nom * (1.0 + pluto.model.lo_ppm * 1e-6)
        n = int(round(cap.duration_s * fs_nom))
        pose = self.timeline.pose(cap.t_start + 0.5 * cap.duration_s)
        return {"index": cap.index, "t_start": cap.t_start, "n_samples": n, "sample_rate": fs,
                "ues": srs_paths(self.scene, cap.t_start, n, fs, pose)}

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

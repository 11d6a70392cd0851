"""``SitlVehicle``: the JSBSim F450, its sensors, the ArduCopter-like autopilot and the MAVLink endpoint.

The harness (``tools/runner.py``) drives it in lockstep::

    v = SitlVehicle(home=(lat, lon, alt_amsl), rng=rng.spawn(1)[0], tcp_port=5760)
    v.advance_to(t)   # drain and apply every MAVLink message already received, then step physics and
                      # autopilot at 400 Hz up to t, sending streams at their simulation times
    v.time            # simulation time, s
    v.truth()         # VehicleTruth
    v.close()

Random streams: ``rng.spawn(2)`` gives the flight model's (turbulence seed) and the sensors' generators, in
that order.
"""

from __future__ import annotations

import math
from collections.abc import Callable
from dataclasses import dataclass

import numpy as np

from .autopilot import Autopilot, Params
from .flight_model import BatteryConfig, FlightModel, Wind
from .mavlink_endpoint import EPOCH_UNIX_S, MavlinkEndpoint
from .pilot_input import PILOT_EXTRA_SPECS
from .sensors import SensorConfig, Sensors
from .sim_params import SIM_PARAM_SPECS, SimFaults, pack_defaults


@dataclass(frozen=True)
class VehicleTruth:
    """Truth of the vehicle (for the world log), SI units.  NED about home; quaternion body→NED (w, x, y, z)."""

    t: float
    lat: float
    lon: float
    alt_amsl: float
    position_ned: tuple[float, float, float]
    velocity_ned: tuple[float, float, float]
    quaternion: tuple[float, float, float, float]
    roll: float
    pitch: float
    yaw: float
    angular_rates: tuple[float, float, float]
    armed: bool
    mode: str
    battery_voltage: float
    battery_remaining: float
    on_ground: bool


class SitlVehicle:
    """The virtual F450 behind an ArduCopter-compatible MAVLink endpoint.

    Parameters
    ----------
    home : (lat_deg, lon_deg, alt_m_amsl)
    rng : numpy.random.Generator
    wind : Wind, optional
    battery : BatteryConfig, optional
    params : dict, optional
        ArduCopter parameter overrides (names or aliases of :data:`sitl.params.PARAM_SPECS`).
    sensors : SensorConfig, optional
    tcp_port : int or None
        TCP server port (default 5760; 0 = any free port; None = no TCP).
    udp_ports : sequence of int
        UDP ports the vehicle listens on, replying to senders (pymavlink ``udpout:127.0.0.1:PORT``).
    udp_out : sequence of (host, port)
        Addresses streamed to like ArduPilot's ``--out`` (pymavlink ``udpin:HOST:PORT``, MAVSDK
        ``udpin://HOST:PORT``).
    bind : str
        Local address the ``tcp_port``/``udp_ports``/``udp_out`` sockets bind, default 127.0.0.1.
    links : sequence of (url, role)
        Further MAVLink links (``tcpin:HOST:PORT``, ``tcp:``, ``udpin:``, ``udp:``; role "onboard" or "gcs"), see
        :class:`sitl.mavlink_endpoint.MavlinkEndpoint`; ``endpoint.link_addresses`` says where they are.
    on_mavlink : callable(t, "in"|"out", bytes), optional
        Raw MAVLink packets both ways, for the world log.
    epoch_unix_s : int
        Unix time of sim time 0, reported in SYSTEM_TIME (default 1 765 000 000, fixed for determinism).
    link_clock : callable returning s, optional
        Clock of the ground-station link timeout (FS_GCS_TIMEOUT); default simulation time.  A harness pacing
        the world in real time passes ``time.monotonic`` so that a ground station's 1 Hz heartbeat counts in
        wall time whatever the speed-up.
    signing_key : bytes, optional
        32-byte MAVLink 2 signing key: every link signs and refuses unsigned input (:mod:`sitl.mavlink_signing`).
    """

    def __init__(self, home, rng: np.random.Generator, *, wind: Wind | None = None,
                 battery: BatteryConfig | None = None, params: dict | None = None,
                 sensors: SensorConfig | None = None, tcp_port: int | None = 5760, udp_ports=(), udp_out=(),
                 bind: str = "127.0.0.1", links=(), on_mavlink: Callable[[float, str, bytes], None] | None = None,
                 epoch_unix_s: int = EPOCH_UNIX_S, link_clock: Callable[[], float] | None = None,
                 signing_key: bytes | None = None):
        rng_fm, rng_sens = rng.spawn(2)
        self.flight_model = FlightModel(home, rng_fm, wind=wind, battery=battery)
        self.sensors = Sensors(sensors or SensorConfig(), rng_sens)
        # battery parameters follow the pack unless given: per-cell thresholds as on a 4S setup
        bc = self.flight_model.battery_config
        defaults = {"BATT_CAPACITY": round(bc.capacity_mah), "BATT_ARM_VOLT": 3.55 * bc.cells,
                    "BATT_LOW_VOLT": 3.5 * bc.cells, "BATT_CRT_VOLT": 3.35 * bc.cells, **pack_defaults(bc)}
        self.params = Params({**defaults, **(params or {})}, extra_specs={**SIM_PARAM_SPECS, **PILOT_EXTRA_SPECS})
        self.autopilot = Autopilot(self.flight_model, self.sensors, self.params, link_clock=link_clock)
        self.sim_faults = SimFaults(self.params, self.flight_model, self.sensors, self.autopilot.pilot)
        self.endpoint = MavlinkEndpoint(self.autopilot, tcp_port=tcp_port, udp_ports=udp_ports, udp_out=udp_out,
                                        bind=bind, links=links, on_mavlink=on_mavlink, epoch_unix_s=epoch_unix_s,
                                        signing_key=signing_key)
        self.home = self.flight_model.home

    @property
    def time(self) -> float:
        return self.autopilot.t

    def advance_to(self, t_s: float) -> None:
        """Apply every MAVLink message already received, then fly up to sim time ``t_s`` (s)."""
        ap, ep = self.autopilot, self.endpoint
        ep.poll(ap.t)
        if ap.n == 0:
            ep.service(0.0)
        end = t_s - 0.5 * ap.dt
        step = ap.step
        while ap.t < end:
            step()
            if ap.n % 8 == 0:
                ep.service(ap.t)
        ep.flush()

    def truth(self) -> VehicleTruth:
        s = self.flight_model.state()
        ap = self.autopilot
        return VehicleTruth(t=s.t, lat=s.lat_deg, lon=s.lon_deg, alt_amsl=s.alt_amsl_m, position_ned=s.position_ned,
                            velocity_ned=s.velocity_ned, quaternion=s.quaternion, roll=s.euler[0], pitch=s.euler[1],
                            yaw=math.remainder(s.euler[2], 2 * math.pi), angular_rates=s.gyro_body,
                            armed=ap.armed, mode=ap.mode, battery_voltage=s.battery_voltage,
                            battery_remaining=s.battery_remaining, on_ground=s.on_ground)

    def set_param(self, name: str, value: float) -> tuple[bool, str]:
        """Set a parameter exactly as a ground station's PARAM_SET does (e.g. ``SIM_GPS1_ENABLE``, 0).

        The harness's fault events use this; the change reaches the flight model and sensors before the next
        physics step, and ground stations are told the new value (PARAM_VALUE) as after a PARAM_SET.

        Returns
        -------
        (ok, why) : (bool, str)
            ``why`` names the refusal (unknown parameter, out of range).
        """
        ok, why = self.params.set(name, value)
        if ok:  # every ground station hears the new value, as ArduPilot sends PARAM_VALUE on all links
            ep, canon = self.endpoint, Params.canonical(name)
            ep._broadcast(lambda link: ep._msg_param_value(link, canon))
        return ok, why

    @property
    def addresses(self) -> dict:
        """Where the endpoint listens: {"tcp": (host, port) | None, "udp": [(host, port), ...]}."""
        return {"tcp": self.endpoint.tcp_address, "udp": list(self.endpoint.udp_addresses)}

    def close(self) -> None:
        self.endpoint.close()

    def __enter__(self):
        return self

    def __exit__(self, *exc):
        self.close()

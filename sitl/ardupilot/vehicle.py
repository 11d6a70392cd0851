"""`ArduPilotVehicle`: the real arducopter behind the same interface as the built-in `sitl.vehicle.SitlVehicle`.

The harness drives either the same way: ``advance_to(t)`` (lockstep: arducopter runs until the physics reaches
``t`` and then waits on its next servo packet), ``truth()`` (a :class:`sitl.vehicle.VehicleTruth` of the
JSBSim F450), ``addresses["tcp"]`` (where the onboard stack connects), ``time`` and ``close()``. The flight model
gets the same random stream as in ``SitlVehicle`` (first child of ``rng``), so a scenario flies the same air.

``armed`` and ``mode`` in the truth come from arducopter's own HEARTBEATs as they pass the MAVLink relay (so they
are known once a client is connected; before that the vehicle is reported disarmed in ``"UNKNOWN"`` mode).
"""

from __future__ import annotations

import math
from collections.abc import Callable, Sequence
from pathlib import Path

import numpy as np

from sitl.ardupilot import DEFAULTS_FILE
from sitl.ardupilot.launcher import ArduCopterOptions, ArduPilotSitl, find_arducopter, free_instance
from sitl.json_bridge import FlightModelPhysics

COPTER_MODE_NAMES = {0: "STABILIZE", 2: "ALT_HOLD", 3: "AUTO", 4: "GUIDED", 5: "LOITER", 6: "RTL", 9: "LAND",
                     17: "BRAKE"}
"""ArduCopter custom_mode numbers of the modes the harness uses (as in ``sitl.autopilot``)."""


class ArduPilotVehicle:
    """A real arducopter flying the JSBSim F450; see the module docstring.

    Parameters
    ----------
    home : (lat_deg, lon_deg, alt_m_amsl)
        Take-off ground point (as for ``SitlVehicle``).
    rng : numpy.random.Generator
        Its first child seeds the flight model (turbulence).
    wind, battery
        ``sitl.flight_model.Wind`` and ``BatteryConfig``.
    binary : path, optional
        arducopter; default from the ``ARDUCOPTER`` environment variable.
    instance : int or None
        arducopter instance (ports 5760/9002 + 10·instance); None (default) takes the first one with free ports.
    speedup : float
        arducopter ``--speedup``: its pacing ceiling against the wall clock (lockstep gates it anyway).
    isolation : str
        ``auto``, ``netns`` or ``none`` (see :class:`ArduCopterOptions`).
    defaults : sequence of path
        More parameter files after ``f450_quadx.parm``.
    on_mavlink : callable(t, "in"|"out", bytes), optional
        Raw MAVLink both ways (world log).
    """

    def __init__(self, home, rng: np.random.Generator, *, wind=None, battery=None, binary=None,
                 instance: int | None = None, speedup: float = 1000.0, isolation: str = "auto",
                 defaults: Sequence[Path] = (), workdir: Path | None = None, heading_deg: float = 0.0,
                 on_mavlink: Callable[[float, str, bytes], None] | None = None) -> None:
        from pymavlink.dialects.v20 import ardupilotmega as mav

        rng_fm, _ = rng.spawn(2)
        kwargs = {k: v for k, v in (("wind", wind), ("battery", battery)) if v is not None}
        self.physics = FlightModelPhysics.create(home, rng_fm, heading_deg=heading_deg, **kwargs)
        self.flight_model = self.physics.fm
        self.home = self.physics.home
        if instance is None:
            instance = free_instance()
        options = ArduCopterOptions(binary=find_arducopter(binary), home=(*self.home, heading_deg), instance=instance,
                                    speedup=speedup, isolation=isolation, defaults=(DEFAULTS_FILE, *defaults),
                                    workdir=workdir)
        self._user_on_mavlink = on_mavlink
        self._parser = mav.MAVLink(None)
        self._parser.robust_parsing = True
        self.armed = False
        self.mode = "UNKNOWN"
        self.sitl = ArduPilotSitl(options, self.physics, on_mavlink=self._on_mavlink)
        self.sitl.start()

    def _on_mavlink(self, t: float, direction: str, data: bytes) -> None:
        if direction == "out":
            try:
                msgs = self._parser.parse_buffer(data) or []
            except Exception:  # noqa: BLE001 - garbled bytes: keep relaying
                msgs = []
            for m in msgs:
                if m.get_type() == "HEARTBEAT" and m.get_srcComponent() == 1:
                    self.armed = bool(m.base_mode & 128)
                    self.mode = COPTER_MODE_NAMES.get(m.custom_mode, str(m.custom_mode))
        if self._user_on_mavlink is not None:
            self._user_on_mavlink(t, direction, data)

    @property
    def time(self) -> float:
        return self.sitl.time

    @property
    def isolation(self) -> str:
        return self.sitl.isolation

    def advance_to(self, t_s: float) -> None:
        """Let arducopter fly until sim time ``t_s`` (s); it then waits for the physics."""
        self.sitl.advance_to(t_s, wall_timeout=60.0)

    def truth(self):
        from sitl.vehicle import VehicleTruth

        s = self.flight_model.state()
        return VehicleTruth(t=self.time, lat=s.lat_deg, lon=s.lon_deg, alt_amsl=s.alt_amsl_m,
                            position_ned=s.position_ned, velocity_ned=s.velocity_ned, quaternion=s.quaternion,
                            roll=s.euler[0], pitch=s.euler[1], yaw=math.remainder(s.euler[2], 2 * math.pi),
                            angular_rates=s.gyro_body, armed=self.armed, mode=self.mode,
                            battery_voltage=s.battery_voltage, battery_remaining=s.battery_remaining,
                            on_ground=s.on_ground)

    def set_param(self, name: str, value: float) -> tuple[bool, str]:
        """Not available yet: the relay only observes arducopter's MAVLink and has no way to inject a PARAM_SET.

        Raises
        ------
        NotImplementedError
            Always; set SIM_* on a real arducopter from a ground station (MAVProxy ``param set``) instead.
        """
        raise NotImplementedError(f"ArduPilotVehicle.set_param({name!r}): the MAVLink relay of sitl/ardupilot "
                                  "cannot inject messages yet; use a ground station's PARAM_SET")

    @property
    def addresses(self) -> dict:
        host, port = self.sitl.mavlink_url.removeprefix("tcp:").rsplit(":", 1)
        return {"tcp": (host, int(port)), "udp": []}

    def close(self) -> None:
        self.sitl.stop()

    def __enter__(self) -> ArduPilotVehicle:
        return self

    def __exit__(self, *exc: object) -> None:
        self.close()

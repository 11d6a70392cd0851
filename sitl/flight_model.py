"""JSBSim flight model of the lawn-hil F450: four ESC commands in, the airframe's state out.

The aircraft lives in ``sitl/f450/`` (``f450.xml``, ``engine/f450_motor.xml``, ``engine/f450_prop.xml``,
``systems/esc.xml``) and is loaded with the wheel's JSBSim engine.  The paper's UAV (Sec. VI-A: F450 frame,
Pixhawk 2.4.8, Jetson Orin NX, ADALM-Pluto, two leg antennas) is modelled as a 1.72 kg X quad with
JSBSim's brushless-DC motor and propeller models, a first-order ESC lag, a 4S LiPo whose terminal voltage
sags under load and drains (computed here and fed to the ESC model as a voltage ratio), four leg contacts and
body drag.  Steady wind and JSBSim's MIL-SPEC (Dryden) turbulence come from :class:`Wind`.

**Contract** — the JSON bridge (``sitl/json_bridge.py``, ArduPilot's SIM_JSON) and the autopilot
(``sitl/autopilot.py``) depend on this API; keep it stable::

    fm = FlightModel(home=(lat_deg, lon_deg, alt_m_amsl), rng=np.random.default_rng(seed),
                     wind=Wind(...), battery=BatteryConfig(...))
    fm.reset()                       # back on the ground at home, battery as configured, t = 0
    fm.step((m1, m2, m3, m4))        # one step of fm.dt = 1/400 s; ESC commands 0..1 in ArduPilot
                                     # quad-X motor order (1 front-right CCW, 2 back-left CCW,
                                     # 3 front-left CW, 4 back-right CW)
    s = fm.state()                   # FlightState snapshot (SI units, NED, body FRD)
    s.gyro_body, s.specific_force_body, s.position_ned, s.velocity_ned, s.quaternion, s.lat_deg, ...

``FlightModel.getter(prop)`` returns a bound, cheap reader of one JSBSim property for per-step use.
"""

from __future__ import annotations

import math
import os
from dataclasses import dataclass, field
from pathlib import Path

import jsbsim
import numpy as np

FT = 0.3048
LBF = 4.4482216152605
SLUG_FT2 = 1.3558179483314
AIRCRAFT_DIR = Path(__file__).resolve().parent
MODEL = "f450"
DT = 1.0 / 400.0
LEG_HEIGHT_M = 0.176  # CG above ground when resting on the legs (springs compressed)
MAX_VOLTS = 16.8  # maxvolts of engine/f450_motor.xml: full 4S pack

# MIL-F-8785C probability-of-exceedance index used by JSBSim's milspec turbulence (atmosphere/turbulence/
# milspec/severity): light 1e-2 (3), moderate 1e-3 (4), severe 1e-5 (6).
TURBULENCE_SEVERITY = {"none": 0, "light": 3, "moderate": 4, "severe": 6}


@dataclass(frozen=True)
class Wind:
    """Steady wind (direction it blows *towards*, NED m/s) plus JSBSim MIL-SPEC turbulence.

    Parameters
    ----------
    north_mps, east_mps, down_mps : float
        Steady wind velocity in NED, m/s (|v| <= 30 m/s).
    turbulence : str
        ``none``, ``light``, ``moderate`` or ``severe`` (MIL-F-8785C exceedance levels).
    turbulence_wind_20ft_mps : float
        Wind speed at 20 ft AGL driving the turbulence intensity, m/s (0..30).
    """

    north_mps: float = 0.0
    east_mps: float = 0.0
    down_mps: float = 0.0
    turbulence: str = "none"
    turbulence_wind_20ft_mps: float = 0.0

    def __post_init__(self):
        speed = math.sqrt(self.north_mps**2 + self.east_mps**2 + self.down_mps**2)
        if not speed <= 30.0:
            raise ValueError(f"wind: speed {speed:.1f} m/s out of range 0..30 m/s")
        if self.turbulence not in TURBULENCE_SEVERITY:
            raise ValueError(f"wind.turbulence: {self.turbulence!r} not one of {sorted(TURBULENCE_SEVERITY)}")
        if not 0.0 <= self.turbulence_wind_20ft_mps <= 30.0:
            raise ValueError(f"wind.turbulence_wind_20ft_mps: {self.turbulence_wind_20ft_mps} out of 0..30 m/s")


@dataclass(frozen=True)
class BatteryConfig:
    """LiPo pack: open-circuit voltage from state of charge, ohmic sag and a polarisation RC.

    Parameters
    ----------
    cells : int
        Series cells (3..6; the F450 flies 4S).
    capacity_mah : float
        Capacity, mAh (500..30000).
    r0_ohm : float
        Ohmic internal resistance of the pack, ohm (0..0.5).
    r1_ohm, tau1_s : float
        Polarisation resistance (ohm) and its time constant (s) of the slow sag.
    initial_remaining : float
        State of charge at start, 0..1.
    avionics_current_a : float
        Constant draw of Pixhawk, GNSS, Jetson Orin NX and Pluto, A (0..10).
    """

    cells: int = 4
    capacity_mah: float = 5000.0
    r0_ohm: float = 0.040
    r1_ohm: float = 0.020
    tau1_s: float = 20.0
    initial_remaining: float = 1.0
    avionics_current_a: float = 1.2

    def __post_init__(self):
        if not 3 <= self.cells <= 6:
            raise ValueError(f"battery.cells: {self.cells} out of 3..6")
        if not 500.0 <= self.capacity_mah <= 30000.0:
            raise ValueError(f"battery.capacity_mah: {self.capacity_mah} out of 500..30000")
        if not (0.0 <= self.r0_ohm <= 0.5 and 0.0 <= self.r1_ohm <= 0.5 and self.tau1_s > 0.0):
            raise ValueError("battery: r0_ohm/r1_ohm must be in 0..0.5 ohm and tau1_s > 0")
        if not 0.0 <= self.initial_remaining <= 1.0:
            raise ValueError(f"battery.initial_remaining: {self.initial_remaining} out of 0..1")
        if not 0.0 <= self.avionics_current_a <= 10.0:
            raise ValueError(f"battery.avionics_current_a: {self.avionics_current_a} out of 0..10 A")


# LiPo cell open-circuit voltage vs state of charge (typical discharge curve at low rate)
_SOC = np.array([0.0, 0.05, 0.10, 0.20, 0.30, 0.40, 0.50, 0.60, 0.70, 0.80, 0.90, 1.0])
_OCV = np.array([3.27, 3.50, 3.61, 3.69, 3.73, 3.77, 3.81, 3.86, 3.92, 4.00, 4.08, 4.20])


def cell_ocv(soc: float) -> float:
    """Open-circuit voltage (V) of one LiPo cell at state of charge ``soc`` (0..1)."""
    return float(np.interp(soc, _SOC, _OCV))


def cell_soc(ocv: float) -> float:
    """State of charge (0..1) of one LiPo cell resting at ``ocv`` volts (inverse of :func:`cell_ocv`)."""
    return float(np.interp(ocv, _OCV, _SOC))


class Battery:
    """The pack's electrical state, stepped with the total current drawn (A) over ``dt`` (s)."""

    def __init__(self, cfg: BatteryConfig):
        self.cfg = cfg
        self.soc = cfg.initial_remaining
        self.v1 = 0.0
        self.current = 0.0
        self.consumed_mah = 0.0
        self.voltage = cfg.cells * cell_ocv(self.soc)
        # state of charge = soc0 - (consumed_mah - mah0) / capacity_mah; reinit() moves the origin
        self.capacity_mah = cfg.capacity_mah
        self.soc0 = cfg.initial_remaining
        self.mah0 = 0.0

    def reinit(self, resting_voltage: float, capacity_mah: float) -> None:
        """Re-initialise the charge as ArduPilot's SIM_BATT_VOLTAGE / SIM_BATT_CAP_AH do (SIM_Battery).

        Parameters
        ----------
        resting_voltage : float
            Pack voltage at rest (no load sag), V; clipped to the full pack (4.2 V a cell).  The state of charge
            becomes the one whose open-circuit voltage this is.
        capacity_mah : float
            Capacity from now on, mAh; 0 means unlimited (the charge no longer drops).
        """
        cells = self.cfg.cells
        self.soc0 = self.soc = cell_soc(min(max(resting_voltage, 0.0), cells * _OCV[-1]) / cells)
        self.mah0 = self.consumed_mah  # the monitor's consumed mAh keeps counting, as the autopilot's does
        self.capacity_mah = max(0.0, capacity_mah)
        self.voltage = max(0.0, cells * cell_ocv(self.soc) - self.current * self.cfg.r0_ohm - self.v1)

    def step(self, current_a: float, dt: float) -> float:
        cfg = self.cfg
        self.current = current_a
        self.consumed_mah += current_a * dt / 3.6
        if self.capacity_mah > 0.0:
            self.soc = max(0.0, self.soc0 - (self.consumed_mah - self.mah0) / self.capacity_mah)
        a = math.exp(-dt / cfg.tau1_s)
        self.v1 = a * self.v1 + (1.0 - a) * current_a * cfg.r1_ohm
        self.voltage = max(0.0, cfg.cells * cell_ocv(self.soc) - current_a * cfg.r0_ohm - self.v1)
        return self.voltage


@dataclass(frozen=True)
class FlightState:
    """Snapshot of the airframe (truth).  SI units; NED about home (:meth:`FlightModel.local_ned`); body FRD.

    ``quaternion`` is (w, x, y, z) rotating body to NED; ``specific_force_body`` is what an ideal
    accelerometer at the CG reads (m/s², about (0, 0, -9.8) at rest); ``gyro_body`` is (p, q, r) rad/s.
    """

    t: float
    lat_deg: float
    lon_deg: float
    alt_amsl_m: float
    position_ned: tuple[float, float, float]
    velocity_ned: tuple[float, float, float]
    quaternion: tuple[float, float, float, float]
    euler: tuple[float, float, float]
    gyro_body: tuple[float, float, float]
    specific_force_body: tuple[float, float, float]
    airspeed_mps: float
    motor_rpm: tuple[float, float, float, float]
    battery_voltage: float
    battery_current: float
    battery_remaining: float
    battery_consumed_mah: float
    on_ground: bool
    wind_ned: tuple[float, float, float] = field(default=(0.0, 0.0, 0.0))


def euler_to_quaternion(roll: float, pitch: float, yaw: float) -> tuple[float, float, float, float]:
    """ZYX Euler angles (rad) to the body→NED quaternion (w, x, y, z)."""
    cr, sr = math.cos(roll / 2), math.sin(roll / 2)
    cp, sp = math.cos(pitch / 2), math.sin(pitch / 2)
    cy, sy = math.cos(yaw / 2), math.sin(yaw / 2)
    q = (
        cr * cp * cy + sr * sp * sy,
        sr * cp * cy - cr * sp * sy,
        cr * sp * cy + sr * cp * sy,
        cr * cp * sy - sr * sp * cy,
    )
    return q if q[0] >= 0.0 else (-q[0], -q[1], -q[2], -q[3])


class FlightModel:
    """The JSBSim F450 stepped at 400 Hz.  See the module docstring for the contract.

    Parameters
    ----------
    home : (lat_deg, lon_deg, alt_m_amsl)
        Take-off point; the ground is flat at ``alt_m_amsl``.  ``self.home`` (the origin of ``position_ned``,
        as ArduPilot's home) is the resting CG, ``LEG_HEIGHT_M`` above that ground.
    rng : numpy.random.Generator
        Seeds JSBSim's turbulence generator (one draw at each reset).
    wind : Wind, optional
    battery : BatteryConfig, optional
    heading_deg : float
        Initial heading, degrees from north.
    """

    def __init__(self, home, rng: np.random.Generator | None = None, *, wind: Wind | None = None,
                 battery: BatteryConfig | None = None, heading_deg: float = 0.0):
        lat, lon, alt = (float(v) for v in home)
        if not (-85.0 <= lat <= 85.0 and -180.0 <= lon <= 180.0 and -400.0 <= alt <= 8000.0):
            raise ValueError(f"home: ({lat}, {lon}, {alt}) out of range (lat ±85°, lon ±180°, alt -400..8000 m)")
        self.ground_alt = alt
        # home: where the autopilot rests at the take-off point, LEG_HEIGHT_M above the ground at alt
        self.home = (lat, lon, alt + LEG_HEIGHT_M)
        self.rng = rng if rng is not None else np.random.default_rng(0)
        self.wind = wind or Wind()
        self.battery_config = battery or BatteryConfig()
        self.heading_deg = float(heading_deg)
        self.dt = DT
        # local tangent plane (first order) for fast NED: radii of curvature at home (WGS84)
        a, e2 = 6378137.0, 6.69437999014e-3
        s = math.sin(math.radians(lat))
        n_rad = a / math.sqrt(1 - e2 * s * s)
        m_rad = n_rad * (1 - e2) / (1 - e2 * s * s)
        self._k_north = m_rad + alt
        self._cos0 = math.cos(math.radians(lat))
        self._k_east = (n_rad + alt) * self._cos0
        self.fdm = None
        self.reset()

    # -- set-up -------------------------------------------------------------------------------------------
    def reset(self) -> None:
        """Rebuild the JSBSim instance: on the ground at home, level, battery as configured, t = 0."""
        os.environ.setdefault("JSBSIM_DEBUG", "0")
        fdm = jsbsim.FGFDMExec(None)
        fdm.set_debug_level(0)
        ok = fdm.load_model_with_paths(MODEL, str(AIRCRAFT_DIR), str(AIRCRAFT_DIR / MODEL / "engine"),
                                       str(AIRCRAFT_DIR / MODEL / "systems"))
        if not ok:
            raise RuntimeError(f"JSBSim could not load {AIRCRAFT_DIR / MODEL / (MODEL + '.xml')}")
        fdm.set_dt(self.dt)
        lat, lon, alt = self.home[0], self.home[1], self.ground_alt
        fdm["simulation/randomseed"] = int(self.rng.integers(0, 2**31 - 1))
        fdm["ic/lat-geod-deg"] = lat
        fdm["ic/long-gc-deg"] = lon
        fdm["ic/terrain-elevation-ft"] = alt / FT
        fdm["ic/h-agl-ft"] = LEG_HEIGHT_M / FT
        fdm["ic/psi-true-deg"] = self.heading_deg
        for k in ("ic/u-fps", "ic/v-fps", "ic/w-fps", "ic/p-rad_sec", "ic/q-rad_sec", "ic/r-rad_sec"):
            fdm[k] = 0.0
        if not fdm.run_ic():
            raise RuntimeError("JSBSim run_ic failed for the F450")
        w = self.wind
        fdm["atmosphere/wind-north-fps"] = w.north_mps / FT
        fdm["atmosphere/wind-east-fps"] = w.east_mps / FT
        fdm["atmosphere/wind-down-fps"] = w.down_mps / FT
        sev = TURBULENCE_SEVERITY[w.turbulence]
        if sev:
            fdm["atmosphere/turb-type"] = 3  # ttMilspec: Dryden spectra, MIL-F-8785C
            fdm["atmosphere/turbulence/milspec/windspeed_at_20ft_AGL-fps"] = w.turbulence_wind_20ft_mps / FT
            fdm["atmosphere/turbulence/milspec/severity"] = sev
        self.fdm = fdm
        pm = fdm.get_property_manager()
        self._pm = pm
        self._set = [pm.get_node(f"fcs/throttle-cmd-norm[{i}]").set_double_value for i in range(4)]
        self._amps = [self.getter(f"propulsion/engine[{i}]/current-amperes") for i in range(4)]
        self._duty = [self.getter(f"systems/esc/duty[{i}]") for i in range(4)]
        self._set_vratio = pm.get_node("systems/battery/voltage-ratio").set_double_value
        self._set_wind = [pm.get_node(f"atmosphere/wind-{a}-fps").set_double_value for a in ("north", "east", "down")]
        self._h_agl = self.getter("position/h-agl-ft")
        self.motor_mul = None  # SIM_ENGINE_FAIL/MUL: factor on each motor's command, None = all 1
        self.sim_wind = None  # SIM_WIND_*: see set_sim_wind
        self.sim_wind_ned = [0.0, 0.0, 0.0]  # the SIM_* part of the wind now (filtered + turbulence), NED m/s
        self._sw_steady = [0.0, 0.0, 0.0]
        self._turb = [0.0, 0.0, 0.0]  # horizontal speed, azimuth (deg), vertical speed
        self.battery = Battery(self.battery_config)
        self._set_vratio(self.battery.voltage / MAX_VOLTS)
        self.t = 0.0
        self._n = 0
        self.throttles = (0.0, 0.0, 0.0, 0.0)
        # settle on the legs
        for _ in range(40):
            fdm.run()

    def getter(self, prop: str):
        """A bound, cheap reader (no string lookup per call) of JSBSim property ``prop``."""
        node = self._pm.get_node(prop)
        if node is None:
            raise KeyError(f"JSBSim F450 has no property {prop!r}")
        return node.get_double_value

    # -- stepping -----------------------------------------------------------------------------------------
    def step(self, throttles) -> None:
        """Advance one step (``dt`` = 1/400 s) with ESC commands ``throttles[4]`` in 0..1 (clipped)."""
        s = self._set
        m1, m2, m3, m4 = throttles
        mm = self.motor_mul
        if mm is not None:  # SIM_ENGINE_FAIL: the ESC command scaled, as SITL scales the PWM above 1000 us
            m1, m2, m3, m4 = m1 * mm[0], m2 * mm[1], m3 * mm[2], m4 * mm[3]
        if self.sim_wind is not None:
            self._step_sim_wind()
        s[0](m1 if 0.0 <= m1 <= 1.0 else (0.0 if not m1 > 0.0 else 1.0))  # NaN → 0
        s[1](m2 if 0.0 <= m2 <= 1.0 else (0.0 if not m2 > 0.0 else 1.0))
        s[2](m3 if 0.0 <= m3 <= 1.0 else (0.0 if not m3 > 0.0 else 1.0))
        s[3](m4 if 0.0 <= m4 <= 1.0 else (0.0 if not m4 > 0.0 else 1.0))
        self.throttles = throttles
        self.fdm.run()
        self._n += 1
        self.t = self._n * self.dt
        if self._n % 8 == 0:  # battery at 50 Hz
            amps, duty = self._amps, self._duty
            current = self.battery_config.avionics_current_a
            for i in range(4):
                current += abs(amps[i]()) * duty[i]()
            self._set_vratio(self.battery.step(current, 8 * self.dt) / MAX_VOLTS)

    # -- SIM_WIND_* (ArduPilot SITL's wind, on top of the scenario's) ----------------------------------------
    def set_sim_wind(self, speed: float, dir_from_deg: float, dir_z_deg: float, turbulence: float, tc_s: float,
                     profile: int, profile_alt_m: float, profile_coef: float) -> None:
        """Set ArduPilot SITL's wind (SIM_WIND_SPD/DIR/DIR_Z/TURB/TC/T/T_ALT/T_COEF), added to :attr:`wind`.

        The steady part follows ``speed`` from ``dir_from_deg`` (true, direction it comes from) scaled by the
        altitude profile of SIM_WIND_T and approaches it with time constant ``tc_s``; ``turbulence`` (m/s) adds
        ArduPilot's random variation (``Aircraft::update_wind``: speed and azimuth random walks through a 0.98
        IIR at 1200 Hz, i.e. a standard deviation of about ``turbulence`` m/s and a 42 ms correlation time,
        reproduced here at 400 Hz), off while on the ground.  Applied from the next step.
        """
        from .sim_params import sim_wind_ned

        self.sim_wind = (sim_wind_ned(1.0, dir_from_deg, dir_z_deg), speed, turbulence, tc_s, profile,
                         profile_alt_m, profile_coef)
        if turbulence > 0.0 and not hasattr(self, "_turb_rng"):
            self._turb_rng = self.rng.spawn(1)[0]  # its own stream: the turbulence seed draws stay as they were
            self._turb_block, self._turb_i = [], 0

    def _step_sim_wind(self) -> None:
        from .sim_params import TURB_IIR, wind_profile_speed

        unit, speed, turb, tc, prof, t_alt, coef = self.sim_wind
        dt = self.dt
        alt = self._h_agl() * FT - LEG_HEIGHT_M
        sp = wind_profile_speed(speed, alt, prof, t_alt, coef)
        k = 1.0 if tc <= 0.0 else 1.0 - math.exp(-dt / tc)
        st = self._sw_steady
        for i in range(3):
            st[i] += (unit[i] * sp - st[i]) * k
        tb = self._turb
        if turb > 0.0 and alt > 0.05:
            if self._turb_i >= len(self._turb_block):
                self._turb_block = self._turb_rng.standard_normal((4096, 3)).tolist()
                self._turb_i = 0
            z = self._turb_block[self._turb_i]
            self._turb_i += 1
            a = TURB_IIR ** (1200.0 * dt)  # the same filter per second as SITL's 1200 Hz loop
            g = 10.0 * turb * (1.0 - TURB_IIR) * math.sqrt((1.0 - a * a) / (1.0 - TURB_IIR * TURB_IIR))
            tb[0] = a * tb[0] + g * z[0]
            tb[1] += 2.0 * z[1] * math.sqrt(1200.0 * dt)  # azimuth random walk, deg
            tb[2] = a * tb[2] + g * z[2]
        elif turb <= 0.0:
            tb[0] = tb[2] = 0.0
        az = math.radians(tb[1])
        w = self.sim_wind_ned
        w[0] = st[0] - math.cos(az) * tb[0]
        w[1] = st[1] - math.sin(az) * tb[0]
        w[2] = st[2] - tb[2]
        base = self.wind
        self._set_wind[0]((base.north_mps + w[0]) / FT)
        self._set_wind[1]((base.east_mps + w[1]) / FT)
        self._set_wind[2]((base.down_mps + w[2]) / FT)
        if speed == 0.0 and turb <= 0.0 and abs(st[0]) + abs(st[1]) + abs(st[2]) < 1e-6:
            self.sim_wind = None  # decayed: back to the scenario's wind alone
            self._sw_steady = [0.0, 0.0, 0.0]
            self.sim_wind_ned = [0.0, 0.0, 0.0]
            self._set_wind[0](base.north_mps / FT)
            self._set_wind[1](base.east_mps / FT)
            self._set_wind[2](base.down_mps / FT)

    # -- state --------------------------------------------------------------------------------------------
    def local_ned(self, lat_rad: float, lon_rad: float, alt_m: float) -> tuple[float, float, float]:
        """NED (m) about home in ArduPilot's flat-Earth convention (``Location::get_distance_NED``).

        North and east from the latitude/longitude differences (longitude scaled at the mean latitude), down
        from the altitude difference.  Within 1 km of home it differs from pymap3d's tangent-plane NED by less
        than 0.1 % horizontally; vertically it ignores the Earth's curvature, as ArduPilot does.
        """
        lat0, lon0, alt0 = self.home
        lat0r = math.radians(lat0)
        return ((lat_rad - lat0r) * self._k_north,
                (lon_rad - math.radians(lon0)) * self._k_east * math.cos(0.5 * (lat_rad + lat0r)) / self._cos0,
                alt0 - alt_m)

    def state(self) -> FlightState:
        """Full snapshot (truth).  Costs ~30 property reads; use :meth:`getter` for per-step reads."""
        f = self.fdm
        lat = f["position/lat-geod-deg"]
        lon = f["position/long-gc-deg"]
        alt = f["position/h-sl-meters"]
        n, e, d = self.local_ned(math.radians(lat), math.radians(lon), alt)
        roll, pitch, yaw = f["attitude/phi-rad"], f["attitude/theta-rad"], f["attitude/psi-rad"]
        sf = (f["accelerations/a-pilot-x-ft_sec2"] * FT, f["accelerations/a-pilot-y-ft_sec2"] * FT,
              f["accelerations/a-pilot-z-ft_sec2"] * FT)
        b = self.battery
        return FlightState(
            t=self.t, lat_deg=lat, lon_deg=lon, alt_amsl_m=alt,
            position_ned=(float(n), float(e), float(d)),
            velocity_ned=(f["velocities/v-north-fps"] * FT, f["velocities/v-east-fps"] * FT,
                          f["velocities/v-down-fps"] * FT),
            quaternion=euler_to_quaternion(roll, pitch, yaw),
            euler=(roll, pitch, yaw),
            gyro_body=(f["velocities/p-rad_sec"], f["velocities/q-rad_sec"], f["velocities/r-rad_sec"]),
            specific_force_body=sf,
            airspeed_mps=f["velocities/vt-fps"] * FT,
            motor_rpm=tuple(f[f"propulsion/engine[{i}]/propeller-rpm"] for i in range(4)),
            battery_voltage=b.voltage, battery_current=b.current, battery_remaining=b.soc,
            battery_consumed_mah=b.consumed_mah,
            on_ground=f["position/h-agl-ft"] * FT < LEG_HEIGHT_M + 0.02,
            wind_ned=(f["atmosphere/total-wind-north-fps"] * FT, f["atmosphere/total-wind-east-fps"] * FT,
                      f["atmosphere/total-wind-down-fps"] * FT),
        )

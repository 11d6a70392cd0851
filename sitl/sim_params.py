"""ArduPilot SITL's ``SIM_*`` fault parameters on the built-in vehicle: names, defaults, ranges and effects.

A field team rehearses failures from its ground station by PARAM_SET of the names ArduPilot's SITL uses; the
harness's fault events (``SitlVehicle.set_param``) go the same way.  The table follows ArduPilot master as of
the per-instance GNSS parameters (ArduPilot PR #28578, 4.7-dev; 4.5 and older called them SIM_GPS_DISABLE,
SIM_GPS_GLITCH_X, ...), read from

* ``libraries/SITL/SITL.cpp``      ``SIM::var_info`` (ENGINE_MUL, ENGINE_FAIL, WIND_SPD/DIR/TURB/TC,
  BATT_VOLTAGE, BATT_CAP_AH, RC_FAIL) and ``var_info2`` (WIND_DIR_Z, WIND_T, WIND_T_ALT, WIND_T_COEF);
* ``libraries/SITL/SIM_GPS.cpp``   ``SIM::GPSParms::var_info`` (group ``GPS1_``: ENABLE, NUMSATS, GLTCH) and
  ``GPS::update`` (how the glitch is added: X/Y in *degrees* of latitude/longitude, Z in metres of altitude);
* ``libraries/SITL/SIM_Aircraft.cpp`` ``Aircraft::update_wind`` (wind vector, turbulence) and
  ``SITL_State_common`` (the motor command of each motor in the ENGINE_FAIL mask scaled by ENGINE_MUL).

ArduPilot gives most SIM_* no range; the ranges here are what this vehicle can represent.  Where ArduPilot's
default describes its own 3S model (SIM_BATT_VOLTAGE 12.6 V, SIM_BATT_CAP_AH 0 = unlimited) the vehicle starts
from its configured pack instead (:func:`pack_defaults`): ArduPilot documents the voltage as "defaults to and
clipped to the battery model's maximum voltage".

:class:`SimFaults` subscribes to :class:`sitl.autopilot.Params` and applies each change to the flight model and
the sensors before the next physics step (the endpoint applies PARAM_SET between steps), so a run with the
same parameter changes at the same sim times is the same to the bit; with every SIM_* at its default nothing is
touched.
"""

from __future__ import annotations

import math

from .params import ParamSpec

SIM_PARAM_SPECS: dict[str, ParamSpec] = {
    # libraries/SITL/SIM_GPS.cpp, SIM::GPSParms (group SIM_GPS1_)
    "SIM_GPS1_ENABLE": ParamSpec(1, 0, 1, True, "GNSS receiver 1: 0 disabled (no lock, 3 satellites), 1 enabled"),
    "SIM_GPS1_NUMSATS": ParamSpec(10, 0, 50, True, "satellites in view; below 4 there is no 3-D fix"),
    "SIM_GPS1_GLTCH_X": ParamSpec(0, -1, 1, False, "deg of latitude added to the reported position (glitch)"),
    "SIM_GPS1_GLTCH_Y": ParamSpec(0, -1, 1, False, "deg of longitude added to the reported position (glitch)"),
    "SIM_GPS1_GLTCH_Z": ParamSpec(0, -1000, 1000, False, "m added to the reported altitude (glitch, up)"),
    # libraries/SITL/SITL.cpp, SIM::var_info
    "SIM_BATT_VOLTAGE": ParamSpec(16.8, 0, 100, False,
                                  "V resting voltage of the pack; a change re-initialises its state of charge"),
    "SIM_BATT_CAP_AH": ParamSpec(5.0, 0, 100, False,
                                 "Ah capacity of the pack (0: unlimited); a change re-initialises the charge"),
    "SIM_ENGINE_FAIL": ParamSpec(0, 0, 15, True, "bitmask of motors (bit 0 = motor 1) scaled by SIM_ENGINE_MUL"),
    "SIM_ENGINE_MUL": ParamSpec(0, 0, 1, False, "factor on the command of the motors in SIM_ENGINE_FAIL"),
    "SIM_WIND_SPD": ParamSpec(0, 0, 30, False, "m/s wind speed (added to the scenario's [wind])"),
    "SIM_WIND_DIR": ParamSpec(180, -360, 360, False, "deg true, direction the wind comes FROM"),
    "SIM_WIND_TURB": ParamSpec(0, 0, 10, False, "m/s random wind variation (ArduPilot's turbulence)"),
    "SIM_WIND_TC": ParamSpec(5, 0, 60, False, "s time constant over which wind changes take effect"),
    # libraries/SITL/SITL.cpp, SIM::var_info2
    "SIM_WIND_DIR_Z": ParamSpec(0, -90, 90, False, "deg vertical direction: 0 horizontal, 90 pure updraft"),
    "SIM_WIND_T": ParamSpec(0, 0, 2, True, "wind profile: 0 square law below SIM_WIND_T_ALT, 1 none, 2 linear"),
    "SIM_WIND_T_ALT": ParamSpec(60, 1, 1000, False, "m altitude where the wind reaches full strength"),
    "SIM_WIND_T_COEF": ParamSpec(0.01, -1, 1, False, "linear profile: wind += (alt - SIM_WIND_T_ALT) x this"),
    "SIM_RC_FAIL": ParamSpec(0, 0, 2, True, "RC failure: 0 none, 1 no pulses, 2 all neutral, throttle 950 us"),
}

WIND_TYPE_SQRT, WIND_TYPE_NO_LIMIT, WIND_TYPE_COEF = 0, 1, 2
TURB_IIR = 0.98  # Aircraft::update_wind: iir_coef of the turbulence filter (per physics step)


def pack_defaults(battery_config) -> dict[str, float]:
    """SIM_BATT_VOLTAGE / SIM_BATT_CAP_AH describing the configured pack (its resting voltage and capacity)."""
    from .flight_model import cell_ocv

    return {"SIM_BATT_VOLTAGE": round(battery_config.cells * cell_ocv(battery_config.initial_remaining), 3),
            "SIM_BATT_CAP_AH": battery_config.capacity_mah / 1000.0}


def wind_profile_speed(speed: float, alt_m: float, wind_type: int, t_alt: float, coef: float) -> float:
    """Wind speed (m/s) at ``alt_m`` above home under ArduPilot's SIM_WIND_T profile (SITL_State_common)."""
    if wind_type == WIND_TYPE_SQRT:
        if alt_m < t_alt:
            return speed * math.sqrt(max(alt_m / t_alt, 0.0))
        return speed
    if wind_type == WIND_TYPE_COEF:
        return speed + (alt_m - t_alt) * coef
    return speed


def sim_wind_ned(speed: float, dir_from_deg: float, dir_z_deg: float) -> tuple[float, float, float]:
    """NED velocity (m/s) of the air mass for ArduPilot's SIM_WIND_SPD / DIR (from) / DIR_Z (90 = updraft)."""
    d, z = math.radians(dir_from_deg), math.radians(dir_z_deg)
    # Aircraft::update_wind builds (cos d cos z, sin d cos z, sin z) * speed and negates it ("opposite sense")
    return (-math.cos(d) * math.cos(z) * speed, -math.sin(d) * math.cos(z) * speed, -math.sin(z) * speed)


class SimFaults:
    """Applies SIM_* parameter changes to a :class:`FlightModel` and :class:`Sensors` (via ``params.listeners``).

    Parameters
    ----------
    params : sitl.autopilot.Params
    fm : sitl.flight_model.FlightModel
    sensors : sitl.sensors.Sensors
    pilot : sitl.pilot_input.PilotInput, optional
        Receives SIM_RC_FAIL.
    """

    def __init__(self, params, fm, sensors, pilot=None):
        self.params, self.fm, self.sensors, self.pilot = params, fm, sensors, pilot
        params.listeners.append(self._on_param)

    def _on_param(self, name: str, value: float) -> None:
        if not name.startswith("SIM_"):
            return
        p = self.params
        if name == "SIM_GPS1_ENABLE":
            self.sensors.gnss_enabled = bool(value)
        elif name == "SIM_GPS1_NUMSATS":
            self.sensors.numsats = int(value)
        elif name.startswith("SIM_GPS1_GLTCH_"):
            self.sensors.glitch = (p["SIM_GPS1_GLTCH_X"], p["SIM_GPS1_GLTCH_Y"], p["SIM_GPS1_GLTCH_Z"])
        elif name in ("SIM_BATT_VOLTAGE", "SIM_BATT_CAP_AH"):
            self.fm.battery.reinit(p["SIM_BATT_VOLTAGE"], p["SIM_BATT_CAP_AH"] * 1000.0)
        elif name in ("SIM_ENGINE_FAIL", "SIM_ENGINE_MUL"):
            mask, mul = int(p["SIM_ENGINE_FAIL"]), p["SIM_ENGINE_MUL"]
            self.fm.motor_mul = tuple(mul if mask >> i & 1 else 1.0 for i in range(4)) if mask else None
        elif name.startswith("SIM_WIND_"):
            self.fm.set_sim_wind(p["SIM_WIND_SPD"], p["SIM_WIND_DIR"], p["SIM_WIND_DIR_Z"], p["SIM_WIND_TURB"],
                                 p["SIM_WIND_TC"], int(p["SIM_WIND_T"]), p["SIM_WIND_T_ALT"], p["SIM_WIND_T_COEF"])
        elif name == "SIM_RC_FAIL" and self.pilot is not None:
            self.pilot.set_rc_fail(int(value))

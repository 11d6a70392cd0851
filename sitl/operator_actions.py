"""What a ground station asks of the vehicle, named for the run's event stream (design.md, "Rehearsal": every
operator action is logged).

:func:`describe` turns a message that arrived on a ground-station link (role ``gcs``) into ``(action, detail)`` or
None when it is no operator action (heartbeats, stream and parameter requests, mission downloads, acknowledgements).
Actions: ``set_mode`` (SET_MODE and MAV_CMD_DO_SET_MODE: ``mode``), ``arm`` / ``disarm`` (``force``), ``takeoff``,
``land``, ``rtl``, ``reposition`` (``lat``, ``lon``, ``alt``), ``pause`` / ``resume`` (MAV_CMD_DO_PAUSE_CONTINUE, to
the vehicle or to the onboard computer: ``target_component``), ``command`` (any other MAV_CMD: ``command`` name),
``position_target``, ``mission_upload`` (``count``), ``param_set`` (``name``, ``value``; not the SIM_* faults, which
are ``param`` events of their own), ``sticks`` (RC_CHANNELS_OVERRIDE / MANUAL_CONTROL: only the first message of a
burst, see :class:`OperatorTap`).
"""

from __future__ import annotations

import math
from collections.abc import Callable
from typing import Any

from pymavlink.dialects.v20 import ardupilotmega as mavlink

from .autopilot import MODE_NAMES

M = mavlink
STICKS_QUIET_S = 5.0  # a stick message after this long without one starts a new "sticks" action

_CMD = {
    M.MAV_CMD_COMPONENT_ARM_DISARM: None,  # arm / disarm, by param1
    M.MAV_CMD_DO_SET_MODE: "set_mode",
    M.MAV_CMD_NAV_TAKEOFF: "takeoff",
    M.MAV_CMD_NAV_LAND: "land",
    M.MAV_CMD_NAV_RETURN_TO_LAUNCH: "rtl",
    M.MAV_CMD_DO_REPOSITION: "reposition",
    M.MAV_CMD_DO_PAUSE_CONTINUE: None,  # pause / resume, by param1
    M.MAV_CMD_MISSION_START: "mission_start",
    M.MAV_CMD_DO_CHANGE_SPEED: "change_speed",
}
_NOT_ACTIONS = {M.MAV_CMD_REQUEST_MESSAGE, M.MAV_CMD_SET_MESSAGE_INTERVAL, M.MAV_CMD_GET_MESSAGE_INTERVAL,
                M.MAV_CMD_REQUEST_AUTOPILOT_CAPABILITIES, M.MAV_CMD_GET_HOME_POSITION,
                M.MAV_CMD_REQUEST_PROTOCOL_VERSION}


def _num(x: float) -> float | None:
    return float(x) if math.isfinite(x) else None


def _command(msg) -> tuple[str, dict[str, Any]] | None:
    cmd = int(msg.command)
    if cmd in _NOT_ACTIONS:
        return None
    p1, p2 = float(msg.param1), float(msg.param2)
    detail: dict[str, Any] = {"target_component": int(msg.target_component)}
    if cmd == M.MAV_CMD_COMPONENT_ARM_DISARM:
        return ("arm" if p1 == 1 else "disarm"), {**detail, "force": abs(p2 - 21196) < 0.5}
    if cmd == M.MAV_CMD_DO_PAUSE_CONTINUE:
        return ("resume" if p1 == 1 else "pause"), detail
    if cmd == M.MAV_CMD_DO_SET_MODE:
        return "set_mode", {**detail, "mode": MODE_NAMES.get(int(p2), str(int(p2)))}
    if cmd == M.MAV_CMD_DO_REPOSITION:
        if msg.get_type() == "COMMAND_INT":
            lat, lon, alt = msg.x / 1e7, msg.y / 1e7, float(msg.z)
        else:
            lat, lon, alt = float(msg.param5), float(msg.param6), float(msg.param7)
        return "reposition", {**detail, "lat": _num(lat), "lon": _num(lon), "alt": _num(alt)}
    name = _CMD.get(cmd)
    if name is None:
        entry = M.enums["MAV_CMD"].get(cmd)
        return "command", {**detail, "command": entry.name if entry is not None else cmd}
    return name, detail


def describe(msg) -> tuple[str, dict[str, Any]] | None:
    """``(action, detail)`` of a ground station's message, or None (see the module docstring)."""
    mtype = msg.get_type()
    if mtype == "SET_MODE":
        return "set_mode", {"mode": MODE_NAMES.get(int(msg.custom_mode), str(msg.custom_mode))}
    if mtype in ("COMMAND_LONG", "COMMAND_INT"):
        return _command(msg)
    if mtype in ("SET_POSITION_TARGET_GLOBAL_INT", "SET_POSITION_TARGET_LOCAL_NED"):
        return "position_target", {"frame": int(msg.coordinate_frame)}
    if mtype == "MISSION_COUNT":
        return "mission_upload", {"count": int(msg.count), "mission_type": int(getattr(msg, "mission_type", 0))}
    if mtype == "PARAM_SET":
        name = msg.param_id.split("\0", 1)[0] if isinstance(msg.param_id, str) else str(msg.param_id)
        if name.startswith("SIM_"):
            return None
        return "param_set", {"name": name, "value": _num(float(msg.param_value))}
    if mtype in ("RC_CHANNELS_OVERRIDE", "MANUAL_CONTROL"):
        return "sticks", {"message": mtype}
    return None


class OperatorTap:
    """Calls ``sink(t, action, detail)`` for each operator action of a ground-station link; a burst of stick
    messages (RC override at 10–50 Hz) is one ``sticks`` action until :data:`STICKS_QUIET_S` pass without one."""

    def __init__(self, sink: Callable[[float, str, dict[str, Any]], None]):
        self.sink = sink
        self._sticks_t: float | None = None

    def __call__(self, t: float, link_name: str, msg) -> None:
        try:
            d = describe(msg)
        except Exception:  # noqa: BLE001 - a message we cannot name is not worth a failure
            return
        if d is None:
            return
        action, detail = d
        if action == "sticks":
            last, self._sticks_t = self._sticks_t, t
            if last is not None and 0.0 <= t - last < STICKS_QUIET_S:
                return
        try:
            self.sink(t, action, {**detail, "link": link_name,
                                  "sysid": int(msg.get_srcSystem()), "compid": int(msg.get_srcComponent())})
        except Exception:  # noqa: BLE001 - logging an action must never stop the vehicle's input
            return

"""The parameter protocol of the SITL vehicle, and the one place the vehicle's own ids are read from parameters.

PARAM_REQUEST_LIST (the banner as STATUSTEXT first, as ArduPilot, then every parameter, 10 per service call),
PARAM_REQUEST_READ (by index or name), PARAM_SET (answered with the value held, refused values with a
STATUSTEXT), over the vehicle's :class:`sitl.params.Params` (ArduCopter 4.6.3's table with SITL's SIM_* and the
pilot-input extras), each PARAM_VALUE with the type ArduCopter sends it as. ``MAV1_*`` (4.7) is an alias of ``SR0_*``.

:func:`vehicle_sysid` and :func:`gcs_sysid` read the system ids under ArduCopter 4.7's names (MAV_SYSID,
MAV_GCS_SYSID) or the older ones (SYSID_THISMAV, SYSID_MYGCS), whichever the parameter table has.
"""

from __future__ import annotations

from .mavlink_messages import BANNER

SYSID_PARAMS = ("MAV_SYSID", "SYSID_THISMAV")  # ArduCopter 4.7 renamed SYSID_THISMAV to MAV_SYSID
GCS_SYSID_PARAMS = ("MAV_GCS_SYSID", "SYSID_MYGCS")


def _first(params, names: tuple[str, ...], default: float) -> float:
    for name in names:
        try:
            return params[name]
        except KeyError:
            continue
    return default


def vehicle_sysid(params) -> int:
    """The vehicle's MAVLink system id (MAV_SYSID, formerly SYSID_THISMAV; 1 when neither exists)."""
    return int(_first(params, SYSID_PARAMS, 1))


def gcs_sysid(params) -> int:
    """The ground station's system id whose heartbeat feeds the GCS failsafe (MAV_GCS_SYSID / SYSID_MYGCS)."""
    return int(_first(params, GCS_SYSID_PARAMS, 255))


class ParamProtocol:
    """PARAM_* handlers (mixin; needs ``self.ap``, ``self._send``, ``self._text``)."""

    def _msg_param_value(self, link, name):
        idx = self.ap.params.names.index(name)
        ptype = self.ap.params.mav_type(name)
        return link.mav.param_value_encode(name.encode(), self.ap.params[name], ptype, len(self.ap.params.names),
                                           idx)

    def _on_param_request_list(self, link, msg):
        for text in BANNER:  # ArduPilot sends its banner when a GCS fetches parameters
            self._text(link, 6, text)
        link.param_queue.extend(self.ap.params.names)

    def _on_param_request_read(self, link, msg):
        names = self.ap.params.names
        if msg.param_index >= 0:
            if msg.param_index < len(names):
                link.param_queue.append(names[msg.param_index])
            return
        name = self.ap.params.canonical(_pid(msg.param_id))
        if name in self.ap.params:
            self._send(link, self._msg_param_value(link, name))

    def _on_param_set(self, link, msg):
        name = self.ap.params.canonical(_pid(msg.param_id))
        ok, why = self.ap.params.set(name, msg.param_value)
        if name in self.ap.params:
            if not ok:
                self._text(link, 3, f"Param {name}: {why}")
            self._send(link, self._msg_param_value(link, name))  # ArduPilot answers with the value it holds
        else:
            self._text(link, 3, f"Param {name[:30]}: unknown")


def _pid(param_id) -> str:
    if isinstance(param_id, bytes):
        param_id = param_id.decode("ascii", "replace")
    return param_id.split("\0", 1)[0].strip()

"""``hil view`` of a field log: a flight.mcap alone (the real UAV's, no world.mcap), on the same page (docs/view.md).

No truth layer and no scenario: the map is the mission's (its search area, the area centre as the origin of the
page's ENU frame, home where the UAV's first fix was), the mission from ``mission.toml`` next to the log, else the
log's ``/mission/config`` topic. The UAV comes from what onboard received: ``/uav/fix`` (position), ATTITUDE (yaw),
HEARTBEAT (mode, arming), GPS_RAW_INT (GNSS), SYS_STATUS (battery) on ``/mavlink/in``; onboard's guided targets
from SET_POSITION_TARGET_GLOBAL_INT on ``/mavlink/out``; the estimates, phases, operator actions and γ maps as
for a harness run.
"""

from __future__ import annotations

import json
import math
from pathlib import Path
from typing import Any

FIX = {0: "no GPS", 1: "no fix", 2: "2D", 3: "3D", 4: "DGPS", 5: "RTK float", 6: "RTK fixed"}


def field_mission(flight_path: Path):
    """The mission of a field log: ``mission.toml`` next to it, else its ``/mission/config`` topic."""
    from onboard.log import iter_topic
    from onboard.mission_config import MissionConfig, load_mission
    from tools.view_playback import PlaybackError

    sibling = flight_path.parent / "mission.toml"
    try:
        if sibling.is_file():
            return load_mission(sibling)
        for _, v in iter_topic(flight_path, "/mission/config"):
            return MissionConfig.from_dict(v, source=f"{flight_path} /mission/config")
    except ValueError as exc:
        raise PlaybackError(f"{flight_path}: its mission: {exc}") from None
    raise PlaybackError(f"{flight_path}: no mission (no mission.toml next to it, no /mission/config topic in it)")


def field_scene(cfg, home: list[float]) -> dict[str, Any]:
    """The page's map of a mission alone (mission ENU about the area centre, m): area, home, planned path; no
    obstacles, gNB or UEs (the field knows none)."""
    area = [[float(e), float(n)] for e, n in cfg.area.polygon_enu]
    return {"v": 1, "name": cfg.name, "seed": "field", "field": True, "area": area, "obstacles": [], "home": home,
            "fence": {"enabled": False}, "gnb": None, "mission_origin": [0.0, 0.0], "ues": [],
            "planned": [home[:2], [0.0, 0.0], *area, *area[:1]], "time_limit_s": None, "faults": []}


def field_recording(flight_path: str | Path) -> dict[str, Any]:
    """A field log as the page's recording (format of ``tools.view_playback.recording``; no truth)."""
    from onboard.gamma_map import GammaGrid
    from onboard.log import iter_records
    from tools.view_playback import PlaybackError, _changes, gamma_history
    from tools.view_state import ue_entries

    fp = Path(flight_path)
    cfg = field_mission(fp)
    area = cfg.area

    def to_enu(d):
        if d.get("east") is not None and d.get("north") is not None:
            return [float(d["east"]), float(d["north"])]
        if d.get("lat") is not None and d.get("lon") is not None:
            e, n = area.to_enu(float(d["lat"]), float(d["lon"]))
            return [float(e), float(n)]
        return None

    to_enu.origin = (0.0, 0.0)
    uav: dict[str, list] = {k: [] for k in ("t", "east", "north", "up", "yaw_deg", "battery_voltage",
                                             "battery_pct", "sag_v")}
    yaw, volt, pct, v_max = 0.0, None, None, 0.0
    modes, gnss, targets, estimates, phases, events = [], [], [], [], [], []
    try:
        for ch, msg in iter_records(fp):
            if ch.message_encoding != "json" or ch.topic not in ("/uav/fix", "/mavlink/in", "/mavlink/out",
                                                                 "/estimates", "/mission/state", "/operator"):
                continue
            m = json.loads(msg.data)
            t = msg.log_time * 1e-9
            if ch.topic == "/uav/fix":
                e, n = area.to_enu(m["latitude"], m["longitude"])
                for k, v in (("t", t), ("east", e), ("north", n), ("up", m["altitude"] - area.ground_alt_m),
                             ("yaw_deg", yaw), ("battery_voltage", volt), ("battery_pct", pct),
                             ("sag_v", None if volt is None else v_max - volt)):
                    uav[k].append(None if v is None else round(float(v), 3))
            elif ch.topic == "/mavlink/in":
                typ = m.get("mavpackettype")
                if typ == "ATTITUDE":
                    yaw = math.degrees(m["yaw"]) % 360.0
                elif typ == "HEARTBEAT" and m.get("type") != 6:
                    from pymavlink import mavutil

                    modes.append({"t": t, "mode": mavutil.mode_mapping_acm.get(int(m["custom_mode"]),
                                                                              str(m["custom_mode"])),
                                  "armed": bool(int(m["base_mode"]) & 128)})
                elif typ == "GPS_RAW_INT":
                    gnss.append({"t": t, "gnss": {"fix_type": int(m["fix_type"]), "fix": FIX.get(int(m["fix_type"]),
                                                                                                 "?"),
                                                  "satellites": int(m["satellites_visible"])}})
                elif typ == "SYS_STATUS":
                    volt = m["voltage_battery"] / 1000.0 if m.get("voltage_battery") not in (None, 65535) else None
                    pct = m.get("battery_remaining") if m.get("battery_remaining", -1) >= 0 else None
                    v_max = max(v_max, volt or 0.0)
            elif ch.topic == "/mavlink/out" and m.get("mavpackettype") == "SET_POSITION_TARGET_GLOBAL_INT":
                targets.append({"t": t, "target": to_enu({"lat": m["lat_int"] * 1e-7, "lon": m["lon_int"] * 1e-7})})
            elif ch.topic == "/estimates":
                estimates.append({"t": m["t"], "ues": ue_entries(m.get("ues") or [], to_enu)})
            elif ch.topic == "/mission/state":
                phases.append({"t": m["t"], "phase": m["phase"]})
                events.append({"t": m["t"], "kind": "phase", "name": m["phase"], "source": "onboard", "detail": {}})
            elif ch.topic == "/operator":
                events.append({"t": m["t"], "kind": "operator", "name": str(m.get("action")),
                               "source": str(m.get("by") or "operator"), "detail": m.get("detail") or {}})
    except (OSError, ValueError, KeyError) as exc:  # a log cut short: what was read
        if not uav["t"]:
            raise PlaybackError(f"{fp}: {exc}") from None
    if not uav["t"]:
        raise PlaybackError(f"{fp}: no /uav/fix (the UAV's position) in this log")
    modes = _changes(modes, lambda r: (r["mode"], r["armed"]))
    events += [{"t": r["t"], "kind": "mode", "name": r["mode"], "source": "vehicle", "detail": {}} for r in modes]
    events.sort(key=lambda e: e["t"])
    sc = field_scene(cfg, [uav["east"][0], uav["north"][0], uav["up"][0]])
    t_end = max(uav["t"][-1], *(e["t"] for e in events[-1:]))
    return {
        "v": 1, "scene": sc, "run_dir": fp.parent.name,
        "origin": [area.centre_lat, area.centre_lon, area.ground_alt_m],
        "t_end": float(t_end), "uav": uav, "field": True,
        "track_stride": max(1, len(uav["t"]) // 5000), "truth": [], "events": events, "modes": modes,
        "gnss": _changes(gnss, lambda r: (r["gnss"]["fix"], r["gnss"]["satellites"])),
        "targets": _changes(targets, lambda r: r["target"]), "estimates": estimates,
        "phases": _changes(phases, lambda r: r["phase"]),
        "gamma": gamma_history(fp, GammaGrid.for_area(area.polygon_enu)), "summary": None,
    }

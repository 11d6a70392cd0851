"""``hil view RUN_DIR`` and ``hil debrief RUN_DIR``: a finished run on the live page, from its logs (docs/view.md).

:func:`recording` reads ``world.mcap`` (the UAV's truth ``/uav/state``, the UEs' ``/ue/truth``, the event stream
``/events``, the vehicle's MAVLink to onboard: HEARTBEAT mode and arming, GPS_RAW_INT, onboard's
SET_POSITION_TARGET_GLOBAL_INT) and ``flight.mcap`` (``/estimates``, ``/mission/state``), plus ``summary.json``'s
timeline when there is one (the bus's events merged with onboard's). The scenario comes from world.mcap's
``scenario`` metadata. ``hil view`` serves it (the page's slider, play/pause and speed); ``hil debrief`` writes one
self-contained HTML file (the page, its script and the recording inlined) and a PNG of its final picture taken with
a headless Chromium when one is found.
"""

from __future__ import annotations

import argparse
import json
import math
import os
import shutil
import sys
import time
from pathlib import Path
from typing import Any

from tools.view_state import enu_mapper, scene, ue_entries

FIX = {0: "no GPS", 1: "no fix", 2: "2D", 3: "3D", 4: "DGPS", 5: "RTK float", 6: "RTK fixed"}
BROWSERS = ("chromium", "chromium-browser", "google-chrome", "google-chrome-stable")


class PlaybackError(Exception):
    """A run directory that cannot be played (missing or unreadable world.mcap)."""


def load_scenario(world_path: Path):
    """The scenario a world.mcap was recorded from: the run directory's ``scenario.toml`` (``hil run`` writes it:
    a custom scenario rebuilds from it), else the shipped scenario its ``scenario`` metadata names, at the
    recorded seed."""
    from tools import scenario as scenario_mod
    from tools.worldlog import metadata

    own = world_path.parent / "scenario.toml"
    if own.is_file():
        try:
            return scenario_mod.load(own)
        except (ValueError, OSError) as exc:
            raise PlaybackError(f"{own}: {exc}") from None
    md = metadata(world_path).get("scenario")
    if not md or "scenario" not in md:
        raise PlaybackError(f"{world_path}: no scenario metadata (not a world.mcap of hil run?)")
    errors = []
    for name in (md.get("source"), md.get("name")):  # the shipped scenario it names, at the recorded seed
        if not name:
            continue
        try:
            return scenario_mod.load(name).with_seed(int(md.get("seed", 0)))
        except (ValueError, OSError) as exc:
            errors.append(str(exc))
    raise PlaybackError(f"{world_path}: its scenario {md.get('name')!r} does not load here (and no scenario.toml "
                        f"next to it): {'; '.join(errors)}")


def gamma_history(flight_path: Path, grid, origin=(0.0, 0.0)) -> dict[str, Any]:
    """Each UE's γ map as it grew, from flight.mcap's ``/measurements`` (γ̂ dB at the UAV's mission east/north):
    ``{"grid": {east0, north0 (scenario ENU: + origin), cell_m, nx, ny}, "ues": {id: {"t": [], "k": [], "g": []}}}``
    — the times at which a cell k = j·nx + i reached a new maximum γ (dB); the map at t is the last value of each
    cell at or before t (the page's slider)."""
    from onboard.log import iter_topic as flight_topic

    best: dict[str, dict[int, float]] = {}
    out: dict[str, dict[str, list]] = {}
    try:
        for _, v in flight_topic(flight_path, "/measurements"):
            for r in v.get("measurements") or ():
                g, e, n = r.get("gamma_db"), r.get("east"), r.get("north")
                if g is None or e is None or n is None:
                    continue
                i = math.floor((e - grid.east0) / grid.cell_m)
                j = math.floor((n - grid.north0) / grid.cell_m)
                if not (0 <= i < grid.nx and 0 <= j < grid.ny and math.isfinite(g)):
                    continue
                uid, k = str(r.get("ue_id")), j * grid.nx + i
                b = best.setdefault(uid, {})
                if g > b.get(k, -math.inf):
                    b[k] = g
                    h = out.setdefault(uid, {"t": [], "k": [], "g": []})
                    h["t"].append(round(float(r.get("t") or v.get("capture_time") or 0.0), 3))
                    h["k"].append(k)
                    h["g"].append(round(float(g), 1))
    except Exception:  # noqa: BLE001 - a damaged flight log: what was read
        pass
    d = grid.to_dict()
    d["east0"] += origin[0]
    d["north0"] += origin[1]
    return {"grid": d, "ues": out}


def _changes(rows: list[dict], key) -> list[dict]:
    out, last = [], object()
    for r in rows:
        k = key(r)
        if k != last:
            out.append(r)
            last = k
    return out


def recording(run_dir: str | Path) -> dict[str, Any]:
    """Everything the page plays back from a run directory, or a field log (a flight.mcap alone, or a directory
    with no world.mcap: ``tools.view_field``); JSON-able, format in docs/view.md."""
    from mcap.exceptions import McapError

    from onboard.log import iter_topic as flight_topic
    from tools.world import geodetic_to_enu
    from tools.worldlog import iter_topic

    run_dir = Path(run_dir)
    if run_dir.is_file() and run_dir.suffix == ".mcap" and run_dir.name != "world.mcap":
        from tools.view_field import field_recording

        return field_recording(run_dir)  # a flight.mcap named on the command line
    if run_dir.is_file() and run_dir.name == "world.mcap":
        run_dir = run_dir.parent
    wp = run_dir / "world.mcap"
    if not wp.is_file():
        if (run_dir / "flight.mcap").is_file():
            from tools.view_field import field_recording

            return field_recording(run_dir / "flight.mcap")  # a field log: no world, no truth
        raise PlaybackError(f"{run_dir}: no world.mcap nor flight.mcap (a run directory of hil run, a field log)")
    sc = load_scenario(wp)
    to_enu = enu_mapper(sc)
    uav: dict[str, list] = {k: [] for k in ("t", "east", "north", "up", "yaw_deg", "battery_voltage",
                                             "battery_pct", "sag_v")}
    truth: dict[str, dict[str, list]] = {}
    events, modes, gnss, targets = [], [], [], []
    v_max = 0.0
    try:
        for topic, _, m in iter_topic(wp):
            if topic == "/uav/state":
                v_max = max(v_max, m["battery_voltage"])
                for k, v in (("t", m["t"]), ("east", m["east"]), ("north", m["north"]), ("up", m["up"]),
                             ("yaw_deg", math.degrees(m["yaw"]) % 360.0), ("battery_voltage", m["battery_voltage"]),
                             ("battery_pct", m["battery_remaining"] * (100.0 if m["battery_remaining"] <= 1 else 1)),
                             ("sag_v", v_max - m["battery_voltage"])):
                    uav[k].append(round(float(v), 3))
            elif topic == "/ue/truth":
                t = m["timestamp"]["sec"] + m["timestamp"]["nsec"] * 1e-9
                e, n, _ = geodetic_to_enu(sc, m["latitude"], m["longitude"], m["altitude"])
                tr = truth.setdefault(m["frame_id"], {"t": [], "east": [], "north": []})
                if not tr["t"] or abs(tr["east"][-1] - e) + abs(tr["north"][-1] - n) > 0.05:
                    tr["t"].append(t)
                    tr["east"].append(round(e, 3))
                    tr["north"].append(round(n, 3))
            elif topic == "/events":
                events.append({"t": m["t"], "kind": m["kind"], "name": m["name"], "source": m["source"],
                               "detail": m.get("detail") or {}})
            elif topic == "/mavlink/from_vehicle":
                f = m.get("fields") or {}
                if m["type"] == "HEARTBEAT" and f.get("type") != 6:  # the vehicle's, not a GCS's
                    from pymavlink import mavutil

                    modes.append({"t": m["t"], "mode": mavutil.mode_mapping_acm.get(int(f["custom_mode"]),
                                                                                   str(f["custom_mode"])),
                                  "armed": bool(int(f["base_mode"]) & 128)})
                elif m["type"] == "GPS_RAW_INT":
                    gnss.append({"t": m["t"], "gnss": {"fix_type": int(f["fix_type"]),
                                                       "fix": FIX.get(int(f["fix_type"]), "?"),
                                                       "satellites": int(f["satellites_visible"])}})
            elif topic == "/mavlink/to_vehicle" and m["type"] == "SET_POSITION_TARGET_GLOBAL_INT":
                f = m["fields"]
                targets.append({"t": m["t"], "target": to_enu({"lat": f["lat_int"] * 1e-7,
                                                               "lon": f["lon_int"] * 1e-7})})
    except (McapError, OSError, ValueError) as exc:  # a log cut short stays readable up to its last chunk
        if not uav["t"]:
            raise PlaybackError(f"{wp}: {exc}") from None
    estimates, phases = [], []
    fp = run_dir / "flight.mcap"
    if fp.is_file():
        try:
            for _, v in flight_topic(fp, "/estimates"):
                estimates.append({"t": v["t"], "ues": ue_entries(v.get("ues") or [], to_enu)})
            for _, v in flight_topic(fp, "/mission/state"):
                phases.append({"t": v["t"], "phase": v["phase"]})
        except Exception:  # noqa: BLE001 - a damaged flight log: play what was read
            pass
    summary = None
    sp = run_dir / "summary.json"
    if sp.is_file():
        try:
            summary = json.loads(sp.read_text())
        except ValueError:
            summary = None
    if summary and isinstance(summary.get("timeline"), list):
        events = [e for e in summary["timeline"] if isinstance(e, dict) and "t" in e]
    else:
        events += [{"t": p["t"], "kind": "phase", "name": p["phase"], "source": "onboard", "detail": {}}
                   for p in phases]
    modes = _changes(modes, lambda r: (r["mode"], r["armed"]))
    have_mode_events = any(e.get("kind") == "mode" for e in events)
    if not have_mode_events:
        events += [{"t": r["t"], "kind": "mode", "name": r["mode"], "source": "vehicle", "detail": {}} for r in modes]
    events.sort(key=lambda e: e["t"])
    t_end = max([uav["t"][-1] if uav["t"] else 0.0] + [e["t"] for e in events[-1:]])
    gamma = None
    if fp.is_file():
        from onboard.gamma_map import GammaGrid
        from onboard.mission_config import MissionConfig

        try:
            cfg = MissionConfig.from_dict(sc.mission_dict(), source=sc.source)
            gamma = gamma_history(fp, GammaGrid.for_area(cfg.area.polygon_enu), to_enu.origin)
        except ValueError:
            gamma = None
    stride = max(1, len(uav["t"]) // 5000)  # the page draws at most ~5000 track points
    return {
        "v": 1, "scene": scene(sc), "run_dir": run_dir.name,
        "origin": [sc.origin.lat_deg, sc.origin.lon_deg, sc.origin.alt_m], "t_end": float(t_end), "uav": uav,
        "track_stride": stride,
        "truth": [{"id": k, **v} for k, v in truth.items()] or
                 [{"id": u["id"], "t": [0.0], "east": [u["position"][0]], "north": [u["position"][1]]}
                  for u in scene(sc)["ues"]],
        "events": events, "modes": modes, "gnss": _changes(gnss, lambda r: (r["gnss"]["fix"], r["gnss"]["satellites"])),
        "targets": _changes(targets, lambda r: r["target"]), "estimates": estimates,
        "phases": _changes(phases, lambda r: r["phase"]), "gamma": gamma,
        "summary": {k: summary.get(k) for k in ("completed", "phase", "reason", "mission_time_s", "sim_time_s",
                                                 "n_found", "n_ues", "mean_error_m")} if summary else None,
    }


def debrief_html(rec: dict[str, Any]) -> str:
    """One self-contained HTML file: the page with its style, script and the recording inlined."""
    from tools.view_server import asset, dumps

    page = asset("index.html").decode()
    css = asset("view.css").decode()
    js = asset("view.js").decode()
    data = dumps({**rec, "debrief": True}).replace("</", "<\\/")
    page = page.replace('<link rel="stylesheet" href="view.css">', f"<style>\n{css}\n</style>")
    return page.replace('<script src="view.js"></script>',
                        f"<script>window.VIEW_RECORDING = {data};</script>\n<script>\n{js}\n</script>")


def find_browser() -> str | None:
    """A Chromium binary ($LAWN_HIL_CHROMIUM, else on PATH), or None."""
    env = os.environ.get("LAWN_HIL_CHROMIUM")
    if env and Path(env).is_file():
        return env
    for name in BROWSERS:
        p = shutil.which(name)
        if p:
            return p
    return None


def screenshot(html: Path, png: Path, browser: str, size=(1400, 900), timeout_s: float = 60.0) -> None:
    """A PNG of an HTML file, by the browser's own headless ``--screenshot``."""
    import subprocess
    import tempfile

    with tempfile.TemporaryDirectory(prefix="hil-debrief-") as profile:
        cmd = [browser, "--headless", "--no-sandbox", "--disable-gpu", "--hide-scrollbars",
               f"--user-data-dir={profile}", f"--window-size={size[0]},{size[1]}", f"--screenshot={png}",
               "--virtual-time-budget=3000", html.resolve().as_uri()]
        subprocess.run(cmd, check=True, timeout=timeout_s, stdout=subprocess.DEVNULL, stderr=subprocess.DEVNULL)
    if not png.is_file():
        raise OSError(f"{browser} wrote no {png}")


# ------------------------------------------------------------------------------------------------------------
# command line


def main_view(argv: list[str]) -> int:
    """``hil view RUN_DIR [--port P] [--bind HOST] [--for S]``."""
    from tools.view_server import ViewServer

    ap = argparse.ArgumentParser(prog="hil view", description="play a finished run on the live page (docs/view.md)")
    ap.add_argument("run_dir", type=Path)
    ap.add_argument("--port", type=int, default=0, help="port (default: a free one, printed)")
    ap.add_argument("--bind", default="127.0.0.1", help="address to listen on (default 127.0.0.1)")
    ap.add_argument("--for", dest="for_s", type=float, default=None, metavar="S",
                    help="serve for S seconds, then exit (default: until Ctrl-C)")
    ap.add_argument("--basemap", type=Path, default=None, metavar="FILE", help="an MBTiles file under the map")
    args = ap.parse_args(argv)
    if not 0 <= args.port < 65536:
        ap.error("--port must be in 0..65535")
    from tools.view_basemap import BasemapError, add_to_scene

    try:
        rec = recording(args.run_dir)
        bm = add_to_scene(rec["scene"], args.basemap, rec["origin"]) if args.basemap else None
        server = ViewServer(rec["scene"], recording=rec, host=args.bind, port=args.port, basemap=bm).start()
    except BasemapError as exc:
        print(f"hil view: --basemap: {exc}", file=sys.stderr)
        return 2
    except PlaybackError as exc:
        print(f"hil view: {exc}", file=sys.stderr)
        return 2
    except OSError as exc:
        print(f"hil view: cannot listen on {args.bind}:{args.port}: {exc.strerror or exc}", file=sys.stderr)
        return 2
    print(f"hil view: {args.run_dir} at {server.url} (Ctrl-C ends)", file=sys.stderr, flush=True)
    try:
        end = None if args.for_s is None else time.monotonic() + args.for_s
        while end is None or time.monotonic() < end:
            time.sleep(0.2)
    except KeyboardInterrupt:
        pass
    finally:
        server.stop()
    return 0


def main_debrief(argv: list[str]) -> int:
    """``hil debrief RUN_DIR [--out FILE.html] [--no-png]``."""
    ap = argparse.ArgumentParser(prog="hil debrief",
                                 description="one HTML file (and a PNG) of a finished run, to mail (docs/view.md)")
    ap.add_argument("run_dir", type=Path)
    ap.add_argument("--out", type=Path, default=None, help="HTML file (default RUN_DIR/debrief.html)")
    ap.add_argument("--no-png", action="store_true", help="no PNG (needs no browser)")
    ap.add_argument("--basemap", type=Path, default=None, metavar="FILE",
                    help="an MBTiles file under the map (its tiles inlined)")
    args = ap.parse_args(argv)
    from tools.view_basemap import BasemapError, add_to_scene, inline_tiles

    try:
        rec = recording(args.run_dir)
        if args.basemap:
            inline_tiles(rec["scene"], add_to_scene(rec["scene"], args.basemap, rec["origin"]))
    except BasemapError as exc:
        print(f"hil debrief: --basemap: {exc}", file=sys.stderr)
        return 2
    except PlaybackError as exc:
        print(f"hil debrief: {exc}", file=sys.stderr)
        return 2
    out = args.out or args.run_dir / "debrief.html"
    out.write_text(debrief_html(rec))
    print(f"hil debrief: {out}")
    if args.no_png:
        return 0
    browser = find_browser()
    if browser is None:
        print("hil debrief: no Chromium found (apt install chromium, or $LAWN_HIL_CHROMIUM): no PNG", file=sys.stderr)
        return 0
    png = out.with_suffix(".png")
    try:
        screenshot(out, png, browser)
    except Exception as exc:  # noqa: BLE001 - the HTML is written whatever the browser does
        print(f"hil debrief: no PNG: {exc}", file=sys.stderr)
        return 1
    print(f"hil debrief: {png}")
    return 0

"""``world.mcap``: the harness's record of the truth (design.md, Logs).

What the onboard stack cannot know: where the UAV and the UEs really are, what every link looked like at each
capture, and every MAVLink byte that crossed between the onboard stack and the vehicle. MCAP, chunked, zstd; JSON
messages with JSON Schema; Foxglove well-known schemas where they fit, so the file opens in Foxglove's Map, 3D and
Plot panels. Log time is simulation time (ns); nothing here reads the wall clock, so lockstep runs with the same
scenario and seed write the same payloads.

==================  ======================  ==================================================================
topic               schema                  payload
==================  ======================  ==================================================================
``/uav/truth``      ``foxglove.LocationFix``  the UAV's true position (frame_id ``uav``), 10 Hz of sim time
``/uav/state``      ``lawnhil.UavTruth``      ENU position/velocity (m, m/s), roll/pitch/yaw (rad), battery
``/ue/truth``       ``foxglove.LocationFix``  each UE's true position (frame_id = UE id), at each capture
``/map``            ``foxglove.SceneUpdate``  area, obstacles, gNB and UEs in the ENU frame ``enu`` (at t = 0)
``/links``          ``lawnhil.Links``         per capture, per UE per antenna: path loss, shadowing, LOS, delay,
                                              SNR, received power, the direct path's antenna gain
``/captures``       ``lawnhil.Capture``       each rx() capture: start, duration, UAV pose at its start
``/srs_paths``      ``lawnhil.SrsPaths``      per capture, per UE: its SRS arrivals (samples from the capture's
                                              start) and, per antenna, its paths (excess delay, power share)
``/mavlink/to_vehicle``    ``lawnhil.MavlinkRaw``  each MAVLink message onboard → vehicle: fields and raw bytes
``/mavlink/from_vehicle``  ``lawnhil.MavlinkRaw``  each MAVLink message vehicle → onboard
``/events``         ``lawnhil.Event``         the run's event stream (tools.events): faults, operator actions, ...
``/log``            ``foxglove.Log``          harness events (each ``/events`` entry as a line too)
==================  ======================  ==================================================================

Metadata record ``scenario``: name, seed, source, the scenario as JSON, lawn-hil version.

Durability (docs/mission.md, Log durability): a chunk ends at the first message at or after each
``chunk_period_s`` of sim time (and at ``chunk_size`` bytes), so chunk boundaries, like everything else in the
file, depend on the run only; the file is written through :class:`onboard.mcap_file.CrashSafeSink`, so after a
kill it is a valid MCAP file up to the last chunk, and every ``disk_period_s`` of wall time the chunk in progress
is put on disk provisionally too (that changes when bytes reach the disk, never which bytes the file holds).
The readers (:mod:`tools.worldlog_read`, re-exported here) recover a file cut short and say so once on stderr.
"""

from __future__ import annotations

import collections
import json
import math
import threading
import time
from collections.abc import Callable, Mapping, Sequence
from pathlib import Path
from typing import Any

import numpy as np
from mcap.writer import CompressionType, Writer

from onboard.log import SCHEMAS as FLIGHT_SCHEMAS
from onboard.mcap_file import CrashSafeSink

_TIME = {
    "type": "object",
    "properties": {"sec": {"type": "integer", "minimum": 0}, "nsec": {"type": "integer", "minimum": 0}},
}
_VEC3 = {"type": "object", "properties": {k: {"type": "number"} for k in "xyz"}}
_QUAT = {"type": "object", "properties": {k: {"type": "number"} for k in "xyzw"}}
_POSE = {"type": "object", "properties": {"position": _VEC3, "orientation": _QUAT}}
_COLOR = {"type": "object", "properties": {k: {"type": "number"} for k in "rgba"}}
_PRIM_SIZE = {"type": "object", "properties": {"pose": _POSE, "size": _VEC3, "color": _COLOR}}

SCHEMAS: dict[str, dict] = {
    **{name: FLIGHT_SCHEMAS[name] for name in ("foxglove.LocationFix", "foxglove.Log")},
    "foxglove.SceneUpdate": {
        "title": "foxglove.SceneUpdate",
        "description": "An update to the entities displayed in a 3D scene",
        "type": "object",
        "properties": {
            "deletions": {"type": "array", "items": {"type": "object"}},
            "entities": {
                "type": "array",
                "items": {
                    "type": "object",
                    "properties": {
                        "timestamp": _TIME,
                        "frame_id": {"type": "string"},
                        "id": {"type": "string"},
                        "lifetime": {"type": "object", "properties": {"sec": {"type": "integer"},
                                                                      "nsec": {"type": "integer"}}},
                        "frame_locked": {"type": "boolean"},
                        "metadata": {"type": "array", "items": {"type": "object", "properties": {
                            "key": {"type": "string"}, "value": {"type": "string"}}}},
                        "arrows": {"type": "array"},
                        "cubes": {"type": "array", "items": _PRIM_SIZE},
                        "spheres": {"type": "array", "items": _PRIM_SIZE},
                        "cylinders": {"type": "array"},
                        "lines": {"type": "array", "items": {"type": "object", "properties": {
                            "type": {"type": "integer", "enum": [0, 1, 2]}, "pose": _POSE,
                            "thickness": {"type": "number"}, "scale_invariant": {"type": "boolean"},
                            "points": {"type": "array", "items": _VEC3}, "color": _COLOR,
                            "colors": {"type": "array"}, "indices": {"type": "array"}}}},
                        "triangles": {"type": "array", "items": {"type": "object", "properties": {
                            "pose": _POSE, "points": {"type": "array", "items": _VEC3}, "color": _COLOR,
                            "colors": {"type": "array"}, "indices": {"type": "array"}}}},
                        "texts": {"type": "array", "items": {"type": "object", "properties": {
                            "pose": _POSE, "billboard": {"type": "boolean"}, "font_size": {"type": "number"},
                            "scale_invariant": {"type": "boolean"}, "color": _COLOR, "text": {"type": "string"}}}},
                        "models": {"type": "array"},
                    },
                },
            },
        },
    },
    "lawnhil.UavTruth": {
        "title": "lawnhil.UavTruth",
        "description": "The UAV's true state in the scenario's ENU frame (m, m/s, rad), battery",
        "type": "object",
        "properties": {
            "t": {"type": "number"},
            "east": {"type": "number"}, "north": {"type": "number"}, "up": {"type": "number"},
            "v_east": {"type": "number"}, "v_north": {"type": "number"}, "v_up": {"type": "number"},
            "roll": {"type": "number"}, "pitch": {"type": "number"}, "yaw": {"type": "number"},
            "battery_voltage": {"type": "number"}, "battery_remaining": {"type": "number"},
            "on_ground": {"type": "boolean"},
        },
    },
    "lawnhil.Links": {
        "title": "lawnhil.Links",
        "description": "Per-link propagation at one capture: one entry per UE per UAV antenna",
        "type": "object",
        "properties": {
            "t": {"type": "number"},
            "links": {
                "type": "array",
                "items": {
                    "type": "object",
                    "properties": {
                        "ue_id": {"type": "string"},
                        "antenna": {"type": "integer"},
                        "path_loss_db": {"type": "number"},
                        "los": {"type": "boolean"},
                        "delay_s": {"type": "number"},
                        "snr_db": {"type": "number"},
                        "antenna_gain_db": {"type": "number"},
                    },
                },
            },
        },
    },
    "lawnhil.Capture": {
        "title": "lawnhil.Capture",
        "description": "One rx() capture of the virtual Pluto: its window and the UAV pose at its start",
        "type": "object",
        "properties": {
            "index": {"type": "integer"},
            "t_start": {"type": "number"},
            "duration_s": {"type": "number"},
            "east": {"type": "number"}, "north": {"type": "number"}, "up": {"type": "number"},
            "lost": {"type": "boolean"},
        },
    },
    "lawnhil.SrsPaths": {
        "title": "lawnhil.SrsPaths",
        "description": "Where each UE's SRS arrived in one capture (rf_emulator.srs_paths): the truth labels' input",
        "type": "object",
        "properties": {
            "index": {"type": "integer"},
            "t_start": {"type": "number"},
            "n_samples": {"type": "integer"},
            "sample_rate": {"type": "number", "description": "S/s, the Pluto's crystal error included"},
            "ues": {
                "type": "array",
                "items": {
                    "type": "object",
                    "properties": {
                        "ue_id": {"type": "string"},
                        "n_cs": {"type": "integer"},
                        "k0": {"type": "integer"},
                        "arrivals": {"type": "array", "items": {"type": "number"},
                                     "description": "useful part of each SRS symbol, samples from the capture start"},
                        "paths": {"type": "array", "description": "per antenna: [excess delay samples, power share]"},
                    },
                },
            },
        },
    },
    "lawnhil.Event": {
        "title": "lawnhil.Event",
        "description": "One event of the run's event stream (tools.events.Event): a fault starting or ending, an "
                       "operator action, a phase, a failsafe, a mode or parameter change",
        "type": "object",
        "properties": {
            "index": {"type": "integer", "minimum": 0},
            "t": {"type": "number", "description": "sim time, s"},
            "kind": {"type": "string", "enum": ["fault_start", "fault_end", "operator", "phase", "failsafe",
                                                "mode", "param", "statustext", "log"]},
            "name": {"type": "string"},
            "source": {"type": "string"},
            "detail": {"type": "object"},
        },
        "required": ["t", "kind", "name", "source"],
    },
    "lawnhil.MavlinkRaw": {
        "title": "lawnhil.MavlinkRaw",
        "description": "A MAVLink message between onboard and vehicle: pymavlink fields and the raw bytes (hex)",
        "type": "object",
        "properties": {
            "t": {"type": "number"},
            "type": {"type": "string"},
            "fields": {"type": "object"},
            "raw": {"type": "string", "contentEncoding": "base16"},
        },
    },
}

TOPIC_SCHEMAS = {
    "/uav/truth": "foxglove.LocationFix",
    "/uav/state": "lawnhil.UavTruth",
    "/ue/truth": "foxglove.LocationFix",
    "/map": "foxglove.SceneUpdate",
    "/links": "lawnhil.Links",
    "/captures": "lawnhil.Capture",
    "/srs_paths": "lawnhil.SrsPaths",
    "/mavlink/to_vehicle": "lawnhil.MavlinkRaw",
    "/mavlink/from_vehicle": "lawnhil.MavlinkRaw",
    "/events": "lawnhil.Event",
    "/log": "foxglove.Log",
}


def schema_data(name: str) -> bytes:
    """The JSON Schema bytes of schema ``name`` as world.mcap (and the live server) registers them."""
    return json.dumps(SCHEMAS.get(name, {"title": name, "type": "object"})).encode()


def stamp(t_s: float) -> dict:
    """Seconds → foxglove ``{sec, nsec}``."""
    ns = max(0, int(round(t_s * 1e9)))
    return {"sec": ns // 1_000_000_000, "nsec": ns % 1_000_000_000}


def _plain(o: Any) -> Any:
    """JSON-able copy: numpy scalars and arrays, tuples, bytes (hex), non-finite floats (None)."""
    if isinstance(o, Mapping):
        return {str(k): _plain(v) for k, v in o.items()}
    if isinstance(o, list | tuple):
        return [_plain(v) for v in o]
    if isinstance(o, np.ndarray):
        return _plain(o.tolist())
    if isinstance(o, bool | np.bool_):
        return bool(o)
    if isinstance(o, int | np.integer):
        return int(o)
    if isinstance(o, float | np.floating):
        f = float(o)
        return f if math.isfinite(f) else None
    if isinstance(o, bytes | bytearray):
        return bytes(o).hex()
    return o


def _default(o: Any) -> Any:
    if isinstance(o, np.bool_):
        return bool(o)
    if isinstance(o, np.integer):
        return int(o)
    if isinstance(o, np.floating | np.ndarray):
        return _plain(o)
    if isinstance(o, bytes | bytearray):
        return bytes(o).hex()
    raise TypeError(f"not JSON serialisable: {type(o).__name__}")


# one encoder for every message (json.dumps with options builds a new JSONEncoder per call); same output
_ENCODE = json.JSONEncoder(separators=(",", ":"), allow_nan=False, default=_default).encode


def _dumps(data: Any) -> bytes:
    """Compact JSON; non-finite floats become null (JSON has no NaN), numpy values plain numbers."""
    try:
        return _ENCODE(data).encode()
    except ValueError:  # a NaN or infinity somewhere: take the slow path that replaces them
        return json.dumps(_plain(data), separators=(",", ":"), allow_nan=False).encode()


class WorldLog:
    """The writer of ``world.mcap``.

    Parameters
    ----------
    path : file to create
    chunk_size : bytes per chunk before it is zstd-compressed
    background : serialise and compress on the log's own writer thread (real time)
    chunk_period_s : sim time (s) per chunk: a chunk ends with the first message at or after each multiple
    disk_period_s : wall time (s) after which the chunk in progress is also put on disk (provisionally)
    tee : also given every channel as it is registered, ``tee.channel(topic, schema_name, schema_encoding,
        schema_bytes, message_encoding)``, and every message as it is written, ``tee.message(topic, payload,
        log_time_ns)`` (the same bytes; in log order, under the log's lock; must not block): the live view
        (tools.foxglove_live). With a tee every topic of :data:`TOPIC_SCHEMAS` is registered at once, so the log
        and the live server (which advertises them all before its first client) hold the same channels.
    """

    def __init__(self, path: str | Path, chunk_size: int = 1 << 20, background: bool = False,
                 chunk_period_s: float = 0.5, disk_period_s: float = 1.0, tee: Any = None):
        if not chunk_period_s > 0 or not disk_period_s > 0:
            raise ValueError(f"WorldLog: chunk_period_s and disk_period_s must be > 0 s, got {chunk_period_s}, "
                             f"{disk_period_s}")
        self.path = Path(path)
        self.tee = tee
        self._f = CrashSafeSink(self.path)
        self._w = Writer(self._f, chunk_size=chunk_size, compression=CompressionType.ZSTD)
        self._w.start(profile="", library="lawn-hil hil")
        self._w.flush()  # a readable (empty) file from the start
        self._chunk_ns = int(round(chunk_period_s * 1e9))
        self._next_chunk_ns = self._chunk_ns
        self._disk_s = float(disk_period_s)
        self._last_disk = time.monotonic()
        self._schemas: dict[str, int] = {}
        self._schema_data: dict[str, bytes] = {}
        self._channels: dict[str, int] = {}
        self._seq: dict[str, int] = {}
        self._lock = threading.Lock()  # the real-time clock writes truth from its own thread
        self.closed = False
        self.background = bool(background)
        self._queue: collections.deque = collections.deque()
        self._wake = threading.Event()
        self._writer: threading.Thread | None = None
        self._stopping = False
        if tee is not None:
            for topic in TOPIC_SCHEMAS:
                self._channel(topic)
        if self.background:
            self._writer = threading.Thread(target=self._drain_forever, name="hil-worldlog-writer", daemon=True)
            self._writer.start()

    # -- the background writer (real time: serialising, decoding and compressing off the clock's thread) ---------
    def defer(self, job: Callable[[], None]) -> None:
        """Run ``job`` (which calls :meth:`write`) on the writer thread when ``background``, else now. Jobs run in
        the order they were deferred, so a run's log holds the same records either way."""
        if not self.background:
            job()
            return
        self._queue.append(job)
        if not self._wake.is_set():  # the writer clears it before it drains: one set per drain, not per record
            self._wake.set()

    def _drain(self) -> None:
        q = self._queue
        while q:
            job = q.popleft()
            try:
                job()
            except Exception as exc:  # noqa: BLE001 - one bad record must not end the log
                self._write_now("/log", {"timestamp": stamp(0.0), "level": 4, "message": f"log job failed: {exc!r}",
                                         "name": "hil", "file": "", "line": 0}, 0.0)

    def _drain_forever(self) -> None:
        while True:
            self._wake.wait(0.2)
            self._wake.clear()
            self._drain()
            if self._stopping and not self._queue:
                return

    def _channel(self, topic: str) -> int:
        cid = self._channels.get(topic)
        if cid is None:
            name = TOPIC_SCHEMAS.get(topic, "lawnhil.Json")
            data = self._schema_data.get(name)
            if data is None:
                data = schema_data(name)
                self._schemas[name] = self._w.register_schema(name, "jsonschema", data)
                self._schema_data[name] = data
            cid = self._w.register_channel(topic, "json", self._schemas[name])
            self._channels[topic] = cid
            if self.tee is not None:
                self.tee.channel(topic, name, "jsonschema", data, "json")
        return cid

    def write(self, topic: str, data: Any, t: float) -> None:
        """One JSON message on ``topic`` at sim time ``t`` (s) (on the writer thread when ``background``: ``data``
        must not change after the call)."""
        if self.background and threading.current_thread() is not self._writer:
            self.defer(lambda: self._write_now(topic, data, t))
            return
        self._write_now(topic, data, t)

    def _write_now(self, topic: str, data: Any, t: float) -> None:
        payload = _dumps(data)
        ns = max(0, int(round(t * 1e9)))
        with self._lock:
            if self.closed:
                return
            cid = self._channel(topic)
            seq = self._seq.get(topic, 0)
            self._seq[topic] = seq + 1
            self._w.add_message(cid, log_time=ns, data=payload, publish_time=ns, sequence=seq)
            if self.tee is not None:  # here, the one place: the live topics are the log's, byte for byte
                self.tee.message(topic, payload, ns)
            if ns >= self._next_chunk_ns:  # by sim time: the same chunks in every run of a scenario and seed
                self._w.flush()
                self._next_chunk_ns = ns - ns % self._chunk_ns + self._chunk_ns
                self._last_disk = time.monotonic()
            elif time.monotonic() - self._last_disk >= self._disk_s:  # by wall time: only when bytes hit disk
                self._f.snapshot(self._w)
                self._last_disk = time.monotonic()

    def metadata(self, name: str, data: Mapping[str, Any]) -> None:
        """An MCAP metadata record; values that are not strings are stored as JSON."""
        if self.background and threading.current_thread() is not self._writer:
            self.defer(lambda: self.metadata(name, data))
            return
        with self._lock:
            if self.closed:
                return
            self._w.add_metadata(name, {k: v if isinstance(v, str) else json.dumps(_plain(v))
                                        for k, v in data.items()})

    # -- typed helpers ----------------------------------------------------------------------------------------
    def fix(self, topic: str, frame_id: str, lat: float, lon: float, alt: float, t: float) -> None:
        """A ``foxglove.LocationFix`` (truth: covariance zero, type 0 = unknown)."""
        self.write(topic, {"timestamp": stamp(t), "frame_id": frame_id, "latitude": lat, "longitude": lon,
                           "altitude": alt, "position_covariance": [0.0] * 9, "position_covariance_type": 0}, t)

    def log(self, message: str, t: float, level: int = 2) -> None:
        """A ``foxglove.Log`` line (level 2 = info, 3 = warning, 4 = error)."""
        self.write("/log", {"timestamp": stamp(t), "level": level, "message": message, "name": "hil",
                            "file": "", "line": 0}, t)

    def event(self, ev: Any) -> None:
        """One ``tools.events.Event`` on ``/events``, and its line on ``/log`` (warning for a fault's start)."""
        from tools.events import LOG_LEVEL

        self.write("/events", {"index": ev.index, "t": ev.t_sim, "kind": ev.kind, "name": ev.name,
                               "source": ev.source, "detail": _plain(dict(ev.detail))}, ev.t_sim)
        self.log(ev.text(), ev.t_sim, LOG_LEVEL.get(ev.kind, 2))

    def mavlink(self, to_vehicle: bool, t: float, msg_type: str, fields: Mapping[str, Any], raw: bytes) -> None:
        """One MAVLink message with its decoded fields and its raw bytes."""
        topic = "/mavlink/to_vehicle" if to_vehicle else "/mavlink/from_vehicle"
        self.write(topic, {"t": t, "type": msg_type, "fields": fields, "raw": bytes(raw).hex()}, t)

    def flush(self) -> None:
        """End the current chunk (queued behind what was written before, when ``background``)."""
        if self.background and threading.current_thread() is not self._writer:
            self.defer(self.flush)
            return
        with self._lock:
            if not self.closed:
                self._w.flush()

    def close(self) -> None:
        """Write what is queued, then the footer, summary and index (the file is then complete)."""
        if self._writer is not None:
            self._stopping = True
            self._wake.set()
            if threading.current_thread() is not self._writer:
                self._writer.join(timeout=30)
        self._drain()  # whatever the writer thread left (it never started, or it timed out)
        with self._lock:
            if self.closed:
                return
            self._w.finish()
            self._f.close()
            self.closed = True

    def __enter__(self):
        return self

    def __exit__(self, *exc):
        self.close()


# ------------------------------------------------------------------------------------------------------------
# the map scene


def _rgba(r: float, g: float, b: float, a: float = 1.0) -> dict:
    return {"r": r, "g": g, "b": b, "a": a}


_IDENTITY = {"position": {"x": 0.0, "y": 0.0, "z": 0.0}, "orientation": {"x": 0.0, "y": 0.0, "z": 0.0, "w": 1.0}}


def _at(x: float, y: float, z: float) -> dict:
    return {"position": {"x": x, "y": y, "z": z}, "orientation": {"x": 0.0, "y": 0.0, "z": 0.0, "w": 1.0}}


def _entity(eid: str, t: float, **prims) -> dict:
    base = {"timestamp": stamp(t), "frame_id": "enu", "id": eid, "lifetime": {"sec": 0, "nsec": 0},
            "frame_locked": False, "metadata": [], "arrows": [], "cubes": [], "spheres": [], "cylinders": [],
            "lines": [], "triangles": [], "texts": [], "models": []}
    base.update(prims)
    return base


def map_scene(area_polygon: Sequence[tuple[float, float]], obstacles: Sequence[Any],
              gnb: tuple[float, float, float], ues: Sequence[tuple[str, tuple[float, float, float], str]],
              t: float = 0.0) -> dict:
    """A ``foxglove.SceneUpdate`` of the world in the ENU frame ``enu`` (x east, y north, z up, m).

    ``obstacles`` have ``name``, ``polygon``, ``height_m`` (tools.scenario.Obstacle); ``ues`` are
    (id, position, placement).
    """
    ents = []
    ring = [{"x": float(e), "y": float(n), "z": 0.0} for e, n in area_polygon]
    ents.append(_entity("area", t, lines=[{"type": 2, "pose": _IDENTITY, "thickness": 0.5, "scale_invariant": False,
                                           "points": ring, "color": _rgba(0.1, 0.8, 0.2), "colors": [],
                                           "indices": []}]))
    for o in obstacles:
        poly = list(o.polygon)
        lo, hi = 0.0, float(o.height_m)
        tris = []
        for (x0, y0), (x1, y1) in zip(poly, poly[1:] + poly[:1]):
            a, b = {"x": x0, "y": y0, "z": lo}, {"x": x1, "y": y1, "z": lo}
            c, d = {"x": x1, "y": y1, "z": hi}, {"x": x0, "y": y0, "z": hi}
            tris += [a, b, c, a, c, d]
        # roof as a fan from the centroid (exact for the convex and star-shaped footprints of the scenarios)
        cx, cy = float(np.mean([p[0] for p in poly])), float(np.mean([p[1] for p in poly]))
        for (x0, y0), (x1, y1) in zip(poly, poly[1:] + poly[:1]):
            tris += [{"x": cx, "y": cy, "z": hi}, {"x": x0, "y": y0, "z": hi}, {"x": x1, "y": y1, "z": hi}]
        ents.append(_entity(f"obstacle/{o.name}", t, triangles=[{"pose": _IDENTITY, "points": tris,
                                                                "color": _rgba(0.6, 0.6, 0.65, 0.8),
                                                                "colors": [], "indices": []}],
                            metadata=[{"key": "height_m", "value": f"{o.height_m:g}"}]))
    ents.append(_entity("gnb", t, cubes=[{"pose": _at(gnb[0], gnb[1], gnb[2] / 2), "size": {"x": 2.0, "y": 2.0,
                                                                                       "z": max(gnb[2], 1.0)},
                                          "color": _rgba(0.9, 0.3, 0.1)}],
                        texts=[{"pose": _at(gnb[0], gnb[1], gnb[2] + 3), "billboard": True, "font_size": 14.0,
                                "scale_invariant": True, "color": _rgba(1, 1, 1), "text": "gNB"}]))
    colours = {"outdoor": _rgba(0.2, 0.5, 1.0), "car": _rgba(1.0, 0.8, 0.1)}
    for ue_id, (e, n, u), placement in ues:
        ents.append(_entity(f"ue/{ue_id}", t,
                            spheres=[{"pose": _at(e, n, u), "size": {"x": 1.5, "y": 1.5, "z": 1.5},
                                      "color": colours.get(placement, _rgba(1, 1, 1))}],
                            texts=[{"pose": _at(e, n, u + 2.5), "billboard": True, "font_size": 14.0,
                                    "scale_invariant": True, "color": _rgba(1, 1, 1), "text": ue_id}],
                            metadata=[{"key": "placement", "value": placement}]))
    return {"deletions": [], "entities": ents}


# the readers live in tools/worldlog_read.py; importable from here as before
from tools.worldlog_read import (  # noqa: E402,F401,I001
    add_link_rows, iter_topic, link_tracks, log_status, metadata, payload_digest)

"""``flight.mcap``: the flight software's own record of a flight, as it is written in the field (design.md, Logs).

MCAP, chunked, zstd. Every turn ends with a flush of the chunk in progress, written through
:class:`onboard.mcap_file.CrashSafeSink`: a process killed mid-flight leaves a file that ``mcap``'s own
``make_reader(f).iter_messages()`` reads to the end of the last turn, and :func:`iter_topic` / :func:`iter_iq`
read even a file cut in the middle of a write up to its last complete chunk (docs/mission.md, Log durability).

Topics (log time = vehicle time in ns; the wall clock is never used). An I/Q header has no ``capture_time``
while no vehicle time is known yet (the first buffers of a flight).

=================  =====================  ===================================================================
topic              encoding / schema      payload
=================  =====================  ===================================================================
``/sdr/iq``        ``lawnhil.iq.v1``      uint32 LE header length, UTF-8 JSON header (capture_time, sample_rate,
                   (no schema)            rx_lo, rx_rf_bandwidth, gain_control_modes, hardware_gains,
                                          n_channels, n_samples, seq[, packing]), int16 interleaved I/Q,
                                          channel-major; with ``packing = "planar-zstd"`` (what FlightLog
                                          writes) those int16 bytes split into a low-byte and a high-byte plane,
                                          zstd level 1 (lossless; ~3x cheaper than the chunk's level-3 zstd on
                                          12-bit samples, ~5 % larger); no ``packing``: the plain bytes
``/mavlink/in``    json ``lawnhil.Mavlink``  every MAVLink message as received (pymavlink ``to_dict()``)
``/mavlink/out``   json ``lawnhil.Mavlink``  every MAVLink message sent (also the ground-station reports)
``/uav/fix``       json ``foxglove.LocationFix``  the UAV (GLOBAL_POSITION_INT)
``/measurements``  json ``lawnhil.Measurements``  per turn: the receiver's measurements with the UAV position
``/sync``          json ``lawnhil.SyncEvent``  receiver sync events (when the receiver reports them)
``/estimates``     json ``lawnhil.Estimates``  per UE both estimates (``UeEstimate.to_dict``)
``/ue/estimate``   json ``foxglove.LocationFix``  the steering estimate of each UE (frame_id = UE id)
``/mission/state`` json ``lawnhil.MissionState``  phase changes
``/operator``      json ``lawnhil.OperatorAction``  every operator action ``{t, action, mode, by, detail}``
``/log``           json ``foxglove.Log``      human-readable events
``/result``        json ``lawnhil.Result``    the final ``FlightResult.to_dict()``
=================  =====================  ===================================================================
"""

from __future__ import annotations

import json
import struct
from collections.abc import Iterator
from dataclasses import dataclass
from pathlib import Path
from typing import Any

import numpy as np
import zstandard
from mcap.records import Channel, Message
from mcap.writer import CompressionType, Writer

from onboard.mcap_file import CrashSafeSink, iter_recovered

__all__ = [
    "IQ_ENCODING", "IQ_TOPIC", "FlightLog", "IqRecord",
    "decode_iq", "encode_iq", "iter_iq", "iter_records", "iter_topic", "json_default",
]

IQ_TOPIC = "/sdr/iq"
IQ_ENCODING = "lawnhil.iq.v1"

_TIME = {
    "type": "object",
    "properties": {"sec": {"type": "integer", "minimum": 0}, "nsec": {"type": "integer", "minimum": 0}},
}
SCHEMAS: dict[str, dict] = {
    "foxglove.LocationFix": {
        "title": "foxglove.LocationFix",
        "description": "A navigation satellite fix for any Global Navigation Satellite System",
        "type": "object",
        "properties": {
            "timestamp": _TIME,
            "frame_id": {"type": "string"},
            "latitude": {"type": "number"},
            "longitude": {"type": "number"},
            "altitude": {"type": "number"},
            "position_covariance": {"type": "array", "items": {"type": "number"}, "minItems": 9, "maxItems": 9},
            "position_covariance_type": {"type": "integer", "enum": [0, 1, 2, 3]},
        },
    },
    "foxglove.Log": {
        "title": "foxglove.Log",
        "description": "A log message",
        "type": "object",
        "properties": {
            "timestamp": _TIME,
            "level": {"type": "integer", "enum": [0, 1, 2, 3, 4, 5]},
            "message": {"type": "string"},
            "name": {"type": "string"},
            "file": {"type": "string"},
            "line": {"type": "integer", "minimum": 0},
        },
    },
    "lawnhil.Mavlink": {
        "title": "lawnhil.Mavlink",
        "description": "A MAVLink message as pymavlink decodes it (mavpackettype and fields)",
        "type": "object",
        "properties": {"mavpackettype": {"type": "string"}, "srcSystem": {"type": "integer"}},
    },
    "lawnhil.Measurements": {
        "title": "lawnhil.Measurements",
        "description": "One turn's SRS measurements, each with the UAV position interpolated at its time",
        "type": "object",
        "properties": {
            "capture_time": {"type": "number"},
            "measurements": {
                "type": "array",
                "items": {
                    "type": "object",
                    "properties": {
                        "t": {"type": "number"},
                        "sample_index": {"type": "integer"},
                        "antenna": {"type": "integer"},
                        "subband": {"type": "integer"},
                        "ue_id": {"type": "string"},
                        "eta": {"type": "number"},
                        "gamma_db": {"type": "number"},
                        "epsilon": {"type": "number"},
                        "snr_db": {"type": "number"},
                        "metric": {"type": "number", "description": "M[n0] = |P|²/R² of the window, 0..1"},
                        "east": {"type": "number"},
                        "north": {"type": "number"},
                        "up": {"type": "number"},
                    },
                },
            },
        },
    },
    "lawnhil.SyncEvent": {"title": "lawnhil.SyncEvent", "type": "object"},
    "lawnhil.Estimates": {
        "title": "lawnhil.Estimates",
        "description": "Per-UE estimates: mean-shift (Alg. 2) and path-loss fit, east/north m and lat/lon",
        "type": "object",
        "properties": {"t": {"type": "number"}, "phase": {"type": "string"}, "ues": {"type": "array"}},
    },
    "lawnhil.MissionState": {
        "title": "lawnhil.MissionState",
        "type": "object",
        "properties": {"t": {"type": "number"}, "phase": {"type": "string"}, "previous": {"type": "string"}},
    },
    "lawnhil.OperatorAction": {
        "title": "lawnhil.OperatorAction",
        "description": "An operator action seen by onboard (onboard.operator): mode change, arm/disarm, pause/resume",
        "type": "object",
        "properties": {
            "t": {"type": ["number", "null"]},
            "action": {"type": "string"},
            "mode": {"type": ["string", "null"]},
            "by": {"type": "string"},
            "detail": {"type": "string"},
        },
    },
    "lawnhil.Result": {
        "title": "lawnhil.Result",
        "description": "FlightResult.to_dict(): phase, mission time and per-UE estimates",
        "type": "object",
    },
}

TOPIC_SCHEMAS = {
    "/mavlink/in": "lawnhil.Mavlink",
    "/mavlink/out": "lawnhil.Mavlink",
    "/uav/fix": "foxglove.LocationFix",
    "/measurements": "lawnhil.Measurements",
    "/sync": "lawnhil.SyncEvent",
    "/estimates": "lawnhil.Estimates",
    "/ue/estimate": "foxglove.LocationFix",
    "/mission/state": "lawnhil.MissionState",
    "/operator": "lawnhil.OperatorAction",
    "/log": "foxglove.Log",
    "/result": "lawnhil.Result",
}

LOG_LEVELS = {"debug": 1, "info": 2, "warning": 3, "error": 4, "fatal": 5}


def stamp(t_s: float) -> dict:
    """Seconds → foxglove ``{sec, nsec}``."""
    ns = max(0, int(round(t_s * 1e9)))
    return {"sec": ns // 1_000_000_000, "nsec": ns % 1_000_000_000}


IQ_PACKINGS = (None, "planar-zstd")


def encode_iq(buffers, header: dict, packing: str | None = None) -> bytes:
    """One ``lawnhil.iq.v1`` payload: header length (uint32 LE), JSON header, int16 I/Q interleaved per channel.

    ``buffers`` are complex arrays of 12-bit sample values (rx() output); they are rounded to int16. The header
    gets ``n_channels`` and ``n_samples`` from the buffers. ``packing`` None: the int16 bytes as they are;
    ``"planar-zstd"``: the same bytes as two planes (every low byte, then every high byte), zstd level 1 — the
    header says so in ``packing``; :func:`decode_iq` reads both.
    """
    if packing not in IQ_PACKINGS:
        raise ValueError(f"encode_iq: packing must be one of {IQ_PACKINGS}, got {packing!r}")
    chans = [np.asarray(b) for b in buffers]
    n = len(chans[0]) if chans else 0
    iq = np.empty((len(chans), n, 2), dtype=np.int16)
    for i, c in enumerate(chans):
        if len(c) != n:
            raise ValueError(f"all channels must have the same length, got {[len(x) for x in chans]}")
        iq[i, :, 0] = np.clip(np.rint(c.real), -32768, 32767)
        iq[i, :, 1] = np.clip(np.rint(c.imag), -32768, 32767)
    h = dict(header)
    h["n_channels"], h["n_samples"] = len(chans), n
    body = iq.astype("<i2", copy=False)
    if packing is None:
        h.pop("packing", None)
        data = body.tobytes()
    else:
        h["packing"] = packing
        data = zstandard.ZstdCompressor(level=1).compress(body.view(np.uint8).reshape(-1, 2).T.tobytes())
    hb = json.dumps(h, separators=(",", ":")).encode()
    return struct.pack("<I", len(hb)) + hb + data


@dataclass(frozen=True)
class IqRecord:
    """One logged rx() buffer: ``header`` (capture_time, sample_rate, rx_lo, …) and ``buffers`` (complex64)."""

    log_time: int
    header: dict
    buffers: list[np.ndarray]


def decode_iq(data: bytes) -> tuple[dict, list[np.ndarray]]:
    """Inverse of :func:`encode_iq`: (header, list of complex64 arrays of sample values)."""
    if len(data) < 4:
        raise ValueError("lawnhil.iq.v1 payload shorter than its 4-byte header length")
    (hl,) = struct.unpack_from("<I", data, 0)
    if 4 + hl > len(data):
        raise ValueError(f"lawnhil.iq.v1 header length {hl} exceeds the payload ({len(data)} bytes)")
    header = json.loads(data[4 : 4 + hl].decode())
    nc, ns = int(header["n_channels"]), int(header["n_samples"])
    packing = header.get("packing")
    if packing is None:
        raw = np.frombuffer(data, dtype="<i2", offset=4 + hl)
    elif packing == "planar-zstd":
        try:
            planes = zstandard.ZstdDecompressor().decompress(bytes(data[4 + hl :]), max_output_size=4 * nc * ns)
        except zstandard.ZstdError as exc:
            raise ValueError(f"lawnhil.iq.v1 planar-zstd payload does not decompress: {exc}") from exc
        if len(planes) != 4 * nc * ns:
            raise ValueError(f"lawnhil.iq.v1 payload has {len(planes) // 2} int16, header says {nc}×{ns}×2")
        raw = np.frombuffer(planes, np.uint8).reshape(2, -1).T.copy().view("<i2").reshape(-1)
    else:
        raise ValueError(f"lawnhil.iq.v1 header packing {packing!r} unknown (known: {IQ_PACKINGS[1:]})")
    if raw.size != nc * ns * 2:
        raise ValueError(f"lawnhil.iq.v1 payload has {raw.size} int16, header says {nc}×{ns}×2")
    raw = raw.reshape(nc, ns, 2).astype(np.float32)
    return header, [(raw[c, :, 0] + 1j * raw[c, :, 1]).astype(np.complex64) for c in range(nc)]


def iter_records(path) -> Iterator[tuple[Channel, Message]]:
    """Messages of an MCAP file in file order, tolerating a file cut short (stops at the last whole record)."""
    return iter_recovered(path)


def iter_topic(path: str | Path, topic: str) -> Iterator[tuple[int, Any]]:
    """(log_time ns, value) for each message of ``topic``: JSON topics parsed, ``/sdr/iq`` as :class:`IqRecord`."""
    for ch, msg in iter_records(path):
        if ch.topic != topic:
            continue
        if ch.message_encoding == IQ_ENCODING:
            header, bufs = decode_iq(msg.data)
            yield msg.log_time, IqRecord(msg.log_time, header, bufs)
        elif ch.message_encoding == "json":
            yield msg.log_time, json.loads(msg.data)
        else:
            yield msg.log_time, bytes(msg.data)


def iter_iq(path: str | Path) -> Iterator[IqRecord]:
    """Every logged rx() buffer of a flight.mcap, in order."""
    for _, rec in iter_topic(path, IQ_TOPIC):
        yield rec


def topics(path: str | Path) -> dict[str, int]:
    """Message count per topic (a quick look at a file, complete or cut short)."""
    out: dict[str, int] = {}
    for ch, _ in iter_records(path):
        out[ch.topic] = out.get(ch.topic, 0) + 1
    return out


class FlightLog:
    """The writer of ``flight.mcap``.

    Parameters
    ----------
    path : file to create
    chunk_size : bytes of a chunk before it is compressed and written (every :meth:`flush` also ends one)
    """

    def __init__(self, path: str | Path, chunk_size: int = 512 * 1024):
        self.path = Path(path)
        self._f = CrashSafeSink(self.path)
        self._w = Writer(self._f, chunk_size=chunk_size, compression=CompressionType.ZSTD)
        self._w.start(profile="", library="lawn-hil onboard")
        self._w.flush()  # the header and a provisional tail: a readable (empty) file from the start
        self._schemas: dict[str, int] = {}
        self._channels: dict[str, int] = {}
        self._seq: dict[str, int] = {}
        self.t = 0.0  # vehicle time of the messages written next, s
        self.closed = False

    def _channel(self, topic: str) -> int:
        cid = self._channels.get(topic)
        if cid is not None:
            return cid
        if topic == IQ_TOPIC:
            cid = self._w.register_channel(topic, IQ_ENCODING, 0)
        else:
            name = TOPIC_SCHEMAS.get(topic, "lawnhil.Json")
            sid = self._schemas.get(name)
            if sid is None:
                schema = SCHEMAS.get(name, {"title": name, "type": "object"})
                sid = self._w.register_schema(name, "jsonschema", json.dumps(schema).encode())
                self._schemas[name] = sid
            cid = self._w.register_channel(topic, "json", sid)
        self._channels[topic] = cid
        return cid

    def write(self, topic: str, data: Any, t: float | None = None) -> None:
        """Write one message; ``data`` a JSON-able value (or bytes for /sdr/iq); ``t`` vehicle time (s)."""
        if self.closed:
            return
        cid = self._channel(topic)
        ns = max(0, int(round((self.t if t is None else t) * 1e9)))
        payload = data if isinstance(data, bytes | bytearray) else _ENCODE(data).encode()
        seq = self._seq.get(topic, 0)
        self._seq[topic] = seq + 1
        self._w.add_message(cid, log_time=ns, data=payload, publish_time=ns, sequence=seq)

    def iq(self, buffers, header: dict, t: float | None = None) -> None:
        self.write(IQ_TOPIC, encode_iq(buffers, header, packing="planar-zstd"), t)

    def log(self, message: str, level: str = "info", t: float | None = None, name: str = "onboard") -> None:
        tt = self.t if t is None else t
        self.write(
            "/log",
            {"timestamp": stamp(tt), "level": LOG_LEVELS.get(level, 0), "message": message, "name": name,
             "file": "", "line": 0},
            t,
        )  # fmt: skip

    def fix(self, topic: str, frame_id: str, lat: float, lon: float, alt: float, cov=None, t=None) -> None:
        """A ``foxglove.LocationFix``; ``cov`` a 3×3 ENU covariance (m²) or None (unknown)."""
        tt = self.t if t is None else t
        c = [0.0] * 9 if cov is None else [float(x) for x in np.asarray(cov, float).reshape(9)]
        self.write(
            topic,
            {"timestamp": stamp(tt), "frame_id": frame_id, "latitude": lat, "longitude": lon, "altitude": alt,
             "position_covariance": c, "position_covariance_type": 0 if cov is None else 3},
            t,
        )  # fmt: skip

    def flush(self) -> None:
        """End the chunk in progress and write it to the file with a provisional tail (what survives a kill)."""
        if not self.closed:
            self._w.flush()

    def close(self) -> None:
        if self.closed:
            return
        self._w.finish()
        self._f.close()
        self.closed = True

    def __enter__(self):
        return self

    def __exit__(self, *exc):
        self.close()


def json_default(o):
    """``json`` default= for numpy scalars and arrays and bytes (as lists)."""
    if isinstance(o, np.integer):
        return int(o)
    if isinstance(o, np.floating):
        return float(o)
    if isinstance(o, np.ndarray):
        return o.tolist()
    if isinstance(o, bytes | bytearray):
        return list(o)
    raise TypeError(f"not JSON serialisable: {type(o).__name__}")


# one encoder for every message (json.dumps with options builds a new JSONEncoder per call); same output
_ENCODE = json.JSONEncoder(default=json_default).encode

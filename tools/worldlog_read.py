"""Readers of ``world.mcap`` (and of any lawn-hil MCAP with JSON payloads): topics, status, digest, metadata,
link tracks (tools/worldlog.py writes the file; its docstring lists the topics).

A file cut short (no summary: the run was killed) is read up to its last whole record through
:mod:`onboard.mcap_file`'s recovery, and :func:`log_status` says so once on stderr (docs/mission.md, Log
durability). These names stay importable as ``tools.worldlog.X`` for existing callers.
"""

from __future__ import annotations

import json
import math
import sys
from collections.abc import Iterator
from pathlib import Path
from typing import Any

from mcap.reader import make_reader

from onboard.mcap_file import LogStatus, iter_recovered, scan

__all__ = ["add_link_rows", "iter_topic", "link_tracks", "log_status", "metadata", "payload_digest"]


_ANNOUNCED: set[tuple[str, int, int]] = set()


def log_status(path: str | Path, announce: bool = True) -> LogStatus:
    """:func:`onboard.mcap_file.scan` of an MCAP file; for one cut short (no summary: the run was killed), the
    note ``"world.mcap: no footer (the run was killed?): read N messages up to t=… s"`` goes to stderr, once per
    file state (path, size, mtime) and process."""
    st = scan(path)
    if not st.complete and announce:
        info = Path(path).stat()
        key = (str(Path(path).resolve()), info.st_size, info.st_mtime_ns)
        if key not in _ANNOUNCED:
            _ANNOUNCED.add(key)
            print(f"hil: {st.note()}", file=sys.stderr, flush=True)
    return st


def _recovered(path: str | Path, topic: str | None, log_time_order: bool = False):
    """(channel, message) of a file cut short, in file order or (stable) log-time order."""
    rows = ((ch, m) for ch, m in iter_recovered(path) if topic is None or ch.topic == topic)
    return sorted(rows, key=lambda r: r[1].log_time) if log_time_order else rows


def iter_topic(path: str | Path, topic: str | None = None) -> Iterator[tuple[str, int, Any]]:
    """(topic, log_time ns, parsed JSON) for each message of ``topic`` (all topics when None), in log order; a
    file cut short is read up to its last whole record, in file order (:func:`log_status` says so)."""
    if not log_status(path).complete:
        for channel, message in _recovered(path, topic):
            yield channel.topic, message.log_time, json.loads(message.data)
        return
    with open(path, "rb") as f:
        reader = make_reader(f)
        for _schema, channel, message in reader.iter_messages(topics=None if topic is None else [topic]):
            yield channel.topic, message.log_time, json.loads(message.data)


def payload_digest(path: str | Path) -> str:
    """SHA-256 over every message's (topic, log time, payload) in log order: equal for identical logs."""
    import hashlib

    h = hashlib.sha256()
    if log_status(path).complete:
        f = open(path, "rb")  # noqa: SIM115 - closed below
        rows = ((c, m) for _s, c, m in make_reader(f).iter_messages(log_time_order=True))
    else:
        f, rows = None, _recovered(path, None, log_time_order=True)
    try:
        for channel, message in rows:
            h.update(channel.topic.encode())
            h.update(message.log_time.to_bytes(8, "little"))
            h.update(len(message.data).to_bytes(8, "little"))
            h.update(message.data)
    finally:
        if f is not None:
            f.close()
    return h.hexdigest()


def metadata(path: str | Path) -> dict[str, dict[str, str]]:
    """The file's metadata records by name (also of a file cut short: read record by record)."""
    if not log_status(path).complete:
        from mcap.records import Metadata
        from mcap.stream_reader import StreamReader

        out: dict[str, dict[str, str]] = {}
        with open(path, "rb") as f:
            try:
                for rec in StreamReader(f, skip_magic=False).records:
                    if isinstance(rec, Metadata):
                        out[rec.name] = dict(rec.metadata)
            except Exception:  # noqa: BLE001 - the unfinished record at the end of the file
                pass
        return out
    with open(path, "rb") as f:
        reader = make_reader(f)
        return {m.name: dict(m.metadata) for m in reader.iter_metadata()}


def link_tracks(path: str | Path) -> dict[str, dict[int, list[tuple[float, ...]]]]:
    """Per UE id, per antenna, (capture start s, SNR dB, received SRS power dBm, mean received power dBm, path loss
    dB, direct-path antenna gain dB) from the ``/links`` topic (``tools.world.World.link_tracks``); missing values
    are −inf (NaN for the path loss and the antenna gain, which older logs lack)."""
    out: dict[str, dict[int, list[tuple[float, ...]]]] = {}
    for _, _, m in iter_topic(path, "/links"):
        add_link_rows(out, float(m["t"]), m.get("links", []))
    return out


def add_link_rows(tracks: dict[str, dict[int, list[tuple[float, ...]]]], t: float, links: list[dict]) -> None:
    """Append one capture's link reports (``RfScene.link_report`` dicts) to per-UE, per-antenna tracks as
    :func:`link_tracks` returns them: (t, SNR, received power, mean received power, path loss, antenna gain)."""

    def num(v, missing):
        return missing if v is None else float(v)

    for lk in links:
        tracks.setdefault(str(lk["ue_id"]), {}).setdefault(int(lk["antenna"]), []).append(
            (t, num(lk.get("snr_db"), -math.inf), num(lk.get("rx_power_dbm"), -math.inf),
             num(lk.get("mean_rx_power_dbm"), -math.inf), num(lk.get("pathloss_db"), math.nan),
             num(lk.get("antenna_gain_db"), math.nan)))

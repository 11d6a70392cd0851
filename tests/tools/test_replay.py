"""hil replay: the committed flight log through today's code, and a fresh harness log replayed bit for bit.

``tests/data/flight.mcap`` was flown by the harness (``tests/data/replay_smoke.toml``; its ``mission.toml`` and
``summary.json`` with the truth sit next to it). Replaying it through the current receiver, tagging and localiser
must still find every UE within the accuracy thresholds of that log: the error the flight itself achieved, plus
:data:`MARGIN_M`. A change of the signal chain may move the estimates a little (the replay then reports
divergences from the record, which this test prints but tolerates); one that loses a UE or degrades it beyond the
margin fails here.
"""

from __future__ import annotations

import json
import math
import shutil
from pathlib import Path

import pytest

from tools import replay

DATA = Path(__file__).resolve().parents[1] / "data"
MARGIN_M = 5.0  # how much worse than the recorded flight a replayed estimate may be


def _truth():
    s = json.loads((DATA / "summary.json").read_text())
    return s, {u["id"]: u for u in s["ues"]}


@pytest.mark.slow
def test_committed_log_meets_its_accuracy_thresholds():
    summary, ues = _truth()
    rep = replay.replay(DATA / "flight.mcap")
    for d in rep.divergences[:5]:
        print("divergence:", d)
    assert rep.buffers > 50 and rep.processed > 20
    origin = summary["mission_origin_enu"]
    for uid, u in ues.items():
        est = rep.estimates[uid]
        assert est["found"], f"{uid} no longer found"
        recorded = u["estimates"]["mean_shift"]["error_m"]
        e = est["mean_shift"]["east"] + origin[0] - u["true"]["east"]
        n = est["mean_shift"]["north"] + origin[1] - u["true"]["north"]
        err = math.hypot(e, n)
        assert err <= recorded + MARGIN_M, f"{uid}: {err:.1f} m, the log's flight achieved {recorded:.1f} m"


@pytest.mark.slow
def test_replay_reports_divergence_and_where(tmp_path):
    """Tampering with one recorded measurement is caught and located."""
    from mcap.reader import make_reader
    from mcap.writer import CompressionType, Writer

    src = DATA / "flight.mcap"
    dst = tmp_path / "flight.mcap"
    shutil.copy(DATA / "mission.toml", tmp_path / "mission.toml")
    changed = None
    with open(src, "rb") as f, open(dst, "wb") as g:
        reader = make_reader(f)
        w = Writer(g, compression=CompressionType.ZSTD)
        w.start()
        schemas, channels = {}, {}
        for schema, channel, msg in reader.iter_messages(log_time_order=False):
            if schema is not None and schema.id not in schemas:
                schemas[schema.id] = w.register_schema(schema.name, schema.encoding, schema.data)
            if channel.id not in channels:
                channels[channel.id] = w.register_channel(channel.topic, channel.message_encoding,
                                                          schemas.get(channel.schema_id, 0))
            data = msg.data
            if channel.topic == "/measurements" and changed is None:
                m = json.loads(data)
                if m["measurements"]:
                    m["measurements"][0]["gamma_db"] += 3.0
                    changed = m["capture_time"]
                    data = json.dumps(m).encode()
            w.add_message(channels[channel.id], msg.log_time, data, msg.publish_time, msg.sequence)
        w.finish()
    assert changed is not None
    rep = replay.replay(dst)
    assert not rep.ok
    first = rep.divergences[0]
    assert f"t = {changed:.6f}" in first.where and "gamma_db" in first.detail
    assert replay.main([str(dst)]) == 1


def test_replay_errors_are_clear(tmp_path):
    with pytest.raises(replay.ReplayError, match="no such file"):
        replay.replay(tmp_path / "missing.mcap")
    junk = tmp_path / "junk.mcap"
    junk.write_bytes(b"not an mcap file at all")
    (tmp_path / "mission.toml").write_text((DATA / "mission.toml").read_text())
    with pytest.raises(replay.ReplayError, match="not an MCAP file"):
        replay.replay(junk)
    lonely = tmp_path / "lonely"
    lonely.mkdir()
    shutil.copy(DATA / "flight.mcap", lonely / "flight.mcap")
    with pytest.raises(replay.ReplayError, match="no mission"):
        replay.replay(lonely / "flight.mcap")
    assert replay.main([str(tmp_path / "missing.mcap")]) == 2

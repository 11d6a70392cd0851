"""flight.mcap: I/Q payload format, JSON topics with schemas, and a file cut short by a killed process."""

from __future__ import annotations

import json
import os
import signal
import subprocess
import sys
import time
from pathlib import Path

import numpy as np
import pytest
from mcap.reader import make_reader

from onboard.log import IQ_ENCODING, IQ_TOPIC, FlightLog, decode_iq, encode_iq, iter_iq, iter_topic, topics

ROOT = Path(__file__).resolve().parents[2]


def _bufs(rng, n=1000):
    return [(rng.integers(-2048, 2048, n) + 1j * rng.integers(-2048, 2048, n)).astype(np.complex64) for _ in range(2)]


def test_iq_payload_layout_is_the_documented_one():
    rng = np.random.default_rng(0)
    b = _bufs(rng, 5)
    data = encode_iq(b, {"capture_time": 1.5, "sample_rate": 3.84e6, "seq": 3})
    hl = int.from_bytes(data[:4], "little")
    header = json.loads(data[4 : 4 + hl])
    assert header["n_channels"] == 2 and header["n_samples"] == 5 and header["capture_time"] == 1.5
    raw = np.frombuffer(data[4 + hl :], "<i2")
    assert raw.size == 2 * 5 * 2
    # channel-major, I then Q interleaved
    assert raw[0] == b[0][0].real and raw[1] == b[0][0].imag and raw[10] == b[1][0].real
    h2, b2 = decode_iq(data)
    assert h2 == header and all(np.array_equal(x, y) for x, y in zip(b, b2))
    with pytest.raises(ValueError, match="header says"):
        decode_iq(data[:-2])


def test_writer_topics_schemas_and_reader(tmp_path):
    rng = np.random.default_rng(1)
    p = tmp_path / "flight.mcap"
    bufs = _bufs(rng)
    with FlightLog(p) as log:
        log.iq(bufs, {"capture_time": 0.99, "seq": 0}, t=0.99)
        log.fix("/uav/fix", "uav", 45.5, 9.04, 195.0, t=1.0)
        log.log("hello", "warning", t=1.0)
        log.write("/estimates", {"t": 1.0, "ues": []}, t=1.0)
        log.write("/result", {"phase": "DONE"}, t=2.0)
    assert topics(p) == {IQ_TOPIC: 1, "/uav/fix": 1, "/log": 1, "/estimates": 1, "/result": 1}
    (rec,) = list(iter_iq(p))
    assert rec.header["capture_time"] == 0.99 and rec.log_time == 990_000_000
    assert np.array_equal(rec.buffers[1], bufs[1])
    (_, fix), = list(iter_topic(p, "/uav/fix"))
    assert fix["latitude"] == 45.5 and fix["timestamp"] == {"sec": 1, "nsec": 0}
    (_, lg), = list(iter_topic(p, "/log"))
    assert lg["level"] == 3 and lg["message"] == "hello"
    # the mcap package's own (seeking) reader agrees: chunked, zstd, schemas as declared
    with open(p, "rb") as f:
        r = make_reader(f)
        s = r.get_summary()
        assert s.statistics.message_count == 5 and s.statistics.chunk_count >= 1
        chans = {c.topic: c for c in s.channels.values()}
        assert chans[IQ_TOPIC].message_encoding == IQ_ENCODING and chans[IQ_TOPIC].schema_id == 0
        assert s.schemas[chans["/uav/fix"].schema_id].name == "foxglove.LocationFix"
        assert s.schemas[chans["/log"].schema_id].name == "foxglove.Log"
        assert s.schemas[chans["/log"].schema_id].encoding == "jsonschema"
        idx = list(r.iter_messages(topics=[IQ_TOPIC]))
        assert len(idx) == 1
    with open(p, "rb") as f:
        assert b"zstd" in f.read()


def test_not_an_mcap_file(tmp_path):
    p = tmp_path / "x.mcap"
    p.write_bytes(b"this is not mcap at all")
    with pytest.raises(ValueError, match="not an MCAP file"):
        list(iter_topic(p, "/log"))


WRITER = """
import sys, numpy as np
from onboard.log import FlightLog
log = FlightLog(sys.argv[1])
rng = np.random.default_rng(0)
i = 0
while True:
    b = [(rng.integers(-2048, 2048, 4000) + 1j * rng.integers(-2048, 2048, 4000)) for _ in range(2)]
    log.iq(b, {"capture_time": i * 1.0, "seq": i}, t=i * 1.0)
    log.write("/estimates", {"t": i * 1.0, "seq": i}, t=i * 1.0)
    log.flush()
    if i == 5:
        print("ready", flush=True)
    i += 1
"""


def test_killed_writer_leaves_a_readable_file(tmp_path):
    p = tmp_path / "flight.mcap"
    env = dict(os.environ, PYTHONPATH=str(ROOT))
    proc = subprocess.Popen([sys.executable, "-c", WRITER, str(p)], stdout=subprocess.PIPE, env=env, cwd=ROOT)
    try:
        assert proc.stdout.readline().strip() == b"ready"
        time.sleep(0.3)
        proc.send_signal(signal.SIGKILL)  # no chance to write the summary or the footer
        proc.wait(timeout=10)
    finally:
        if proc.poll() is None:
            proc.kill()
            proc.wait()
    data = p.read_bytes()
    from onboard.mcap_file import scan

    st = scan(p)  # no summary, but the provisional tail of the last flush: the plain reader reads it too
    assert not st.complete and st.footer
    with open(p, "rb") as f:
        from mcap.reader import make_reader

        assert sum(1 for _ in make_reader(f).iter_messages()) == st.messages
    seqs = [m["seq"] for _, m in iter_topic(p, "/estimates")]
    iq = [r.header["seq"] for r in iter_iq(p)]
    assert len(seqs) >= 6 and seqs == list(range(len(seqs)))
    assert iq == list(range(len(iq))) and abs(len(iq) - len(seqs)) <= 1
    # cut it again in the middle of a chunk: still readable up to the chunk before
    p2 = tmp_path / "cut.mcap"
    p2.write_bytes(data[: len(data) * 2 // 3])
    seqs2 = [m["seq"] for _, m in iter_topic(p2, "/estimates")]
    assert 0 < len(seqs2) < len(seqs) and seqs2 == list(range(len(seqs2)))


def test_iq_planar_zstd_packing_round_trips_and_old_payloads_still_decode():
    rng = np.random.default_rng(4)
    b = _bufs(rng, 3000)
    plain = encode_iq(b, {"seq": 1})
    packed = encode_iq(b, {"seq": 1}, packing="planar-zstd")
    h_plain, b_plain = decode_iq(plain)
    h_packed, b_packed = decode_iq(packed)
    assert "packing" not in h_plain and h_packed.pop("packing") == "planar-zstd" and h_packed == h_plain
    assert all(np.array_equal(x, y) for x, y in zip(b, b_packed)) and all(
        np.array_equal(x, y) for x, y in zip(b_plain, b_packed))
    # small 12-bit samples: the high-byte plane compresses away
    quiet = [(rng.integers(-60, 60, 3000) + 1j * rng.integers(-60, 60, 3000)).astype(np.complex64)] * 2
    assert len(encode_iq(quiet, {}, packing="planar-zstd")) < 0.7 * len(encode_iq(quiet, {}))
    with pytest.raises(ValueError, match="does not decompress"):
        decode_iq(packed[:-20])
    with pytest.raises(ValueError, match="packing"):
        encode_iq(b, {}, packing="gzip")

"""onboard.mcap_file: a file written through CrashSafeSink is a readable MCAP after every flush and snapshot, the
finished file has the bytes of a plain Writer, and a file cut anywhere is recovered up to its last whole record."""

import io
import json

import pytest
from mcap.reader import make_reader
from mcap.writer import CompressionType, Writer

from onboard.log import FlightLog
from onboard.mcap_file import CrashSafeSink, iter_recovered, scan


def _plain_count(path) -> int:
    with open(path, "rb") as f:
        return sum(1 for _ in make_reader(f).iter_messages())


def _script(w: Writer, sink=None) -> None:
    """The same writer calls for both sinks; ``sink`` snapshots (or nothing, for the plain stream)."""
    w.start(profile="", library="test")
    sid = w.register_schema("s", "jsonschema", b"{}")
    cid = w.register_channel("/a", "json", sid)
    for i in range(300):
        w.add_message(cid, log_time=i * 10_000_000, data=json.dumps({"i": i, "pad": "x" * (i % 40)}).encode(),
                      publish_time=i, sequence=i)
        if i % 50 == 49:
            w.flush()
        elif sink is not None and i % 7 == 3:
            sink.snapshot(w)
    w.finish()


def test_finished_file_has_the_bytes_of_a_plain_writer(tmp_path):
    plain = io.BytesIO()
    _script(Writer(plain, chunk_size=2000, compression=CompressionType.ZSTD))
    path = tmp_path / "safe.mcap"
    sink = CrashSafeSink(path)
    _script(Writer(sink, chunk_size=2000, compression=CompressionType.ZSTD), sink)
    sink.close()
    assert sink.snapshots > 10
    assert path.read_bytes() == plain.getvalue()
    assert scan(path).complete and _plain_count(path) == 300


def test_readable_by_make_reader_after_each_flush_and_snapshot(tmp_path):
    path = tmp_path / "f.mcap"
    log = FlightLog(path)
    assert _plain_count(path) == 0  # an empty but valid file from the start
    for i in range(40):
        log.write("/log", {"i": i}, t=i * 0.1)
        if i % 10 == 9:
            log.flush()
            assert _plain_count(path) == i + 1
    log.write("/log", {"i": "open"}, t=5.0)
    assert _plain_count(path) == 40  # the open chunk is not on disk yet
    log._f.snapshot(log._w)  # what WorldLog does by wall time
    assert _plain_count(path) == 41
    st = scan(path)
    assert not st.complete and st.footer and st.messages == 41 and st.last_time_ns == 5_000_000_000
    assert st.note() == "f.mcap: no summary (the run was killed?): read 41 messages up to t=5.000 s"
    log.write("/log", {"i": "more"}, t=6.0)
    log.flush()  # the real chunk replaces the provisional one
    assert _plain_count(path) == 42
    log.close()
    assert scan(path).complete and _plain_count(path) == 42


def test_a_file_cut_anywhere_is_recovered_to_its_last_whole_chunk(tmp_path):
    path = tmp_path / "f.mcap"
    log = FlightLog(path)
    ends = []
    for i in range(30):
        log.write("/log", {"i": i}, t=float(i))
        if i % 3 == 2:
            log.flush()
            ends.append((log._f.tell(), i + 1))  # committed bytes and the messages they hold
    log.close()
    data = path.read_bytes()
    cut = tmp_path / "cut.mcap"
    for size in range(8, len(data), 97):
        cut.write_bytes(data[:size])
        want = max([n for end, n in ends if end <= size], default=0)
        got = [json.loads(m.data)["i"] for _, m in iter_recovered(cut)]
        assert got == list(range(len(got))) and len(got) >= want, size
        st = scan(cut)
        assert not st.complete and st.messages == len(got)
        assert st.note().startswith("cut.mcap: no footer (the run was killed?)")


def test_not_an_mcap_file_is_named(tmp_path):
    bad = tmp_path / "notes.mcap"
    bad.write_bytes(b"hello, this is not MCAP at all" * 10)
    with pytest.raises(ValueError, match="notes.mcap: not an MCAP file"):
        scan(bad)

"""hil run --foxglove: world.mcap's topics live on foxglove-sdk's WebSocket server, read by a real protocol client.

The client speaks the Foxglove WebSocket protocol (subprotocol ``foxglove.sdk.v1``, the wire format of
``foxglove.websocket.v1``) with the ``websockets`` package: it takes the advertised channels, subscribes, and
decodes message-data (0x01) and time (0x02) frames; what it gets is compared with what the log wrote.
"""

from __future__ import annotations

import json
import socket
import struct
import threading
import time
from collections import defaultdict

import pytest

pytest.importorskip("foxglove")
pytest.importorskip("websockets")

from mcap.reader import make_reader  # noqa: E402
from websockets.exceptions import ConnectionClosed, InvalidStatus  # noqa: E402
from websockets.sync.client import connect  # noqa: E402

from tools.events import Event  # noqa: E402
from tools.foxglove_live import SUBPROTOCOL, FoxgloveLive, LiveError  # noqa: E402
from tools.worldlog import TOPIC_SCHEMAS, WorldLog  # noqa: E402


class ProtocolClient:
    """A minimal Foxglove WebSocket client: subscribes to every channel as it is advertised (``auto``)."""

    def __init__(self, url: str, *, auto: bool = True, subprotocol: str = SUBPROTOCOL):
        self.ws = connect(url, subprotocols=[subprotocol], open_timeout=5, max_size=None).__enter__()
        self.auto = auto
        self.server_info: dict | None = None
        self.channels: dict[int, dict] = {}
        self.subs: dict[int, int] = {}  # subscription id -> channel id
        self.received: list[tuple[str, int, bytes]] = []  # (topic, log time ns, payload)
        self.times: list[int] = []

    def subscribe(self, *topics: str) -> None:
        subs = []
        for cid, ch in self.channels.items():
            if (not topics or ch["topic"] in topics) and cid not in self.subs.values():
                sid = len(self.subs) + 1
                self.subs[sid] = cid
                subs.append({"id": sid, "channelId": cid})
        if subs:
            self.ws.send(json.dumps({"op": "subscribe", "subscriptions": subs}))

    def handle(self, frame: str | bytes) -> None:
        if isinstance(frame, str):
            msg = json.loads(frame)
            if msg["op"] == "serverInfo":
                self.server_info = msg
            elif msg["op"] == "advertise":
                for ch in msg["channels"]:
                    self.channels[ch["id"]] = ch
                if self.auto:
                    self.subscribe()
        elif frame[0] == 0x01:
            sid, t_ns = struct.unpack_from("<IQ", frame, 1)
            self.received.append((self.channels[self.subs[sid]]["topic"], t_ns, bytes(frame[13:])))
        elif frame[0] == 0x02:
            self.times.append(struct.unpack_from("<Q", frame, 1)[0])

    def pump(self, until, timeout: float = 5.0) -> None:
        """Read frames until ``until(self)`` holds (or fail after ``timeout`` s)."""
        deadline = time.monotonic() + timeout
        while not until(self):
            left = deadline - time.monotonic()
            assert left > 0, f"timed out: {len(self.received)} messages, channels {sorted(self.topics())}"
            try:
                self.handle(self.ws.recv(timeout=left))
            except TimeoutError:
                pass

    def run_until_closed(self) -> None:
        try:
            while True:
                self.handle(self.ws.recv())
        except ConnectionClosed:
            pass

    def topics(self) -> dict[str, dict]:
        return {ch["topic"]: ch for ch in self.channels.values()}

    def close(self) -> None:
        self.ws.close()


def read_log(path) -> tuple[dict[str, tuple[str, str, str, bytes]], dict[tuple[str, int], list[bytes]], dict]:
    """world.mcap's channels (topic -> message encoding, schema name, schema encoding, schema bytes: every channel
    record, with messages or not), its payloads by (topic, log time), and each topic's payload order."""
    by_key, order = defaultdict(list), defaultdict(list)
    with open(path, "rb") as f:
        reader = make_reader(f)
        summary = reader.get_summary()
        channels = {ch.topic: (ch.message_encoding, summary.schemas[ch.schema_id].name,
                               summary.schemas[ch.schema_id].encoding, bytes(summary.schemas[ch.schema_id].data))
                    for ch in summary.channels.values()}
        for _schema, channel, message in reader.iter_messages(log_time_order=False):
            by_key[(channel.topic, message.log_time)].append(bytes(message.data))
            order[channel.topic].append((message.log_time, bytes(message.data)))
    return channels, by_key, order


def assert_same_as_log(client: ProtocolClient, path) -> dict[str, int]:
    """The advertised channels are the log's (topic, encoding, schema); every message received is one the log holds
    at that log time, in the log's order per topic. Returns the count received per topic."""
    channels, by_key, order = read_log(path)
    adv = client.topics()
    assert set(adv) == set(channels)
    for topic, (enc, name, sch_enc, data) in channels.items():
        ch = adv[topic]
        assert (ch["encoding"], ch["schemaName"], ch["schemaEncoding"]) == (enc, name, sch_enc)
        assert json.loads(ch["schema"]) == json.loads(data)
    counts: dict[str, int] = defaultdict(int)
    pos: dict[str, int] = defaultdict(int)
    for topic, t_ns, payload in client.received:
        assert payload in by_key[(topic, t_ns)], (topic, t_ns)
        assert json.loads(payload) == json.loads(by_key[(topic, t_ns)][by_key[(topic, t_ns)].index(payload)])
        if topic != "/map":  # latched: sent again to each new subscriber
            seq = order[topic]
            i = pos[topic]
            while seq[i] != (t_ns, payload):  # a subsequence of the log's order (a slow client may lose some)
                i += 1
            pos[topic] = i + 1
        counts[topic] += 1
    return counts


def test_live_channels_and_messages_are_the_logs(tmp_path):
    path = tmp_path / "world.mcap"
    with FoxgloveLive(port=0) as live:
        log = WorldLog(path, tee=live)
        log.write("/map", {"deletions": [], "entities": []}, 0.0)  # before anyone listens: latched
        client = ProtocolClient(live.url)
        client.pump(lambda c: c.server_info is not None and len(c.subs) == len(TOPIC_SCHEMAS))  # every topic, at once
        assert client.server_info["capabilities"] == ["time"]
        assert client.ws.subprotocol == SUBPROTOCOL
        log.write("/custom", {"x": 1}, 0.05)  # a topic beyond TOPIC_SCHEMAS: advertised when first written
        client.pump(lambda c: len(c.subs) == len(TOPIC_SCHEMAS) + 1)
        time.sleep(0.2)  # the subscriptions reach the server
        log.write("/uav/state", {"t": 0.1, "east": float("nan"), "up": 3}, 0.1)  # NaN → null, in the log too
        log.mavlink(True, 0.1, "HEARTBEAT", {"type": 2}, b"\xfd\x09\x00")
        for k in range(2, 50):
            log.fix("/uav/truth", "uav", 52.0 + k * 1e-6, 5.0, 12.5, k / 10)
            log.write("/uav/state", {"t": k / 10, "east": k * 0.5}, k / 10)
            log.event(Event(k / 10, "log", "note", "hil", {"k": k}, index=k))
        client.pump(lambda c: len(c.received) >= 2 + 4 * 48)
        try:  # nothing more in flight
            while True:
                client.handle(client.ws.recv(timeout=0.3))
        except TimeoutError:
            pass
        log.close()
        counts = assert_same_as_log(client, path)
    assert dict(counts) == {"/map": 1, "/uav/truth": 48, "/uav/state": 49, "/events": 48, "/log": 48,
                            "/mavlink/to_vehicle": 1}
    assert client.times and client.times == sorted(client.times) and client.times[-1] >= 4_800_000_000
    client.close()


def test_old_subprotocol_is_refused_and_port_in_use_is_an_error(tmp_path, capsys):
    from tools import runner

    with FoxgloveLive(port=0) as live:
        with pytest.raises(InvalidStatus):  # Foxglove Studio 1.x, Lichtblick <= 1.21 offer only this one
            connect(live.url, subprotocols=["foxglove.websocket.v1"], open_timeout=5)
        with pytest.raises(LiveError):
            FoxgloveLive(port=live.port)
        assert runner.main(["ci_smoke", "--out", str(tmp_path), "--quiet", "--foxglove-port", str(live.port)]) == 2
        assert "--foxglove" in capsys.readouterr().err
        assert not (tmp_path / "world.mcap").exists()


def test_stalled_and_garbage_clients_never_slow_the_writer(tmp_path):
    """A client that subscribes and never reads, and one that sends garbage, cost the writer nothing: the SDK
    queues per client (bounded, oldest dropped) and never blocks; a fresh client still gets the newest data."""
    payload = {"t": 0.0, "links": [{"ue_id": f"UE{i}", "antenna": i % 2, "snr_db": 1.5 * i} for i in range(40)]}
    with FoxgloveLive(port=0, backlog=64) as live:
        log = WorldLog(tmp_path / "world.mcap", tee=live)
        log.write("/links", payload, 0.0)
        stalled = ProtocolClient(live.url)
        stalled.pump(lambda c: len(c.subs) == len(TOPIC_SCHEMAS))
        time.sleep(0.2)
        with socket.create_connection(("127.0.0.1", live.port)) as raw:  # not even HTTP
            raw.sendall(b"\x00\xff garbage \r\n\r\n" * 100)
        rude = ProtocolClient(live.url, auto=False)
        rude.ws.send("{not json")
        rude.ws.send(b"\x09\x01\x02")
        rude.ws.send(json.dumps({"op": "subscribe", "subscriptions": [{"id": 1, "channelId": 999}]}))
        n = 5000
        t0 = time.perf_counter()
        for k in range(n):  # ~2.6 kB each: 13 MB that the stalled client never reads
            log.write("/links", payload, k * 1e-3)
        elapsed = time.perf_counter() - t0
        assert live.counts["messages"] == n + 1 and live.counts["errors"] == 0
        with WorldLog(tmp_path / "alone.mcap") as alone:  # the same writes without the live view
            t0 = time.perf_counter()
            for k in range(n):
                alone.write("/links", payload, k * 1e-3)
            base = time.perf_counter() - t0
        assert elapsed < 3 * base + 1.0, (elapsed, base)  # measured: +8 %; a blocking send would stall for good
        fresh = ProtocolClient(live.url)
        fresh.pump(lambda c: len(c.subs) == len(TOPIC_SCHEMAS))
        time.sleep(0.2)
        log.write("/links", payload, 99.0)
        fresh.pump(lambda c: any(t_ns == 99_000_000_000 for _, t_ns, _ in c.received))
        log.close()
        for c in (stalled, rude, fresh):
            c.ws.close_timeout = 0.5
            c.close()


@pytest.mark.slow
def test_hil_run_foxglove_serves_the_ci_smoke_world(tmp_path):
    """A lockstep ci_smoke run with --foxglove (its first 50 s of sim time: take-off and the search under way): a
    client connected from the start sees exactly world.mcap's channels and schemas, and the messages it gets decode
    to the log's values at the same log times."""
    import dataclasses

    from tools import runner
    from tools import scenario as sc

    with socket.socket() as s:  # a free port for the run's server, so the client knows where to connect
        s.bind(("127.0.0.1", 0))
        port = s.getsockname()[1]
    box: dict = {}

    def client_thread():
        deadline = time.monotonic() + 30
        while time.monotonic() < deadline:
            try:
                box["client"] = client = ProtocolClient(f"ws://127.0.0.1:{port}")
            except OSError:
                time.sleep(0.01)
                continue
            client.run_until_closed()  # the run's end stops the server
            return

    th = threading.Thread(target=client_thread, daemon=True)
    th.start()
    out = tmp_path / "run"
    scenario = dataclasses.replace(sc.load("ci_smoke"), time_limit_s=50.0)
    result = runner.run(scenario, out, progress=False, foxglove=port)
    th.join(10)
    assert not th.is_alive()
    assert result.summary["sim_time_s"] >= 49.0 and "time_limit_s" in result.summary["note"]
    client = box["client"]
    counts = assert_same_as_log(client, out / "world.mcap")
    _, _, order = read_log(out / "world.mcap")
    assert {"/uav/truth", "/uav/state", "/captures", "/links", "/mavlink/from_vehicle", "/map"} <= set(counts)
    for topic in ("/uav/truth", "/links", "/mavlink/from_vehicle"):  # connected before the world moved
        assert counts[topic] >= 0.9 * len(order[topic]), (topic, counts[topic], len(order[topic]))
    assert client.times == sorted(client.times)
    assert client.times[-1] >= result.summary["sim_time_s"] * 1e9 - 0.2e9

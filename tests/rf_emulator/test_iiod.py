"""iiod protocol server: replies, framing and bad clients, driven over raw sockets as libiio 0.24's client would."""

from __future__ import annotations

import socket
import struct
import threading
import time
import xml.etree.ElementTree as ET

import numpy as np
import pytest
import zstandard

from rf_emulator.iio_context import pluto_context, rx_gain_range_db
from rf_emulator.iiod import IiodServer, is_loopback, pack_samples
from rf_emulator.pluto import StandaloneTimeline, VirtualPluto

EINVAL, ENOENT, ENODEV, EBADF, EBUSY, ENXIO = 22, 2, 19, 9, 16, 6


class StepTimeline:
    """Continuous capture: each capture starts where the previous one ended (records every request)."""

    def __init__(self):
        self.t = 0.0
        self.calls: list[tuple[float, float]] = []

    def next_capture(self, duration_s: float) -> float:
        t = self.t
        self.t += duration_s
        self.calls.append((t, duration_s))
        return t


class ScriptedPluto:
    """A device with ``adi.ad9361``'s receive interface whose samples encode (capture k, sample n, channel c).

    I = (n + 7k + 100c) mod 4096 − 2048, Q = −(I + 1): every value is a valid 12-bit sample, so a test can tell
    exactly which capture, sample and channel a byte on the wire came from. Setters validate like the
    VirtualPluto contract (ValueError on nonsense).
    """

    def __init__(self, timeline=None, fail_after: int | None = None, fail_at: tuple[int, ...] = (),
                 world_ends_after: int | None = None):
        self.timeline = timeline or StepTimeline()
        self._rate = 3_840_000
        self.rx_lo = 866_000_000
        self.rx_rf_bandwidth = 4_000_000
        self.gain_control_mode_chan0 = "slow_attack"
        self.gain_control_mode_chan1 = "slow_attack"
        self.rx_hardwaregain_chan0 = 50.0
        self.rx_hardwaregain_chan1 = 50.0
        self.rx_enabled_channels = [0, 1]
        self.rx_buffer_size = 1024
        self.captures = 0
        self.destroyed = 0
        self.fail_after = fail_after
        self.fail_at = set(fail_at)
        self.world_ends_after = world_ends_after
        self.attempts = 0

    @property
    def sample_rate(self):
        return self._rate

    @sample_rate.setter
    def sample_rate(self, v):
        if v <= 0:
            raise ValueError("sample_rate must be positive")
        self._rate = int(v)

    def rx_destroy_buffer(self):
        self.destroyed += 1

    def rx(self):
        self.attempts += 1
        if self.world_ends_after is not None and self.captures >= self.world_ends_after:
            raise WorldOver("time limit")
        if self.fail_after is not None and self.captures >= self.fail_after or self.attempts - 1 in self.fail_at:
            raise RuntimeError("scripted failure")
        n = self.rx_buffer_size
        self.timeline.next_capture(n / self._rate)
        out = [expected_channel(self.captures, c, n) for c in self.rx_enabled_channels]
        self.captures += 1
        return out


class WorldOver(BaseException):  # noqa: N818 - like the harness's SimulationOver
    """The harness ends the world from inside rx() with a BaseException."""


def expected_channel(k: int, c: int, n: int) -> np.ndarray:
    i = (np.arange(n) + 7 * k + 100 * c) % 4096 - 2048
    return i - 1j * (i + 1)


class Raw:
    """A bare iiod client over one socket."""

    def __init__(self, port: int):
        self.s = socket.create_connection(("127.0.0.1", port), timeout=5)
        self.buf = b""

    def send(self, data: bytes):
        self.s.sendall(data)

    def _more(self):
        chunk = self.s.recv(1 << 20)
        if not chunk:
            raise ConnectionError("closed")
        self.buf += chunk

    def line(self) -> bytes:
        while b"\n" not in self.buf:
            self._more()
        line, self.buf = self.buf.split(b"\n", 1)
        return line

    def exact(self, n: int) -> bytes:
        while len(self.buf) < n:
            self._more()
        data, self.buf = self.buf[:n], self.buf[n:]
        return data

    def cmd(self, text: str) -> int:
        self.send(text.encode() + b"\r\n")
        return int(self.line())

    def read_attr(self, text: str) -> str | int:
        n = self.cmd(text)
        if n < 0:
            return n
        data = self.exact(n + 1)
        assert data[-1:] == b"\n" and data[-2:-1] == b"\0"
        return data[:-2].decode()

    def write_attr(self, text: str, value: str) -> int:
        payload = value.encode() + b"\0"
        self.send(f"{text} {len(payload)}\r\n".encode() + payload)
        return int(self.line())

    def closed(self, timeout=3.0) -> bool:
        self.s.settimeout(timeout)
        try:
            while True:
                if not self.s.recv(65536):
                    return True
        except (ConnectionResetError, BrokenPipeError):
            return True
        except TimeoutError:
            return False

    def close(self):
        self.s.close()


@pytest.fixture
def device():
    return ScriptedPluto()


class NoiseScene:
    """Thermal noise at both antenna ports (√W), seeded."""

    def __init__(self, seed: int = 0):
        self.rng = np.random.default_rng(seed)

    def synthesise(self, t0, n, fs, lo, pose_fn):
        sigma = np.sqrt(1.380649e-23 * 290 * fs * 10 ** 0.7 / 2)
        return sigma * (self.rng.standard_normal((2, n)) + 1j * self.rng.standard_normal((2, n)))


@pytest.fixture(params=["scripted", "virtual_pluto"])
def radio(request):
    """Both kinds of device behind the server: the scripted one (the server's own attribute semantics) and the
    real VirtualPluto (its own attribute table)."""
    if request.param == "scripted":
        return ScriptedPluto()
    return VirtualPluto(NoiseScene(), StandaloneTimeline(0.0), rng=np.random.default_rng(1), rx_lo=866_000_000)


@pytest.fixture
def radio_client(radio):
    with IiodServer(radio, port=0) as srv:
        c = Raw(srv.port)
        yield c
        c.close()


@pytest.fixture
def server(device):
    srv = IiodServer(device, port=0, stall_timeout_s=0.5).start()
    yield srv
    srv.stop()


@pytest.fixture
def client(server):
    c = Raw(server.port)
    yield c
    c.close()


def test_version_and_context_xml(client):
    client.send(b"VERSION\r\n")
    line = client.line()
    major, minor, tag = line.decode().split(".", 2)
    assert (major, minor) == ("0", "24") and len(tag) == 7
    n = client.cmd("PRINT")
    xml = client.exact(n + 1)
    assert xml.endswith(b"\n")
    root = ET.fromstring(xml[xml.index(b"<context"):-1])
    attrs = {a.get("name"): a.get("value") for a in root.findall("context-attribute")}
    assert attrs["hw_model"].startswith("Analog Devices PlutoSDR Rev.C")
    assert attrs["ad9361-phy,model"] == "ad9361" and "local,kernel" in attrs and "fw_version" in attrs
    devs = {d.get("name"): d for d in root.findall("device")}
    assert set(devs) == {"ad9361-phy", "cf-ad9361-lpc", "cf-ad9361-dds-core-lpc"}
    scans = [(c.get("id"), c.find("scan-element").get("format")) for c in devs["cf-ad9361-lpc"].findall("channel")]
    assert scans == [(f"voltage{i}", "le:S12/16>>0") for i in range(4)]
    phy_inputs = {c.get("id") for c in devs["ad9361-phy"].findall("channel") if c.get("type") == "input"}
    assert {"voltage0", "voltage1"} <= phy_inputs


def test_zprint_is_the_same_xml_compressed(client):
    n = client.cmd("PRINT")
    xml = client.exact(n + 1)[:-1]
    n = client.cmd("ZPRINT")
    z = client.exact(n + 1)[:-1]
    assert zstandard.ZstdDecompressor().decompress(z) == xml


def test_attribute_write_changes_the_radio(radio_client, radio):
    client, device = radio_client, radio
    assert client.read_attr("READ iio:device0 OUTPUT altvoltage0 frequency") == "866000000"
    assert client.write_attr("WRITE ad9361-phy OUTPUT RX_LO frequency", "915000000") == len("915000000") + 1
    assert device.rx_lo == 915_000_000
    assert client.read_attr("READ ad9361-phy OUTPUT altvoltage0 frequency") == "915000000"

    assert client.write_attr("WRITE ad9361-phy INPUT voltage0 sampling_frequency", "7680000") > 0
    assert device.sample_rate == 7_680_000
    assert client.read_attr("READ cf-ad9361-lpc INPUT voltage2 sampling_frequency") == "7680000"
    assert client.write_attr("WRITE ad9361-phy INPUT voltage1 rf_bandwidth", "5000000") > 0
    assert device.rx_rf_bandwidth == 5_000_000
    assert client.write_attr("WRITE ad9361-phy INPUT voltage1 gain_control_mode", "manual") > 0
    assert device.gain_control_mode_chan1 == "manual" and device.gain_control_mode_chan0 == "slow_attack"
    assert client.write_attr("WRITE ad9361-phy INPUT voltage1 hardwaregain", "33.000000 dB") > 0
    assert device.rx_hardwaregain_chan1 == 33.0
    assert client.read_attr("READ ad9361-phy INPUT voltage1 hardwaregain") == "33.000000 dB"


def test_out_of_range_and_unknown_are_refused_with_errno(radio_client, radio):
    client, device = radio_client, radio
    gain0 = device.rx_hardwaregain_chan0
    assert client.write_attr("WRITE ad9361-phy OUTPUT altvoltage0 frequency", "6000000001") == -EINVAL
    assert client.write_attr("WRITE ad9361-phy OUTPUT altvoltage0 frequency", "abc") == -EINVAL
    assert client.write_attr("WRITE ad9361-phy INPUT voltage0 sampling_frequency", "100000") == -EINVAL
    assert client.write_attr("WRITE ad9361-phy INPUT voltage0 rf_bandwidth", "60000000") == -EINVAL
    assert client.write_attr("WRITE ad9361-phy INPUT voltage0 gain_control_mode", "turbo") == -EINVAL
    # outside manual gain control a gain write is taken and ignored (the ad9361 driver's behaviour)
    assert client.write_attr("WRITE ad9361-phy INPUT voltage0 hardwaregain", "30") > 0
    assert device.rx_hardwaregain_chan0 == gain0
    assert client.write_attr("WRITE ad9361-phy INPUT voltage0 gain_control_mode", "manual") > 0
    lo, hi = rx_gain_range_db(device.rx_lo)
    assert client.read_attr("READ ad9361-phy INPUT voltage0 hardwaregain_available") == f"[{lo} 1 {hi}]"
    assert client.write_attr("WRITE ad9361-phy INPUT voltage0 hardwaregain", str(hi + 1)) == -EINVAL
    assert device.rx_lo == 866_000_000 and device.sample_rate == 3_840_000 and device.rx_hardwaregain_chan0 == gain0
    assert client.read_attr("READ ad9361-phy INPUT voltage0 nonexistent") == -ENOENT
    assert client.read_attr("READ ad9361-phy INPUT voltage7 frequency") == -ENXIO
    assert client.read_attr("READ nosuchdev INPUT voltage0 frequency") == -ENODEV
    assert client.read_attr("READ ad9361-phy OUTPUT altvoltage0 frequency_available") == "[70000000 1 6000000000]"


def test_device_refusal_maps_to_einval(radio_client, radio):
    # the device refuses (ValueError / OSError(EINVAL)) nonsense the context lets through to it
    assert radio_client.write_attr("WRITE ad9361-phy INPUT voltage0 sampling_frequency", "0") == -EINVAL
    assert radio.sample_rate == 3_840_000


def test_gain_range_follows_the_lo(radio_client):
    assert radio_client.write_attr("WRITE ad9361-phy OUTPUT altvoltage0 frequency", "2400000000") > 0
    assert radio_client.read_attr("READ ad9361-phy INPUT voltage1 hardwaregain_available") == "[-3 1 71]"
    assert radio_client.write_attr("WRITE ad9361-phy OUTPUT altvoltage0 frequency", "5800000000") > 0
    assert radio_client.read_attr("READ ad9361-phy INPUT voltage1 hardwaregain_available") == "[-10 1 62]"


def test_read_all_attributes_of_a_channel(client):
    n = client.cmd("READ ad9361-phy OUTPUT altvoltage0")
    data = client.exact(n + 1)[:-1]
    values, pos = [], 0
    while pos < len(data):
        (length,) = struct.unpack(">i", data[pos:pos + 4])
        pos += 4
        values.append(data[pos:pos + length - 1].decode())
        pos += length + (-length % 4)
    assert "866000000" in values and "[70000000 1 6000000000]" in values


def read_buffer(c: Raw, dev: str, nbytes: int, mask_words: int = 1) -> tuple[str, bytes, list[int]]:
    c.send(f"READBUF {dev} {nbytes}\r\n".encode())
    data, chunks, mask = b"", [], None
    while len(data) < nbytes:
        n = int(c.line())
        if n <= 0:
            assert n == 0
            break
        if mask is None:
            mask = c.line().decode()
            assert len(mask) == 8 * mask_words
        data += c.exact(n)
        chunks.append(n)
    return mask, data, chunks


def test_readbuf_framing_and_layout(client, device):
    assert client.cmd("OPEN cf-ad9361-lpc 256 0000000f") == 0
    mask, data, chunks = read_buffer(client, "cf-ad9361-lpc", 256 * 8)
    assert mask == "0000000f" and chunks == [2048]
    x = np.frombuffer(data, "<i2").reshape(256, 4)
    assert np.array_equal(x[:, 0] + 1j * x[:, 1], expected_channel(0, 0, 256))
    assert np.array_equal(x[:, 2] + 1j * x[:, 3], expected_channel(0, 1, 256))
    assert device.rx_buffer_size == 256 and device.rx_enabled_channels == [0, 1]
    # two kernel buffers in one READBUF: two chunks, one mask line, two captures
    mask, data, chunks = read_buffer(client, "cf-ad9361-lpc", 2 * 256 * 8)
    assert chunks == [2048, 2048] and device.captures == 3
    x = np.frombuffer(data, "<i2").reshape(512, 4)
    assert np.array_equal(x[256:, 0] + 1j * x[256:, 1], expected_channel(2, 0, 256))
    assert client.cmd("CLOSE cf-ad9361-lpc") == 0
    assert client.cmd("CLOSE cf-ad9361-lpc") == -ENXIO
    assert client.cmd("READBUF cf-ad9361-lpc 2048") == -EBADF


def test_readbuf_one_channel_and_partial_masks(client, device):
    assert client.cmd("OPEN cf-ad9361-lpc 100 0000000c") == 0  # RX2 only
    mask, data, _ = read_buffer(client, "cf-ad9361-lpc", 400)
    assert mask == "0000000c" and device.rx_enabled_channels == [1]
    x = np.frombuffer(data, "<i2").reshape(100, 2)
    assert np.array_equal(x[:, 0] + 1j * x[:, 1], expected_channel(0, 1, 100))
    assert client.cmd("CLOSE cf-ad9361-lpc") == 0
    assert client.cmd("OPEN cf-ad9361-lpc 100 00000005") == 0  # I of both channels
    _, data, _ = read_buffer(client, "cf-ad9361-lpc", 400)
    x = np.frombuffer(data, "<i2").reshape(100, 2)
    assert np.array_equal(x[:, 0], expected_channel(1, 0, 100).real)
    assert np.array_equal(x[:, 1], expected_channel(1, 1, 100).real)


def test_readbuf_smaller_than_a_kernel_buffer_and_leftover(client, device):
    assert client.cmd("OPEN cf-ad9361-lpc 64 0000000f") == 0
    # 100 bytes: one chunk of 100 cut out of a 512-byte kernel buffer, nothing after it
    client.send(b"READBUF cf-ad9361-lpc 100\r\n")
    assert int(client.line()) == 100
    assert client.line() == b"0000000f"
    client.exact(100)
    # 1028 bytes: two kernel buffers, then a 0 line for the 4 bytes left under a sample (iiod's rw_buffer)
    client.send(b"READBUF cf-ad9361-lpc 1028\r\n")
    assert int(client.line()) == 512
    assert client.line() == b"0000000f"
    client.exact(512)
    assert int(client.line()) == 512
    client.exact(512)
    assert int(client.line()) == 0
    assert device.captures == 3
    assert client.cmd("READBUF cf-ad9361-lpc 4") == 0  # less than one sample


def test_open_errors(client):
    assert client.cmd("OPEN nosuch 16 0000000f") == -ENODEV
    assert client.cmd("OPEN cf-ad9361-lpc 16 0f") == -EINVAL  # mask of the wrong width
    assert client.cmd("OPEN cf-ad9361-lpc 0 0000000f") == -EINVAL
    assert client.cmd("OPEN cf-ad9361-lpc 16 00000000") == -EINVAL
    assert client.cmd("OPEN cf-ad9361-lpc 16 0000000f CYCLIC") == -EINVAL
    assert client.cmd("OPEN cf-ad9361-lpc 100000000 0000000f") == -12  # ENOMEM: 800 MB of DMA buffer
    assert client.cmd("OPEN cf-ad9361-lpc 16 0000000f") == 0
    assert client.cmd("OPEN cf-ad9361-lpc 16 0000000f") == -EBUSY
    assert client.cmd("SET cf-ad9361-lpc BUFFERS_COUNT 8") == -EBUSY
    assert client.cmd("CLOSE cf-ad9361-lpc") == 0
    assert client.cmd("SET cf-ad9361-lpc BUFFERS_COUNT 8") == 0
    assert client.cmd("SET cf-ad9361-lpc BUFFERS_COUNT 0") == -EINVAL
    assert client.cmd("GETTRIG cf-ad9361-lpc") == -ENOENT
    assert client.cmd("TIMEOUT 5000") == 0


def test_writebuf_takes_the_samples(client):
    assert client.cmd("OPEN cf-ad9361-dds-core-lpc 64 0000000f CYCLIC") == 0
    client.send(b"WRITEBUF cf-ad9361-dds-core-lpc 512\r\n")
    assert int(client.line()) == 0
    client.send(bytes(512))
    assert int(client.line()) == 512
    assert client.cmd("CLOSE cf-ad9361-dds-core-lpc") == 0


def test_lockstep_one_capture_per_kernel_buffer(client, device):
    assert client.cmd("OPEN cf-ad9361-lpc 384 0000000f") == 0
    for _ in range(3):
        read_buffer(client, "cf-ad9361-lpc", 384 * 8)
    calls = device.timeline.calls
    assert len(calls) == 3 and device.captures == 3
    assert [d for _, d in calls] == [384 / 3_840_000] * 3
    # nothing moves between READBUFs
    time.sleep(0.2)
    assert device.captures == 3


def test_garbage_lines_get_einval_then_the_client_is_dropped(server, client):
    assert client.cmd("FOO BAR") == -EINVAL
    assert client.cmd("READ") == -EINVAL
    assert client.cmd("VERSION extra") == -EINVAL
    client.send(b"VERSION\r\n")
    assert client.line().startswith(b"0.24.")
    for _ in range(8):
        client.send(b"NONSENSE\r\n")
    assert client.closed()
    # the server carries on
    other = Raw(server.port)
    assert other.read_attr("READ ad9361-phy OUTPUT altvoltage0 frequency") == "866000000"
    other.close()


def test_binary_garbage_and_overlong_lines_are_dropped(server):
    a = Raw(server.port)
    a.send(b"\x00\xff\xfe\x10garbage\n")
    assert a.closed()
    b = Raw(server.port)
    b.send(b"A" * 5000)
    assert b.closed()
    assert server.stats["dropped_clients"] >= 2


def test_stall_mid_command_is_dropped_but_idle_is_not(server):
    idle = Raw(server.port)
    stall = Raw(server.port)
    stall.send(b"WRITE ad9361-phy OUTPUT altvoltage0 frequency 10\r\n12345")  # 5 of 10 bytes, then silence
    assert stall.closed(timeout=3)
    time.sleep(0.7)  # idle past the stall timeout: still served
    assert idle.read_attr("READ ad9361-phy OUTPUT altvoltage0 frequency") == "866000000"
    idle.close()


def test_disconnect_mid_buffer_leaves_the_others_running(server, device):
    a, b = Raw(server.port), Raw(server.port)
    assert a.cmd("OPEN cf-ad9361-lpc 262144 0000000f") == 0  # 2 MiB kernel buffers
    a.send(b"READBUF cf-ad9361-lpc 8388608\r\n")
    a.exact(1000)
    a.s.setsockopt(socket.SOL_SOCKET, socket.SO_LINGER, struct.pack("ii", 1, 0))
    a.close()  # reset in the middle of the transfer
    assert b.cmd("OPEN cf-ad9361-lpc 128 0000000f") == 0
    _, data, _ = read_buffer(b, "cf-ad9361-lpc", 128 * 8)
    assert len(data) == 1024
    assert b.read_attr("READ ad9361-phy OUTPUT altvoltage0 frequency") == "866000000"
    b.close()


def test_client_not_reading_its_buffer_is_dropped(server):
    a = Raw(server.port)
    a.s.setsockopt(socket.SOL_SOCKET, socket.SO_RCVBUF, 4096)
    assert a.cmd("OPEN cf-ad9361-lpc 1048576 0000000f") == 0
    a.send(b"READBUF cf-ad9361-lpc 67108864\r\n")  # then never reads
    deadline = time.time() + 10
    while server.stats["dropped_clients"] < 1 and time.time() < deadline:
        time.sleep(0.1)
    assert server.stats["dropped_clients"] >= 1
    b = Raw(server.port)
    assert b.cmd("TIMEOUT 1000") == 0
    b.close()
    a.close()


def test_connections_beyond_the_limit_close_the_longest_idle(server):
    server.max_clients = 2
    a, b = Raw(server.port), Raw(server.port)
    assert a.cmd("TIMEOUT 100") == 0
    time.sleep(0.05)
    assert b.cmd("TIMEOUT 100") == 0
    c = Raw(server.port)  # both are idle: the one idle longest (a) makes room
    assert c.cmd("TIMEOUT 100") == 0
    assert a.closed()
    assert b.cmd("TIMEOUT 100") == 0 and server.stats["evicted_clients"] == 1
    b.close()
    c.close()


def test_several_clients_at_once(server, device):
    errors: list[BaseException] = []

    def attr_worker(i):
        try:
            c = Raw(server.port)
            for _ in range(20):
                assert c.read_attr("READ ad9361-phy INPUT voltage0 sampling_frequency") == "3840000"
            c.close()
        except BaseException as exc:  # noqa: BLE001
            errors.append(exc)

    def stream_worker():
        try:
            c = Raw(server.port)
            assert c.cmd("OPEN cf-ad9361-lpc 512 0000000f") == 0
            for _ in range(10):
                _, data, _ = read_buffer(c, "cf-ad9361-lpc", 512 * 8)
                x = np.frombuffer(data, "<i2").reshape(512, 4)
                # each buffer is one whole capture: consecutive samples within it
                assert np.all(np.diff(x[:, 0].astype(int)) % 4096 == 1)
            c.close()
        except BaseException as exc:  # noqa: BLE001
            errors.append(exc)

    threads = [threading.Thread(target=attr_worker, args=(i,)) for i in range(4)]
    threads += [threading.Thread(target=stream_worker) for _ in range(2)]
    for t in threads:
        t.start()
    for t in threads:
        t.join(20)
    assert not errors, errors
    assert 10 <= device.captures <= 20  # concurrent readers share refills


def test_failing_device_reports_eio_and_server_survives(device):
    device.fail_after = 1
    with IiodServer(device, port=0) as srv:
        c = Raw(srv.port)
        assert c.cmd("OPEN cf-ad9361-lpc 32 0000000f") == 0
        read_buffer(c, "cf-ad9361-lpc", 256)
        assert c.cmd("READBUF cf-ad9361-lpc 256") == -5
        assert c.read_attr("READ ad9361-phy OUTPUT altvoltage0 frequency") == "866000000"
        c.close()


def test_a_transient_device_error_costs_one_buffer(device):
    device.fail_at = {1}
    with IiodServer(device, port=0) as srv:
        c = Raw(srv.port)
        assert c.cmd("OPEN cf-ad9361-lpc 32 0000000f") == 0
        read_buffer(c, "cf-ad9361-lpc", 256)
        assert c.cmd("READBUF cf-ad9361-lpc 256") == -5
        _, data, _ = read_buffer(c, "cf-ad9361-lpc", 256)
        x = np.frombuffer(data, "<i2").reshape(32, 4)
        assert np.array_equal(x[:, 0] + 1j * x[:, 1], expected_channel(1, 0, 32))
        c.close()


def test_the_world_ending_ends_the_stream_not_the_server():
    dev = ScriptedPluto(world_ends_after=2)
    with IiodServer(dev, port=0) as srv:
        c = Raw(srv.port)
        assert c.cmd("OPEN cf-ad9361-lpc 32 0000000f") == 0
        read_buffer(c, "cf-ad9361-lpc", 512)
        assert c.cmd("READBUF cf-ad9361-lpc 256") == -108  # ESHUTDOWN
        assert c.cmd("READBUF cf-ad9361-lpc 256") == -108
        assert dev.attempts == 3  # no capture attempted once the world is over
        assert c.cmd("CLOSE cf-ad9361-lpc") == 0
        assert c.cmd("OPEN cf-ad9361-lpc 32 0000000f") == 0
        assert c.cmd("READBUF cf-ad9361-lpc 256") == -108
        assert c.read_attr("READ ad9361-phy OUTPUT altvoltage0 frequency") == "866000000"
        c.close()


def test_realtime_ring_drops_when_the_client_is_slow():
    dev = ScriptedPluto()
    dev.sample_rate = 2_500_000
    with IiodServer(dev, port=0, realtime=True) as srv:
        c = Raw(srv.port)
        assert c.cmd("SET cf-ad9361-lpc BUFFERS_COUNT 2") == 0
        assert c.cmd("OPEN cf-ad9361-lpc 25000 00000003") == 0  # 10 ms buffers
        _, first, _ = read_buffer(c, "cf-ad9361-lpc", 100_000)
        time.sleep(0.3)  # ~30 buffer periods without reading: the ring (2) overflows
        ks = []
        for _ in range(3):
            _, data, _ = read_buffer(c, "cf-ad9361-lpc", 100_000)
            i0 = int(np.frombuffer(data[:2], "<i2")[0])
            ks.append(((i0 + 2048) % 4096) // 7)
        stats = srv.stream_stats()
        c.close()
    assert stats.dropped >= 10
    # the two buffers kept in the ring are consecutive, then a gap (the dropped ones)
    assert ks[1] == ks[0] + 1 and ks[2] > ks[1] + 5


class PacedTimeline(StepTimeline):
    """Like the harness's RealtimeTimeline: next_capture waits (wall clock) for the capture's end."""

    def __init__(self):
        super().__init__()
        self.wall0 = time.monotonic()

    def sim_now(self) -> float:
        return time.monotonic() - self.wall0

    def next_capture(self, duration_s: float) -> float:
        t = max(self.t, self.sim_now())
        self.t = t
        start = super().next_capture(duration_s)
        while self.sim_now() < start + duration_s:
            time.sleep(0.002)
        return start


def test_realtime_with_a_self_paced_timeline_is_not_paced_twice():
    dev = ScriptedPluto(PacedTimeline())
    with IiodServer(dev, port=0, realtime=True) as srv:
        assert not srv.pace
        c = Raw(srv.port)
        assert c.cmd("OPEN cf-ad9361-lpc 76800 00000003") == 0  # 20 ms buffers
        t0 = time.monotonic()
        for _ in range(6):
            read_buffer(c, "cf-ad9361-lpc", 76800 * 4)
        elapsed = time.monotonic() - t0
        c.close()
    starts = [t for t, _ in dev.timeline.calls]
    # one capture right after the other (the timeline loses what falls between), not one per two periods
    assert np.all(np.diff(starts[:6]) < 0.035)
    assert elapsed < 0.25  # ~6 periods (0.12 s), not 12


def test_realtime_refill_times_out_after_the_clients_timeout():
    dev = ScriptedPluto()
    dev.sample_rate = 2_500_000
    with IiodServer(dev, port=0, realtime=True) as srv:
        srv.min_refill_timeout_s = 0.0
        c = Raw(srv.port)
        assert c.cmd("TIMEOUT 100") == 0
        assert c.cmd("OPEN cf-ad9361-lpc 2500000 00000003") == 0  # one-second kernel buffers
        t0 = time.monotonic()
        assert c.cmd("READBUF cf-ad9361-lpc 10000000") == -110  # ETIMEDOUT
        assert 0.08 < time.monotonic() - t0 < 0.6
        c.close()


def test_pack_samples_matches_a_plain_loop():
    rng = np.random.default_rng(1)
    b = [rng.integers(-2100, 2100, 50) + 1j * rng.integers(-2100, 2100, 50) for _ in range(2)]
    for comps in ([0, 1, 2, 3], [0, 2], [1], [1, 2, 3]):
        got = pack_samples(b, comps)
        want = np.array([[np.clip((b[c // 2][n].real, b[c // 2][n].imag)[c % 2], -2048, 2047) for c in comps]
                         for n in range(50)])
        assert np.array_equal(got, want) and got.dtype == np.dtype("<i2")


def test_context_channel_numbers_follow_libiio_order():
    ctx = pluto_context(ScriptedPluto())
    adc = ctx.find_device("cf-ad9361-lpc")
    assert [c.id for c in adc.channels] == ["voltage0", "voltage1", "voltage2", "voltage3"]
    assert adc.mask_words == 1
    dds = ctx.find_device("cf-ad9361-dds-core-lpc")
    assert [c.scan_index for c in dds.channels[:4]] == [0, 1, 2, 3]


def test_only_loopback_counts_as_not_exposed():
    assert is_loopback("127.0.0.1") and is_loopback("localhost") and is_loopback("::1")
    assert not is_loopback("0.0.0.0") and not is_loopback("192.168.2.10")

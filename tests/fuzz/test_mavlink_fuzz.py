"""Issue #16 part 7: a bounded MAVLink fuzz of ``hil sitl`` as a subprocess, over its TCP and UDP links.

Two ``hil sitl`` processes: one unsigned, one with a signing key. Before the fuzz a clean pymavlink client records
state on the vehicle (a parameter, a mission); then fuzzers send random bytes, valid frames with a bad CRC, truncated
frames, every message the vehicle handles (``sitl.mavlink_endpoint``'s ``_on_*`` handlers) with hostile field
values (NaN, ±inf, huge floats, integer extremes, non-UTF-8 strings) and, to the signed vehicle, frames signed with
a wrong key, with a corrupted signature or replayed. Every fuzz stream ends with a clean sentinel request whose
answer proves the server read it all (the links are rate-limited: ``GCS_READ_RATE``). Afterwards each server still
serves a clean client (HEARTBEAT, PARAM_VALUE), the recorded parameter and mission are unchanged, nothing sent with a
bad signature took effect, and the process ends cleanly (exit 0, no traceback). The figures go to stdout as one
JSON line ``fuzz-mavlink: {...}``.
"""

from __future__ import annotations

import json
import math
import os
import signal
import socket
import subprocess
import sys
import time
from pathlib import Path

import numpy as np
import pytest

os.environ.setdefault("MAVLINK20", "1")
from pymavlink import mavutil  # noqa: E402
from pymavlink.dialects.v20 import ardupilotmega as M  # noqa: E402

from sitl.mavlink_endpoint import MavlinkEndpoint  # noqa: E402

ROOT = Path(__file__).resolve().parents[2]
ENV = dict(os.environ, JSBSIM_DEBUG="0", PYTHONUNBUFFERED="1", MAVLINK20="1")
HOME = "45.4642,9.19,120"

# counts and seeds: the whole fuzz is bounded by these (and by the servers' read rate, 4 KiB/s per peer)
SEED = 16_007
N_RANDOM_BLOBS = 40  # random byte strings (1..200 bytes, 5 % MAVLink start markers), per link
N_BAD_CRC = 120  # valid frames with one CRC byte flipped, per link
N_TRUNCATED = 120  # valid frames cut short (followed by the next frame), per link
N_HOSTILE_PER_ID = 10  # frames with hostile field values per handled message id, per link
N_BAD_SIGNED = 90  # signed frames: wrong key, corrupted signature, replayed (a third each)
N_DROPS = 12  # TCP clients that connect, send half a frame and vanish
RECORDED = ("WPNAV_SPEED", 740.0)  # set by the clean client before the fuzz; must read back unchanged
KEY = bytes(range(32))
WRONG_KEY = bytes(range(1, 33))
HOSTILE_FLOATS = [math.nan, math.inf, -math.inf, 1e30, -1e30, 3.4e38, -3.4e38, 1e-40]
FUZZ_S = 60.0  # wall-time bound of each fuzz (s)
# handled messages whose hostile forms are legitimate state changes (a clear, a new key): addressed elsewhere
ELSEWHERE = {"MISSION_CLEAR_ALL", "SETUP_SIGNING"}


def handled_messages() -> list[type]:
    """The pymavlink classes of every message the vehicle's endpoint has a handler for."""
    by_name = {c.msgname: c for c in M.mavlink_map.values()}
    names = sorted(n[4:].upper() for n in dir(MavlinkEndpoint) if n.startswith("_on_"))
    return [by_name[n] for n in names if n in by_name]


_INT_RANGES = {"int8_t": (-128, 127), "uint8_t": (0, 255), "int16_t": (-(1 << 15), (1 << 15) - 1),
               "uint16_t": (0, (1 << 16) - 1), "int32_t": (-(1 << 31), (1 << 31) - 1), "uint32_t": (0, (1 << 32) - 1),
               "int64_t": (-(1 << 63), (1 << 63) - 1), "uint64_t": (0, (1 << 64) - 1)}


def hostile(cls: type, rng: np.random.Generator):
    """One instance of ``cls`` with hostile field values (targets the vehicle, or another system for the messages
    in :data:`ELSEWHERE`)."""
    values = []
    lengths = dict(zip(cls.ordered_fieldnames, cls.array_lengths))  # array_lengths is in wire order
    for name, ftype in zip(cls.fieldnames, cls.fieldtypes):
        n = lengths[name]

        def one(ftype=ftype):
            if ftype in ("float", "double"):
                return HOSTILE_FLOATS[int(rng.integers(len(HOSTILE_FLOATS)))]
            lo, hi = _INT_RANGES[ftype]
            pick = int(rng.integers(5))
            return (lo, hi, hi - 1, lo + 1)[pick] if pick < 4 else lo + int(rng.integers(1 << 62)) % (hi - lo + 1)
        if name == "target_system":
            values.append(77 if cls.msgname in ELSEWHERE else int(rng.choice([1, 0])))
        elif name == "target_component":
            values.append(int(rng.choice([1, 0, 191])))
        elif ftype == "char":
            if cls.msgname == "PARAM_SET" and rng.random() < 0.5:
                values.append(RECORDED[0].encode())  # the recorded parameter, with a non-finite value below
            else:
                values.append(bytes(rng.integers(1, 256, max(n, 1), dtype=np.uint8)))
        elif n:
            values.append([one() for _ in range(n)])
        elif cls.msgname == "MISSION_COUNT" and name == "count":
            values.append(int(rng.choice([1, 2, 700, 701, 65535])))  # 0 is a clear, a legitimate change
        else:
            values.append(one())
    msg = cls(*values)
    if cls.msgname == "PARAM_SET" and msg.param_id == RECORDED[0].encode():
        msg.param_value = [math.nan, math.inf, -math.inf][int(rng.integers(3))]
    return msg


def _free_udp_port() -> int:
    s = socket.socket(socket.AF_INET, socket.SOCK_DGRAM)
    s.bind(("127.0.0.1", 0))
    port = s.getsockname()[1]
    s.close()
    return port


def start_sitl(*extra: str) -> tuple[subprocess.Popen, int, int]:
    """``hil sitl`` on a free TCP and UDP port of 127.0.0.1: (process, TCP port, UDP port)."""
    udp = _free_udp_port()
    proc = subprocess.Popen([sys.executable, "-m", "tools.cli", "sitl", "--home", HOME, "--port", "0", "--udp",
                             str(udp), *extra], cwd=ROOT, env=ENV, stdout=subprocess.PIPE, stderr=subprocess.PIPE,
                            text=True)
    lines = [proc.stdout.readline() for _ in range(3)]
    assert lines[0].startswith("hil sitl: F450"), (lines, proc.poll())
    tcp = next(int(ln.split("TCP  127.0.0.1:")[1].split()[0]) for ln in lines if "TCP  127.0.0.1:" in ln)
    return proc, tcp, udp


def clean_client(tcp: int, key: bytes | None = None):
    c = mavutil.mavlink_connection(f"tcp:127.0.0.1:{tcp}", source_system=255, source_component=190,
                                   dialect="ardupilotmega", autoreconnect=False)
    if key is not None:
        c.setup_signing(key, sign_outgoing=True, allow_unsigned_callback=lambda mav, mid: mid in (109, 166))
    return c


def heartbeat(c, timeout: float = 10.0):
    """The vehicle's HEARTBEAT, ours sent every second meanwhile (a signed link signs only after a signed
    message from us, as ArduPilot's GCS_Signing)."""
    end = time.monotonic() + timeout
    while time.monotonic() < end:
        c.mav.heartbeat_send(M.MAV_TYPE_GCS, M.MAV_AUTOPILOT_INVALID, 0, 0, 0)
        m = c.recv_match(type="HEARTBEAT", blocking=True, timeout=1.0, condition="HEARTBEAT.get_srcSystem()==1")
        if m is not None:
            return m
    return None


def read_param(c, name: str, timeout: float = 20.0) -> float | None:
    """PARAM_REQUEST_READ, repeated every 2 s, until its PARAM_VALUE comes (the links are rate-limited)."""
    end = time.monotonic() + timeout
    while time.monotonic() < end:
        c.mav.param_request_read_send(1, 1, name.encode(), -1)
        m = c.recv_match(type="PARAM_VALUE", blocking=True, timeout=2.0)
        while m is not None and m.param_id != name:
            m = c.recv_match(type="PARAM_VALUE", blocking=True, timeout=2.0)
        if m is not None:
            return m.param_value
    return None


def upload(c, items: list[tuple], timeout: float = 20.0) -> int:
    """Upload a mission (MISSION_ITEM_INT field tuples: frame, command, x, y, z); the MISSION_ACK type."""
    c.mav.mission_count_send(1, 1, len(items), M.MAV_MISSION_TYPE_MISSION)
    end = time.monotonic() + timeout
    while time.monotonic() < end:
        m = c.recv_match(type=["MISSION_REQUEST_INT", "MISSION_REQUEST", "MISSION_ACK"], blocking=True, timeout=2.0)
        if m is None:
            continue
        if m.get_type() == "MISSION_ACK":
            return m.type
        frame, cmd, x, y, z = items[m.seq]
        c.mav.mission_item_int_send(1, 1, m.seq, frame, cmd, 0, 1, 0, 0, 0, 0, x, y, z)
    raise AssertionError("mission upload: no MISSION_ACK")


def download(c, timeout: float = 20.0) -> list[tuple]:
    c.mav.mission_request_list_send(1, 1)
    n = c.recv_match(type="MISSION_COUNT", blocking=True, timeout=timeout)
    assert n is not None, "no MISSION_COUNT"
    out = []
    for seq in range(n.count):
        c.mav.mission_request_int_send(1, 1, seq)
        m = c.recv_match(type="MISSION_ITEM_INT", blocking=True, timeout=timeout,
                         condition=f"MISSION_ITEM_INT.seq=={seq}")
        assert m is not None, f"no mission item {seq}"
        out.append((m.frame, m.command, m.x, m.y, m.z))
    return out


class RawLink:
    """A fuzzer's socket (TCP or UDP) with a MAVLink parser for what comes back."""

    def __init__(self, kind: str, port: int):
        self.kind, self.addr = kind, ("127.0.0.1", port)
        if kind == "tcp":
            self.sock = socket.create_connection(self.addr, timeout=5)
        else:
            self.sock = socket.socket(socket.AF_INET, socket.SOCK_DGRAM)
        self.sock.settimeout(0.2)
        self.parser = M.MAVLink(None, srcSystem=250, srcComponent=190)
        self.parser.robust_parsing = True
        self.sent_bytes = 0

    def send(self, data: bytes) -> None:
        if self.kind == "tcp":
            self.sock.sendall(data)
        else:
            self.sock.sendto(data[:1400], self.addr)
        self.sent_bytes += len(data)

    def sentinel(self, pack, name: str, timeout: float = FUZZ_S) -> bool:
        """Pad (the parser resynchronises on zeros), then a clean PARAM_REQUEST_READ until its PARAM_VALUE comes
        back: the server has read everything sent before it."""
        end = time.monotonic() + timeout
        self.send(bytes(300))
        while time.monotonic() < end:
            self.send(pack(M.MAVLink_param_request_read_message(1, 1, name.encode(), -1)))
            t_ask = time.monotonic()
            while time.monotonic() - t_ask < 3.0:
                try:
                    data = self.sock.recv(65536)
                except TimeoutError:
                    continue
                for m in self.parser.parse_buffer(data) or []:
                    if m.get_type() == "PARAM_VALUE" and m.param_id == name:
                        return True
        return False

    def close(self) -> None:
        self.sock.close()


def _paced(link: RawLink, frames: list[bytes], t0: float, rate: float) -> None:
    """Send ``frames`` no faster than ``rate`` bytes per wall second (what the server reads from one peer)."""
    for f in frames:
        link.send(f)
        ahead = link.sent_bytes / rate - (time.monotonic() - t0)
        if ahead > 0:
            time.sleep(ahead)


def fuzz_frames(rng: np.random.Generator, mav: M.MAVLink) -> tuple[list[bytes], dict]:
    """The unsigned fuzz of one link, shuffled: random blobs, bad CRC, truncated, hostile values."""
    frames, counts = [], {"random": 0, "bad_crc": 0, "truncated": 0, "hostile": 0}
    good = [M.MAVLink_command_long_message(1, 1, 400, 0, 1, 0, 0, 0, 0, 0, 0),
            M.MAVLink_param_set_message(1, 1, b"ANGLE_MAX", 2000.0, M.MAV_PARAM_TYPE_REAL32),
            M.MAVLink_param_set_message(1, 1, RECORDED[0].encode(), 100.0, M.MAV_PARAM_TYPE_REAL32),
            M.MAVLink_mission_clear_all_message(1, 1, 0),
            M.MAVLink_set_mode_message(1, M.MAV_MODE_FLAG_CUSTOM_MODE_ENABLED, 4)]
    for _ in range(N_RANDOM_BLOBS):
        blob = rng.integers(0, 256, int(rng.integers(1, 200)), dtype=np.uint8)
        blob[rng.random(blob.size) < 0.05] = 0xFD
        frames.append(blob.tobytes())
        counts["random"] += 1
    for _ in range(N_BAD_CRC):  # state-changing frames: a bad CRC must not let any of them through
        f = bytearray(good[int(rng.integers(len(good)))].pack(mav))
        f[-1 - int(rng.integers(2))] ^= 1 << int(rng.integers(8))
        frames.append(bytes(f))
        counts["bad_crc"] += 1
    for _ in range(N_TRUNCATED):
        f = good[int(rng.integers(len(good)))].pack(mav)
        frames.append(f[: int(rng.integers(1, len(f) - 1))])
        counts["truncated"] += 1
    for cls in handled_messages():
        for _ in range(N_HOSTILE_PER_ID):
            frames.append(hostile(cls, rng).pack(mav))
            counts["hostile"] += 1
    order = rng.permutation(len(frames))
    return [frames[i] for i in order], counts


def _finish(proc: subprocess.Popen) -> tuple[int, str]:
    proc.send_signal(signal.SIGINT)
    try:
        _, err = proc.communicate(timeout=30)
    except subprocess.TimeoutExpired:
        proc.kill()
        _, err = proc.communicate()
    return proc.returncode, err


@pytest.fixture
def sitl_pair(tmp_path):
    keyfile = tmp_path / "key"
    keyfile.write_text(KEY.hex())
    procs = [start_sitl(), start_sitl("--signing-key", str(keyfile))]
    yield procs
    for p, _, _ in procs:
        if p.poll() is None:
            p.kill()
            p.wait()


@pytest.mark.slow
def test_mavlink_fuzz_against_hil_sitl(sitl_pair):
    (plain, p_tcp, p_udp), (signed, s_tcp, s_udp) = sitl_pair
    rng = np.random.default_rng(SEED)
    t_start = time.monotonic()
    home_x, home_y = 454642000, 91900000
    mission = [(0, 16, home_x, home_y, 120.0), (3, 22, 0, 0, 20.0), (3, 16, home_x + 900, home_y, 20.0),
               (3, 16, home_x + 900, home_y + 1300, 25.0)]
    # the clean clients record state before the fuzz
    c = clean_client(p_tcp)
    assert heartbeat(c) is not None
    c.mav.param_set_send(1, 1, RECORDED[0].encode(), RECORDED[1], M.MAV_PARAM_TYPE_REAL32)
    assert read_param(c, RECORDED[0]) == pytest.approx(RECORDED[1])
    assert upload(c, mission) == M.MAV_MISSION_ACCEPTED
    recorded_mission = download(c)
    assert len(recorded_mission) == len(mission)
    cs = clean_client(s_tcp, KEY)
    assert heartbeat(cs) is not None
    angle_max = read_param(cs, "ANGLE_MAX")
    assert angle_max is not None

    mav = M.MAVLink(None, srcSystem=250, srcComponent=190)  # the fuzzers' packer (MAVLink 2, unsigned)
    figures = {"frames": 0, "bytes": 0, "kinds": {}, "disconnects": 0, "bad_signed": 0}
    links = [RawLink("tcp", p_tcp), RawLink("udp", p_udp)]
    t0 = time.monotonic()
    for link in links:  # interleaved: each link paced at ~3/4 of a peer's read rate, both under the total
        frames, counts = fuzz_frames(rng, mav)
        link.frames = frames
        figures["frames"] += len(frames)
        for k, v in counts.items():
            figures["kinds"][k] = figures["kinds"].get(k, 0) + v
    n = max(len(link.frames) for link in links)
    for i in range(0, n, 20):
        for link in links:
            _paced(link, link.frames[i:i + 20], t0, 3 << 10)
        if figures["disconnects"] < N_DROPS:  # a client that drops mid-frame
            s = socket.create_connection(("127.0.0.1", p_tcp))
            s.sendall(mav.param_request_list_encode(1, 1).pack(mav)[:7])
            s.close()
            figures["disconnects"] += 1
        assert plain.poll() is None, "hil sitl died during the fuzz"
    pack = lambda m: m.pack(mav)  # noqa: E731
    for link in links:
        assert link.sentinel(pack, "ANGLE_MAX"), f"the {link.kind} fuzz stream was never read through"
        figures["bytes"] += link.sent_bytes
        link.close()

    # the signed vehicle: wrong key, corrupted signatures, replays of a signed frame: none of it acts
    bad = RawLink("tcp", s_tcp)
    wrong = M.MAVLink(None, srcSystem=251, srcComponent=190)
    wrong.signing.secret_key, wrong.signing.sign_outgoing, wrong.signing.link_id = WRONG_KEY, True, 1
    wrong.signing.timestamp = int((time.time() - 1_420_070_400) * 100_000)
    right = M.MAVLink(None, srcSystem=251, srcComponent=190)
    right.signing.secret_key, right.signing.sign_outgoing, right.signing.link_id = KEY, True, 2
    right.signing.timestamp = int((time.time() - 1_420_070_400) * 100_000)
    acts = [lambda: M.MAVLink_param_set_message(1, 1, b"ANGLE_MAX", 2000.0, M.MAV_PARAM_TYPE_REAL32),
            lambda: M.MAVLink_command_long_message(1, 1, 400, 0, 1, 0, 0, 0, 0, 0, 0),
            lambda: M.MAVLink_setup_signing_message(1, 1, list(bytes(32)), 0)]
    replayed = None
    frames = []
    for i in range(N_BAD_SIGNED):
        act = acts[(i // 3) % len(acts)]()  # every act in every kind
        kind = i % 3
        if kind == 0:
            frames.append(act.pack(wrong))
        elif kind == 1:
            f = bytearray(act.pack(right))
            f[-1 - int(rng.integers(6))] ^= 1 << int(rng.integers(8))  # the 6-byte signature itself
            frames.append(bytes(f))
        else:
            if replayed is None:  # one old, correctly signed, harmless frame, then replayed again and again
                replayed = M.MAVLink_param_request_read_message(1, 1, b"ANGLE_MAX", -1).pack(right)
            frames.append(replayed)
    _paced(bad, frames, time.monotonic(), 3 << 10)
    figures["bad_signed"] = len(frames)
    figures["frames"] += len(frames)
    signer = M.MAVLink(None, srcSystem=251, srcComponent=190)
    signer.signing.secret_key, signer.signing.sign_outgoing, signer.signing.link_id = KEY, True, 3
    signer.signing.timestamp = int((time.time() - 1_420_070_400) * 100_000) + 10_000
    assert bad.sentinel(lambda m: m.pack(signer), "ANGLE_MAX"), "the signed fuzz stream was never read through"
    figures["bytes"] += bad.sent_bytes
    bad.close()

    # both servers still serve a clean client, and nothing recorded is lost
    assert heartbeat(c) is not None
    assert read_param(c, RECORDED[0]) == pytest.approx(RECORDED[1]), "the recorded parameter changed"
    assert download(c) == recorded_mission, "the recorded mission changed"
    assert read_param(c, "ANGLE_MAX") == 3000.0  # the bad-CRC PARAM_SETs did nothing
    fresh = clean_client(p_tcp)
    assert heartbeat(fresh) is not None and read_param(fresh, "SYSID_THISMAV") == 1.0
    fresh.close()
    assert heartbeat(cs) is not None
    assert read_param(cs, "ANGLE_MAX") == angle_max, "a badly signed PARAM_SET took effect"
    cs.mav.param_set_send(1, 1, b"ANGLE_MAX", 2500.0, M.MAV_PARAM_TYPE_REAL32)  # a signed one does
    assert read_param(cs, "ANGLE_MAX") == 2500.0
    c.close()
    cs.close()
    crashes = 0
    for proc in (plain, signed):
        rc, err = _finish(proc)
        crashes += rc != 0 or "Traceback" in err
        assert rc == 0 and "Traceback" not in err, err[-3000:]
    figures.update(crashes=crashes, wall_s=round(time.monotonic() - t_start, 1), seed=SEED,
                   handled_ids=len(handled_messages()))
    print("fuzz-mavlink: " + json.dumps(figures, sort_keys=True))

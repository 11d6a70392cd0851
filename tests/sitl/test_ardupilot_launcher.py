"""The arducopter launcher without arducopter: a stand-in binary plays SIM_JSON's client side.

The stand-in behaves as arducopter does on the network: it listens for MAVLink on every interface (TCP 5760,
5762, 5763 + 10·instance), sends 16-channel servo packets to 127.0.0.1:9002+10·instance, blocks for each reply
and re-sends after a second without one. It tells whoever connects over TCP what it saw (its network
interfaces, working directory, arguments, replies). That checks the plumbing the real binary relies on:
scratch directory, arguments, the loopback-only namespace, the MAVLink relay into it, the UDP socket handed out
of it, and lockstep. Flights with the real binary are in ``test_ardupilot_flight.py``.
"""

from __future__ import annotations

import json
import os
import socket
import stat
import sys
import time
from pathlib import Path

import numpy as np
import pytest

from sitl.ardupilot import DEFAULTS_FILE
from sitl.ardupilot.launcher import (
    ArduCopterNotFound,
    ArduCopterOptions,
    ArduPilotSitl,
    find_arducopter,
    free_instance,
)
from sitl.ardupilot.netns import netns_available
from sitl.json_bridge import FlightModelPhysics, mavlink_tcp_port

HOME = (52.2297, 21.0122, 110.0, 90.0)

STAND_IN = r'''
import json, os, socket, struct, sys, threading, time
args = sys.argv[1:]
instance = int(args[args.index("--instance") + 1])
assert args[args.index("--model") + 1] == "JSON:127.0.0.1"
state = {"replies": 0, "last_timestamp": None, "resends": 0}

def report(conn):
    info = dict(state, interfaces=sorted(n for _, n in socket.if_nameindex()), cwd=os.getcwd(), argv=args,
                pid=os.getpid())
    conn.sendall((json.dumps(info) + "\n").encode())
    while conn.recv(1024):
        conn.sendall((json.dumps(dict(state)) + "\n").encode())

def serve(port):
    srv = socket.socket(socket.AF_INET, socket.SOCK_STREAM)
    srv.setsockopt(socket.SOL_SOCKET, socket.SO_REUSEADDR, 1)
    srv.bind(("0.0.0.0", port))  # arducopter binds every interface
    srv.listen(4)
    while True:
        conn, _ = srv.accept()
        threading.Thread(target=report, args=(conn,), daemon=True).start()

for k in (0, 2, 3):
    threading.Thread(target=serve, args=(5760 + 10 * instance + k,), daemon=True).start()
open("eeprom.bin", "wb").write(b"\0" * 16)
udp = socket.socket(socket.AF_INET, socket.SOCK_DGRAM)
udp.settimeout(1.0)
frame, buf = 0, b""
while True:
    pwm = [1000] * 16
    udp.sendto(struct.pack("<HHI16H", 18458, 1200, frame, *pwm), ("127.0.0.1", 9002 + 10 * instance))
    while True:
        try:
            data = udp.recv(65536)
            break
        except TimeoutError:
            state["resends"] += 1
            udp.sendto(struct.pack("<HHI16H", 18458, 1200, frame, *pwm), ("127.0.0.1", 9002 + 10 * instance))
    buf += data
    lines = buf.split(b"\n")
    buf = lines[-1]
    line = [x for x in lines[:-1] if x][-1]
    state["last_timestamp"] = json.loads(line)["timestamp"]
    state["replies"] += 1
    frame += 1
'''


def _free_instance() -> int:
    """A free instance well above the ones a developer's own arducopter would take."""
    try:
        return free_instance(first=31)
    except OSError as exc:
        pytest.skip(str(exc))


def _outer_address() -> str | None:
    """A non-loopback IPv4 address of this machine, if it has one."""
    with socket.socket(socket.AF_INET, socket.SOCK_DGRAM) as s:
        try:
            s.connect(("192.0.2.1", 9))  # TEST-NET-1; nothing is sent
            addr = s.getsockname()[0]
        except OSError:
            return None
    return None if addr.startswith("127.") else addr


@pytest.fixture
def stand_in(tmp_path) -> Path:
    path = tmp_path / "arducopter"
    path.write_text(f"#!{sys.executable}\n{STAND_IN}")
    path.chmod(path.stat().st_mode | stat.S_IXUSR)
    return path


def _report(url: str, replies: int | None = None) -> dict:
    """The stand-in's report; with ``replies``, asked again until it has read that many replies (it counts a
    reply only after parsing it, a moment after the bridge has counted the step)."""
    host, port = url.removeprefix("tcp:").rsplit(":", 1)
    with socket.create_connection((host, int(port)), timeout=10) as s:
        s.settimeout(10)

        def line() -> dict:
            data = b""
            while not data.endswith(b"\n"):
                chunk = s.recv(65536)
                assert chunk, "relay closed the connection"
                data += chunk
            return json.loads(data.splitlines()[-1])

        info = line()
        deadline = time.monotonic() + 5.0
        while replies is not None and info["replies"] < replies and time.monotonic() < deadline:
            time.sleep(0.01)
            s.sendall(b"?")
            info.update(line())
    return info


def _fly(stand_in: Path, tmp_path: Path, isolation: str, on_mavlink=None):
    instance = _free_instance()
    options = ArduCopterOptions(binary=stand_in, home=HOME, instance=instance, speedup=50, isolation=isolation,
                                workdir=tmp_path / "scratch")
    physics = FlightModelPhysics.create(HOME[:3], np.random.default_rng(5))
    return ArduPilotSitl(options, physics, on_mavlink=on_mavlink), instance


needs_netns = pytest.mark.skipif(not netns_available()[0], reason=f"no network namespace: {netns_available()[1]}")


@pytest.mark.slow
@needs_netns
def test_arducopter_runs_in_a_loopback_only_namespace_in_lockstep(stand_in, tmp_path):
    tapped = []
    sitl, instance = _fly(stand_in, tmp_path, "netns", on_mavlink=lambda t, d, b: tapped.append((t, d, b)))
    with sitl:
        assert sitl.isolation.startswith("network namespace")
        assert sitl.mavlink_url == f"tcp:127.0.0.1:{5760 + 10 * instance}"
        t = sitl.advance_to(0.5)
        assert t == pytest.approx(0.5, abs=1 / 1200 + 1e-12)
        steps = sitl.bridge.stats.steps
        assert steps == round(t * 1200)
        time.sleep(0.3)
        assert sitl.bridge.stats.steps == steps  # lockstep: nothing moves until the harness serves again

        info = _report(sitl.mavlink_url, replies=steps)
        assert info["interfaces"] == ["lo"]  # arducopter sees nothing but loopback
        assert Path(info["cwd"]) == tmp_path / "scratch"
        assert (tmp_path / "scratch" / "eeprom.bin").exists()
        argv = info["argv"]
        assert argv[argv.index("--defaults") + 1] == str(DEFAULTS_FILE.resolve())
        assert "-S" in argv and argv[argv.index("--home") + 1] == "52.22970000,21.01220000,110.000,90.0"
        assert info["last_timestamp"] == pytest.approx(t, abs=1e-12)  # its clock is the physics' clock
        for url in sitl.mavlink_urls[1:]:
            assert _report(url)["interfaces"] == ["lo"]
        host, port = sitl.mavlink_url.removeprefix("tcp:").rsplit(":", 1)
        with socket.create_connection((host, int(port)), timeout=10) as s:
            s.settimeout(10)
            s.recv(65536)
            s.sendall(b"\xfd ping")
            s.recv(65536)
        time.sleep(0.2)
        # the world log's tap saw both directions, stamped with the physics time
        assert any(d == "in" and b == b"\xfd ping" for _, d, b in tapped)
        assert any(d == "out" and b'"interfaces"' in b for _, d, b in tapped)
        assert all(ts == pytest.approx(t, abs=1e-9) for ts, _, _ in tapped)

        outer = _outer_address()
        if outer is not None:  # its 0.0.0.0 listener is not on this machine's network
            with pytest.raises(OSError):
                socket.create_connection((outer, mavlink_tcp_port(instance)), timeout=2).close()

        sitl.advance_to(1.0)
        assert sitl.bridge.stats.steps == 1200 and sitl.bridge.stats.garbage == 0
        pid = info["pid"]
    with pytest.raises(ProcessLookupError):  # stopped with the vehicle
        for _ in range(50):
            os.kill(pid, 0)
            time.sleep(0.1)


@pytest.mark.slow
def test_without_isolation_the_same_plumbing_works_and_says_so(stand_in, tmp_path):
    sitl, instance = _fly(stand_in, tmp_path, "none")
    with sitl:
        assert sitl.isolation.startswith("none")
        sitl.advance_to(0.25)
        info = _report(sitl.mavlink_url, replies=300)
        assert info["replies"] == sitl.bridge.stats.steps == 300
        assert Path(info["cwd"]) == tmp_path / "scratch"


def test_the_binary_comes_from_the_argument_or_the_environment(tmp_path, monkeypatch):
    monkeypatch.delenv("ARDUCOPTER", raising=False)
    with pytest.raises(ArduCopterNotFound, match="--arducopter PATH or set ARDUCOPTER"):
        find_arducopter(None)
    with pytest.raises(ArduCopterNotFound, match="does not exist"):
        find_arducopter(tmp_path / "nope")
    plain = tmp_path / "arducopter"
    plain.write_text("not a program")
    plain.chmod(0o644)
    monkeypatch.setenv("ARDUCOPTER", str(plain))
    with pytest.raises(ArduCopterNotFound, match=r"\$ARDUCOPTER is not executable"):
        find_arducopter()
    plain.chmod(0o755)
    assert find_arducopter() == plain.resolve()
    assert find_arducopter(str(plain)) == plain.resolve()


def test_options_are_checked_and_make_the_command_line(tmp_path):
    binary = tmp_path / "arducopter"
    opts = ArduCopterOptions(binary=binary, home=(1.5, 2.5, 30.0, 0.0), instance=2, speedup=10)
    cmd = opts.command()
    assert cmd[0] == str(binary)
    assert cmd[cmd.index("--model") + 1] == "JSON:127.0.0.1"
    assert cmd[cmd.index("--instance") + 1] == "2"
    assert cmd[cmd.index("--speedup") + 1] == "10"
    assert cmd[cmd.index("--serial0") + 1] == "tcp:0"
    assert "-S" in cmd
    text = DEFAULTS_FILE.read_text()
    params = dict(line.split()[:2] for line in text.splitlines() if line.strip() and not line.startswith("#"))
    assert params["FRAME_CLASS"] == "1" and params["FRAME_TYPE"] == "1"
    assert params["MOT_PWM_MIN"] == "1000" and params["MOT_PWM_MAX"] == "2000"
    with pytest.raises(ValueError, match="home"):
        ArduCopterOptions(binary=binary, home=(95.0, 0.0, 0.0, 0.0))
    with pytest.raises(ValueError, match="instance"):
        ArduCopterOptions(binary=binary, instance=99)
    with pytest.raises(ValueError, match="isolation"):
        ArduCopterOptions(binary=binary, isolation="vpn")
    with pytest.raises(FileNotFoundError, match="defaults"):
        ArduCopterOptions(binary=binary, defaults=(tmp_path / "missing.parm",))


@pytest.mark.slow
def test_ardupilot_vehicle_has_the_builtin_vehicles_interface(stand_in, monkeypatch):
    from sitl.ardupilot.vehicle import ArduPilotVehicle

    monkeypatch.setenv("ARDUCOPTER", str(stand_in))
    with ArduPilotVehicle(HOME[:3], np.random.default_rng(1), instance=None) as vehicle:
        vehicle.advance_to(0.5)
        assert vehicle.time == pytest.approx(0.5, abs=1 / 1200 + 1e-12)
        truth = vehicle.truth()
        assert truth.t == vehicle.time and truth.on_ground and not truth.armed
        assert truth.lat == pytest.approx(HOME[0], abs=1e-7) and truth.lon == pytest.approx(HOME[1], abs=1e-7)
        host, port = vehicle.addresses["tcp"]
        assert _report(f"tcp:{host}:{port}")["replies"] == 600

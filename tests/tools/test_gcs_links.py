"""Ground-station links of ``hil run``: real ground-station clients beside the mission, floods, vanishing peers,
MAVLink outages with a ground station attached, and MAVProxy as a router in front of the vehicle."""

from __future__ import annotations

import collections
import json
import os
import shutil
import socket
import subprocess
import sys
import threading
import time
from pathlib import Path

import numpy as np
import pytest

os.environ.setdefault("MAVLINK20", "1")
from pymavlink import mavutil  # noqa: E402

from tools import runner  # noqa: E402
from tools import scenario as sc  # noqa: E402

M = mavutil.mavlink
ROOT = Path(__file__).resolve().parents[2]


def free_port(kind=socket.SOCK_STREAM) -> int:
    with socket.socket(socket.AF_INET, kind) as s:
        s.bind(("127.0.0.1", 0))
        return s.getsockname()[1]


class GroundStation(threading.Thread):
    """A pymavlink ground station as QGroundControl behaves on a link: a HEARTBEAT (type GCS) every wall second once
    it has heard the vehicle, and first a PARAM_SET raising FS_GCS_TIMEOUT (the failsafe counts sim time, and at a
    speed-up a 1 Hz heartbeat is several sim seconds apart). Counts what it hears by (sysid, compid, type)."""

    def __init__(self, url: str, sysid: int = 255, connect_timeout: float = 60.0, fs_timeout: float = 60.0):
        super().__init__(daemon=True)
        self.url, self.sysid, self.fs_timeout = url, sysid, fs_timeout
        self.heard: collections.Counter = collections.Counter()
        self.first: dict = {}
        self.stop_event = threading.Event()
        self.conn = None
        deadline = time.monotonic() + connect_timeout
        while self.conn is None:
            try:
                self.conn = mavutil.mavlink_connection(url, source_system=sysid, source_component=190,
                                                       dialect="ardupilotmega", autoreconnect=False)
            except OSError:
                if time.monotonic() > deadline:
                    raise
                time.sleep(0.2)
        self.port = self.conn.port.getsockname()[1]

    def run(self) -> None:
        next_hb, said_param = 0.0, False
        while not self.stop_event.is_set():
            now = time.monotonic()
            if self.heard and now >= next_hb:
                if not said_param:
                    self.conn.mav.param_set_send(1, 1, b"FS_GCS_TIMEOUT", self.fs_timeout, M.MAV_PARAM_TYPE_REAL32)
                    said_param = True
                self.conn.mav.heartbeat_send(M.MAV_TYPE_GCS, M.MAV_AUTOPILOT_INVALID, 0, 0, 0)
                next_hb = now + 1.0
            try:
                m = self.conn.recv_match(blocking=True, timeout=0.1)
            except OSError:
                break
            if m is not None and m.get_type() != "BAD_DATA":
                key = (m.get_srcSystem(), m.get_srcComponent(), m.get_type())
                self.heard[key] += 1
                self.first.setdefault(key, now)

    def close(self) -> None:
        self.stop_event.set()
        self.join(timeout=5)
        self.conn.close()


def hil_run(args: list[str], out: Path, timeout: float = 400.0) -> subprocess.Popen:
    env = dict(os.environ, JSBSIM_DEBUG="0", PYTHONUNBUFFERED="1")
    err = open(out.parent / f"{out.name}.stderr", "wb")
    return subprocess.Popen([sys.executable, "-m", "tools.cli", "run", *args, "--out", str(out), "--quiet"],
                            cwd=ROOT, stdout=subprocess.DEVNULL, stderr=err, env=env)


def wait(proc: subprocess.Popen, timeout: float) -> int:
    try:
        return proc.wait(timeout=timeout)
    finally:
        if proc.poll() is None:
            proc.kill()
            proc.wait()


def stderr_of(out: Path) -> str:
    return (out.parent / f"{out.name}.stderr").read_text(errors="replace")


@pytest.mark.slow
@pytest.mark.external
def test_qgc_like_client_on_udp_and_a_tcp_client_see_vehicle_and_onboard_computer(tmp_path):
    """hil run ci_smoke --clock realtime --speedup 8 --gcs udp:… --gcs tcpin:…: a pymavlink client playing
    QGroundControl (udpin, 1 Hz heartbeat) and a TCP client both hear the vehicle (compid 1) and the onboard
    computer (compid 191); a third TCP client asks for every stream, never reads and vanishes mid-run; the run
    completes."""
    qgc = GroundStation("udpin:127.0.0.1:0")
    tcp_port = free_port()
    out = tmp_path / "run"
    proc = hil_run(["ci_smoke", "--clock", "realtime", "--speedup", "8", "--gcs", f"udp:127.0.0.1:{qgc.port}",
                    "--gcs", f"tcpin:127.0.0.1:{tcp_port}"], out)
    qgc.start()
    tcp = None
    try:
        tcp = GroundStation(f"tcp:127.0.0.1:{tcp_port}", sysid=254)
        tcp.start()
        # the rude one: all streams at 50 Hz into a socket it never reads, then gone without a goodbye (RST)
        rude = socket.create_connection(("127.0.0.1", tcp_port))
        rude.setsockopt(socket.SOL_SOCKET, socket.SO_RCVBUF, 4096)
        mav = M.MAVLink(None, srcSystem=253, srcComponent=190)
        rude.sendall(mav.request_data_stream_encode(1, 1, M.MAV_DATA_STREAM_ALL, 50, 1).pack(mav))
        time.sleep(5.0)
        rude.setsockopt(socket.SOL_SOCKET, socket.SO_LINGER, b"\x01\x00\x00\x00\x00\x00\x00\x00")
        rude.close()
        heard_at_gone = qgc.heard[(1, 1, "HEARTBEAT")]
        rc = wait(proc, 400)
    finally:
        qgc.close()
        if tcp is not None:
            tcp.close()
    err = stderr_of(out)
    assert rc == 0, err[-2000:]
    summary = json.loads((out / "summary.json").read_text())
    assert summary["completed"] and summary["phase"] == "DONE", summary["note"]
    assert f"ground-station link udp:127.0.0.1:{qgc.port}" in err and f"tcpin:127.0.0.1:{tcp_port}" in err
    for gcs in (qgc, tcp):
        assert gcs.heard[(1, 1, "HEARTBEAT")] >= 20, gcs.heard
        assert gcs.heard[(1, 191, "HEARTBEAT")] >= 20, gcs.heard  # the onboard computer, through the router
    assert tcp.heard[(255, 190, "HEARTBEAT")] >= 5  # one ground station sees the other, as through a router
    # after the rude client vanished the others kept hearing the vehicle (1 Hz sim at speed-up 8) to the end
    assert qgc.heard[(1, 1, "HEARTBEAT")] - heard_at_gone >= 20


@pytest.mark.slow
@pytest.mark.external
def test_mavlink_outages_with_a_ground_station_attached_in_realtime_complete(tmp_path):
    """The run that stalled (issue #13): ci_smoke with [faults] mavlink_outages, --clock realtime, a pymavlink
    ground station attached. It completes; the outage is in the world log; the ground station heard the vehicle
    throughout and the onboard computer except during the outage."""
    scen = tmp_path / "outages.toml"
    scen.write_text('extends = "ci_smoke"\nname = "ci_smoke_outages"\n'
                    "[faults]\nmavlink_outages = [[30.0, 6.0], [80.0, 4.0]]\n")
    tcp_port = free_port()
    out = tmp_path / "run"
    proc = hil_run([str(scen), "--clock", "realtime", "--speedup", "8", "--gcs", f"tcpin:127.0.0.1:{tcp_port}"], out)
    gcs = GroundStation(f"tcp:127.0.0.1:{tcp_port}")
    gcs.start()
    try:
        rc = wait(proc, 400)
    finally:
        gcs.close()
    assert rc == 0, stderr_of(out)[-2000:]
    summary = json.loads((out / "summary.json").read_text())
    assert summary["completed"], summary["note"]
    from tools import worldlog

    logs = [m["message"] for _, _, m in worldlog.iter_topic(out / "world.mcap", "/log")]
    assert "MAVLink onboard link down" in logs and "MAVLink onboard link up" in logs
    assert any(x.startswith("MAVLink links: dropped while down") for x in logs)
    assert gcs.heard[(1, 1, "HEARTBEAT")] >= 20 and gcs.heard[(1, 191, "HEARTBEAT")] >= 10


def test_port_in_use_and_bad_urls_exit_2_naming_the_link(tmp_path, capsys):
    s = socket.socket()
    s.bind(("127.0.0.1", 0))
    s.listen(1)
    port = s.getsockname()[1]
    try:
        rc = runner.main(["ci_smoke", "--gcs", f"tcpin:127.0.0.1:{port}", "--out", str(tmp_path / "o"), "--quiet"])
    finally:
        s.close()
    err = capsys.readouterr().err
    assert rc == 2 and f"tcpin:127.0.0.1:{port}" in err and "already in use" in err and "Traceback" not in err
    with pytest.raises(SystemExit) as exc:
        runner.main(["ci_smoke", "--gcs", "udpout:127.0.0.1:14550"])
    assert exc.value.code == 2 and "expected tcpin:HOST:PORT" in capsys.readouterr().err
    with pytest.raises(SystemExit):
        runner.main(["ci_smoke", "--gcs", "none", "--gcs", "tcpin:127.0.0.1:0"])
    assert "cannot be combined" in capsys.readouterr().err


def test_default_links_per_clock_and_the_exposure_warning():
    assert runner.gcs_links(None, "realtime") == ["tcpin:127.0.0.1:5760", "udp:127.0.0.1:14550"]
    assert runner.gcs_links(None, "lockstep") == [] and runner.gcs_links(["none"], "realtime") == []
    assert runner.gcs_links(None, "realtime", "ardupilot") == []
    from sitl.mavlink_transport import exposure, parse_link_url

    assert exposure(parse_link_url("tcpin:127.0.0.1:5760")) is None
    w = exposure(parse_link_url("tcpin:0.0.0.0:5760"))
    assert "0.0.0.0:5760" in w and "command it" in w


def test_world_exposes_gcs_addresses_and_link_down():
    from tools import world

    w = world.World(sc.load("ci_smoke"), None, gcs=["tcpin:127.0.0.1:0", "udpin:127.0.0.1:0"])
    try:
        (u1, a1), (u2, a2) = w.gcs_addresses
        assert u1 == f"tcpin:127.0.0.1:{a1[1]}" and u2 == f"udpin:127.0.0.1:{a2[1]}" and a1[1] > 0 and a2[1] > 0
        assert w.mavlink_url.startswith("tcp:127.0.0.1:") and int(w.mavlink_url.rsplit(":", 1)[1]) not in (a1[1],)
        w.set_link_down("gcs", True)
        assert w.vehicle.endpoint.link_down("gcs") and not w.vehicle.endpoint.link_down("onboard")
        w.set_link_down("gcs", False)
        assert not w.vehicle.endpoint.link_down("gcs")
    finally:
        w.close()


# ------------------------------------------------------------------------------------------------------------
# a flood while a lockstep run proceeds


FLOOD_FRAMES = 100_000
FLOOD_SCRIPT = r"""
import socket, sys, time
from pymavlink.dialects.v20 import ardupilotmega as M
kind, port, n = sys.argv[1], int(sys.argv[2]), int(sys.argv[3])
mav = M.MAVLink(None, srcSystem=250, srcComponent=190)
frames = [mav.heartbeat_encode(0, 8, 0, 0, 0).pack(mav),  # MAV_TYPE_GENERIC: a GCS-typed one would arm the GCS failsafe
          mav.command_long_encode(1, 1, 512, 0, 0, 0, 0, 0, 0, 0, 0).pack(mav),
          mav.statustext_encode(6, b"flood").pack(mav)]
if kind == "udp":
    s = socket.socket(socket.AF_INET, socket.SOCK_DGRAM)
    for i in range(n):
        s.sendto(frames[i % 3], ("127.0.0.1", port))
else:
    s = socket.create_connection(("127.0.0.1", port))
    for i in range(0, n, 100):
        s.sendall(b"".join(frames[j % 3] for j in range(i, i + 100)))
print("sent", n, flush=True)
time.sleep(3600)  # stay connected (killed by the test): a flooder that left would only be a vanished peer
"""


def _lockstep_run(tmp_path: Path, name: str, flood: str | None) -> tuple[dict, float, float]:
    """ci_smoke in lockstep with two ground-station links; with ``flood`` ("udp", "tcp" or "both") flooders send
    FLOOD_FRAMES frames each at them once the run is under way. Returns summary, wall s, CPU s of this process."""
    tcp_port, udp_port = free_port(), free_port(socket.SOCK_DGRAM)
    gcs = [f"tcpin:127.0.0.1:{tcp_port}", f"udpin:127.0.0.1:{udp_port}"]
    procs: list[subprocess.Popen] = []

    def start_flood(cap):
        if flood and cap.index == 3 and not procs:
            for kind, port in (("udp", udp_port), ("tcp", tcp_port)):
                if flood in (kind, "both"):
                    procs.append(subprocess.Popen([sys.executable, "-c", FLOOD_SCRIPT, kind, str(port),
                                                   str(FLOOD_FRAMES)], stdout=subprocess.PIPE, text=True))

    from tools import world as world_mod

    orig = world_mod.build_world

    def build_world(*a, **kw):
        user = kw.get("on_capture")
        kw["on_capture"] = lambda cap: (start_flood(cap), user and user(cap))
        return orig(*a, **kw)

    world_mod.build_world = build_world
    try:
        w0, c0 = time.perf_counter(), time.process_time()
        res = runner.run(sc.load("ci_smoke"), tmp_path / name, progress=False, gcs=gcs)
        wall, cpu = time.perf_counter() - w0, time.process_time() - c0
    finally:
        world_mod.build_world = orig
        for p in procs:
            if p.poll() is None:
                p.kill()
            p.wait()
    if flood:
        assert procs, "the flood never started"
    return res.summary, wall, cpu


@pytest.mark.slow
def test_a_flooding_ground_station_does_not_slow_a_lockstep_run(tmp_path):
    """Two flooders (10^5 frames each over UDP and TCP: HEARTBEAT of a generic component, COMMAND_LONG, STATUSTEXT;
    a GCS-typed heartbeat would arm the GCS failsafe, which fires when the flood stops, as on ArduCopter) at the
    ground-station links while ci_smoke runs in lockstep: the same mission, and sim time per CPU second of this
    process (what the shared machine does not blur) falls by at most FLOOD_MAX_SLOWDOWN; wall figures printed.
    Measured figures: docs/rehearsal.md, "Ground-station links"."""
    from tools import worldlog

    _lockstep_run(tmp_path, "warm-up", None)  # imports, numba's cache, first-run costs out of the comparison
    flooded, wall_flood, cpu_flood = _lockstep_run(tmp_path, "flood", "both")
    calm, wall_calm, cpu_calm = _lockstep_run(tmp_path, "calm", None)
    sim = calm["sim_time_s"]
    slowdown_cpu = 1.0 - (flooded["sim_time_s"] / cpu_flood) / (sim / cpu_calm)
    slowdown_wall = 1.0 - (flooded["sim_time_s"] / wall_flood) / (sim / wall_calm)
    stats = [m["message"] for _, _, m in worldlog.iter_topic(tmp_path / "flood" / "world.mcap", "/log")
             if m["message"].startswith("MAVLink ground-station links")]
    print(json.dumps({"calm": {"wall_s": wall_calm, "cpu_s": cpu_calm}, "flood": {"wall_s": wall_flood,
                      "cpu_s": cpu_flood}, "slowdown_cpu": slowdown_cpu, "slowdown_wall": slowdown_wall,
                      "links": stats}))
    assert calm["completed"] and flooded["completed"], flooded["note"]
    assert flooded["n_found"] == calm["n_found"] == 2  # the same mission; its timing may move by a service step
    assert abs(flooded["mission_time_s"] - calm["mission_time_s"]) <= 5.0  # (input wakes the stream scheduler)
    assert stats and "discarded 0 datagrams" not in stats[0].split(";")[1]  # the UDP flood met the budget
    assert slowdown_cpu <= FLOOD_MAX_SLOWDOWN, (slowdown_cpu, cpu_calm, cpu_flood)


FLOOD_MAX_SLOWDOWN = 0.25


# ------------------------------------------------------------------------------------------------------------
# MAVProxy as the router in front of the vehicle


def _mavproxy() -> str | None:
    exe = shutil.which("mavproxy.py") or str(Path(sys.executable).with_name("mavproxy.py"))
    return exe if Path(exe).is_file() else None


@pytest.mark.slow
@pytest.mark.external
@pytest.mark.skipif(_mavproxy() is None, reason="MAVProxy not installed (pip install --no-deps MAVProxy)")
def test_mavproxy_routes_the_onboard_computer_to_a_client_behind_it(tmp_path):
    """The vehicle paced in real time with an onboard computer (pymavlink, 1/191) on its onboard link; MAVProxy
    headless on its ground-station link (--master tcp:…, --out udp:…); a pymavlink client behind MAVProxy hears
    the onboard computer's heartbeat, and its COMMAND_LONG for compid 191 reaches the onboard computer."""
    from sitl.clock import SimClock
    from sitl.vehicle import SitlVehicle

    v = SitlVehicle((45.4642, 9.19, 120.0), np.random.default_rng(2), tcp_port=None,
                    links=[("tcpin:127.0.0.1:0", "onboard"), ("tcpin:127.0.0.1:0", "gcs")])
    (_, _, (_, onboard_port)), (_, _, (_, gcs_port)) = v.endpoint.link_addresses
    stop = threading.Event()
    clock = SimClock(speedup=1.0)

    def fly():
        while not stop.is_set():
            v.advance_to(clock.next_tick())

    flyer = threading.Thread(target=fly, daemon=True)
    flyer.start()
    onboard = mavutil.mavlink_connection(f"tcp:127.0.0.1:{onboard_port}", source_system=1, source_component=191,
                                         dialect="ardupilotmega", autoreconnect=False)
    client = GroundStation("udpin:127.0.0.1:0", sysid=250)
    client.start()
    proxy = subprocess.Popen([sys.executable, _mavproxy(), f"--master=tcp:127.0.0.1:{gcs_port}",
                              f"--out=udp:127.0.0.1:{client.port}", "--non-interactive", "--daemon",
                              f"--state-basedir={tmp_path}", "--source-system=251"],
                             cwd=tmp_path, stdout=subprocess.DEVNULL, stderr=subprocess.DEVNULL,
                             stdin=subprocess.DEVNULL)
    commands = []
    try:
        deadline = time.monotonic() + 60
        next_hb = 0.0
        while time.monotonic() < deadline:
            if time.monotonic() >= next_hb:
                onboard.mav.heartbeat_send(M.MAV_TYPE_ONBOARD_CONTROLLER, M.MAV_AUTOPILOT_INVALID, 0, 0, 0)
                next_hb = time.monotonic() + 1.0
                if client.heard[(1, 191, "HEARTBEAT")]:
                    client.conn.mav.command_long_send(1, 191, M.MAV_CMD_USER_2, 0, 42, 0, 0, 0, 0, 0, 0)
            m = onboard.recv_match(type="COMMAND_LONG", blocking=True, timeout=0.1)
            if m is not None and m.command == M.MAV_CMD_USER_2:
                commands.append(m)
                break
        assert proxy.poll() is None, "MAVProxy exited"
    finally:
        proxy.terminate()
        try:
            proxy.wait(timeout=10)
        except subprocess.TimeoutExpired:
            proxy.kill()
            proxy.wait()
        client.close()
        onboard.close()
        stop.set()
        flyer.join(timeout=5)
        v.close()
    assert client.heard[(1, 1, "HEARTBEAT")] >= 1, client.heard
    assert client.heard[(1, 191, "HEARTBEAT")] >= 1, client.heard
    assert commands and commands[0].param1 == 42 and commands[0].get_srcSystem() == 250

"""Keep arducopter on loopback: run it in a network namespace that has nothing but ``lo``.

arducopter binds its MAVLink TCP ports and its SIM_JSON UDP socket on every interface. The launcher therefore
starts it through ``unshare --net`` (plus ``--user --map-root-user`` when not root) under this module's helper,
which, inside the new namespace:

1. brings ``lo`` up (``SIOCSIFFLAGS`` ioctl, no iproute2 needed) and checks that it is the only interface;
2. creates the physics' UDP socket on the namespace's 127.0.0.1:9002+10·i and hands its descriptor to the
   launcher over a Unix socket (``SCM_RIGHTS``), so the JSON bridge keeps running in the harness process
   while its socket lives next to arducopter;
3. starts arducopter;
4. on ``connect PORT`` from the launcher, opens a TCP connection to arducopter's MAVLink port on the
   namespace's 127.0.0.1 and hands that descriptor out too (a socket stays in the namespace it was created
   in), so the launcher relays MAVLink between its own loopback and arducopter, and can log every byte;
5. stops arducopter when the launcher goes away (its control socket closes) and exits with arducopter's code.

Run as ``python -m sitl.ardupilot.netns --ctl-fd N --udp-port P -- arducopter ARGS`` with a ``SOCK_SEQPACKET``
Unix socket as ``N``.
"""

from __future__ import annotations

import argparse
import array
import fcntl
import os
import select
import shutil
import signal
import socket
import struct
import subprocess
import sys
from pathlib import Path

SIOCGIFFLAGS = 0x8913
SIOCSIFFLAGS = 0x8914
IFF_UP = 0x1
_IFREQ = struct.Struct("16sH14x")


def unshare_command() -> list[str]:
    """The ``unshare`` prefix that gives a process its own network namespace as this user."""
    exe = shutil.which("unshare")
    if exe is None:
        raise FileNotFoundError("unshare (util-linux) is not installed")
    if os.geteuid() == 0:
        return [exe, "--net"]
    return [exe, "--user", "--map-root-user", "--net"]


def helper_env() -> dict[str, str]:
    """Environment for a Python child that must import this package from any working directory."""
    env = dict(os.environ)
    root = str(Path(__file__).resolve().parents[2])
    env["PYTHONPATH"] = root + (os.pathsep + env["PYTHONPATH"] if env.get("PYTHONPATH") else "")
    return env


def netns_available() -> tuple[bool, str]:
    """Whether a loopback-only network namespace can be made here, and why not if it cannot."""
    try:
        prefix = unshare_command()
    except FileNotFoundError as exc:
        return False, str(exc)
    probe = [sys.executable, "-c", "import sitl.ardupilot.netns as n; n.loopback_up(); print(n.interfaces())"]
    try:
        out = subprocess.run(prefix + probe, capture_output=True, text=True, timeout=20, env=helper_env())
    except (OSError, subprocess.TimeoutExpired) as exc:
        return False, f"{' '.join(prefix)} failed: {exc}"
    if out.returncode != 0:
        reason = (out.stderr.strip().splitlines() or ["no output"])[-1]
        return False, f"{' '.join(prefix)} refused: {reason}"
    if out.stdout.strip() != "['lo']":
        return False, f"the new namespace has interfaces {out.stdout.strip()}, expected only ['lo']"
    return True, f"{' '.join(prefix)}: loopback-only network namespace"


def loopback_up() -> None:
    """Set ``lo`` up in the current network namespace."""
    with socket.socket(socket.AF_INET, socket.SOCK_DGRAM) as s:
        flags = _IFREQ.unpack(fcntl.ioctl(s, SIOCGIFFLAGS, _IFREQ.pack(b"lo", 0)))[1]
        fcntl.ioctl(s, SIOCSIFFLAGS, _IFREQ.pack(b"lo", flags | IFF_UP))


def interfaces() -> list[str]:
    """Network interfaces of the current namespace."""
    return sorted(name for _, name in socket.if_nameindex())


def send_fd(ctl: socket.socket, tag: bytes, fd: int) -> None:
    ctl.sendmsg([tag], [(socket.SOL_SOCKET, socket.SCM_RIGHTS, array.array("i", [fd]))])


def recv_fd(ctl: socket.socket, timeout: float) -> tuple[bytes, int]:
    """Receive one (tag, descriptor) sent with :func:`send_fd`."""
    ctl.settimeout(timeout)
    msg, fds, _, _ = socket.recv_fds(ctl, 512, 1)
    if not msg:
        raise ConnectionError("netns helper closed its control socket (did it fail? see arducopter.log)")
    if not fds:
        raise ConnectionError(f"netns helper: {msg.decode(errors='replace')}")
    return msg, fds[0]


# --------------------------------------------------------------------------------------------------------------
# the helper (runs inside the namespace)
# --------------------------------------------------------------------------------------------------------------


def _terminate(proc: subprocess.Popen) -> None:
    if proc.poll() is not None:
        return
    proc.terminate()
    try:
        proc.wait(timeout=2)  # arducopter blocked on a physics reply takes ~2 s to act on SIGTERM
    except subprocess.TimeoutExpired:
        proc.kill()
        proc.wait()


def _answer(ctl: socket.socket, request: bytes) -> None:
    """``connect PORT``: a TCP connection to 127.0.0.1:PORT in here, handed out; ``err REASON`` if refused."""
    words = request.split()
    if len(words) != 2 or words[0] != b"connect" or not words[1].isdigit():
        ctl.send(b"err bad request " + request[:60])
        return
    try:
        conn = socket.create_connection(("127.0.0.1", int(words[1])), timeout=2.0)
    except OSError as exc:
        ctl.send(f"err {exc}".encode())
        return
    send_fd(ctl, b"ok", conn.fileno())
    conn.close()


def helper_main(argv: list[str]) -> int:
    parser = argparse.ArgumentParser(prog="python -m sitl.ardupilot.netns")
    parser.add_argument("--ctl-fd", type=int, required=True, help="SOCK_SEQPACKET Unix socket to the launcher")
    parser.add_argument("--udp-port", type=int, required=True, help="SIM_JSON port to bind on 127.0.0.1")
    parser.add_argument("command", nargs=argparse.REMAINDER, help="-- arducopter and its arguments")
    args = parser.parse_args(argv)
    command = args.command[1:] if args.command[:1] == ["--"] else args.command
    if not command:
        parser.error("no command to run after --")

    ctl = socket.socket(fileno=args.ctl_fd)
    loopback_up()
    names = interfaces()
    if names != ["lo"]:
        print(f"netns helper: refusing to run, namespace has interfaces {names}", file=sys.stderr)
        return 3
    udp = socket.socket(socket.AF_INET, socket.SOCK_DGRAM)
    udp.bind(("127.0.0.1", args.udp_port))
    send_fd(ctl, b"udp", udp.fileno())
    udp.close()

    proc = subprocess.Popen(command)
    signal.signal(signal.SIGTERM, lambda *_: _terminate(proc))
    try:
        while proc.poll() is None:
            ready, _, _ = select.select([ctl], [], [], 0.2)
            if not ready:
                continue
            try:
                request = ctl.recv(256)
            except OSError:
                break
            if not request:
                break  # the launcher is gone
            _answer(ctl, request)
    finally:
        _terminate(proc)
    return proc.returncode if proc.returncode is not None else 1


if __name__ == "__main__":
    raise SystemExit(helper_main(sys.argv[1:]))

"""Start a real ``arducopter`` SITL binary that flies the JSBSim F450 through SIM_JSON.

:class:`ArduCopterProcess` runs ``arducopter -S --model JSON:127.0.0.1 --defaults f450_quadx.parm --home …
--instance i`` in a scratch working directory (its ``eeprom.bin``, ``logs/`` and console log stay there), on
loopback only: in a loopback-only network namespace when the machine allows one (:mod:`sitl.ardupilot.netns`),
otherwise directly, with a warning that arducopter then listens on every interface. It exposes

* ``json_socket``: the UDP socket, on the loopback arducopter sends its servo packets to (127.0.0.1:9002+10·i),
  for :class:`sitl.json_bridge.JsonBridgeServer`;
* ``mavlink_url``: ``tcp:127.0.0.1:5760+10·i`` on the harness's own loopback, relayed by this process
  (:mod:`sitl.ardupilot.relay`) into the namespace, so ``on_mavlink`` sees every byte for the world log;
  ``mavlink_urls`` also lists SERIAL1 and SERIAL2 (5762, 5763 +10·i) for a second and third client;
* ``isolation``: what was done to keep it on loopback, in words.

:class:`ArduPilotSitl` puts the process, the JSON bridge and a :class:`sitl.json_bridge.Physics` together with
the same shape as the built-in vehicle: ``start()``, ``advance_to(t)`` (lockstep), ``run_free()`` (arducopter
paces itself by ``--speedup``), ``stop()``.
"""

from __future__ import annotations

import logging
import math
import os
import shutil
import socket
import subprocess
import sys
import tempfile
import threading
import time
from collections.abc import Callable, Sequence
from dataclasses import dataclass, field
from pathlib import Path

from sitl.ardupilot import DEFAULTS_FILE
from sitl.ardupilot import netns as _netns
from sitl.ardupilot.relay import TcpRelay
from sitl.json_bridge import (
    DEFAULT_ESC,
    INSTANCE_PORT_STRIDE,
    MAX_INSTANCE,
    EscRange,
    JsonBridge,
    JsonBridgeServer,
    Physics,
    StepRecord,
    json_port,
    mavlink_tcp_port,
)

log = logging.getLogger(__name__)

ARDUCOPTER_ENV = "ARDUCOPTER"
"""Environment variable naming the arducopter SITL binary."""
SERIAL_TCP_OFFSETS = (0, 2, 3)
"""arducopter's TCP serial ports relative to 5760+10·i: SERIAL0, SERIAL1, SERIAL2."""
ISOLATION_MODES = ("auto", "netns", "none")


class ArduCopterNotFound(FileNotFoundError):
    """No usable arducopter binary was given; the message says what was looked at."""


def find_arducopter(path: str | os.PathLike | None = None) -> Path:
    """The arducopter binary from ``path`` or else the ``ARDUCOPTER`` environment variable.

    Raises
    ------
    ArduCopterNotFound
        Neither is set, or the file does not exist or is not executable.
    """
    source = "--arducopter"
    if path is None or str(path) == "":
        path = os.environ.get(ARDUCOPTER_ENV) or None
        source = f"${ARDUCOPTER_ENV}"
    if path is None:
        raise ArduCopterNotFound(
            f"no arducopter SITL binary: pass --arducopter PATH or set {ARDUCOPTER_ENV}=PATH "
            "(build one with ArduPilot's `./waf configure --board sitl && ./waf copter`)"
        )
    binary = Path(path).expanduser()
    if not binary.is_file():
        raise ArduCopterNotFound(f"arducopter binary from {source} does not exist: {binary}")
    if not os.access(binary, os.X_OK):
        raise ArduCopterNotFound(f"arducopter binary from {source} is not executable: {binary}")
    return binary.resolve()


def _port_free(port: int, kind: int) -> bool:
    with socket.socket(socket.AF_INET, kind) as s:
        try:
            s.bind(("127.0.0.1", port))
        except OSError:
            return False
    return True


def free_instance(first: int = 0) -> int:
    """The first arducopter instance from ``first`` on whose ports (MAVLink TCP 5760/5762/5763 and SIM_JSON UDP
    9002, + 10·instance) are free on 127.0.0.1 here (a namespaced arducopter takes only the outer TCP ports and
    the UDP port inside its namespace, but a plain one takes both on every interface)."""
    for instance in range(first, MAX_INSTANCE + 1):
        base = mavlink_tcp_port(instance)
        if all(_port_free(base + k, socket.SOCK_STREAM) for k in SERIAL_TCP_OFFSETS) and \
                _port_free(json_port(instance), socket.SOCK_DGRAM):
            return instance
    raise OSError(f"no arducopter instance in {first}..{MAX_INSTANCE} has its ports free on 127.0.0.1")


@dataclass(frozen=True)
class ArduCopterOptions:
    """How to start arducopter.

    Attributes
    ----------
    binary : Path
        The arducopter SITL executable.
    home : (lat_deg, lon_deg, alt_m, heading_deg)
        Home location (WGS-84, altitude above MSL as arducopter takes it) and initial heading.
    instance : int
        arducopter ``--instance``: every port moves by 10·instance.
    speedup : float
        arducopter ``--speedup`` (its pacing against the wall clock; in lockstep the physics gates it anyway).
    defaults : tuple of Path
        Parameter defaults files, comma-joined into ``--defaults`` (ours first, later ones override).
    isolation : str
        ``"auto"`` (namespace if possible, else plain with a warning), ``"netns"`` (namespace or fail),
        ``"none"`` (plain process, arducopter then listens on all interfaces).
    workdir : Path, optional
        Working directory; a fresh temporary one (removed on stop) when not given.
    extra_args : tuple of str
        More arducopter arguments.
    """

    binary: Path
    home: tuple[float, float, float, float] = (0.0, 0.0, 0.0, 0.0)
    instance: int = 0
    speedup: float = 1.0
    defaults: tuple[Path, ...] = (DEFAULTS_FILE,)
    isolation: str = "auto"
    workdir: Path | None = None
    extra_args: tuple[str, ...] = ()

    def __post_init__(self) -> None:
        lat, lon, alt, hdg = self.home
        if not (-90.0 <= lat <= 90.0 and -180.0 <= lon <= 180.0 and math.isfinite(alt) and math.isfinite(hdg)):
            raise ValueError(f"ArduCopterOptions.home must be (lat -90..90, lon -180..180, alt, heading), got "
                             f"{self.home}")
        json_port(self.instance)  # validates the instance
        if not (math.isfinite(self.speedup) and self.speedup > 0):
            raise ValueError(f"ArduCopterOptions.speedup must be > 0, got {self.speedup}")
        if self.isolation not in ISOLATION_MODES:
            raise ValueError(f"ArduCopterOptions.isolation must be one of {ISOLATION_MODES}, got {self.isolation!r}")
        for path in self.defaults:
            if not Path(path).is_file():
                raise FileNotFoundError(f"ArduCopterOptions.defaults: no such parameter file {path}")
            if "," in str(path):
                raise ValueError(f"ArduCopterOptions.defaults: arducopter splits --defaults on ',': {path}")

    def command(self) -> list[str]:
        """The arducopter command line (run in the working directory)."""
        lat, lon, alt, hdg = self.home
        return [
            str(self.binary),
            "-S",  # synthetic clock: arducopter's time is the physics' timestamps
            "--model", "JSON:127.0.0.1",
            "--instance", str(self.instance),
            "--speedup", f"{self.speedup:g}",
            "--home", f"{lat:.8f},{lon:.8f},{alt:.3f},{hdg:.1f}",
            "--defaults", ",".join(str(Path(p).resolve()) for p in self.defaults),
            "--serial0", "tcp:0",  # do not wait for a client before booting
            *self.extra_args,
        ]


@dataclass
class ArduCopterProcess:
    """A running arducopter (see module docstring). Use as a context manager or call :meth:`stop`."""

    options: ArduCopterOptions
    json_socket: socket.socket | None = field(default=None, init=False)
    isolation: str = field(default="not started", init=False)
    workdir: Path | None = field(default=None, init=False)
    _proc: subprocess.Popen | None = field(default=None, init=False, repr=False)
    _ctl: socket.socket | None = field(default=None, init=False, repr=False)
    on_mavlink: Callable[[str, bytes], None] | None = None
    _relays: list[TcpRelay] = field(default_factory=list, init=False, repr=False)
    _ctl_lock: threading.Lock = field(default_factory=threading.Lock, init=False, repr=False)
    _own_workdir: bool = field(default=False, init=False, repr=False)
    _log_file: object = field(default=None, init=False, repr=False)

    @property
    def mavlink_urls(self) -> list[str]:
        base = mavlink_tcp_port(self.options.instance)
        return [f"tcp:127.0.0.1:{base + k}" for k in SERIAL_TCP_OFFSETS]

    @property
    def mavlink_url(self) -> str:
        """pymavlink URL of arducopter's SERIAL0 on the harness's loopback."""
        return self.mavlink_urls[0]

    @property
    def log_path(self) -> Path:
        assert self.workdir is not None
        return self.workdir / "arducopter.log"

    def start(self) -> ArduCopterProcess:
        opts = self.options
        if opts.workdir is None:
            self.workdir = Path(tempfile.mkdtemp(prefix=f"arducopter{opts.instance}-"))
            self._own_workdir = True
        else:
            self.workdir = Path(opts.workdir)
            self.workdir.mkdir(parents=True, exist_ok=True)
        use_netns = opts.isolation != "none"
        reason = "isolation 'none' requested"
        if use_netns:
            ok, reason = _netns.netns_available()
            if not ok:
                if opts.isolation == "netns":
                    raise RuntimeError(f"cannot make a loopback-only network namespace for arducopter: {reason}")
                use_netns = False
        self._log_file = open(self.log_path, "wb")  # noqa: SIM115 - closed in stop()
        try:
            if use_netns:
                self._start_in_netns()
                self.isolation = f"network namespace: {reason}; MAVLink relayed to {', '.join(self.mavlink_urls)}"
            else:
                if self.on_mavlink is not None:
                    log.warning("arducopter without a namespace: its MAVLink is not relayed, so not logged")
                self._start_plain()
                self.isolation = (f"none ({reason}): arducopter listens on all interfaces, ports "
                                  f"{mavlink_tcp_port(opts.instance)}+ and the bridge on 127.0.0.1")
                log.warning("arducopter runs without network isolation: %s", self.isolation)
        except BaseException:
            self.stop()
            raise
        log.info("arducopter started in %s (%s)", self.workdir, self.isolation)
        return self

    def _start_plain(self) -> None:
        opts = self.options
        sock = socket.socket(socket.AF_INET, socket.SOCK_DGRAM)
        sock.bind(("127.0.0.1", json_port(opts.instance)))
        self.json_socket = sock
        self._proc = subprocess.Popen(opts.command(), cwd=self.workdir, stdin=subprocess.DEVNULL,
                                      stdout=self._log_file, stderr=subprocess.STDOUT)

    def _start_in_netns(self) -> None:
        opts = self.options
        parent, child = socket.socketpair(socket.AF_UNIX, socket.SOCK_SEQPACKET)
        command = [
            *_netns.unshare_command(), sys.executable, "-m", "sitl.ardupilot.netns",
            "--ctl-fd", str(child.fileno()), "--udp-port", str(json_port(opts.instance)),
            "--", *opts.command(),
        ]
        self._proc = subprocess.Popen(command, cwd=self.workdir, stdin=subprocess.DEVNULL, stdout=self._log_file,
                                      stderr=subprocess.STDOUT, pass_fds=[child.fileno()], env=_netns.helper_env())
        child.close()
        self._ctl = parent
        try:
            tag, fd = _netns.recv_fd(parent, timeout=20.0)
        except (TimeoutError, ConnectionError, OSError) as exc:
            raise RuntimeError(f"arducopter's netns helper did not hand over its UDP socket ({exc}); "
                               f"see {self.log_path}") from exc
        if tag != b"udp":
            raise RuntimeError(f"netns helper sent {tag!r}, expected b'udp'")
        self.json_socket = socket.socket(fileno=fd)
        base = mavlink_tcp_port(opts.instance)
        for k in SERIAL_TCP_OFFSETS:
            port = base + k
            self._relays.append(TcpRelay(port, lambda port=port: self._connect_inside(port), tap=self.on_mavlink))

    def _connect_inside(self, port: int) -> socket.socket:
        """A TCP connection to arducopter's ``port`` inside its namespace (raises OSError until it listens)."""
        with self._ctl_lock:
            if self._ctl is None:
                raise ConnectionError("arducopter stopped")
            self._ctl.send(b"connect %d" % port)
            try:
                _, fd = _netns.recv_fd(self._ctl, timeout=10.0)
            except ConnectionError as exc:
                raise ConnectionRefusedError(str(exc)) from exc
        return socket.socket(fileno=fd)

    def poll(self) -> int | None:
        """arducopter's exit code, or None while it runs."""
        return None if self._proc is None else self._proc.poll()

    def stop(self, timeout: float = 10.0) -> int | None:
        """Stop arducopter (and its namespace helper), close sockets, remove a temporary workdir."""
        code = None
        for relay in self._relays:
            relay.close()
        self._relays.clear()
        with self._ctl_lock:
            if self._ctl is not None:
                self._ctl.close()  # the helper stops arducopter when this closes
                self._ctl = None
        if self._proc is not None:
            if self._proc.poll() is None:
                self._proc.terminate()
            try:
                code = self._proc.wait(timeout=timeout)
            except subprocess.TimeoutExpired:
                self._proc.kill()
                code = self._proc.wait()
            self._proc = None
        if self.json_socket is not None:
            self.json_socket.close()
        self.json_socket = None
        if self._log_file is not None:
            self._log_file.close()
            self._log_file = None
        if self._own_workdir and self.workdir is not None:
            shutil.rmtree(self.workdir, ignore_errors=True)
        return code

    def tail_log(self, lines: int = 30) -> str:
        try:
            return "\n".join(self.log_path.read_text(errors="replace").splitlines()[-lines:])
        except OSError:
            return ""

    def __enter__(self) -> ArduCopterProcess:
        return self.start()

    def __exit__(self, *exc: object) -> None:
        self.stop()


class ArduPilotSitl:
    """arducopter + SIM_JSON bridge + physics: a vehicle flown by the real ArduPilot.

    Parameters
    ----------
    options : ArduCopterOptions
        How to start arducopter.
    physics : Physics
        The flight model the bridge serves (e.g. :class:`sitl.json_bridge.FlightModelPhysics`).
    no_time_sync : bool
        Ask ArduPilot not to pace its frame time to the physics step.
    on_step : callable, optional
        Receives a :class:`sitl.json_bridge.StepRecord` after every physics step (world log truth).
    on_mavlink : callable(t, "in"|"out", bytes), optional
        Raw MAVLink both ways through the relay, stamped with the physics time (world log); namespace only.
    """

    def __init__(
        self,
        options: ArduCopterOptions,
        physics: Physics,
        esc: EscRange = DEFAULT_ESC,
        no_time_sync: bool = False,
        on_step: Callable[[StepRecord], None] | None = None,
        on_mavlink: Callable[[float, str, bytes], None] | None = None,
    ) -> None:
        tap = None
        if on_mavlink is not None:
            def tap(direction: str, data: bytes) -> None:
                on_mavlink(self.bridge.timestamp, direction, data)
        self.process = ArduCopterProcess(options, on_mavlink=tap)
        self.bridge = JsonBridge(physics, esc=esc, no_time_sync=no_time_sync, on_step=on_step)
        self.server: JsonBridgeServer | None = None

    @property
    def mavlink_url(self) -> str:
        return self.process.mavlink_url

    @property
    def mavlink_urls(self) -> Sequence[str]:
        return self.process.mavlink_urls

    @property
    def isolation(self) -> str:
        return self.process.isolation

    @property
    def time(self) -> float:
        """Physics (and therefore arducopter) time, s."""
        return self.bridge.timestamp

    def start(self) -> ArduPilotSitl:
        self.process.start()
        self.server = JsonBridgeServer(self.bridge, sock=self.process.json_socket)
        return self

    def advance_to(self, t: float, wall_timeout: float = 30.0) -> float:
        """Lockstep: let arducopter run until the physics time reaches ``t`` s; it waits on the physics after."""
        assert self.server is not None, "start() first"
        try:
            return self.server.serve_until(t, wall_timeout=wall_timeout)
        except TimeoutError as exc:
            code = self.process.poll()
            state = f"arducopter exited with {code}" if code is not None else "arducopter is running"
            raise TimeoutError(f"{exc}; {state}; last lines of {self.process.log_path}:\n"
                               f"{self.process.tail_log()}") from exc

    def run_free(self) -> None:
        """Serve the physics in a background thread: arducopter runs at its own ``--speedup``."""
        assert self.server is not None, "start() first"
        self.server.start()

    def wait_for_packets(self, timeout: float = 30.0) -> None:
        """Block until arducopter's first servo packet has been answered."""
        deadline = time.monotonic() + timeout
        while self.bridge.stats.steps == 0:
            if self.process.poll() is not None:
                raise RuntimeError(f"arducopter exited with {self.process.poll()}:\n{self.process.tail_log()}")
            if time.monotonic() > deadline:
                raise TimeoutError(f"no servo packet from arducopter in {timeout} s:\n{self.process.tail_log()}")
            if self.server is not None and self.server._thread is None:
                self.server.poll(timeout=0.1)
            else:
                time.sleep(0.05)

    def stop(self) -> None:
        if self.server is not None:
            self.server.stop()
        self.process.stop()
        self.server = None

    def __enter__(self) -> ArduPilotSitl:
        return self.start()

    def __exit__(self, *exc: object) -> None:
        self.stop()


__all__ = [
    "ARDUCOPTER_ENV",
    "ArduCopterNotFound",
    "ArduCopterOptions",
    "ArduCopterProcess",
    "ArduPilotSitl",
    "INSTANCE_PORT_STRIDE",
    "find_arducopter",
    "free_instance",
]

"""libiio 0.x ``iiod`` server over the virtual Pluto: ``iio_info``, ``iio_attr``, ``iio_readdev`` and pyadi-iio
connect to ``ip:HOST:PORT`` exactly as to a real Pluto at ``ip:192.168.2.1``.

The protocol is the text protocol of libiio 0.24's iiod (``iiod/parser.y``, ``iiod/ops.c``), as its network
client (``network.c``, ``iiod-client.c``) speaks it. Commands end with ``\\r\\n`` (a bare ``\\n`` is accepted);
every reply starts with a decimal integer line, negative for ``-errno``:

``VERSION``
    ``0.24.<7-char tag>\\n`` (no integer line).
``PRINT`` / ``ZPRINT``
    length line, the context XML (zstd-compressed for ZPRINT), ``\\n``.
``TIMEOUT ms``, ``SET dev BUFFERS_COUNT n``, ``OPEN dev samples mask [CYCLIC]``, ``CLOSE dev``, ``SETTRIG``
    one integer line (0 or ``-errno``).
``READ dev [DEBUG|BUFFER|INPUT ch|OUTPUT ch] [attr]``
    length line, the value with its NUL (as libiio's local backend reads sysfs), ``\\n``; without ``attr`` all
    attributes, each as a big-endian int32 length and the value padded to 4 bytes.
``WRITE dev [DEBUG|BUFFER|INPUT ch|OUTPUT ch] [attr] nbytes``
    the client then sends ``nbytes``; the reply is the number of bytes taken or ``-errno`` (``-EINVAL`` for a
    value the AD9361 refuses).
``READBUF dev nbytes``
    for each kernel buffer: a length line, on the first one the channel-mask line (``%08x`` per 32-bit word,
    most significant first), then the raw samples; a trailing ``0`` line when less than a sample is left over.
``WRITEBUF dev nbytes``
    ``0`` line, the client's bytes, then the byte count (the emulated world has no transmit path: the samples
    are taken and discarded).
``GETTRIG dev``
    the Pluto's DMA cores have no trigger: ``-ENOENT``.
``EXIT``
    closes the connection.

Streaming (``READBUF``), one kernel buffer = one ``device.rx()`` capture of ``samples`` samples:

* **lockstep** (default): each refill asks the device for its next capture, which in the harness asks the
  harness clock for the next capture instant (``timeline.next_capture``); nothing moves between READBUFs.
* **real time**: a producer thread per open device captures at the sample rate, paced by the wall clock (by the
  server, or by the harness's real-time timeline when the device has one), into a ring of ``BUFFERS_COUNT`` kernel
  buffers; when the ring is full the new buffer is dropped (counted in
  :attr:`IiodServer.stats`), as the AD9361's DMA drops samples when the host does not keep up.

Several clients run at once, each on its own thread; clients that read the same device concurrently share each
refill (iiod's rule). Idle connections cannot lock others out (beyond libiio's iiod, which has neither limit): a
connection that sends no command for ``idle_timeout_s`` (:data:`IDLE_TIMEOUT_S`) is closed, and a new connection
from an address that already holds ``max_clients_per_address`` (:data:`MAX_CLIENTS_PER_ADDRESS`), or one beyond
``max_clients`` (:data:`MAX_CLIENTS`) in all, closes the longest-idle connection (of that address, else of all)
that is waiting for a command; when every one is busy in a command the newcomer is refused.
A client that sends binary garbage or over-long lines, keeps sending unparsable lines,
stalls in the middle of a command or a buffer, or disconnects, is dropped; the server and the other clients
carry on. The server binds 127.0.0.1 unless told otherwise, and logs a warning when it is exposed.

A device that vanishes (a capture raising ``OSError(ENODEV)``: the virtual Pluto's USB link down, harness fault
``usb_disconnect``) drops the connection of every client reading it, as a Pluto's USB network link goes with the
device; a client that connects again (the onboard stack reconnecting) gets buffers once the device is back. In
lockstep each failed refill still moves the world by one capture, so time passes while the device is gone.
"""

from __future__ import annotations

import errno
import logging
import socket
import struct
import threading
import time

from rf_emulator.iio_context import IioAttr, IioContext, IioDevice, IioError, pluto_context
from rf_emulator.iiod_client import _Client
from rf_emulator.iiod_protocol import (
    IDLE_TIMEOUT_S,
    MAX_ATTR_WRITE,
    MAX_BAD_LINES,
    MAX_CLIENTS,
    MAX_CLIENTS_PER_ADDRESS,
    MAX_KERNEL_BUFFER_BYTES,
    MAX_LINE,
    VERSION_REPLY,
    is_loopback,
)
from rf_emulator.iiod_stream import StreamStats, _RxStream, pack_samples

log = logging.getLogger("rf_emulator.iiod")

#: rf_emulator.iiod is the public name of the server and its limits; the parts live in iiod_protocol (limits,
#: grammar), iiod_stream (sample layout, RX buffers) and iiod_client (one connection's commands).
__all__ = ["IDLE_TIMEOUT_S", "MAX_ATTR_WRITE", "MAX_BAD_LINES", "MAX_CLIENTS", "MAX_CLIENTS_PER_ADDRESS",
           "MAX_KERNEL_BUFFER_BYTES", "MAX_LINE", "VERSION_REPLY", "IiodServer", "StreamStats", "is_loopback",
           "pack_samples"]


# ------------------------------------------------------------------------------------------------------------
# The server
# ------------------------------------------------------------------------------------------------------------
class IiodServer:
    """iiod over an ``adi.ad9361``-like device (the virtual Pluto).

    Parameters
    ----------
    device : object with pyadi-iio's ``adi.ad9361`` receive interface (``rf_emulator.pluto.VirtualPluto``).
    host : str — address to bind; 127.0.0.1 unless the bench is meant to reach it (a warning is logged).
    port : int — TCP port, 30431 by default (iiod's own); 0 picks a free one (see :attr:`port`).
    realtime : bool — stream at the sample rate into a ring of BUFFERS_COUNT buffers (else lockstep).
    stall_timeout_s : float — a client silent this long in the middle of a command, or not reading what it is
        sent, is dropped.
    pace : bool, optional — in real time, whether the server paces captures at the sample rate itself. By
        default it does unless the device's timeline is already paced by the wall clock (it has ``sim_now``,
        as the harness's ``RealtimeTimeline``, whose ``next_capture`` waits for the world): then captures
        follow one another as the timeline allows.
    context : IioContext, optional — defaults to :func:`rf_emulator.iio_context.pluto_context` over ``device``.
    idle_timeout_s : float — a connection that sends no command for this long is closed (s; 0: never).
    max_clients_per_address : int — connections at once from one IP address; a newer one closes the longest-idle.

    Use ``start()``/``stop()`` or as a context manager; ``stats`` counts captures, drops and dropped clients.
    """

    def __init__(self, device, host: str = "127.0.0.1", port: int = 30431, *, realtime: bool = False,
                 stall_timeout_s: float = 5.0, context: IioContext | None = None, pace: bool | None = None,
                 idle_timeout_s: float = IDLE_TIMEOUT_S, max_clients_per_address: int = MAX_CLIENTS_PER_ADDRESS):
        self.device = device
        if pace is None:
            pace = not hasattr(getattr(device, "timeline", None), "sim_now")
        self.pace = bool(pace)
        self.host = host
        self._requested_port = int(port)
        self.realtime = bool(realtime)
        self.stall_timeout_s = float(stall_timeout_s)
        self.device_lock = threading.RLock()
        self.context = context or pluto_context(device, uri=f"ip:{host}:{port}")
        self.stopping = threading.Event()
        self.max_clients = MAX_CLIENTS
        if not idle_timeout_s >= 0:
            raise ValueError(f"idle_timeout_s {idle_timeout_s!r}: must be ≥ 0 s (0: never)")
        if int(max_clients_per_address) < 1:
            raise ValueError(f"max_clients_per_address {max_clients_per_address!r}: must be ≥ 1")
        self.idle_timeout_s = float(idle_timeout_s)
        self.max_clients_per_address = int(max_clients_per_address)
        self.min_refill_timeout_s = 2.0
        self.stats = {"clients": 0, "dropped_clients": 0, "evicted_clients": 0, "refused_clients": 0,
                      "commands": 0}
        self._streams: dict[str, _RxStream] = {}
        self._sock: socket.socket | None = None
        self._accept_thread: threading.Thread | None = None
        self._clients: set[_Client] = set()
        self._client_threads: set[threading.Thread] = set()
        self._lock = threading.Lock()
        self._zcache: tuple[str, bytes] | None = None

    # ---- life cycle ------------------------------------------------------------------------------------------
    @property
    def port(self) -> int:
        if self._sock is None:
            return self._requested_port
        return self._sock.getsockname()[1]

    @property
    def uri(self) -> str:
        return f"ip:{self.host}:{self.port}"

    def start(self) -> IiodServer:
        if self._sock is not None:
            return self
        family = socket.AF_INET6 if ":" in self.host else socket.AF_INET
        sock = socket.socket(family, socket.SOCK_STREAM)
        sock.setsockopt(socket.SOL_SOCKET, socket.SO_REUSEADDR, 1)
        try:
            sock.bind((self.host, self._requested_port))
        except OSError as exc:
            sock.close()
            raise OSError(exc.errno, f"iiod: cannot bind {self.host}:{self._requested_port}: {exc.strerror}") from None
        sock.listen(16)
        sock.settimeout(0.1)
        self._sock = sock
        self.context.attrs["uri"] = self.uri
        if not is_loopback(self.host):
            log.warning("iiod: the virtual Pluto is exposed on %s:%d (not loopback); anyone on that network "
                        "can reach it", self.host, self.port)
        self.stopping.clear()
        self._accept_thread = threading.Thread(target=self._accept_loop, name="iiod-accept", daemon=True)
        self._accept_thread.start()
        return self

    def stop(self) -> None:
        self.stopping.set()
        if self._accept_thread is not None:
            self._accept_thread.join(timeout=2)
        if self._sock is not None:
            self._sock.close()
        with self._lock:
            clients = list(self._clients)
            threads = list(self._client_threads)
        for c in clients:
            try:
                c.sock.shutdown(socket.SHUT_RDWR)
            except OSError:
                pass
        for t in threads:
            t.join(timeout=2)
        for s in self._streams.values():
            with s.cond:
                s.generation += 1
                s.cond.notify_all()
            if s.producer is not None:
                s.producer.join(timeout=2)
        self._sock = None
        self._accept_thread = None

    def __enter__(self) -> IiodServer:
        return self.start()

    def __exit__(self, *exc) -> None:
        self.stop()

    def serve_forever(self) -> None:
        """Block until stop() (or KeyboardInterrupt)."""
        self.start()
        try:
            while not self.stopping.wait(0.5):
                pass
        finally:
            self.stop()

    def _accept_loop(self) -> None:
        while not self.stopping.is_set():
            try:
                conn, addr = self._sock.accept()
            except TimeoutError:
                continue
            except OSError:
                break
            if not self._make_room(addr[0]):
                log.warning("iiod: refusing %s:%d, every connection busy (%d from it, %d in all)", addr[0], addr[1],
                            self.max_clients_per_address, self.max_clients)
                self.stats["refused_clients"] += 1
                conn.close()
                continue
            conn.settimeout(self.stall_timeout_s)
            conn.setsockopt(socket.IPPROTO_TCP, socket.TCP_NODELAY, 1)
            client = _Client(self, conn, f"{addr[0]}:{addr[1]}", host=addr[0], idle_since=time.monotonic())
            t = threading.Thread(target=self._run_client, args=(client,), name=f"iiod-{addr[1]}", daemon=True)
            with self._lock:
                self._clients.add(client)
                self._client_threads.add(t)
                self.stats["clients"] += 1
            t.start()

    def _make_room(self, host: str) -> bool:
        """Whether a new connection from ``host`` may be served: under both limits, or once the longest-idle
        connection (of ``host`` when it is at its own limit, else of all) is closed; False when none is idle."""
        with self._lock:
            live = [c for c in self._clients if not c.evicted]
            same = [c for c in live if c.host == host]
            if len(same) >= self.max_clients_per_address:
                pool = same
            elif len(live) >= self.max_clients:
                pool = live
            else:
                return True
            idle = [c for c in pool if c.idle_since is not None]
            if not idle:
                return False
            victim = min(idle, key=lambda c: c.idle_since)
            victim.evicted = True
            self.stats["evicted_clients"] += 1
        try:
            victim.sock.shutdown(socket.SHUT_RDWR)
        except OSError:
            pass
        return True

    def _run_client(self, client: _Client) -> None:
        try:
            client.run()
        except Exception:  # noqa: BLE001 - one client's failure never ends the server
            log.exception("iiod: client %s failed", client.peer)
            client.cleanup()
        finally:
            with self._lock:
                self._clients.discard(client)
                self._client_threads.discard(threading.current_thread())

    # ---- shared state ----------------------------------------------------------------------------------------
    def stream(self, dev_id: str) -> _RxStream:
        with self._lock:
            s = self._streams.get(dev_id)
            if s is None:
                s = self._streams[dev_id] = _RxStream(self, self.context.find_device(dev_id))
            return s

    def stream_stats(self) -> StreamStats:
        """Counters of the receive stream (captured, delivered, dropped, overruns)."""
        return self.stream(self.context.find_device("cf-ad9361-lpc").id).stats

    def buffer_timeout(self, client_timeout_ms: int) -> float:
        """How long a real-time refill may wait for the ring (s): the client's TIMEOUT (0 = forever, as iiod), but
        not less than ``min_refill_timeout_s`` — a synthesised capture may take longer than the hardware's."""
        if client_timeout_ms <= 0:
            return 86400.0
        return max(client_timeout_ms / 1000, self.min_refill_timeout_s)

    def xml(self) -> str:
        with self.device_lock:
            return self.context.xml()

    def zxml(self) -> bytes | None:
        try:
            import zstandard
        except ImportError:
            return None
        xml = self.xml()
        if self._zcache is None or self._zcache[0] != xml:
            self._zcache = (xml, zstandard.ZstdCompressor(level=3, write_content_size=True).compress(xml.encode()))
        return self._zcache[1]

    def _attrs_of(self, dev: IioDevice | None, kind: str, chan_sel) -> tuple[int, list[IioAttr]]:
        if dev is None:
            return -errno.ENODEV, []
        if kind == "channel":
            chan = dev.find_channel(*chan_sel)
            if chan is None:
                return -errno.ENXIO, []
            return 0, chan.attrs
        return 0, {"device": dev.attrs, "debug": dev.debug_attrs, "buffer": dev.buffer_attrs}[kind]

    def read_attr(self, dev, kind, chan_sel, name) -> tuple[int, bytes]:
        code, attrs = self._attrs_of(dev, kind, chan_sel)
        if code < 0:
            return code, b""
        with self.device_lock:
            if name is None:
                out = bytearray()
                for a in attrs:
                    try:
                        value = a.get().encode() + b"\0"
                    except IioError as exc:
                        out += struct.pack(">i", -exc.code)
                        continue
                    out += struct.pack(">i", len(value)) + value + b"\0" * (-len(value) % 4)
                return len(out), bytes(out)
            attr = next((a for a in attrs if a.name == name), None)
            if attr is None:
                return -errno.ENOENT, b""
            try:
                value = attr.get().encode() + b"\0"
            except IioError as exc:
                return -exc.code, b""
            return len(value), value

    def write_attr(self, dev, kind, chan_sel, name, payload: bytes) -> int:
        code, attrs = self._attrs_of(dev, kind, chan_sel)
        if code < 0:
            return code
        if name is None:
            return -errno.ENOSYS  # writing all attributes at once is not supported by this server
        attr = next((a for a in attrs if a.name == name), None)
        if attr is None:
            return -errno.ENOENT
        try:
            text = payload.split(b"\0", 1)[0].decode("utf-8")
        except UnicodeDecodeError:
            return -errno.EINVAL
        with self.device_lock:
            try:
                attr.set(text)
            except IioError as exc:
                log.info("iiod: write %s=%r refused: %s", name, text, exc)
                return -exc.code
        return len(payload)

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
from collections import deque
from dataclasses import dataclass, field

import numpy as np

from rf_emulator.iio_context import IioAttr, IioContext, IioDevice, IioError, pluto_context

log = logging.getLogger("rf_emulator.iiod")

VERSION_REPLY = b"0.24.lawnhil\n"
MAX_LINE = 1024  # iiod reads commands into a 1 KiB line buffer
MAX_BAD_LINES = 8  # consecutive unparsable commands before the client is dropped
MAX_ATTR_WRITE = 1 << 20
MAX_KERNEL_BUFFER_BYTES = 1 << 28  # 256 MiB: far beyond the Pluto's CMA pool, bounds what one OPEN may ask
MAX_CLIENTS = 64  # connections at once, over all addresses
MAX_CLIENTS_PER_ADDRESS = 16  # connections at once from one IP address
IDLE_TIMEOUT_S = 120.0  # a connection that sends no command for this long is closed (0: never)

_HELP = (
    "Available commands:\n\n"
    "\tHELP\n\tEXIT\n\tPRINT\n\tZPRINT\n\tVERSION\n\tTIMEOUT <timeout_ms>\n"
    "\tOPEN <device> <samples_count> <mask> [CYCLIC]\n\tCLOSE <device>\n"
    "\tREAD <device> DEBUG|BUFFER|[INPUT|OUTPUT <channel>] [<attribute>]\n"
    "\tWRITE <device> DEBUG|BUFFER|[INPUT|OUTPUT <channel>] [<attribute>] <bytes_count>\n"
    "\tREADBUF <device> <bytes_count>\n\tWRITEBUF <device> <bytes_count>\n"
    "\tGETTRIG <device>\n\tSETTRIG <device> [<trigger>]\n\tSET <device> BUFFERS_COUNT <count>\n"
)


class _Drop(Exception):
    """The client is to be dropped (garbage, stall, disconnect)."""


def _device_gone(exc: BaseException) -> bool:
    """Whether a capture failed because the device vanished (``OSError(ENODEV)``, e.g. the virtual Pluto's
    ``UsbDisconnected``): the server then drops the clients reading it, as a Pluto's USB network link goes."""
    return isinstance(exc, OSError) and exc.errno == errno.ENODEV


def is_loopback(host: str) -> bool:
    """Whether binding ``host`` keeps the server on this machine."""
    return host in ("localhost", "::1") or host.startswith("127.")


# ------------------------------------------------------------------------------------------------------------
# Sample packing: complex 12-bit values → the DMA's sample-interleaved int16 layout
# ------------------------------------------------------------------------------------------------------------
def pack_samples(buffers: list[np.ndarray], components: list[int]) -> np.ndarray:
    """Interleave complex buffers into the Pluto's DMA layout.

    Parameters
    ----------
    buffers : list of (n,) complex arrays, one per RX channel present, 12-bit sample values.
    components : indices of the enabled scan elements among ``I0, Q0, I1, Q1`` of those channels (sorted).

    Returns
    -------
    (n, len(components)) int16 array, C-contiguous: per sample the enabled components in index order,
    rounded and saturated to the 12-bit range (``le:S12/16>>0``).
    """
    n = len(buffers[0])
    z = np.empty((n, len(buffers)), dtype=np.complex128)
    for i, b in enumerate(buffers):
        z[:, i] = b
    f = z.view(np.float64)  # (n, 2·channels): I0 Q0 I1 Q1
    if len(components) != f.shape[1]:
        f = f[:, components]
    np.rint(f, out=f)
    np.clip(f, -2048, 2047, out=f)
    return f.astype("<i2", order="C")


# ------------------------------------------------------------------------------------------------------------
# Streams: one per buffer-capable device, shared by the clients that opened it
# ------------------------------------------------------------------------------------------------------------
@dataclass(eq=False)
class _Reader:
    conn: _Client
    mask: int
    samples: int
    pending: memoryview | None = None
    error: int = 0


@dataclass
class StreamStats:
    captured: int = 0
    delivered: int = 0
    dropped: int = 0
    overruns: int = 0


class _RxStream:
    """The receive DMA of ``cf-ad9361-lpc``: refills shared by concurrent readers; real-time ring."""

    def __init__(self, server: IiodServer, dev: IioDevice):
        self.server = server
        self.dev = dev
        self.cond = threading.Condition()
        self.readers: set[_Reader] = set()
        self.waiting: set[_Reader] = set()
        self.refilling = False
        self.mask = 0
        self.samples = 0
        self.buffers_count = 4
        self.ring: deque[memoryview] = deque()
        self.producer: threading.Thread | None = None
        self.generation = 0
        self.stats = StreamStats()
        self.ended: str | None = None  # why the device stopped giving buffers, once it has
        self._end_final = False  # the world ended (not a device error): no new buffer either
        self._end_code = errno.ESHUTDOWN  # what readers are told once it ended (ENODEV: the device vanished)

    # ---- membership ------------------------------------------------------------------------------------------
    def open(self, reader: _Reader) -> int:
        with self.cond:
            if self.ended is not None and not self._end_final and not self.readers:
                self.ended = None  # a device error ended the last stream; a new buffer starts afresh
            self.readers.add(reader)
            self._reconfigure()
        return 0

    def close(self, reader: _Reader) -> None:
        with self.cond:
            self.readers.discard(reader)
            self.waiting.discard(reader)
            self._reconfigure()
            self.cond.notify_all()

    def _reconfigure(self) -> None:
        """Union of the readers' masks, largest buffer (iiod's update_mask); restart the real-time ring."""
        mask = 0
        samples = 0
        for r in self.readers:
            mask |= r.mask
            samples = max(samples, r.samples)
        changed = (mask, samples) != (self.mask, self.samples)
        self.mask, self.samples = mask, samples
        if changed:
            self.generation += 1
            self.ring.clear()
        if self.server.realtime:
            if self.readers and (changed or self.producer is None):
                self.producer = threading.Thread(target=self._produce, args=(self.generation,),
                                                 name=f"iiod-rt-{self.dev.name}", daemon=True)
                self.producer.start()
            elif not self.readers:
                self.generation += 1
                self.producer = None

    @property
    def sample_size(self) -> int:
        return 2 * bin(self.mask).count("1")

    # ---- capture ---------------------------------------------------------------------------------------------
    def _capture(self, mask: int, samples: int) -> memoryview:
        """One kernel buffer: one capture of the device with the channels of ``mask``, packed as the DMA packs it.

        Uses the device's raw ``capture()`` (int16 planes, as ``VirtualPluto`` has it) when there is one, else
        ``rx()`` (complex 12-bit values, any ``adi.ad9361``-like object).
        """
        comps = [i for i in range(4) if mask >> i & 1]
        chans = sorted({c // 2 for c in comps})
        idx = [(chans.index(c // 2)) * 2 + c % 2 for c in comps]
        dev = self.server.device
        raw = None
        # In lockstep (and when the server paces) a capture holds the device: attribute writes wait for it, so
        # they land between buffers. A timeline that waits for the wall clock would hold it for a whole buffer:
        # then attribute access goes on during the capture, as on the hardware.
        hold = not self.server.realtime or self.server.pace
        with self.server.device_lock:
            if list(dev.rx_enabled_channels) != chans or int(dev.rx_buffer_size) != samples:
                dev.rx_destroy_buffer()
                dev.rx_enabled_channels = chans
                dev.rx_buffer_size = samples
            if hold:
                if callable(getattr(dev, "capture", None)):
                    raw, _ = dev.capture()
                else:
                    data = dev.rx()
        if not hold:
            if callable(getattr(dev, "capture", None)):
                raw, _ = dev.capture()
            else:
                data = dev.rx()
        if raw is not None:
            raw = np.asarray(raw)
            if raw.shape != (len(chans), samples, 2) or raw.dtype != np.int16:
                raise IioError(errno.EIO, f"device capture() gave {raw.dtype} {raw.shape}, "
                                          f"expected int16 {(len(chans), samples, 2)}")
            raw = np.ascontiguousarray(raw, dtype="<i2")
            if len(idx) == 2 * len(chans):
                # (channels, n, I/Q) → per sample I0 Q0 I1 Q1: move whole 4-byte I/Q pairs, one column per
                # channel (a single channel is already in DMA order and is sent as it is)
                pairs = raw.view(np.int32).reshape(len(chans), samples)
                if len(chans) == 1:
                    out = pairs[0]
                else:
                    out = np.empty((samples, len(chans)), dtype=np.int32)
                    for i in range(len(chans)):
                        out[:, i] = pairs[i]
            else:
                out = np.ascontiguousarray(raw.transpose(1, 0, 2).reshape(samples, 2 * len(chans))[:, idx])
        else:
            if isinstance(data, np.ndarray):
                data = [data]
            if len(data) != len(chans) or any(len(d) != samples for d in data):
                raise IioError(errno.EIO, f"device returned {len(data)} buffers of {[len(d) for d in data]} "
                                          f"samples, expected {len(chans)} of {samples}")
            out = pack_samples(list(data), idx)
        self.stats.captured += 1
        return memoryview(out).cast("B")

    def _produce(self, generation: int) -> None:
        """Real-time producer: one capture per buffer period into a ring of BUFFERS_COUNT buffers."""
        with self.cond:
            mask, samples = self.mask, self.samples
        if not mask or not samples:
            return
        next_due = time.monotonic()
        pace = self.server.pace
        while not self.server.stopping.is_set():
            with self.server.device_lock:
                period = samples / float(self.server.device.sample_rate)
            next_due += period
            wait = next_due - time.monotonic()
            if pace and wait > 0 and self.server.stopping.wait(wait):
                return
            with self.cond:
                if self.generation != generation:
                    return
            try:
                buf = self._capture(mask, samples)
            except BaseException as exc:  # a failing device, or the world ending, ends the stream, not the server
                if isinstance(exc, KeyboardInterrupt | SystemExit):
                    raise
                log.log(logging.ERROR if isinstance(exc, Exception) else logging.INFO,
                        "iiod: real-time stream of %s ended: %s", self.dev.name, exc)
                with self.cond:
                    self.ended = f"{type(exc).__name__}: {exc}"
                    self._end_final = not isinstance(exc, Exception)
                    self._end_code = errno.ENODEV if _device_gone(exc) else errno.ESHUTDOWN
                    self.cond.notify_all()
                return
            behind = time.monotonic() - (next_due + period)
            if pace and behind > 0:  # capture slower than real time: skip the periods it cannot make
                skipped = int(behind // period) + 1
                next_due += skipped * period
                self.stats.overruns += skipped
            with self.cond:
                if self.generation != generation:
                    return
                if len(self.ring) < self.buffers_count:
                    self.ring.append(buf)
                else:
                    self.stats.dropped += 1  # DMA ring full: the newest buffer is lost
                self.cond.notify_all()

    # ---- refill ----------------------------------------------------------------------------------------------
    def next_buffer(self, reader: _Reader, timeout: float) -> memoryview:
        """Block until the next kernel buffer for ``reader``; shared with the readers waiting at the same time."""
        deadline = time.monotonic() + timeout
        with self.cond:
            reader.pending = None
            reader.error = 0
            self.waiting.add(reader)
            while True:
                if self.ended is not None:
                    self.waiting.discard(reader)
                    raise IioError(self._end_code, self.ended)
                if reader.error:
                    raise IioError(-reader.error)
                if reader.pending is not None:
                    buf, reader.pending = reader.pending, None
                    return buf
                if reader not in self.readers:
                    raise IioError(errno.EBADF)
                if not self.refilling:
                    if self.server.realtime:
                        if self.ring:
                            self._hand_out(self.ring.popleft())
                            continue
                    else:
                        self.refilling = True
                        batch = set(self.waiting)
                        mask, samples = self.mask, self.samples
                        self.cond.release()
                        try:
                            buf = self._capture(mask, samples)
                        except IioError as exc:
                            buf, err = None, exc.code
                        except Exception as exc:  # noqa: BLE001
                            if _device_gone(exc):  # the USB link went (harness fault): its readers are dropped
                                log.warning("iiod: %s is gone: %s", self.dev.name, exc)
                                buf, err = None, errno.ENODEV
                            else:
                                log.error("iiod: capture on %s failed: %s", self.dev.name, exc)
                                buf, err = None, errno.EIO
                        except BaseException as exc:
                            if isinstance(exc, KeyboardInterrupt | SystemExit):
                                raise
                            # the world ended (the harness's SimulationOver): no more buffers, for anyone
                            self.ended = f"{type(exc).__name__}: {exc}"
                            self._end_final = True
                            log.info("iiod: stream of %s ended: %s", self.dev.name, self.ended)
                            buf, err = None, errno.ESHUTDOWN
                        finally:
                            self.cond.acquire()
                            self.refilling = False
                        if buf is None:
                            for r in batch:
                                r.error = -err
                        else:
                            for r in batch:
                                if r in self.waiting:
                                    r.pending = buf
                            self.waiting -= batch
                        self.cond.notify_all()
                        continue
                left = deadline - time.monotonic()
                if left <= 0 or self.server.stopping.is_set():
                    self.waiting.discard(reader)
                    raise IioError(errno.ETIMEDOUT)
                self.cond.wait(min(left, 0.5))

    def _hand_out(self, buf: memoryview) -> None:
        for r in self.waiting:
            r.pending = buf
        self.waiting.clear()
        self.cond.notify_all()


# ------------------------------------------------------------------------------------------------------------
# One client connection
# ------------------------------------------------------------------------------------------------------------
@dataclass(eq=False)
class _Client:
    server: IiodServer
    sock: socket.socket
    peer: str
    buf: bytearray = field(default_factory=bytearray)
    timeout_ms: int = 0
    opened: dict[str, _Reader] = field(default_factory=dict)
    writers: dict[str, tuple[int, int]] = field(default_factory=dict)
    host: str = ""
    idle_since: float | None = None  # time.monotonic() since when it waits for a command; None while in one
    evicted: bool = False
    _timeout: float | None = None

    # ---- I/O ---------------------------------------------------------------------------------------------------
    def send(self, data) -> None:
        try:
            self.sock.sendall(data)
        except (TimeoutError, OSError) as exc:
            raise _Drop(f"send failed ({exc.__class__.__name__})") from None

    def reply(self, value: int) -> None:
        self.send(b"%d\n" % value)

    def _set_timeout(self, seconds: float) -> None:
        if seconds != self._timeout:
            self.sock.settimeout(seconds)
            self._timeout = seconds

    def _fill(self, idle_ok: bool) -> None:
        while True:
            idle = idle_ok and not self.buf
            limit = self.server.idle_timeout_s
            if idle and limit > 0 and self.idle_since is not None:
                left = self.idle_since + limit - time.monotonic()
                if left <= 0:
                    raise _Drop(f"idle for {limit:g} s")
                self._set_timeout(min(self.server.stall_timeout_s, left))
            else:
                self._set_timeout(self.server.stall_timeout_s)
            try:
                chunk = self.sock.recv(65536)
            except TimeoutError:
                if idle and not self.server.stopping.is_set():
                    continue
                raise _Drop("stalled mid-command") from None
            except OSError as exc:
                raise _Drop(f"recv failed ({exc.__class__.__name__})") from None
            if not chunk:
                raise _Drop("evicted" if self.evicted else "disconnected")
            self.buf += chunk
            return

    def readline(self) -> bytes:
        while True:
            i = self.buf.find(b"\n")
            if i >= 0:
                line = bytes(self.buf[:i])
                del self.buf[: i + 1]
                return line.rstrip(b"\r")
            if len(self.buf) > MAX_LINE:
                raise _Drop(f"line longer than {MAX_LINE} bytes")
            self._fill(idle_ok=True)

    def readexact(self, n: int) -> bytes:
        while len(self.buf) < n:
            self._fill(idle_ok=False)
        data = bytes(self.buf[:n])
        del self.buf[:n]
        return data

    def discard(self, n: int) -> None:
        while n > 0:
            if not self.buf:
                self._fill(idle_ok=False)
            k = min(n, len(self.buf))
            del self.buf[:k]
            n -= k

    # ---- session -------------------------------------------------------------------------------------------------
    def run(self) -> None:
        bad = 0
        try:
            while not self.server.stopping.is_set():
                self.idle_since = time.monotonic()
                line = self.readline()
                self.idle_since = None
                self._set_timeout(self.server.stall_timeout_s)
                try:
                    text = line.decode("ascii")
                except UnicodeDecodeError:
                    raise _Drop("binary garbage") from None
                if any(ord(ch) < 32 and ch != "\t" for ch in text):
                    raise _Drop("control characters in command")
                words = text.split()
                if not words:
                    continue
                self.server.stats["commands"] += 1
                try:
                    keep = self.dispatch(words)
                except _Syntax:
                    bad += 1
                    self.reply(-errno.EINVAL)
                    if bad >= MAX_BAD_LINES:
                        raise _Drop(f"{bad} unparsable commands in a row") from None
                    continue
                bad = 0
                if not keep:
                    break
        except _Drop as exc:
            if self.evicted:
                log.info("iiod: closed idle client %s to make room for a new one", self.peer)
            elif str(exc) != "disconnected":
                log.warning("iiod: dropping client %s: %s", self.peer, exc)
                self.server.stats["dropped_clients"] += 1
        finally:
            self.cleanup()

    def cleanup(self) -> None:
        for name, reader in list(self.opened.items()):
            self.server.stream(name).close(reader)
        self.opened.clear()
        try:
            self.sock.close()
        except OSError:
            pass

    # ---- commands ---------------------------------------------------------------------------------------------
    def dispatch(self, w: list[str]) -> bool:
        cmd = w[0]
        if cmd not in _KEYWORDS:
            raise _Syntax
        cmd = cmd.upper()
        ctx = self.server.context
        if cmd in ("EXIT", "QUIT"):
            _expect(w, 1)
            return False
        if cmd == "HELP":
            _expect(w, 1)
            self.send(_HELP.encode())
        elif cmd == "VERSION":
            _expect(w, 1)
            self.send(VERSION_REPLY)
        elif cmd == "PRINT":
            _expect(w, 1)
            xml = self.server.xml().encode()
            self.send(b"%d\n" % len(xml) + xml + b"\n")
        elif cmd == "ZPRINT":
            _expect(w, 1)
            z = self.server.zxml()
            if z is None:
                self.reply(-errno.EINVAL)
            else:
                self.send(b"%d\n" % len(z) + z + b"\n")
        elif cmd == "TIMEOUT":
            _expect(w, 2)
            self.timeout_ms = _atoi(w[1])
            self.reply(0)
        elif cmd == "OPEN":
            if len(w) == 5 and w[4] in ("CYCLIC", "cyclic"):
                self.reply(self.open(w[1], w[2], w[3], cyclic=True))
            else:
                _expect(w, 4)
                self.reply(self.open(w[1], w[2], w[3], cyclic=False))
        elif cmd == "CLOSE":
            _expect(w, 2)
            self.reply(self.close(w[1]))
        elif cmd == "READBUF":
            _expect(w, 3)
            self.readbuf(w[1], _atoi(w[2]))
        elif cmd == "WRITEBUF":
            _expect(w, 3)
            self.writebuf(w[1], _atoi(w[2]))
        elif cmd in ("READ", "WRITE"):
            self.attr_command(cmd, w[1:])
        elif cmd == "GETTRIG":
            _expect(w, 2)
            self.reply(-errno.ENOENT if ctx.find_device(w[1]) else -errno.ENODEV)
        elif cmd == "SETTRIG":
            if len(w) not in (2, 3):
                raise _Syntax
            dev = ctx.find_device(w[1])
            self.reply(-errno.ENOENT if dev else -errno.ENODEV)
        elif cmd == "SET":
            if len(w) != 4 or w[2] not in ("BUFFERS_COUNT", "buffers_count"):
                raise _Syntax
            self.reply(self.set_buffers_count(w[1], w[3]))
        return True

    # ---- buffers -------------------------------------------------------------------------------------------------
    def open(self, dev_name: str, samples: str, mask_hex: str, cyclic: bool) -> int:
        dev = self.server.context.find_device(dev_name)
        if dev is None:
            return -errno.ENODEV
        if len(mask_hex) != dev.mask_words * 8:
            return -errno.EINVAL
        try:
            mask = int(mask_hex, 16)
        except ValueError:
            return -errno.EINVAL
        n = _atoi(samples)
        scan_bits = (1 << len(dev.scan_channels)) - 1
        mask &= scan_bits
        if n <= 0 or mask == 0:
            return -errno.EINVAL
        if n * 2 * bin(mask).count("1") > MAX_KERNEL_BUFFER_BYTES:
            return -errno.ENOMEM  # more than the Pluto's DMA buffers can hold
        if dev.id in self.opened or dev.id in self.writers:
            return -errno.EBUSY
        if dev.name == "cf-ad9361-lpc":
            if cyclic:
                return -errno.EINVAL  # cyclic buffers are for output devices
            reader = _Reader(self, mask, n)
            self.server.stream(dev.id).open(reader)
            self.opened[dev.id] = reader
            return 0
        if dev.name == "cf-ad9361-dds-core-lpc":
            self.writers[dev.id] = (mask, n)
            return 0
        return -errno.ENOENT  # no buffer on this device

    def close(self, dev_name: str) -> int:
        dev = self.server.context.find_device(dev_name)
        if dev is None:
            return -errno.ENODEV
        if dev.id in self.opened:
            self.server.stream(dev.id).close(self.opened.pop(dev.id))
            return 0
        if dev.id in self.writers:
            del self.writers[dev.id]
            return 0
        return -errno.ENXIO

    def readbuf(self, dev_name: str, nbytes: int) -> None:
        dev = self.server.context.find_device(dev_name)
        if dev is None:
            return self.reply(-errno.ENODEV)
        reader = self.opened.get(dev.id)
        if reader is None:
            return self.reply(-errno.EBADF)
        stream = self.server.stream(dev.id)
        sample_size = stream.sample_size
        if nbytes < sample_size:
            return self.reply(0)
        remaining = nbytes
        first = True
        timeout = self.server.buffer_timeout(self.timeout_ms)
        while remaining >= sample_size:
            try:
                buf = stream.next_buffer(reader, timeout)
            except IioError as exc:
                if exc.code == errno.ENODEV:  # the device vanished (USB): the network link goes with it
                    raise _Drop(f"device gone ({exc})") from None
                return self.reply(-exc.code)
            n = min(len(buf), remaining)
            head = b"%d\n" % n
            if first:
                words = dev.mask_words
                head += b"".join(b"%08x" % (stream.mask >> (32 * i) & 0xFFFFFFFF)
                                 for i in reversed(range(words))) + b"\n"
                first = False
            self.send(head)
            self.send(buf[:n])
            stream.stats.delivered += 1
            remaining -= n
        if 0 < remaining < nbytes:
            self.reply(0)

    def writebuf(self, dev_name: str, nbytes: int) -> None:
        dev = self.server.context.find_device(dev_name)
        if dev is None:
            return self.reply(-errno.ENODEV)
        if dev.id not in self.writers:
            return self.reply(-errno.EBADF)
        mask, _ = self.writers[dev.id]
        if nbytes < 2 * bin(mask).count("1"):
            return self.reply(0)
        self.reply(0)
        self.discard(nbytes)  # no transmit path in the emulated world
        self.reply(nbytes)

    def set_buffers_count(self, dev_name: str, value: str) -> int:
        dev = self.server.context.find_device(dev_name)
        if dev is None:
            return -errno.ENODEV
        try:
            n = int(value)
        except ValueError:
            return -errno.EINVAL
        if n < 1:
            return -errno.EINVAL
        if dev.name != "cf-ad9361-lpc":
            return 0 if dev.buffer_attrs else -errno.ENOENT
        stream = self.server.stream(dev.id)
        with stream.cond:
            if stream.readers:
                return -errno.EBUSY  # kernel buffers cannot be re-allocated while the buffer is enabled
            stream.buffers_count = n
        return 0

    # ---- attributes ------------------------------------------------------------------------------------------
    def attr_command(self, cmd: str, w: list[str]) -> None:
        """READ/WRITE dev [DEBUG|BUFFER|INPUT ch|OUTPUT ch] [attr] (WRITE: … nbytes)."""
        if not w:
            raise _Syntax
        dev = self.server.context.find_device(w[0])
        rest = w[1:]
        length = None
        if cmd == "WRITE":
            if not rest:
                raise _Syntax
            length = _atoi(rest[-1])
            rest = rest[:-1]
        kind, chan_sel, attr = "device", None, None
        if rest and rest[0] in ("DEBUG", "debug", "BUFFER", "buffer"):
            kind = rest[0].lower()
            rest = rest[1:]
        elif rest and rest[0] in ("INPUT", "input", "OUTPUT", "output"):
            if len(rest) < 2:
                raise _Syntax
            kind, chan_sel = "channel", (rest[1], rest[0][0] in "oO")
            rest = rest[2:]
        if len(rest) > 1:
            raise _Syntax
        attr = rest[0] if rest else None

        if cmd == "WRITE":
            if length is None or length < 0 or length > MAX_ATTR_WRITE:
                raise _Drop(f"attribute write of {length} bytes")
            payload = self.readexact(length)
            self.reply(self.server.write_attr(dev, kind, chan_sel, attr, payload))
            return
        code, data = self.server.read_attr(dev, kind, chan_sel, attr)
        if code < 0:
            self.reply(code)
        else:
            self.send(b"%d\n" % len(data) + data + b"\n")


class _Syntax(Exception):
    """A command iiod's grammar does not accept (answered with -EINVAL, as yyerror does)."""


_KEYWORDS = {k for w in ("VERSION", "PRINT", "ZPRINT", "EXIT", "QUIT", "HELP", "TIMEOUT", "OPEN", "CLOSE", "READ",
                         "READBUF", "WRITEBUF", "WRITE", "SETTRIG", "GETTRIG", "SET") for k in (w, w.lower())}


def _expect(w: list[str], n: int) -> None:
    if len(w) != n:
        raise _Syntax


def _atoi(text: str) -> int:
    """C ``atol``: leading decimal digits, 0 when there are none."""
    s = text.strip()
    sign = -1 if s[:1] == "-" else 1
    s = s.lstrip("+-")
    digits = ""
    for ch in s:
        if not ch.isdigit():
            break
        digits += ch
    return sign * int(digits) if digits else 0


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

"""One client connection of the virtual Pluto's iiod server (:mod:`rf_emulator.iiod`): its command parser and
handlers, as iiod's own (libiio 0.24/0.25 protocol)."""

from __future__ import annotations

import errno
import logging
import socket
import time
from dataclasses import dataclass, field
from typing import TYPE_CHECKING

from rf_emulator.iio_context import IioError
from rf_emulator.iiod_protocol import (
    _HELP,
    _KEYWORDS,
    MAX_ATTR_WRITE,
    MAX_BAD_LINES,
    MAX_KERNEL_BUFFER_BYTES,
    MAX_LINE,
    VERSION_REPLY,
    _atoi,
    _Drop,
    _expect,
    _Syntax,
)
from rf_emulator.iiod_stream import _Reader

if TYPE_CHECKING:  # annotations only
    from rf_emulator.iiod import IiodServer


log = logging.getLogger("rf_emulator.iiod")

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
        if dev.name == "cf-ad9361-lpc" or dev.source is not None:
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



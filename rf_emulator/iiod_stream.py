"""Sample streams of the virtual Pluto's iiod server (:mod:`rf_emulator.iiod`): the DMA's sample-interleaved int16
layout (:func:`pack_samples`) and one open RX buffer's capture pipeline (:class:`_RxStream`)."""

from __future__ import annotations

import errno
import logging
import threading
import time
from collections import deque
from dataclasses import dataclass
from typing import TYPE_CHECKING

import numpy as np

from rf_emulator.iio_context import IioDevice, IioError
from rf_emulator.iiod_protocol import _device_gone

if TYPE_CHECKING:  # annotations only
    from rf_emulator.iiod import IiodServer
    from rf_emulator.iiod_client import _Client


log = logging.getLogger("rf_emulator.iiod")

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
        if self.server.realtime and self.dev.source is None:  # a device with its own source has its own queue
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
        if self.dev.source is not None:  # the baselines' array (rf_emulator.array_device): its queued windows
            buf = self.dev.source.read(mask, samples)
            self.stats.captured += 1
            return buf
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
                    if self.server.realtime and self.dev.source is None:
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



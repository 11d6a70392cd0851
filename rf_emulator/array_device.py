"""The baselines' wideband array as an IIO device of the virtual iiod context: ``lawnhil-array`` (docs/baselines.md).

A real N-element array at 61.44 MS/s would be N/2 phase-locked AD9361s behind one capture core, as ADI's FMCOMMS5
(two AD9361 → one ``cf-ad9361-lpc`` with eight scan elements). The device here follows that layout: scan elements
``voltage0 … voltage(2N−1)`` = I and Q of element 0, I and Q of element 1, …, each ``le:S12/16>>0`` (12-bit values
in int16, sample-interleaved, as the Pluto's DMA), one kernel buffer = one SRS symbol window (CP + N_FFT samples).

It is triggered, not free-running: at each narrowband capture the world synthesises the first SRS occasion at or
after the capture's start (``rf_emulator.wideband``) and queues it here (:meth:`ArraySource.push`); each ``READBUF``
hands out the oldest queued window. Device attributes (read-only): ``sampling_frequency`` (S/s), ``elements``,
``buffer_samples`` (the window length a buffer must have), ``window_slot`` (absolute slot number on the gNB grid of
the window last handed out, −1 before any: what a receiver synchronised to the cell knows from its SFN and slot
timing), ``pending`` (windows queued), ``dropped`` (windows lost because the queue was full, :data:`QUEUE_LIMIT`).
In lockstep an empty queue answers ``-EAGAIN`` at once; in real time a refill waits for the next window.
"""

from __future__ import annotations

import errno
import threading
from collections import deque

import numpy as np

from rf_emulator.iio_context import IioAttr, IioChannel, IioDevice, IioError

DEVICE_NAME = "lawnhil-array"
QUEUE_LIMIT = 8  # windows held for a reader that does not keep up; the oldest is dropped beyond it
FULL_SCALE = 2047  # 12-bit values, as the AD9361's ADC


class ArraySource:
    """The queue of wideband windows behind the ``lawnhil-array`` device.

    Parameters
    ----------
    elements : N, the array's element count; samples : the window length (CP + N_FFT); sample_rate : S/s;
    lsb_w : √W per least significant bit (the fixed receive gain: the world sets it so that thermal noise is
        2 LSB rms per I/Q component); realtime : whether a refill waits for the next window (else ``EAGAIN``).
    """

    def __init__(self, elements: int, samples: int, sample_rate: float, lsb_w: float, realtime: bool = False,
                 wait_s: float = 5.0):  # fmt: skip
        self.elements = int(elements)
        self.samples = int(samples)
        self.sample_rate = float(sample_rate)
        self.lsb_w = float(lsb_w)
        self.realtime = bool(realtime)
        self.wait_s = float(wait_s)
        self._queue: deque[tuple[int, np.ndarray]] = deque()
        self._cond = threading.Condition()
        self.window_slot = -1
        self.pushed = 0
        self.dropped = 0
        self.clipped = 0  # I/Q values saturated at ±2047/−2048

    def quantise(self, y: np.ndarray) -> np.ndarray:
        """(N, L) complex √W → (L, 2N) int16 in DMA order (per sample I0 Q0 I1 Q1 …), 12-bit saturated."""
        y = np.asarray(y)
        if y.shape != (self.elements, self.samples):
            raise ValueError(f"{DEVICE_NAME}: window of shape {y.shape}, expected {(self.elements, self.samples)}")
        f = np.empty((self.samples, self.elements, 2))
        f[..., 0] = y.real.T / self.lsb_w
        f[..., 1] = y.imag.T / self.lsb_w
        np.rint(f, out=f)
        self.clipped += int(np.count_nonzero((f > FULL_SCALE) | (f < -FULL_SCALE - 1)))
        np.clip(f, -FULL_SCALE - 1, FULL_SCALE, out=f)
        return f.reshape(self.samples, 2 * self.elements).astype("<i2")

    def push(self, slot_k: int, y: np.ndarray) -> None:
        """Queue the window of absolute slot ``slot_k`` ((N, L) complex √W at the element ports)."""
        raw = self.quantise(y)
        with self._cond:
            if len(self._queue) >= QUEUE_LIMIT:
                self._queue.popleft()
                self.dropped += 1
            self._queue.append((int(slot_k), raw))
            self.pushed += 1
            self._cond.notify_all()

    @property
    def pending(self) -> int:
        with self._cond:
            return len(self._queue)

    def read(self, mask: int, samples: int) -> memoryview:
        """The next window's scan elements of ``mask`` (bit i: ``voltage{i}``), packed per sample."""
        if samples != self.samples:
            raise IioError(errno.EINVAL, f"{DEVICE_NAME}: a buffer is one window of {self.samples} samples")
        with self._cond:
            if not self._queue and self.realtime:
                self._cond.wait_for(lambda: bool(self._queue), timeout=self.wait_s)
            if not self._queue:
                raise IioError(errno.EAGAIN, f"{DEVICE_NAME}: no window queued")
            slot, raw = self._queue.popleft()
            self.window_slot = slot
        cols = [i for i in range(2 * self.elements) if mask >> i & 1]
        out = raw if len(cols) == raw.shape[1] else np.ascontiguousarray(raw[:, cols])
        return memoryview(out).cast("B")


def array_device(source: ArraySource, dev_id: str = "iio:device5") -> IioDevice:
    """The ``lawnhil-array`` IIO device over ``source`` (module docstring)."""
    rate = str(int(round(source.sample_rate)))

    def ro(name: str, read) -> IioAttr:
        return IioAttr(name, read, None, name)

    chans = [IioChannel(f"voltage{i}", False, [IioAttr("sampling_frequency", lambda: rate, None,
                                                       "in_voltage_sampling_frequency")],
                        scan_index=i, scan_format="le:S12/16>>0") for i in range(2 * source.elements)]  # fmt: skip
    attrs = [ro("sampling_frequency", lambda: rate), ro("elements", lambda: str(source.elements)),
             ro("buffer_samples", lambda: str(source.samples)), ro("window_slot", lambda: str(source.window_slot)),
             ro("pending", lambda: str(source.pending)), ro("dropped", lambda: str(source.dropped))]  # fmt: skip
    return IioDevice(dev_id, DEVICE_NAME, channels=chans, attrs=attrs, source=source)

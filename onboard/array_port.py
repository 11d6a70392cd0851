"""The baselines' wideband array port: one SRS symbol window per buffer from an IIO device, read with libiio.

The device (``[baselines] device``, default ``lawnhil-array``; docs/baselines.md) has 2N scan elements, I and Q
of each element in turn (``voltage0`` = I of element 0, ``voltage1`` = its Q, …), 12-bit values in int16, and the
device attributes ``sampling_frequency``, ``elements``, ``buffer_samples`` (the window length) and ``window_slot``
(absolute slot number on the cell's grid of the window just read). ``ArrayPort(uri).read()`` refills one buffer and
returns ``ArrayWindow(samples (N, L) complex 12-bit values, slot)``; a refused refill (no window queued: the device
answers ``EAGAIN``) returns None.

pylibiio 0.25 frees a buffer with a pointer into its context: the buffer is released first (:meth:`close`), while the
context lives (as ``onboard.sdr`` does for the Pluto).
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np


class ArrayPortError(RuntimeError):
    """The array device is missing or does not look like one (names the URI and what is wrong)."""


@dataclass(frozen=True)
class ArrayWindow:
    samples: np.ndarray  # (N, L) complex, 12-bit sample values
    slot: int  # absolute slot on the cell's grid


class ArrayPort:
    """An N-element wideband array behind libiio's ``iio`` module (``ip:HOST[:PORT]``, ``usb:``, ``local:``)."""

    def __init__(self, uri: str, device: str = "lawnhil-array"):
        import iio

        self.uri = uri
        try:
            self.ctx = iio.Context(uri)
        except Exception as exc:  # noqa: BLE001 - libiio raises OSError or a bare Exception
            raise ArrayPortError(f"baselines array {uri}: cannot open the IIO context: {exc}") from None
        self.dev = self.ctx.find_device(device)
        if self.dev is None:
            names = ", ".join(d.name or d.id for d in self.ctx.devices)
            raise ArrayPortError(f"baselines array {uri}: no IIO device {device!r} (devices: {names})")
        try:
            self.elements = int(self.dev.attrs["elements"].value)
            self.samples = int(self.dev.attrs["buffer_samples"].value)
            self.sample_rate = float(self.dev.attrs["sampling_frequency"].value)
        except (KeyError, ValueError, OSError) as exc:
            raise ArrayPortError(f"baselines array {uri}: device {device!r} lacks elements / buffer_samples / "
                                 f"sampling_frequency ({exc})") from None  # fmt: skip
        chans = sorted((c for c in self.dev.channels if c.scan_element and not c.output), key=lambda c: c.index)
        if len(chans) != 2 * self.elements:
            raise ArrayPortError(f"baselines array {uri}: {len(chans)} scan elements for {self.elements} elements "
                                 "(expected I and Q of each)")  # fmt: skip
        for c in chans:
            c.enabled = True
        self.buffer = iio.Buffer(self.dev, self.samples)
        self.windows = 0
        self.refused = 0

    def read(self) -> ArrayWindow | None:
        """The next window, or None when the device has none (``EAGAIN``, counted in ``refused``)."""
        try:
            self.buffer.refill()
        except OSError:
            self.refused += 1
            return None
        raw = np.frombuffer(bytes(self.buffer.read()), dtype="<i2").reshape(self.samples, self.elements, 2)
        z = (raw[..., 0] + 1j * raw[..., 1]).T.astype(np.complex128)
        self.windows += 1
        return ArrayWindow(np.ascontiguousarray(z), int(self.dev.attrs["window_slot"].value))

    def close(self) -> None:
        """Release the buffer (before the context)."""
        buf, self.buffer = getattr(self, "buffer", None), None
        if buf is not None:
            try:
                buf.cancel()
            except Exception:  # noqa: BLE001
                pass
            del buf

"""``TimeHistory``: the newest rows of a telemetry stream in time order (the vehicle port's position and attitude
histories, for interpolation at a measurement's vehicle time)."""

from __future__ import annotations

import numpy as np

__all__ = ["TimeHistory"]


class TimeHistory:
    """The newest ``size`` rows (t, …) of a telemetry stream in time order, appended in amortised O(1).

    A row not newer than the last is dropped, unless it is more than 5 s older: the autopilot rebooted (its
    ``time_boot_ms`` restarted), and the history starts again.
    """

    def __init__(self, size: int, width: int):
        self._size = size
        self._buf = np.empty((2 * size, width))  # live rows [_i0, _i1)
        self._i0 = self._i1 = 0

    @property
    def rows(self) -> np.ndarray:
        return self._buf[self._i0 : self._i1]

    def last(self) -> np.ndarray | None:
        return self._buf[self._i1 - 1] if self._i1 > self._i0 else None

    def append(self, row) -> bool:
        """Add a row (its first value the time, s); False when it was dropped as not newer."""
        last = self.last()
        if last is not None and row[0] <= last[0]:
            if row[0] >= last[0] - 5.0:
                return False
            self._i0 = self._i1 = 0
        if self._i1 == self._buf.shape[0]:  # keep the newest `size` rows
            self._buf[: self._size] = self._buf[self._i1 - self._size : self._i1].copy()
            self._i0, self._i1 = 0, self._size
        self._buf[self._i1] = row
        self._i1 += 1
        self._i0 = max(self._i0, self._i1 - self._size)
        return True

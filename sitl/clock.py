"""The simulation clock: stepped by a caller (lockstep) or paced to the wall clock with a speed-up.

Simulation time advances only in whole quanta of ``quantum_s`` whatever the mode, so the trajectory is the
same to the bit in lockstep and paced runs (the wall clock only decides *when* a quantum is computed, never
what it computes).  Nothing in lockstep reads the wall clock.
"""

from __future__ import annotations

import time


class SimClock:
    """Simulation time in seconds.

    Parameters
    ----------
    speedup : float or None
        None: lockstep (``advance`` returns at once).  A number: paced, ``speedup`` simulated seconds per wall
        second (0.01..10000).
    quantum_s : float
        Granularity of pacing, s of simulation time (multiple of the 1/400 s physics step).
    """

    def __init__(self, speedup: float | None = None, quantum_s: float = 0.01):
        if speedup is not None and not 0.01 <= speedup <= 10000.0:
            raise ValueError(f"speedup: {speedup} out of 0.01..10000")
        if not 0.0025 <= quantum_s <= 1.0:
            raise ValueError(f"quantum_s: {quantum_s} out of 0.0025..1 s")
        self.speedup = speedup
        self.quantum_s = quantum_s
        self.t = 0.0
        self._n = 0
        self._wall0 = None

    @property
    def paced(self) -> bool:
        return self.speedup is not None

    def next_tick(self) -> float:
        """Sim time at the end of the next quantum; in paced mode sleeps until the wall clock reaches it."""
        self._n += 1
        target = self._n * self.quantum_s
        if self.speedup is not None:
            if self._wall0 is None:
                self._wall0 = time.monotonic()
            delay = self._wall0 + target / self.speedup - time.monotonic()
            if delay > 0:
                time.sleep(delay)
        self.t = target
        return target

    def lag_s(self) -> float:
        """How far (sim seconds) the paced clock lags the wall clock (0 in lockstep)."""
        if self.speedup is None or self._wall0 is None:
            return 0.0
        return max(0.0, (time.monotonic() - self._wall0) * self.speedup - self.t)

"""Fine synchronisation: following the SRS occasions n_q = n_sync + q·T_per − ε̃(q) (paper §IV-C).

The paper filters the residual error of the strongest component, ε̃(q) = β ε̂(q) + (1 − β) ε̃(q−1). Here the
filtered quantity is the total offset of the reference arrival from the grid n_sync + q·T_per (the window's own
position plus the measured ε̂), which is the paper's recursion written for a window that already follows the
track; an optional second gain ``beta_rate`` also learns the per-occasion drift (UE/UAV clock drift), so a
steady drift leaves no lag. After ``max_misses`` consecutive occasions without an accepted detection the track is
lost and the receiver re-acquires.
"""

from __future__ import annotations

from dataclasses import dataclass


@dataclass
class Tracker:
    """Track of one subband on one antenna.

    Parameters
    ----------
    period : float
        T_per in samples (T_SRS slots × samples per slot).
    beta : float
        β ∈ [0, 1], weight of the newest timing measurement.
    beta_rate : float
        Gain of the drift estimate (0 gives the paper's first-order filter).
    max_misses : int
        Consecutive occasions without detection before the track is declared lost.
    """

    period: float
    beta: float = 0.5
    beta_rate: float = 0.05
    max_misses: int = 8
    position: float = 0.0
    rate: float = 0.0
    misses: int = 0
    locked: bool = False
    occasions: int = 0

    def __post_init__(self) -> None:
        if not 0.0 <= self.beta <= 1.0:
            raise ValueError(f"Tracker.beta = {self.beta}: β must be in [0, 1] (paper §IV-C)")
        if not 0.0 <= self.beta_rate <= 1.0:
            raise ValueError(f"Tracker.beta_rate = {self.beta_rate}: must be in [0, 1]")
        if self.period <= 0:
            raise ValueError(f"Tracker.period = {self.period}: must be positive (samples)")
        if self.max_misses < 0:
            raise ValueError(f"Tracker.max_misses = {self.max_misses}: must be >= 0")

    def start(self, arrival: float) -> None:
        """Lock on an accepted occasion whose reference arrival is ``arrival`` (absolute samples); the next
        occasion is expected one period later."""
        self.position = float(arrival) + self.period
        self.rate = 0.0
        self.misses = 0
        self.locked = True
        self.occasions = 1

    def window(self) -> int:
        """Integer sample where the current occasion's reference is expected (the window start)."""
        return round(self.position)

    def predicted(self, k: int) -> int:
        """Window of the k-th occasion after the current one, with no further correction."""
        return round(self.position + k * (self.period + self.rate))

    def update(self, arrival: float | None) -> bool:
        """Close the current occasion: ``arrival`` is the measured reference arrival (window + ε̂), or None if
        nothing was accepted. Returns False when the track has just been lost."""
        if not self.locked:
            raise RuntimeError("Tracker.update on a track that is not locked")
        self.occasions += 1
        if arrival is None:
            self.misses += 1
            if self.misses > self.max_misses:
                self.locked = False
                return False
        else:
            residual = float(arrival) - self.position
            self.position += self.beta * residual
            self.rate += self.beta_rate * residual
            self.misses = 0
        self.position += self.period + self.rate
        return True

    def run(self, arrivals: list[float], windows: list[int] | None = None, tolerance: int = 0) -> int:
        """Close consecutive occasions at once: ``arrivals[i]`` is the measured reference arrival of the i-th, or
        NaN when nothing was accepted. Returns how many were consumed: all of them, or up to and including the
        one at which the track was lost (then ``locked`` is False).

        With ``windows`` (the window each arrival was measured in, extrapolated ahead), consumption also stops
        before the first occasion whose window is more than ``tolerance`` samples from the one the track, updated
        occasion by occasion, predicts (:meth:`window`): that occasion has to be measured again where the track
        now expects it."""
        if not self.locked:
            raise RuntimeError("Tracker.run on a track that is not locked")
        pos, rate, misses = self.position, self.rate, self.misses
        beta, beta_rate, period, max_misses = self.beta, self.beta_rate, self.period, self.max_misses
        used = 0
        for i, arrival in enumerate(arrivals):
            if windows is not None and abs(round(pos) - windows[i]) > tolerance:
                break
            used += 1
            if arrival != arrival:  # NaN: missed occasion
                misses += 1
                if misses > max_misses:
                    self.locked = False
                    break
            else:
                residual = arrival - pos
                pos += beta * residual
                rate += beta_rate * residual
                misses = 0
            pos += period + rate
        self.position, self.rate, self.misses = pos, rate, misses
        self.occasions += used
        return used

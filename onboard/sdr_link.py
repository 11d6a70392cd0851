"""Riding out a lost SDR (a USB disconnect of the Pluto): the flight's ``rx()`` with recovery.

:meth:`SdrLink.rx` is ``sdr.rx()`` that never raises for a device error: it returns None instead, counts it and
keeps the state of the outage. One failed ``rx()`` is a lost buffer (an overflow: the next one usually works).
From the second failure in a row the SDR is *down*: the outage is timed on the onboard clock (vehicle time;
before any vehicle time, one turn counts as one second), and

* an SDR opened from a URI (``ip:…``) is closed and opened again from that URI (``reopen``) at
  :data:`REOPEN_AFTER_S` of outage, then every :data:`REOPEN_EVERY_S` — the device comes back with default
  settings, so ``reopen`` also writes the mission's radio settings again;
* an injected SDR object (the harness's in-process virtual Pluto, a test double) cannot be re-opened: ``rx()`` is
  simply tried again on the same object every turn (in lockstep each call is also what moves the world on).

After ``lost_s`` down (``safety.sdr_lost_s``) :attr:`SdrLink.lost` turns true: the flight ends the search (RTL,
reason ``SDR lost``). The first buffer that arrives ends the outage. ``StopIteration``/``EOFError`` (a recording's
end) pass through: they are not device errors.
"""

from __future__ import annotations

from collections.abc import Callable

__all__ = ["REOPEN_AFTER_S", "REOPEN_EVERY_S", "SdrLink"]

REOPEN_AFTER_S = 1.0  # first re-open this long into an outage (s, onboard clock)
REOPEN_EVERY_S = 4.0  # then every this long


class SdrLink:
    """``rx()`` with failure counting, outage timing and re-opening (see the module docstring).

    Parameters
    ----------
    sdr : the SDR object (``rx()``)
    reopen : callable() → a new SDR object (opened from the URI and configured), or None for an injected object
    lost_s : outage length (s) after which :attr:`lost` is true
    on_event : callable(message, level) for the log; ``on_text(severity, text)`` for the ground station
    """

    def __init__(self, sdr, reopen: Callable | None = None, lost_s: float = 30.0,
                 on_event: Callable | None = None, on_text: Callable | None = None):  # fmt: skip
        self.sdr = sdr
        self.reopen_fn = reopen
        self.lost_s = lost_s
        self.on_event, self.on_text = on_event, on_text
        self.errors = 0  # failed rx() calls
        self.consecutive = 0
        self.reopens = 0  # re-open attempts
        self.outages = 0
        self.down_since: float | None = None  # clock value at the first failure of the current outage
        self._next_reopen: float | None = None
        self.lost = False
        self.last_error = ""

    @property
    def down(self) -> bool:
        return self.consecutive >= 2

    def down_for(self, t: float) -> float:
        return 0.0 if self.down_since is None or not self.down else max(0.0, t - self.down_since)

    def _say(self, msg: str, level: str, severity: int | None = None, text: str | None = None) -> None:
        if self.on_event is not None:
            self.on_event(msg, level)
        if severity is not None and self.on_text is not None:
            self.on_text(severity, text[:50])

    def rx(self, t: float):
        """One buffer list from the SDR, or None when it failed; ``t`` is the onboard clock (s)."""
        try:
            bufs = self.sdr.rx()
        except (StopIteration, EOFError):
            raise
        except Exception as e:  # noqa: BLE001 - any device error (OSError, TimeoutError, iio errors …)
            self._failed(t, e)
            return None
        if self.consecutive:
            if self.down:
                d = self.down_for(t)
                self._say(f"SDR back after {d:.1f} s ({self.consecutive} failed rx, {self.reopens} re-opens so far)",
                          "info", 6, f"SRS: SDR back after {d:.0f} s")  # fmt: skip
            self.consecutive, self.down_since, self._next_reopen, self.lost = 0, None, None, False
        return bufs

    def _failed(self, t: float, e: Exception) -> None:
        self.errors += 1
        self.consecutive += 1
        self.last_error = f"{type(e).__name__}: {e}"
        if self.consecutive == 1:
            self.down_since = t
            self._say(f"SDR buffer lost: {self.last_error}", "warning")
            return
        if self.consecutive == 2:
            self.outages += 1
            self._next_reopen = self.down_since + REOPEN_AFTER_S
            self._say(f"SDR down ({self.last_error}): reconnecting", "warning", 4, "SRS: SDR lost, reconnecting")
        down = self.down_for(t)
        if not self.lost and down >= self.lost_s:
            self.lost = True
            self._say(f"SDR lost for {down:.1f} s ({self.errors} errors): giving up", "error", 3,
                      f"SRS: SDR lost for {down:.0f} s")  # fmt: skip
        if self.reopen_fn is not None and self._next_reopen is not None and t >= self._next_reopen:
            self._next_reopen = t + REOPEN_EVERY_S
            self.reopens += 1
            try:
                self.sdr = self.reopen_fn()
            except Exception as exc:  # noqa: BLE001 - still gone: try again later
                self._say(f"SDR re-open {self.reopens} failed: {type(exc).__name__}: {exc}", "warning")
            else:
                self._say(f"SDR re-opened (attempt {self.reopens})", "info")

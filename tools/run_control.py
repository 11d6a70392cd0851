"""A run's progress line and its signals: what `hil run` shows while it flies and how Ctrl-C / SIGTERM end it.

:class:`Progress` reads onboard's GCS telemetry (loopback UDP) into one status line; :class:`interruptible` turns
SIGINT/SIGTERM into :class:`Interrupted` at the run's next safe point, so both MCAP logs are finished and a summary
written. Used by :mod:`tools.runner` (which re-exports every name) and :mod:`tools.cmd_run`.
"""

from __future__ import annotations

import json
import math
import signal
import socket
import sys
import threading
import time

__all__ = ["Interrupted", "Progress", "interruptible"]

# ------------------------------------------------------------------------------------------------------------
# progress


class Progress:
    """One status line: sim time, mission phase, UEs found, real-time factor (from onboard's GCS telemetry).

    The GCS datagrams are read non-blocking on a loopback UDP socket; on a terminal the line is redrawn in
    place, otherwise a line is printed every ``every_s`` of sim time. Display only: nothing here feeds back.
    """

    def __init__(self, stream=sys.stderr, every_s: float = 30.0, enabled: bool = True):
        self.stream = stream
        self.enabled = enabled
        self.tty = enabled and hasattr(stream, "isatty") and stream.isatty()
        self.every_s = every_s
        self.sock = socket.socket(socket.AF_INET, socket.SOCK_DGRAM)
        self.sock.bind(("127.0.0.1", 0))
        self.sock.setblocking(False)
        self.addr = f"127.0.0.1:{self.sock.getsockname()[1]}"
        self.phase = "-"
        self.found = 0
        self.n_ues = 0
        self.last_print = -math.inf
        self.wall0 = time.perf_counter()
        self.last: dict | None = None

    def poll(self) -> None:
        while True:
            try:
                data = self.sock.recv(65536)
            except (BlockingIOError, OSError):
                return
            try:
                msg = json.loads(data)
            except ValueError:
                continue
            if not isinstance(msg, dict) or msg.get("v") != 1:
                continue
            self.last = msg
            self.phase = str(msg.get("phase", self.phase))
            ues = msg.get("ues") or []
            self.n_ues = len(ues)
            self.found = sum(1 for u in ues if u.get("found"))

    def update(self, t: float) -> None:
        self.poll()  # also when quiet: the live view reads ``last``
        if not self.enabled:
            return
        if not self.tty and t - self.last_print < self.every_s:
            return
        self.last_print = t
        wall = time.perf_counter() - self.wall0
        rtf = t / wall if wall > 0 else float("nan")
        line = f"t {t:7.1f} s  phase {self.phase:<14} UEs found {self.found}/{self.n_ues}  {rtf:6.1f}x real time"
        if self.tty:
            self.stream.write("\r" + line)
        else:
            self.stream.write(line + "\n")
        self.stream.flush()

    def close(self) -> None:
        if self.tty:
            self.stream.write("\n")
        self.sock.close()


# ------------------------------------------------------------------------------------------------------------
# signals: SIGINT / SIGTERM end a run with its logs finished and a summary


class Interrupted(BaseException):  # noqa: N818 - a control-flow signal like KeyboardInterrupt, not an error
    """Raised in the main thread by SIGINT or SIGTERM during :func:`run` (see :func:`interruptible`).

    A ``BaseException``, so that no ``except Exception`` of the onboard stack swallows it; :func:`run` catches it,
    finishes both MCAP logs (footer, summary section, index: readable by any MCAP reader) and writes
    summary.json with ``completed: false``, ``interrupted`` and the reason in ``note``.
    """

    def __init__(self, signum: int):
        self.signum = int(signum)
        self.signal_name = signal.Signals(self.signum).name
        super().__init__(f"interrupted by {self.signal_name}")

    @property
    def exit_code(self) -> int:
        """128 + the signal number, as a shell reports a process ended by it (130 SIGINT, 143 SIGTERM)."""
        return 128 + self.signum


class interruptible:  # noqa: N801 - used as a context manager, like contextlib's
    """Within the block, SIGINT and SIGTERM end the run at the next safe point.

    The handler only records the signal; :meth:`check` (called between world steps, from the capture callback,
    and by the subprocess supervisor) raises :class:`Interrupted` there, never in the middle of a log write. A
    second signal before a safe point is reached raises at once (a run stuck elsewhere can still be stopped).
    """

    SIGNALS = (signal.SIGINT, signal.SIGTERM)
    pending: int | None = None

    def __enter__(self):
        self._old = {}
        interruptible.pending = None
        if threading.current_thread() is threading.main_thread():
            for s in self.SIGNALS:
                self._old[s] = signal.signal(s, self._on_signal)
        return self

    @staticmethod
    def _on_signal(signum, frame):
        if interruptible.pending is not None:
            raise Interrupted(signum)
        interruptible.pending = signum

    @staticmethod
    def check() -> None:
        """Raise :class:`Interrupted` if a signal arrived (and forget it: the run is ending)."""
        if interruptible.pending is not None and threading.current_thread() is threading.main_thread():
            signum, interruptible.pending = interruptible.pending, None
            raise Interrupted(signum)

    def __exit__(self, *exc):
        for s, h in self._old.items():
            signal.signal(s, h)
        interruptible.pending = None
        return False

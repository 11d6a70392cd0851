"""The iiod wire protocol of the virtual Pluto's server (:mod:`rf_emulator.iiod`): its limits, its grammar's
helpers (:func:`_atoi` is C ``atol``), the reasons a client is dropped."""

from __future__ import annotations

import errno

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


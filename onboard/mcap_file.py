"""Crash-safe MCAP files: written so a process killed at any moment leaves a file the plain reader reads, and a
reader that recovers whatever a cut-short file holds (design.md, Logs: "A file cut short by a crash stays readable
up to its last chunk"; docs/mission.md, "Log durability").

Writing (:class:`CrashSafeSink`, the output stream given to ``mcap.writer.Writer``): every ``Writer.flush()``
writes the bytes written so far with ``os.pwrite`` (no user-space buffer) followed by a *provisional tail* — a
DataEnd record, a Footer with ``summary_start = 0`` ("no summary") and the closing magic. The file on disk is
then a complete MCAP file without summary, which ``mcap.reader.make_reader(f).iter_messages()`` reads linearly
(MCAP spec, Footer: a zero summary start means there is no summary section). The next write overwrites the tail;
``close()`` writes the real DataEnd, summary and footer in its place, so the finished file has exactly the bytes
a plain ``Writer`` on an ordinary file writes: when data reaches the disk never changes what the file holds.

:meth:`CrashSafeSink.snapshot` additionally puts the chunk still being filled on disk as a provisional chunk
record (then the tail) after the committed bytes, without ending it: the next commit overwrites it. A writer
calls it by wall time, so a kill loses at most that much even while chunks end by sim time or size only.

Reading (:func:`scan`, :func:`iter_recovered`): a file with a summary is complete; one whose footer says "no
summary", or that has no footer at all (killed in the middle of a write, or written by an older version), is
read record by record from the start, stopping cleanly at the first unfinished record.
"""

from __future__ import annotations

import os
import struct
import zlib
from collections.abc import Iterator
from dataclasses import dataclass
from pathlib import Path

import zstandard
from mcap.data_stream import RecordBuilder
from mcap.exceptions import InvalidMagic, McapError
from mcap.opcode import Opcode
from mcap.records import Channel, Chunk, DataEnd, Footer, Message
from mcap.stream_reader import StreamReader

__all__ = ["CrashSafeSink", "LogStatus", "iter_recovered", "scan"]

MAGIC = b"\x89MCAP0\r\n"  # MCAP spec, Magic
FOOTER_LEN = 1 + 8 + 8 + 8 + 4  # opcode, record length, summary_start, summary_offset_start, summary_crc


def _tail() -> bytes:
    b = RecordBuilder()
    DataEnd(data_section_crc=0).write(b)
    Footer(summary_start=0, summary_offset_start=0, summary_crc=0).write(b)
    return b.end() + MAGIC


TAIL = _tail()


class CrashSafeSink:
    """The output stream of an ``mcap.writer.Writer`` that keeps the file on disk a readable MCAP file.

    ``write`` only buffers; ``flush`` (called by ``Writer.flush()``) commits the buffer and the provisional tail;
    ``close`` (after ``Writer.finish()``) commits the final bytes and cuts the file there. Not thread-safe: the
    caller serialises writer calls as it already must for the ``Writer``.
    """

    def __init__(self, path: str | Path):
        self.path = Path(path)
        self._fd = os.open(self.path, os.O_WRONLY | os.O_CREAT | os.O_TRUNC, 0o644)
        self._pos = 0  # bytes committed (final bytes; the provisional part follows them)
        self._pending = bytearray()
        self._size = 0  # bytes on disk
        self.commits = 0
        self.snapshots = 0
        self.closed = False

    # the stream interface the Writer uses
    def write(self, data) -> int:
        self._pending += data
        return len(data)

    def tell(self) -> int:
        return self._pos + len(self._pending)

    def flush(self) -> None:
        """Commit everything written so far, then the provisional tail."""
        if not self.closed:
            self._commit(TAIL)

    def _put(self, data: bytes, at: int) -> None:
        view = memoryview(data)
        done = 0
        while done < len(view):
            done += os.pwrite(self._fd, view[done:], at + done)
        end = at + len(view)
        if self._size > end:
            os.ftruncate(self._fd, end)
        self._size = end

    def _commit(self, after: bytes) -> None:
        n = len(self._pending)
        self._put(bytes(self._pending) + after, self._pos)
        self._pos += n
        self._pending.clear()
        self.commits += 1

    def snapshot(self, writer) -> bool:
        """Put ``writer``'s chunk in progress on disk as a provisional chunk (then the tail), leaving the writer as
        it was. Returns False when there is nothing to add (no open chunk with messages) beyond a commit.

        Uses the chunk builder of mcap 1.6's ``Writer`` (pinned in pyproject.toml); with another version that has
        none the call only commits.
        """
        if self.closed:
            return False
        cb = getattr(writer, "_Writer__chunk_builder", None)
        buf = getattr(getattr(cb, "record_writer", None), "_buffer", None)
        if cb is None or buf is None or cb.num_messages == 0:
            self._commit(TAIL)
            return False
        data = buf.getvalue()
        b = RecordBuilder()
        Chunk(compression="zstd", data=zstandard.compress(data), message_start_time=cb.message_start_time,
              message_end_time=cb.message_end_time, uncompressed_crc=zlib.crc32(data),
              uncompressed_size=len(data)).write(b)
        self._commit(b.end() + TAIL)
        self.snapshots += 1
        return True

    def close(self) -> None:
        """Commit the final bytes (the Writer's summary and footer) and cut the file after them."""
        if self.closed:
            return
        self._commit(b"")
        os.close(self._fd)
        self.closed = True


@dataclass(frozen=True)
class LogStatus:
    """What :func:`scan` found in an MCAP file.

    ``complete``: it has its summary (finished by ``close``). Otherwise ``footer`` tells a provisional tail (the
    writer was stopped between two writes) from no footer (stopped in the middle of one, or an older writer);
    ``messages`` and ``last_time_ns`` (the newest log time) count what :func:`iter_recovered` reads.
    """

    path: Path
    complete: bool
    footer: bool
    messages: int | None
    last_time_ns: int | None

    def note(self) -> str | None:
        """The line a tool prints about a file cut short (None when complete)."""
        if self.complete:
            return None
        what = "no summary" if self.footer else "no footer"
        upto = "" if self.last_time_ns is None else f" up to t={self.last_time_ns / 1e9:.3f} s"
        return f"{self.path.name}: {what} (the run was killed?): read {self.messages} messages{upto}"


def _footer(path: Path) -> Footer | None:
    size = path.stat().st_size
    if size < len(MAGIC) * 2 + FOOTER_LEN:
        return None
    with open(path, "rb") as f:
        f.seek(size - len(MAGIC) - FOOTER_LEN)
        raw = f.read(FOOTER_LEN + len(MAGIC))
    if raw[-len(MAGIC):] != MAGIC or raw[0] != Opcode.FOOTER or struct.unpack_from("<Q", raw, 1)[0] != 20:
        return None
    start, offsets, crc = struct.unpack_from("<QQI", raw, 9)
    return Footer(summary_start=start, summary_offset_start=offsets, summary_crc=crc)


def iter_recovered(path: str | Path) -> Iterator[tuple[Channel, Message]]:
    """Every message of an MCAP file in file order, stopping cleanly at an unfinished record or chunk.

    Raises ``ValueError`` naming the file when it does not start like an MCAP file.
    """
    channels: dict[int, Channel] = {}
    with open(path, "rb") as f:
        it = StreamReader(f, skip_magic=False).records
        first = True
        while True:
            try:
                rec = next(it)
            except StopIteration:
                return
            except InvalidMagic as e:
                if first:
                    raise ValueError(f"{path}: not an MCAP file ({e})") from e
                return
            except (McapError, EOFError, struct.error, ValueError, OSError, zstandard.ZstdError):
                return  # the rest of the file is an unfinished record or chunk
            first = False
            if isinstance(rec, Channel):
                channels[rec.id] = rec
            elif isinstance(rec, Message):
                ch = channels.get(rec.channel_id)
                if ch is not None:
                    yield ch, rec


def scan(path: str | Path) -> LogStatus:
    """Is ``path`` complete? If not, how much of it is readable (one pass over the file)."""
    p = Path(path)
    footer = _footer(p)
    if footer is not None and footer.summary_start != 0:
        return LogStatus(p, True, True, None, None)  # not counted: the summary has it
    n, last = 0, None
    for _, msg in iter_recovered(p):
        n += 1
        last = msg.log_time if last is None else max(last, msg.log_time)
    return LogStatus(p, False, footer is not None, n, last)

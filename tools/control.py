"""A run's control socket: ``RUN_DIR/control.sock``, where ``hil inject`` starts faults in a running world.

A Unix stream socket, mode 0600 (only the user who started the run can inject; created under a 0177 umask so it
is never reachable by others, not even for an instant), served by a thread of its own and removed at the end of
the run. The protocol is one JSON object per line, each answered by one JSON line:

``{"fault": "gnss_loss", "duration_s": 30, ...parameters}`` (parameters inline, or as ``"params": {...}``)
    → ``{"ok": true, "event": {"fault", "start_s", "duration_s", "params", "source": "inject"}}``: the fault is
    scheduled at the current sim time, and the clock applies it before its next step (its ``fault_start`` event
    follows on the event stream); or ``{"ok": false, "error": "duration_s: must be a number > 0 s, got -1"}``.
``{"cmd": "list"}`` (or the bare line ``list``)
    → ``{"ok": true, "faults": [...]}``: the catalogue (tools.faults.describe).
``{"cmd": "status"}`` (or ``status``)
    → ``{"ok": true, "t_sim": ..., "active": [...], "scheduled": [...], "events": n}``.

Garbage (not JSON, not an object, over-long lines, binary) is answered with ``{"ok": false, "error": ...}``; a
client that disconnects mid-line or stalls is dropped; neither affects the run.
"""

from __future__ import annotations

import contextlib
import json
import os
import socket
import threading
from pathlib import Path
from typing import Any

from tools.faults import FaultError, describe

SOCKET_NAME = "control.sock"
MAX_LINE = 64 * 1024
CLIENT_TIMEOUT_S = 30.0
_SUN_PATH_MAX = 100  # sockaddr_un holds 108 bytes; longer paths are reached through /proc/self/fd


def socket_path(run_dir: str | Path) -> Path:
    return Path(run_dir) / SOCKET_NAME


@contextlib.contextmanager
def _short_path(path: Path):
    """A path for ``bind``/``connect`` that fits sockaddr_un: the path itself, or /proc/self/fd/N/NAME through an
    open descriptor of its directory (Linux)."""
    text = str(path)
    if len(os.fsencode(text)) <= _SUN_PATH_MAX:
        yield text
        return
    fd = os.open(path.parent, os.O_RDONLY | os.O_DIRECTORY)
    try:
        yield f"/proc/self/fd/{fd}/{path.name}"
    finally:
        os.close(fd)


def connect(run_dir: str | Path, timeout: float = 10.0) -> socket.socket:
    """A connected client socket to the run's control socket (``FileNotFoundError``/``ConnectionRefusedError``
    when no run is live there)."""
    path = socket_path(run_dir)
    s = socket.socket(socket.AF_UNIX, socket.SOCK_STREAM)
    s.settimeout(timeout)
    try:
        with _short_path(path) as p:
            s.connect(p)
    except OSError:
        s.close()
        raise
    return s


def request(run_dir: str | Path, message: dict[str, Any], timeout: float = 10.0) -> dict[str, Any]:
    """Send one request, return the reply (a dict)."""
    with connect(run_dir, timeout) as s:
        s.sendall(json.dumps(message).encode() + b"\n")
        buf = b""
        while b"\n" not in buf:
            chunk = s.recv(65536)
            if not chunk:
                break
            buf += chunk
    if not buf.strip():
        raise ConnectionError("the run closed the control socket without a reply")
    return json.loads(buf.split(b"\n", 1)[0])


class ControlServer:
    """The control socket of a run (see the module docstring).

    Parameters
    ----------
    run_dir : the run's output directory (the socket is ``run_dir/control.sock``)
    faults : ``tools.fault_scheduler.FaultScheduler`` (``inject``, ``status``)
    bus : the run's ``tools.events.EventBus`` (its event count in ``status``), or None
    """

    def __init__(self, run_dir: str | Path, faults: Any, bus: Any = None):
        self.path = socket_path(run_dir)
        self.faults = faults
        self.bus = bus
        self.stats = {"clients": 0, "requests": 0, "errors": 0}
        self._sock: socket.socket | None = None
        self._stop = threading.Event()
        self._thread: threading.Thread | None = None
        self._clients: set[socket.socket] = set()
        self._lock = threading.Lock()

    def start(self) -> ControlServer:
        self.path.unlink(missing_ok=True)
        s = socket.socket(socket.AF_UNIX, socket.SOCK_STREAM)
        old = os.umask(0o177)
        try:
            with _short_path(self.path) as p:
                s.bind(p)
        except OSError:
            s.close()
            raise
        finally:
            os.umask(old)
        os.chmod(self.path, 0o600)
        s.listen(8)
        s.settimeout(0.2)
        self._sock = s
        self._thread = threading.Thread(target=self._accept, name="hil-control", daemon=True)
        self._thread.start()
        return self

    def _accept(self) -> None:
        while not self._stop.is_set():
            try:
                conn, _ = self._sock.accept()
            except TimeoutError:
                continue
            except OSError:
                return
            conn.settimeout(CLIENT_TIMEOUT_S)
            with self._lock:
                self._clients.add(conn)
                self.stats["clients"] += 1
            threading.Thread(target=self._serve, args=(conn,), name="hil-control-client", daemon=True).start()

    def _serve(self, conn: socket.socket) -> None:
        buf = b""
        try:
            while not self._stop.is_set():
                i = buf.find(b"\n")
                if i < 0:
                    if len(buf) > MAX_LINE:
                        self._reply(conn, {"ok": False, "error": f"line longer than {MAX_LINE} bytes"})
                        return
                    chunk = conn.recv(65536)
                    if not chunk:
                        return
                    buf += chunk
                    continue
                line, buf = buf[:i], buf[i + 1:]
                if line.strip():
                    self._reply(conn, self.handle(line))
        except (OSError, ValueError):
            return
        finally:
            with self._lock:
                self._clients.discard(conn)
            with contextlib.suppress(OSError):
                conn.close()

    def _reply(self, conn: socket.socket, reply: dict[str, Any]) -> None:
        if not reply.get("ok"):
            self.stats["errors"] += 1
        conn.sendall(json.dumps(reply, default=str).encode() + b"\n")

    def handle(self, line: bytes) -> dict[str, Any]:
        """One request line → its reply (never raises)."""
        self.stats["requests"] += 1
        try:
            text = line.decode("utf-8").strip()
        except UnicodeDecodeError:
            return {"ok": False, "error": "not UTF-8 text: send one JSON object per line"}
        if text in ("list", "status"):
            msg: Any = {"cmd": text}
        else:
            try:
                msg = json.loads(text)
            except ValueError as exc:
                return {"ok": False, "error": f"not JSON ({exc}): send one JSON object per line"}
        if not isinstance(msg, dict):
            return {"ok": False, "error": f"expected a JSON object, got {type(msg).__name__}"}
        cmd = msg.get("cmd")
        if cmd == "list":
            return {"ok": True, "faults": describe()}
        if cmd == "status":
            out = {"ok": True, **self.faults.status()}
            if self.bus is not None:
                out["events"] = self.bus.count
            return out
        if cmd is not None:
            return {"ok": False, "error": f"unknown cmd {cmd!r} (list, status, or a fault request)"}
        if "fault" not in msg:
            return {"ok": False, "error": "a request needs \"fault\" (or \"cmd\": \"list\" / \"status\")"}
        params = msg.get("params", {})
        if not isinstance(params, dict):
            return {"ok": False, "error": "params: must be an object"}
        params = {**params, **{k: v for k, v in msg.items() if k not in ("fault", "duration_s", "params")}}
        try:
            req = self.faults.inject(msg["fault"], params, msg.get("duration_s"), source="inject")
        except FaultError as exc:
            return {"ok": False, "error": str(exc)}
        except Exception as exc:  # noqa: BLE001 - the run must not die of a request
            return {"ok": False, "error": f"{type(exc).__name__}: {exc}"}
        return {"ok": True, "event": req.to_dict()}

    def stop(self) -> None:
        """Stop serving, drop the clients, remove the socket file."""
        self._stop.set()
        if self._sock is not None:
            with contextlib.suppress(OSError):
                self._sock.close()
        with self._lock:
            clients = list(self._clients)
        for c in clients:
            with contextlib.suppress(OSError):
                c.shutdown(socket.SHUT_RDWR)
        if self._thread is not None:
            self._thread.join(timeout=2)
        self.path.unlink(missing_ok=True)

    def __enter__(self) -> ControlServer:
        return self.start()

    def __exit__(self, *exc) -> None:
        self.stop()

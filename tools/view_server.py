"""The operator view's HTTP server: one page, its live state over Server-Sent Events, its buttons (docs/view.md).

Standard library only (``http.server``, one thread per connection). Routes:

``GET /``                 the page (``tools/view/index.html``, with ``view.js`` and ``view.css``)
``GET /api/scene``        the scenario's map (``tools.view_state.scene``)
``GET /api/mode``         ``{"mode": "live" | "playback"}``
``GET /api/state``        the newest state, whole (``ViewState.snapshot``)
``GET /api/stream``       ``text/event-stream``: a ``state`` event whenever the state changed (≤ 20 Hz), the first
                          one whole (``reset: true``), then only new track points and timeline entries
``GET /api/recording``    a finished run for playback (``hil view``; tools.view_playback)
``GET /tiles/Z/X/Y``      a basemap tile (``--basemap FILE``: tools.view_basemap), XYZ numbering
``POST /api/command``     ``{"action": "rtl" | "land" | "pause" | "resume"}`` → the ground-station link
``POST /api/fault``       ``{"fault": NAME, "duration_s": S, "params": {...}}`` → the run's control socket

Bad requests get an HTTP error with a JSON ``{"ok": false, "error": ...}`` (400 malformed, 404, 405, 411, 413,
503 when a live action has nowhere to go); a failing handler answers 500 and the server carries on.
"""

from __future__ import annotations

import json
import threading
import time
from collections.abc import Callable
from http import HTTPStatus
from http.server import BaseHTTPRequestHandler, ThreadingHTTPServer
from importlib import resources
from typing import Any

MAX_BODY = 64 * 1024
MAX_STREAMS = 32
STREAM_MIN_S = 0.05  # at most 20 state events per second per client
KEEPALIVE_S = 2.0
STATIC = {"/": ("index.html", "text/html; charset=utf-8"), "/index.html": ("index.html", "text/html; charset=utf-8"),
          "/view.js": ("view.js", "text/javascript; charset=utf-8"), "/view.css": ("view.css", "text/css")}


def _finite(o: Any) -> Any:
    if isinstance(o, float):
        return o if o == o and abs(o) != float("inf") else None
    if isinstance(o, dict):
        return {k: _finite(x) for k, x in o.items()}
    if isinstance(o, list | tuple):
        return [_finite(x) for x in o]
    return o


def dumps(obj: Any) -> str:
    """Strict JSON (NaN and infinities become null: browsers reject them)."""
    try:
        return json.dumps(obj, allow_nan=False, default=str, separators=(",", ":"))
    except ValueError:
        return json.dumps(_finite(obj), allow_nan=False, default=str, separators=(",", ":"))


def asset(name: str) -> bytes:
    """A file of the page (package data ``tools/view/``)."""
    return resources.files("tools").joinpath("view", name).read_bytes()


class RequestError(Exception):
    def __init__(self, status: int, message: str):
        super().__init__(message)
        self.status = status


class ViewServer:
    """Serve the page for a live run (``state``) or a recording (``recording``).

    Parameters
    ----------
    scene : the map (``tools.view_state.scene``)
    state : ``tools.view_state.ViewState`` of a live run, or None
    recording : a finished run (``tools.view_playback.recording``), or None
    command : ``command(action)`` for the operator buttons (``tools.view_gcs.GcsClient.command``), or None
    fault : ``fault(request_dict) -> reply_dict`` (the control socket, ``tools.control.request``), or None
    host, port : where to listen (127.0.0.1 unless told otherwise; port 0 picks a free one)
    basemap : ``tools.view_basemap.Basemap`` whose tiles ``GET /tiles/Z/X/Y`` serves, or None
    """

    def __init__(self, scene: dict, *, state=None, recording: dict | None = None,
                 command: Callable[[str], Any] | None = None, fault: Callable[[dict], dict] | None = None,
                 host: str = "127.0.0.1", port: int = 0, basemap=None):
        self.scene = scene
        self.basemap = basemap
        self.state = state
        self.recording = recording
        self.command = command
        self.fault = fault
        self.streams = 0
        self.errors = 0
        self._lock = threading.Lock()
        self._stop = threading.Event()
        handler = type("Handler", (_Handler,), {"view": self})
        self.httpd = ThreadingHTTPServer((host, port), handler)
        self.httpd.daemon_threads = True
        self._thread = threading.Thread(target=self.httpd.serve_forever, kwargs={"poll_interval": 0.2},
                                        name="view-http", daemon=True)

    @property
    def url(self) -> str:
        host, port = self.httpd.server_address[:2]
        return f"http://{host}:{port}/"

    def start(self) -> ViewServer:
        self._thread.start()
        return self

    def stop(self) -> None:
        self._stop.set()
        self.httpd.shutdown()
        self.httpd.server_close()
        self._thread.join(timeout=3)


class _Handler(BaseHTTPRequestHandler):
    view: ViewServer
    server_version = "lawn-hil-view"
    protocol_version = "HTTP/1.1"
    timeout = 30  # a client that stalls mid-request is dropped

    def log_message(self, format, *args):  # noqa: A002 - the base class's name
        pass  # quiet: the run's terminal is the operator's

    # -- plumbing ------------------------------------------------------------------------------------------------
    def _send(self, status: int, body: bytes, ctype: str = "application/json", extra: dict | None = None) -> None:
        self.send_response(status)
        self.send_header("Content-Type", ctype)
        self.send_header("Content-Length", str(len(body)))
        self.send_header("Cache-Control", "no-store")
        for k, v in (extra or {}).items():
            self.send_header(k, v)
        self.end_headers()
        if self.command != "HEAD":
            self.wfile.write(body)

    def _json(self, status: int, obj: Any) -> None:
        self._send(status, dumps(obj).encode())

    def _error(self, status: int, message: str) -> None:
        self._json(status, {"ok": False, "error": message})

    def _guard(self, fn) -> None:
        try:
            fn()
        except RequestError as exc:
            self._error(exc.status, str(exc))
        except (BrokenPipeError, ConnectionResetError, TimeoutError):
            self.close_connection = True
        except Exception as exc:  # noqa: BLE001 - one bad request never takes the server down
            self.view.errors += 1
            try:
                self._error(500, f"{type(exc).__name__}: {exc}")
            except OSError:
                self.close_connection = True

    def _body(self) -> dict:
        length = self.headers.get("Content-Length")
        if length is None:
            raise RequestError(HTTPStatus.LENGTH_REQUIRED, "Content-Length required")
        try:
            n = int(length)
        except ValueError:
            raise RequestError(400, f"bad Content-Length {length!r}") from None
        if n < 0:
            raise RequestError(400, f"bad Content-Length {length!r}")
        if n > MAX_BODY:
            raise RequestError(HTTPStatus.REQUEST_ENTITY_TOO_LARGE, f"body over {MAX_BODY} bytes")
        raw = self.rfile.read(n)
        try:
            obj = json.loads(raw)
        except (ValueError, UnicodeDecodeError):
            raise RequestError(400, "body is not JSON") from None
        if not isinstance(obj, dict):
            raise RequestError(400, "body must be a JSON object")
        return obj

    # -- routes --------------------------------------------------------------------------------------------------
    def do_GET(self):  # noqa: N802 - http.server's name
        self._guard(self._get)

    do_HEAD = do_GET  # noqa: N815

    def do_POST(self):  # noqa: N802
        self._guard(self._post)

    def _method_not_allowed(self):
        self._guard(lambda: (_ for _ in ()).throw(RequestError(405, f"{self.command} not allowed")))

    do_PUT = do_DELETE = do_PATCH = do_OPTIONS = _method_not_allowed  # noqa: N815

    def _get(self) -> None:
        path = self.path.split("?", 1)[0]
        v = self.view
        if path in STATIC:
            name, ctype = STATIC[path]
            self._send(200, asset(name), ctype)
        elif path == "/api/scene":
            self._json(200, v.scene)
        elif path == "/api/mode":
            self._json(200, {"mode": "live" if v.state is not None else "playback"})
        elif path == "/api/state":
            if v.state is None:
                raise RequestError(404, "no live run here (a recording: /api/recording)")
            self._json(200, v.state.snapshot())
        elif path == "/api/recording":
            if v.recording is None:
                raise RequestError(404, "no recording here (a live run: /api/stream)")
            self._json(200, v.recording)
        elif path == "/api/stream":
            self._stream()
        elif path.startswith("/tiles/"):
            self._tile(path)
        elif path == "/favicon.ico":
            self._send(204, b"", "image/x-icon")
        elif path.startswith("/api/") and path in ("/api/command", "/api/fault"):
            raise RequestError(405, f"{path} takes POST")
        else:
            raise RequestError(404, f"no such page {path!r}")

    def _tile(self, path: str) -> None:
        bm = self.view.basemap
        if bm is None:
            raise RequestError(404, "no basemap in this view (hil run --basemap FILE)")
        parts = path[len("/tiles/"):].split("/")
        try:
            z, x, y = (int(p) for p in parts)
        except ValueError:
            raise RequestError(400, f"{path!r}: a tile is /tiles/Z/X/Y (integers)") from None
        if not (0 <= z <= 30 and 0 <= x < 2 ** z and 0 <= y < 2 ** z):
            raise RequestError(400, f"{path!r}: no such tile at zoom {z}")
        data = bm.tile(z, x, y)
        if data is None:
            raise RequestError(404, f"{path!r}: not in {bm.path.name}")
        self._send(200, data, bm.content_type)

    def _post(self) -> None:
        path = self.path.split("?", 1)[0]
        v = self.view
        if path == "/api/command":
            body = self._body()
            action = body.get("action")
            if not isinstance(action, str):
                raise RequestError(400, "action: a string (rtl, land, pause, resume)")
            if v.command is None:
                raise RequestError(503, "no ground-station link in this view")
            try:
                v.command(action)
            except ValueError as exc:
                raise RequestError(400, str(exc)) from None
            except ConnectionError as exc:
                raise RequestError(503, str(exc)) from None
            if v.state is not None:
                t = v.state.status.get("sim_t", 0.0)
                v.state.add_event({"t": t, "kind": "operator", "name": f"view {action}", "source": "view",
                                   "detail": {}})
            self._json(200, {"ok": True, "action": action})
        elif path == "/api/fault":
            body = self._body()
            if not isinstance(body.get("fault"), str):
                raise RequestError(400, "fault: a fault name (GET /api/scene lists them)")
            if v.fault is None:
                raise RequestError(503, "no control socket in this view")
            req = {"fault": body["fault"], **({"duration_s": body["duration_s"]} if "duration_s" in body else {}),
                   "params": body.get("params") or {}}
            try:
                reply = v.fault(req)
            except OSError as exc:
                raise RequestError(503, f"control socket: {exc}") from None
            self._json(200 if reply.get("ok") else 400, reply)
        else:
            raise RequestError(404 if not path.startswith("/api/") else 405, f"no POST at {path!r}")

    def _stream(self) -> None:
        v = self.view
        if v.state is None:
            raise RequestError(404, "no live run here (a recording: /api/recording)")
        with v._lock:
            if v.streams >= MAX_STREAMS:
                raise RequestError(503, f"at most {MAX_STREAMS} pages at once")
            v.streams += 1
        try:
            self.send_response(200)
            self.send_header("Content-Type", "text/event-stream")
            self.send_header("Cache-Control", "no-store")
            self.send_header("Connection", "close")
            self.end_headers()
            self.close_connection = True
            self.wfile.write(b"retry: 1000\n\n")
            seq, track, events, ues_seq, first, last_sent = -1, 0, 0, None, True, 0.0
            while not v._stop.is_set():
                cur = v.state.wait_newer(seq, KEEPALIVE_S)
                if cur == seq:
                    self.wfile.write(b": keepalive\n\n")
                    self.wfile.flush()
                    continue
                wait = STREAM_MIN_S - (time.monotonic() - last_sent)
                if wait > 0:
                    time.sleep(wait)
                snap = v.state.snapshot(track, events, ues_seq)  # deltas: new points, entries, changed UEs
                seq, track, events, ues_seq = snap["seq"], snap["track_next"], snap["events_next"], snap["ues_seq"]
                snap["reset"], first = first, False
                snap["sent_ms"] = time.time() * 1000.0
                data = dumps(snap)
                self.wfile.write(b"event: state\ndata: " + data.encode() + b"\n\n")
                self.wfile.flush()
                last_sent = time.monotonic()
        finally:
            with v._lock:
                v.streams -= 1

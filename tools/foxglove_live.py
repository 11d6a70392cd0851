"""World log, live: every ``world.mcap`` topic on a Foxglove WebSocket server (``hil run --foxglove``).

:class:`FoxgloveLive` is the world log's *tee* (``tools.worldlog.WorldLog(tee=...)``): the log hands it each channel
as it registers it (topic, schema name, JSON Schema bytes) and each message as it writes it (the same JSON bytes, the
same log time), so the live topics, schemas, encodings and payloads can never differ from the file's.

The server is foxglove-sdk's (Rust, in its own threads). ``Channel.log`` only queues: per client a bounded backlog
(``backlog`` messages, oldest data message dropped when full), so a slow or stalled viewer loses data and the
simulation never waits; nothing is queued while no client subscribes. It speaks the WebSocket subprotocol
``foxglove.sdk.v1`` (wire-identical to ``foxglove.websocket.v1``, which it refuses); docs/rehearsal.md says which
viewers connect. The server advertises the ``time`` capability and publishes sim time, so a viewer's clock follows
the simulation rather than its wall clock. Every topic of ``tools.worldlog.TOPIC_SCHEMAS`` is advertised from the
start (the log, given a tee, registers them all too). ``/map`` is written once at t = 0: it is kept and published
again when a client subscribes to it, so a viewer that connects late still draws the area.
"""

from __future__ import annotations

import threading
from typing import Any

DEFAULT_PORT = 8765
#: the WebSocket subprotocol of foxglove-sdk's server (the only one it accepts from a client)
SUBPROTOCOL = "foxglove.sdk.v1"
#: topics written once (or rarely) whose last message is sent again to each new subscriber
LATCHED = ("/map",)
#: sim-time steps between two ``time`` messages to the viewers (ns)
TIME_STEP_NS = 10_000_000


class LiveError(OSError):
    """The Foxglove server cannot listen (port in use, bad address)."""


class FoxgloveLive:
    """A foxglove-sdk WebSocket server fed by the world log.

    Parameters
    ----------
    port : TCP port (0: any free one; :attr:`port` says which)
    host : address to bind (loopback unless told otherwise)
    name : server name shown by the viewer
    backlog : outgoing messages buffered per client before the oldest is dropped

    Raises :class:`LiveError` (an ``OSError``) when the server cannot listen (port in use).
    """

    def __init__(self, port: int = DEFAULT_PORT, host: str = "127.0.0.1", *, name: str = "lawn-hil",
                 backlog: int = 1024):
        import foxglove
        from foxglove.websocket import Capability

        self._foxglove = foxglove
        self._ctx = foxglove.Context()  # our own: nothing else logged in this process reaches the viewers
        self._lock = threading.Lock()
        self._channels: dict[str, Any] = {}
        self._latched: dict[str, tuple[bytes, int]] = {}
        self._resend: set[str] = set()  # latched topics someone subscribed to since the last message
        self._time_ns = -1
        self.closed = False
        self.counts = {"messages": 0, "errors": 0}
        # every documented topic before the server listens: foxglove-sdk sends a channel added later to connected
        # clients before it records it as theirs, so a quick client's subscribe can be refused ("Unknown channel
        # ID", measured with foxglove-sdk 0.30.3 on a loaded machine); the channels a client finds at connect
        # time are recorded before the server reads the client's first message
        from tools.worldlog import TOPIC_SCHEMAS, schema_data

        for topic, schema_name in TOPIC_SCHEMAS.items():
            self.channel(topic, schema_name, "jsonschema", schema_data(schema_name), "json")
        try:
            self.server = foxglove.start_server(name=name, host=host, port=int(port), context=self._ctx,
                                                capabilities=[Capability.Time], server_listener=self,
                                                message_backlog_size=int(backlog))
        except RuntimeError as exc:  # the SDK reports a bind failure as RuntimeError
            raise LiveError(f"Foxglove server on {host}:{port}: {exc}") from exc
        self.host = host
        self.port = int(self.server.port)

    @property
    def url(self) -> str:
        """Where a viewer connects (``ws://HOST:PORT``)."""
        return f"ws://{self.host}:{self.port}"

    # -- the world log's tee ---------------------------------------------------------------------------------
    def channel(self, topic: str, schema_name: str, schema_encoding: str, schema: bytes,
                message_encoding: str) -> None:
        """Advertise ``topic`` with the log's schema (called once per topic, when the log registers it)."""
        fg = self._foxglove
        with self._lock:
            if self.closed or topic in self._channels:
                return
            try:
                self._channels[topic] = fg.Channel(
                    topic, schema=fg.Schema(name=schema_name, encoding=schema_encoding, data=bytes(schema)),
                    message_encoding=message_encoding, context=self._ctx)
            except Exception:  # noqa: BLE001 - a topic the viewer cannot have must not stop the log
                self.counts["errors"] += 1

    def message(self, topic: str, payload: bytes, log_time_ns: int) -> None:
        """Publish one message (the log's bytes at its log time); never blocks, never raises."""
        try:
            with self._lock:
                ch = self._channels.get(topic)
                if self.closed or ch is None:
                    return
                if self._resend:
                    self._send_latched()
                if topic in LATCHED:
                    self._latched[topic] = (payload, log_time_ns)
                ch.base.log(payload, log_time_ns)
                self.counts["messages"] += 1
                if log_time_ns >= self._time_ns + TIME_STEP_NS or self._time_ns < 0:
                    self._time_ns = log_time_ns
                    self.server.broadcast_time(log_time_ns)
        except Exception:  # noqa: BLE001 - the live view must never end the run or its log
            self.counts["errors"] += 1

    def _send_latched(self) -> None:
        while self._resend:
            topic = self._resend.pop()
            kept, ch = self._latched.get(topic), self._channels.get(topic)
            if kept is not None and ch is not None:
                ch.base.log(kept[0], kept[1])

    # -- foxglove.websocket.ServerListener (called on the server's threads: it only notes, never logs) ----------
    def on_subscribe(self, client: Any, channel: Any) -> None:
        """A new subscriber to a latched topic gets its last message (again, at its own log time) with the next
        message the log writes: logging from the server's callback could deadlock against a writer."""
        if channel.topic in LATCHED:
            self._resend.add(channel.topic)

    def on_unsubscribe(self, client: Any, channel: Any) -> None:
        return None

    def close(self) -> None:
        """Stop the server (viewers are disconnected)."""
        with self._lock:
            if self.closed:
                return
            self.closed = True
            for ch in self._channels.values():
                ch.close()
        self.server.stop()

    def __enter__(self):
        return self

    def __exit__(self, *exc):
        self.close()

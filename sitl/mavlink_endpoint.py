"""ArduCopter-compatible MAVLink 2 endpoint (pymavlink ``ardupilotmega`` dialect) and router of the SITL vehicle.

Behaves like ArduCopter SITL towards any client: sysid 1 / compid 1, HEARTBEAT at 1 Hz and STATUSTEXT
unasked, every other stream only once asked — by REQUEST_DATA_STREAM (ArduPilot's stream groups), by
MAV_CMD_SET_MESSAGE_INTERVAL, or by the ``SR0_*`` (alias ``MAV1_*``) stream-rate parameters; commands answered
with COMMAND_ACK (:mod:`sitl.mavlink_commands`); the mission protocol (:mod:`sitl.mavlink_mission`); the parameter
protocol over the vehicle's :class:`sitl.params.Params` (:mod:`sitl.mavlink_params`). Anything unknown, malformed
or out of range is answered (UNSUPPORTED / DENIED / FAILED) or dropped, never raised. Timestamps are simulation time.

Links (:mod:`sitl.mavlink_transport`; each link has its own parser, sequence numbers and stream rates, as an
ArduPilot serial port): ``links=[(url, role), ...]`` with URLs ``tcpin:``, ``tcp:``, ``udpin:``, ``udp:`` and roles
``"onboard"`` (the companion computer, like TELEM2) or ``"gcs"`` (ground stations, read at a bounded rate); the older
arguments ``tcp_port``, ``udp_ports``, ``udp_out`` open ``gcs`` links without that rate limit:

* TCP server (default 5760), several clients at once: pymavlink ``tcp:127.0.0.1:5760``, MAVSDK
  ``tcpout://127.0.0.1:5760``.
* UDP listener (``udp_ports``): replies to every address that sent to it (each is its own link), like
  ArduPilot's ``udpin``: pymavlink ``udpout:127.0.0.1:PORT`` (send a heartbeat first).
* UDP out (``udp_out``, like ArduPilot's ``--out``): sends to HOST:PORT from its own socket and accepts the
  replies: pymavlink ``udpin:127.0.0.1:PORT`` or ``udp:127.0.0.1:PORT``, MAVSDK ``udpin://127.0.0.1:PORT``.

Every message received is routed to the other links as ArduPilot's MAVLink_routing does (:mod:`sitl.mavlink_routing`):
the companion computer's messages (sysid 1, compid 191) reach every ground station, a ground station's message for
compid 191 reaches the companion computer. :meth:`MavlinkEndpoint.set_link_down` drops every byte to and from the
links of a role (a dead telemetry radio); :meth:`MavlinkEndpoint.schedule_link_down` does it over sim-time windows.
"""

from __future__ import annotations

import math
from collections import deque
from collections.abc import Callable, Sequence

from . import pilot_input
from .autopilot import Autopilot
from .mavlink_commands import CommandHandlers
from .mavlink_messages import EPOCH_UNIX_S, STREAM_GROUPS, MessageBuilders
from .mavlink_mission import MissionProtocol
from .mavlink_params import SYSID_PARAMS, ParamProtocol, vehicle_sysid
from .mavlink_routing import Router
from .mavlink_signing import SignedMAVLink, Signing, SigningProtocol, signing_timestamp
from .mavlink_transport import (
    MAX_OUT_BUFFER,
    MAX_UDP_PEERS,
    ROLES,
    LinkUrl,
    Peer,
    ReadBudget,
    Transport,
    open_transport,
    parse_link_url,
    readable,
)

__all__ = ["EPOCH_UNIX_S", "MAX_OUT_BUFFER", "MAX_UDP_PEERS", "ROLES", "Link", "MavlinkEndpoint"]

COMPID = 1  # MAV_COMP_ID_AUTOPILOT1


class Link:
    """One peer (a TCP client or a UDP address): its own parser, sequence numbers and stream schedule."""

    def __init__(self, peer: Peer, sysid: int):
        self.peer = peer
        self.name = peer.name
        self.role = peer.role
        self.mav = SignedMAVLink(None, srcSystem=sysid, srcComponent=COMPID)
        self.mav.robust_parsing = True
        self.link_id = 0  # MAVLink 2 signing link id (sitl.mavlink_signing)
        self.intervals: dict[int, float] = {}  # msg id -> interval s
        self.next_due: dict[int, float] = {}
        self.param_queue: deque = deque()
        self.closed = False

    def pack(self, msg) -> bytes:
        return msg.pack(self.mav)


class MavlinkEndpoint(MessageBuilders, CommandHandlers, MissionProtocol, ParamProtocol, SigningProtocol):
    """The MAVLink side of the SITL vehicle.  ``poll(t)`` drains input; ``service(t)`` sends what is due.

    Parameters
    ----------
    autopilot : Autopilot
    tcp_port : int or None
        TCP server port (None: no TCP).  0 picks a free port (see ``tcp_address``).  Role ``gcs``, no rate limit.
    udp_ports : sequence of int
        UDP ports to listen on (replying to senders).  0 picks a free port (see ``udp_addresses``).
    udp_out : sequence of (host, port)
        Addresses to stream to, like ArduPilot's ``--out``.
    bind : str
        Address the ``tcp_port``/``udp_ports``/``udp_out`` sockets bind (default 127.0.0.1).
    links : sequence of (url, role) or (url, role, rate_limited)
        Further links: ``url`` a :class:`sitl.mavlink_transport.LinkUrl` or its text (``tcpin:127.0.0.1:0``, …),
        ``role`` "onboard" or "gcs"; ``rate_limited`` defaults to True for "gcs" (reads bounded in wall time,
        :data:`sitl.mavlink_transport.GCS_READ_RATE` per peer, ``GCS_TOTAL_RATE`` together), False for "onboard"
        (drained whole: lockstep determinism).
    on_mavlink : callable(t, "in"|"out", bytes), optional
        Called with every raw MAVLink packet the vehicle received or sent (not with those it only forwarded, nor
        those dropped by a link that is down).
    epoch_unix_s : int
        Unix time of sim time 0 for SYSTEM_TIME (a scenario constant; never the wall clock).
    signing_key : bytes, optional
        32-byte MAVLink 2 signing key (:func:`sitl.mavlink_signing.load_signing_key`): every link signs what the
        vehicle sends and refuses unsigned or badly signed input but RADIO_STATUS/RADIO (:mod:`sitl.mavlink_signing`;
        counts in ``signing.stats``). None: no signing until a SETUP_SIGNING sets a key.

    Raises
    ------
    sitl.mavlink_transport.LinkError
        A link cannot be opened (port in use …); the message names its URL.
    """

    def __init__(self, autopilot: Autopilot, *, tcp_port: int | None = 5760, udp_ports=(), udp_out=(),
                 bind: str = "127.0.0.1", links: Sequence = (),
                 on_mavlink: Callable[[float, str, bytes], None] | None = None, epoch_unix_s: int = EPOCH_UNIX_S,
                 signing_key: bytes | None = None):
        self.ap = autopilot
        self.epoch_unix_s = int(epoch_unix_s)
        self.signing = Signing(signing_key, signing_timestamp(self.epoch_unix_s))
        self.on_mavlink = on_mavlink
        self.on_link_state: Callable[[float, str, bool], None] | None = None
        # every message a ground-station link sent: (t, link name, msg), e.g. sitl.operator_actions.OperatorTap
        self.on_operator: Callable[[float, str, object], None] | None = None
        self.links: list[Link] = []
        self.t = 0.0
        self.sysid = vehicle_sysid(autopilot.params)
        self.router = Router(lambda: self.sysid, COMPID)
        self.next_heartbeat = 0.0
        self.transports: list[Transport] = []
        self.mission_upload: dict | None = None
        self._wake = 0.0  # service() has nothing to do before this sim time (reset by any input)
        self._handled = 0
        self.stats = {"in": 0, "out": 0, "bad": 0, "refused": 0, "forwarded": 0}
        self.dropped = {role: {"in": 0, "out": 0} for role in ROLES}  # bytes dropped while a role's link was down
        self.link_events: list[tuple[float, str, bool]] = []  # (sim time s, role, down)
        self._manual_down: set[str] = set()
        self._windows: list[tuple[str, float, float]] = []
        self._down: frozenset[str] = frozenset()
        self.closed = False
        specs: list[tuple[LinkUrl, str, bool, str | None]] = []
        if tcp_port is not None:
            specs.append((LinkUrl("tcpin", bind, int(tcp_port)), "gcs", False, None))
        specs += [(LinkUrl("udpin", bind, int(port)), "gcs", False, None) for port in udp_ports]
        specs += [(LinkUrl("udp", host, int(port)), "gcs", False, bind) for host, port in udp_out]
        for spec in links:
            url, role = spec[0], spec[1]
            url = parse_link_url(url) if isinstance(url, str) else url
            if url is None:
                continue
            limited = spec[2] if len(spec) > 2 else role == "gcs"
            specs.append((url, role, limited, None))
        self.gcs_budget = ReadBudget.shared_gcs()
        try:
            for url, role, limited, local in specs:
                tr = open_transport(url, role, limited=limited, bind=local, shared=self.gcs_budget)
                self.transports.append(tr)
                for peer in tr.initial_peers():
                    self.peer_opened(peer)
        except BaseException:
            self.close()
            raise
        servers = [tr for tr in self.transports if tr.url.kind == "tcpin"]
        self.tcp_address = servers[0].address if servers else None
        self.udp_addresses = [tr.address for tr in self.transports if tr.url.kind == "udpin"]
        self.ap.params.listeners.append(self._on_param)
        for name in STREAM_GROUPS:
            rate = self.ap.params[f"SR0_{name}"]
            if rate:
                self._on_param(f"SR0_{name}", rate)

    @property
    def link_addresses(self) -> list[tuple[str, str, tuple[str, int]]]:
        """(url, role, (host, port)) of every link: the bound address for ``tcpin``/``udpin`` (port 0 resolved),
        the far end for ``tcp``/``udp``."""
        out = []
        for tr in self.transports:
            if tr.url.kind in ("tcpin", "udpin"):
                out.append((str(LinkUrl(tr.url.kind, tr.address[0], tr.address[1])), tr.role, tr.address))
            else:
                out.append((str(tr.url), tr.role, tr.address))
        return out

    def link_stats(self) -> list[dict]:
        """Per link: url, role, ``in_bytes`` taken in, ``discarded`` datagrams over the read budget, ``refused``
        peers (client cap, or a sender the link does not talk to)."""
        return [{"url": url, "role": role, **tr.stats} for (url, role, _), tr in zip(self.link_addresses,
                                                                                     self.transports)]

    def _apply_group_params(self, link: Link):
        for name, (_sid, ids) in STREAM_GROUPS.items():
            rate = self.ap.params[f"SR0_{name}"]
            if rate:
                for mid in ids:
                    link.intervals[mid] = 1.0 / rate

    # ------------------------------------------------------------------ links up and down
    def set_link_down(self, role: str, down: bool) -> None:
        """Drop (``down``) or pass again every byte to and from the links of ``role`` ("onboard" or "gcs").

        While down, what arrives on those links is read and dropped unparsed, what the vehicle sends or forwards
        to them is dropped (sequence numbers still advance, as behind a dead radio); bytes are counted in
        :attr:`dropped`, each change is appended to :attr:`link_events` as (sim time s, role, down) and given to
        ``on_link_state``. Safe to call from another thread. Overlaps with :meth:`schedule_link_down`: a role is
        down while either says so.
        """
        if role not in ROLES:
            raise ValueError(f"set_link_down: role must be one of {ROLES}, got {role!r}")
        if down:
            self._manual_down.add(role)
        else:
            self._manual_down.discard(role)
        self._refresh_down(self.t)

    def schedule_link_down(self, role: str, start_s: float, duration_s: float) -> None:
        """Take the links of ``role`` down over sim time [start_s, start_s + duration_s) (see
        :meth:`set_link_down`); evaluated at every poll and service call (every 20 ms of sim time)."""
        if role not in ROLES:
            raise ValueError(f"schedule_link_down: role must be one of {ROLES}, got {role!r}")
        if not (math.isfinite(start_s) and math.isfinite(duration_s) and duration_s >= 0):
            raise ValueError(f"schedule_link_down: bad window start {start_s!r} s, duration {duration_s!r} s")
        self._windows.append((role, float(start_s), float(start_s) + float(duration_s)))
        self._refresh_down(self.t)

    def link_down(self, role: str) -> bool:
        """Whether the links of ``role`` are down now."""
        return role in self._down

    def _refresh_down(self, t: float) -> None:
        down = set(self._manual_down)
        for role, a, b in self._windows:
            if a <= t < b:
                down.add(role)
        if down == self._down:
            return
        old, self._down = self._down, frozenset(down)
        for role in ROLES:
            if (role in down) != (role in old):
                self.link_events.append((t, role, role in down))
                if self.on_link_state is not None:
                    self.on_link_state(t, role, role in down)

    # ------------------------------------------------------------------ transport (the sink of the transports)
    def close(self):
        if self.closed:
            return
        self.closed = True
        for tr in self.transports:
            tr.close()

    def poll(self, t: float) -> int:
        """Drain every socket that has something (one ``select`` finds them; each read within its budget) and apply
        every message received; returns the number of messages handled."""
        self.t = t
        if self._windows:
            self._refresh_down(t)
        self._handled = 0
        ready = readable(self.transports)
        for tr in self.transports:
            tr.poll(self, ready)
        self.flush()
        return self._handled

    def peer_opened(self, peer: Peer) -> None:
        link = Link(peer, self.sysid)
        peer.link = link
        link.link_id = self.signing.new_link_id()
        self.signing.apply(link.mav, link.link_id, self.signing_now())
        self._apply_group_params(link)
        self._wake = 0.0
        self.links.append(link)

    def peer_closed(self, peer: Peer) -> None:
        link = peer.link
        if link is None:
            return
        link.closed = True
        self.links = [lk for lk in self.links if lk is not link]
        self.router.forget(link)

    def peer_data(self, peer: Peer, data: bytes) -> None:
        if peer.role in self._down:
            self.dropped[peer.role]["in"] += len(data)
            return
        if peer.link is not None and not peer.link.closed:
            self._handled += self._feed(peer.link, data)

    def flush(self):
        for tr in self.transports:
            tr.flush(self)

    def _feed(self, link: Link, data: bytes) -> int:
        try:
            msgs = link.mav.parse_buffer(data) or []
        except Exception:  # pymavlink raises on some garbage even with robust parsing
            self.stats["bad"] += 1
            return 0
        n = 0
        for msg in msgs:
            verdict = self.signing.classify(link.mav, msg)
            if verdict != "ok":  # garbage, or refused for its signature (counted in signing.stats)
                self.stats["bad" if verdict == "bad" else "refused"] += 1
                continue
            self.stats["in"] += 1
            self._wake = 0.0
            raw = bytes(msg.get_msgbuf())
            if self.on_mavlink:
                self.on_mavlink(self.t, "in", raw)
            if link.role == "gcs" and self.on_operator is not None:
                self.on_operator(self.t, link.name, msg)
            forward, local = self.router.route(link, msg, self.links)
            for other in forward:
                self._forward(other, raw)
            if local:
                try:
                    self._handle(link, msg)
                except Exception as exc:  # never let a request stop the simulator
                    self.stats["bad"] += 1
                    self._text(link, 4, f"Bad {msg.get_type()}: {type(exc).__name__}")
            n += 1
        return n

    def _forward(self, link: Link, raw: bytes) -> None:
        if link.role in self._down:
            self.dropped[link.role]["out"] += len(raw)
            return
        if link.peer.send(raw):
            self.stats["forwarded"] += 1

    def _send(self, link: Link, msg):
        if msg is None:  # nothing to report yet (e.g. HOME_POSITION before home is set)
            return
        if self.signing.enabled:
            Signing.advance(link.mav, self.signing_now())
        try:
            buf = link.pack(msg)
        except Exception:
            self.stats["bad"] += 1
            return
        if link.role in self._down:
            self.dropped[link.role]["out"] += len(buf)
            return
        link.peer.send(buf)
        self.stats["out"] += 1
        if self.on_mavlink:
            self.on_mavlink(self.t, "out", buf)

    def _broadcast(self, builder):
        for link in self.links:
            try:
                msg = builder(link)
            except Exception:
                self.stats["bad"] += 1
                continue
            self._send(link, msg)

    def _text(self, link: Link | None, severity: int, text: str):
        def b(lk):
            return lk.mav.statustext_encode(severity, text.encode()[:50], 0, 0)
        if link is None:
            self._broadcast(b)
        else:
            self._send(link, b(link))

    # ------------------------------------------------------------------ periodic output
    def service(self, t: float):
        """Send autopilot events, the 1 Hz heartbeat and every stream message due at sim time ``t``."""
        self.t = t
        if self._windows:
            self._refresh_down(t)
        ap = self.ap
        if t < self._wake and not ap.events:
            return
        while ap.events:
            ev = ap.events.popleft()
            kind = ev[0]
            if kind == "statustext":
                self._text(None, ev[1], ev[2])
            elif kind == "mission_reached":
                self._broadcast(lambda lk, s=ev[1]: lk.mav.mission_item_reached_encode(s))
            elif kind == "mission_current":
                self._broadcast(self._msg_mission_current)
            elif kind == "home":
                self._broadcast(self._msg_home_position)
        if t >= self.next_heartbeat:
            self.next_heartbeat = math.floor(t) + 1.0
            self._broadcast(self._msg_heartbeat)
        for link in self.links:
            if link.intervals:
                nd = link.next_due
                for mid, iv in link.intervals.items():
                    due = nd.get(mid, 0.0)
                    if t + 1e-9 >= due:
                        # the first time, each message gets its own phase within its interval (a golden-ratio
                        # spread of its id), as ArduPilot spreads its streams over its loop: the messages of a
                        # "every stream at 10 Hz" request go out over the interval, not all in one step
                        nd[mid] = max(due + iv, t) if due > 0 else t + iv * (1.0 + (mid * 0.6180339887) % 1.0)
                        b = self._builders.get(mid)
                        if b is not None:
                            try:
                                msg = b(self, link)
                            except Exception:  # a state the builder cannot express must not stop the simulator
                                self.stats["bad"] += 1
                                continue
                            self._send(link, msg)
            for _ in range(min(len(link.param_queue), 10)):
                self._send(link, self._msg_param_value(link, link.param_queue.popleft()))
        wake = self.next_heartbeat
        for link in self.links:
            if link.param_queue:
                wake = 0.0
            for mid in link.intervals:
                d = link.next_due.get(mid, 0.0)
                if d < wake:
                    wake = d
        if self.mission_upload:
            wake = min(wake, self.mission_upload["t"] + 1.0 + 1e-6)
        self._wake = wake
        self._mission_upload_tick(t)
        self.flush()

    def _on_param(self, name: str, value: float):
        self._wake = 0.0
        if name.startswith("SR0_"):
            ids = STREAM_GROUPS.get(name[4:], (0, ()))[1]
            for link in self.links:
                for mid in ids:
                    if value > 0:
                        link.intervals[mid] = 1.0 / value
                    else:
                        link.intervals.pop(mid, None)
        elif name in SYSID_PARAMS:
            self.sysid = int(value)
            for link in self.links:
                link.mav.srcSystem = self.sysid

    # ------------------------------------------------------------------ input handling
    def _handle(self, link: Link, msg):
        """A message the router gave to the vehicle itself (for our system and component, or broadcast)."""
        mtype = msg.get_type()
        if mtype == "HEARTBEAT":  # only MAV_GCS_SYSID's feed the GCS failsafe (sitl.failsafe, GCS_MAVLINK)
            self.ap.heartbeat(msg.get_srcSystem())
            return
        if not self.ap.accept_packet(msg.get_srcSystem()):  # SYSID_ENFORCE
            return
        if mtype in pilot_input.HANDLERS:  # RC_CHANNELS_OVERRIDE, MANUAL_CONTROL (sitl/pilot_input.py)
            return pilot_input.HANDLERS[mtype](self.ap, msg, self.t)
        h = getattr(self, f"_on_{mtype.lower()}", None)
        if h is not None:
            h(link, msg)

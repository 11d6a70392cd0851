"""MAVLink transports of the SITL vehicle: sockets only, never blocking, every read and write bounded.

A transport owns sockets and turns them into *peers* (one TCP connection, one UDP address), each with a *role*
(``"onboard"``: the companion computer's link, like ArduPilot's TELEM2; ``"gcs"``: a ground station's). The
endpoint (:mod:`sitl.mavlink_endpoint`) polls every transport once per vehicle step and is told through its sink
``peer_opened(peer)`` / ``peer_data(peer, bytes)`` / ``peer_closed(peer)``.

Link URLs (``hil run --gcs``, ArduPilot SITL's names; not pymavlink's, where ``udp:`` listens):

* ``tcpin:HOST:PORT`` — serve TCP (ArduPilot SITL's 5760); several clients, at most ``max_clients``;
* ``tcp:HOST:PORT`` — connect out to a TCP server, reconnecting every second while it is not there;
* ``udpin:HOST:PORT`` — listen on UDP, reply to every sender (each its own peer, at most ``max_peers``);
* ``udp:HOST:PORT`` — send to HOST:PORT from a socket of our own (ArduPilot's ``--out``), accept its replies;
* ``none`` — no link.

Guarantees (the sim clock never waits on a peer):

* reads: a :class:`ReadBudget` per peer (per socket for UDP) bounds the bytes taken per poll; a ``gcs`` link is
  also rate-limited in wall time (:data:`GCS_READ_RATE` bytes/s per peer, :data:`GCS_TOTAL_RATE` for all of them
  together): a TCP peer beyond it is left unread (TCP flow control slows the sender), UDP datagrams beyond it are
  discarded unparsed (at most :data:`UDP_DISCARD_PER_POLL` per poll, the rest the kernel drops);
* writes: non-blocking; a TCP peer's queue holds at most :data:`MAX_OUT_BUFFER` bytes, whole messages beyond it are
  dropped (counted); a UDP send that would block is dropped; a peer that vanished is closed on its first error.
"""

from __future__ import annotations

import errno
import ipaddress
import select
import socket
import time
from dataclasses import dataclass

ROLES = ("onboard", "gcs")
KINDS = ("tcpin", "tcp", "udpin", "udp")
MAX_OUT_BUFFER = 1 << 20  # bytes queued per TCP peer
MAX_UDP_PEERS = 16  # senders remembered per UDP listening socket (a fuzzer must not exhaust us)
MAX_TCP_CLIENTS = 8  # clients per TCP server; more are accepted and closed at once
ACCEPTS_PER_POLL = 4
TRUSTED_BYTES_PER_POLL = 4 << 20  # a link without rate limit (onboard, tests): everything the kernel holds
TRUSTED_DATAGRAMS_PER_POLL = 4096
# A ground station sends a heartbeat a second and now and then a command, a mission or parameters (~100 messages
# a second at most, ~4 KiB/s); decoding, handling and forwarding one message costs ~0.1-0.2 ms on a busy machine.
GCS_READ_RATE = 4 << 10  # bytes per wall second from one ground-station peer (~0.7 × a 57600-baud radio)
GCS_READ_BURST = 16 << 10  # what a peer may send at once (a connecting ground station's requests)
GCS_BYTES_PER_POLL = 4 << 10
GCS_TOTAL_RATE = 8 << 10  # bytes per wall second from all ground-station peers of a vehicle together
UDP_DISCARD_PER_POLL = 256
RECONNECT_S = 1.0  # wall seconds between connection attempts of a ``tcp:`` link
UDP_BUFFER = 1 << 22


class LinkError(OSError):
    """A link that cannot be opened (port in use, address not available); the message names the URL."""


@dataclass(frozen=True)
class LinkUrl:
    """A parsed link URL: ``kind`` (one of :data:`KINDS`), ``host``, ``port``."""

    kind: str
    host: str
    port: int

    def __str__(self) -> str:
        return f"{self.kind}:{self.host}:{self.port}"

    @property
    def loopback(self) -> bool:
        return is_loopback(self.host)


def is_loopback(host: str) -> bool:
    """Whether ``host`` names this machine only (127.0.0.0/8, ::1, ``localhost``)."""
    if host == "localhost":
        return True
    try:
        return ipaddress.ip_address(host).is_loopback
    except ValueError:
        return False


def parse_link_url(text: str) -> LinkUrl | None:
    """``tcpin:HOST:PORT`` … ``udp:HOST:PORT`` → :class:`LinkUrl`; ``none`` → None; anything else ValueError.

    Port 0 (a free port) is allowed for the listening kinds (``tcpin``, ``udpin``) only.
    """
    text = text.strip()
    if text.lower() == "none":
        return None
    kind, _, rest = text.partition(":")
    host, _, port = rest.rpartition(":")
    if kind not in KINDS or not host or not port.isdigit() or not 0 <= int(port) <= 65535:
        raise ValueError(f"link {text!r}: expected tcpin:HOST:PORT, tcp:HOST:PORT, udpin:HOST:PORT, udp:HOST:PORT "
                         "or none")
    if int(port) == 0 and kind in ("tcp", "udp"):
        raise ValueError(f"link {text!r}: {kind}: connects to HOST:PORT, port 0 names no peer")
    return LinkUrl(kind, host, int(port))


def exposure(url: LinkUrl) -> str | None:
    """A one-line warning when ``url`` reaches beyond this machine, in the words of the virtual Pluto's (``hil
    pluto-server --bind``): "… is exposed on HOST:PORT (not loopback); anyone on that network can reach it"; None
    for loopback."""
    if url.loopback:
        return None
    if url.kind in ("tcpin", "udpin"):
        return (f"{url}: the vehicle is exposed on {url.host}:{url.port} (not loopback); anyone on that network can "
                "reach it and command it (arm, modes, parameters) unless its links are signed (--signing-key)")
    return (f"{url}: the vehicle is exposed to {url.host}:{url.port} (not loopback); its telemetry leaves this machine "
            "and that host can command it unless its links are signed (--signing-key)")


def _resolve(host: str, port: int) -> tuple[str, int]:
    try:
        return socket.getaddrinfo(host, port, socket.AF_INET, socket.SOCK_DGRAM)[0][4][:2]
    except OSError as exc:
        raise LinkError(errno.EADDRNOTAVAIL, f"{host}:{port}: cannot resolve {host!r}: {exc}") from None


def _bind(sock: socket.socket, url: LinkUrl, addr: tuple[str, int]) -> None:
    try:
        sock.bind(addr)
    except OSError as exc:
        sock.close()
        why = ("is already in use (another SITL, MAVProxy or hil run?)" if exc.errno == errno.EADDRINUSE
               else f"cannot be bound: {exc.strerror}")
        raise LinkError(exc.errno, f"{url}: {addr[0]}:{addr[1]} {why}") from None


class ReadBudget:
    """Bytes a peer may deliver per poll: ``per_poll``, and with ``rate`` a token bucket in wall time (bytes/s);
    with ``parent`` also no more than that (shared) budget allows."""

    def __init__(self, per_poll: int, rate: float | None = None, burst: int = 0, parent: ReadBudget | None = None):
        self.per_poll = int(per_poll)
        self.rate = rate
        self.burst = float(burst)
        self.tokens = float(burst)
        self.parent = parent
        self._t = time.monotonic()

    def allowance(self) -> int:
        allow = self.per_poll
        if self.rate is not None:
            now = time.monotonic()
            self.tokens = min(self.burst, self.tokens + (now - self._t) * self.rate)
            self._t = now
            allow = int(min(self.tokens, allow))
        if self.parent is not None:
            allow = min(allow, self.parent.allowance())
        return max(allow, 0)

    def spend(self, n: int) -> None:
        if self.rate is not None:
            self.tokens -= n
        if self.parent is not None:
            self.parent.spend(n)

    @classmethod
    def for_role(cls, role: str, limited: bool, datagrams: bool = False,
                 parent: ReadBudget | None = None) -> ReadBudget:
        if limited:
            return cls(GCS_BYTES_PER_POLL, GCS_READ_RATE, GCS_READ_BURST, parent)
        return cls(TRUSTED_DATAGRAMS_PER_POLL * 2048 if datagrams else TRUSTED_BYTES_PER_POLL)

    @classmethod
    def shared_gcs(cls) -> ReadBudget:
        """The budget all ground-station peers of one vehicle share (:data:`GCS_TOTAL_RATE`)."""
        return cls(1 << 30, GCS_TOTAL_RATE, GCS_READ_BURST)


class Peer:
    """One MAVLink peer: ``name`` (``tcp:HOST:PORT`` of the far end …), ``role``; ``send(bytes) -> bool``."""

    def __init__(self, name: str, role: str):
        self.name = name
        self.role = role
        self.closed = False
        self.link = None  # the endpoint's Link, set by it
        self.stats = {"in_bytes": 0, "out_bytes": 0, "send_dropped": 0}

    def send(self, buf: bytes) -> bool:  # pragma: no cover - overridden
        raise NotImplementedError


class TcpPeer(Peer):
    def __init__(self, sock: socket.socket, name: str, role: str, budget: ReadBudget):
        super().__init__(name, role)
        self.sock = sock
        self.out = bytearray()
        self.budget = budget

    def send(self, buf: bytes) -> bool:
        if self.closed or len(self.out) + len(buf) > MAX_OUT_BUFFER:  # a peer that does not read loses whole msgs
            self.stats["send_dropped"] += 1
            return False
        self.out += buf
        return True

    def read(self) -> bytes | None:
        """What the budget allows of what has arrived (b"" when nothing); None when the peer has gone."""
        allow = self.budget.allowance()
        chunks, got = [], 0
        while got < allow:
            try:
                data = self.sock.recv(min(65536, allow - got))
            except (BlockingIOError, InterruptedError):
                break
            except OSError:
                data = b""
            if not data:
                if chunks:
                    break  # deliver what came before the end; the next poll sees the end
                return None
            chunks.append(data)
            got += len(data)
        self.budget.spend(got)
        self.stats["in_bytes"] += got
        return b"".join(chunks)

    def flush(self) -> bool:
        """Send what is queued (one non-blocking send); False when the peer has gone."""
        if self.out and not self.closed:
            try:
                n = self.sock.send(self.out)
                del self.out[:n]
                self.stats["out_bytes"] += n
            except (BlockingIOError, InterruptedError):
                pass
            except OSError:
                return False
        return True

    def close(self) -> None:
        self.closed = True
        self.sock.close()


class UdpPeer(Peer):
    def __init__(self, sock: socket.socket, addr: tuple[str, int], role: str):
        super().__init__(f"udp:{addr[0]}:{addr[1]}", role)
        self.sock = sock
        self.addr = addr

    def send(self, buf: bytes) -> bool:
        if self.closed:
            return False
        try:
            self.sock.sendto(buf, self.addr)
        except OSError:  # would block, or the peer's port is closed: a datagram lost, as on a radio
            self.stats["send_dropped"] += 1
            return False
        self.stats["out_bytes"] += len(buf)
        return True


class Transport:
    """Base of the four transports: ``url``, ``role``, ``address`` (bound, or the far end for ``tcp``/``udp``)."""

    def __init__(self, url: LinkUrl, role: str, limited: bool, shared: ReadBudget | None = None):
        if role not in ROLES:
            raise ValueError(f"link {url}: role must be one of {ROLES}, got {role!r}")
        self.url = url
        self.role = role
        self.limited = limited
        self.shared = shared if limited else None
        self.address: tuple[str, int] = (url.host, url.port)
        self.stats = {"in_bytes": 0, "discarded": 0, "refused": 0}  # bytes taken; datagrams dropped unparsed; peers

    def initial_peers(self) -> list[Peer]:
        return []

    def watched(self) -> list[socket.socket] | None:
        """The sockets whose readability decides whether :meth:`poll` has work (None: poll every time)."""
        return None

    def poll(self, sink, ready=None) -> None:  # pragma: no cover - overridden
        """Take what arrived; ``ready`` (a set of sockets, or None for all) are those known to be readable."""
        raise NotImplementedError

    def flush(self, sink) -> None:
        return None

    def close(self) -> None:  # pragma: no cover - overridden
        raise NotImplementedError

    def _serve_tcp(self, peer: TcpPeer, sink) -> bool:
        data = peer.read()
        if data is None:
            peer.close()
            sink.peer_closed(peer)
            return False
        if data:
            self.stats["in_bytes"] += len(data)
            sink.peer_data(peer, data)
        return not peer.closed

    def _flush_tcp(self, peer: TcpPeer, sink) -> bool:
        if not peer.flush():
            peer.close()
            sink.peer_closed(peer)
            return False
        return True


def _tcp_options(sock: socket.socket) -> None:
    sock.setblocking(False)
    sock.setsockopt(socket.IPPROTO_TCP, socket.TCP_NODELAY, 1)


class TcpServer(Transport):
    """``tcpin:HOST:PORT``: serve TCP, at most ``max_clients`` at once (port 0: a free port)."""

    def __init__(self, url: LinkUrl, role: str, *, limited: bool = True, max_clients: int = MAX_TCP_CLIENTS,
                 shared: ReadBudget | None = None):
        super().__init__(url, role, limited, shared)
        s = socket.socket(socket.AF_INET, socket.SOCK_STREAM)
        s.setsockopt(socket.SOL_SOCKET, socket.SO_REUSEADDR, 1)
        _bind(s, url, (url.host, url.port))
        s.listen(8)
        s.setblocking(False)
        self.sock = s
        self.address = s.getsockname()[:2]
        self.max_clients = max_clients
        self.clients: list[TcpPeer] = []

    def watched(self) -> list[socket.socket]:
        return [self.sock] + [p.sock for p in self.clients]

    def poll(self, sink, ready=None) -> None:
        for _ in range(ACCEPTS_PER_POLL if ready is None or self.sock in ready else 0):
            try:
                conn, addr = self.sock.accept()
            except OSError:  # BlockingIOError: nobody waiting
                break
            if len(self.clients) >= self.max_clients:
                conn.close()
                self.stats["refused"] += 1
                continue
            _tcp_options(conn)
            peer = TcpPeer(conn, f"tcp:{addr[0]}:{addr[1]}", self.role,
                           ReadBudget.for_role(self.role, self.limited, parent=self.shared))
            self.clients.append(peer)
            sink.peer_opened(peer)
        for peer in list(self.clients):
            if ready is not None and peer.sock not in ready:
                continue
            if not self._serve_tcp(peer, sink):
                self.clients.remove(peer)

    def flush(self, sink) -> None:
        for peer in list(self.clients):
            if not self._flush_tcp(peer, sink):
                self.clients.remove(peer)

    def close(self) -> None:
        for peer in self.clients:
            peer.close()
        self.sock.close()


class TcpClient(Transport):
    """``tcp:HOST:PORT``: connect out (non-blocking), and again :data:`RECONNECT_S` after every loss."""

    def __init__(self, url: LinkUrl, role: str, *, limited: bool = True, shared: ReadBudget | None = None):
        super().__init__(url, role, limited, shared)
        self.target = _resolve(url.host, url.port)
        self.sock: socket.socket | None = None
        self.peer: TcpPeer | None = None
        self.retry_at = 0.0
        self.connects = 0

    def _start(self) -> None:
        s = socket.socket(socket.AF_INET, socket.SOCK_STREAM)
        s.setblocking(False)
        err = s.connect_ex(self.target)
        if err not in (0, errno.EINPROGRESS, errno.EWOULDBLOCK):
            s.close()
            self.retry_at = time.monotonic() + RECONNECT_S
            return
        self.sock = s

    def watched(self) -> list[socket.socket] | None:
        return [self.peer.sock] if self.peer is not None else None  # connecting: its own write check

    def poll(self, sink, ready=None) -> None:
        if self.peer is not None:
            if ready is not None and self.peer.sock not in ready:
                return
            if not self._serve_tcp(self.peer, sink):
                self._lost()
            return
        if self.sock is None:
            if time.monotonic() >= self.retry_at:
                self._start()
            return
        _, w, _ = select.select([], [self.sock], [], 0)
        if not w:
            return
        if self.sock.getsockopt(socket.SOL_SOCKET, socket.SO_ERROR) != 0:
            self.sock.close()
            self.sock = None
            self.retry_at = time.monotonic() + RECONNECT_S
            return
        _tcp_options(self.sock)
        self.connects += 1
        self.peer = TcpPeer(self.sock, f"tcp:{self.target[0]}:{self.target[1]}", self.role,
                            ReadBudget.for_role(self.role, self.limited, parent=self.shared))
        sink.peer_opened(self.peer)

    def _lost(self) -> None:
        self.peer = None
        self.sock = None
        self.retry_at = time.monotonic() + RECONNECT_S

    def flush(self, sink) -> None:
        if self.peer is not None and not self._flush_tcp(self.peer, sink):
            self._lost()

    def close(self) -> None:
        if self.peer is not None:
            self.peer.close()
        elif self.sock is not None:
            self.sock.close()


class _UdpTransport(Transport):
    def __init__(self, url: LinkUrl, role: str, limited: bool, bind_addr: tuple[str, int],
                 shared: ReadBudget | None = None):
        super().__init__(url, role, limited, shared)
        s = socket.socket(socket.AF_INET, socket.SOCK_DGRAM)
        s.setsockopt(socket.SOL_SOCKET, socket.SO_RCVBUF, UDP_BUFFER)
        s.setsockopt(socket.SOL_SOCKET, socket.SO_SNDBUF, UDP_BUFFER)
        _bind(s, url, bind_addr)
        s.setblocking(False)
        self.sock = s
        self.peers: dict[tuple[str, int], UdpPeer] = {}
        self.budget = ReadBudget.for_role(role, limited, datagrams=True, parent=self.shared)
        self.max_datagrams = UDP_DISCARD_PER_POLL if limited else TRUSTED_DATAGRAMS_PER_POLL

    def _peer_for(self, addr, sink) -> UdpPeer | None:  # pragma: no cover - overridden
        raise NotImplementedError

    def watched(self) -> list[socket.socket]:
        return [self.sock]

    def poll(self, sink, ready=None) -> None:
        if ready is not None and self.sock not in ready:
            return
        allow = self.budget.allowance()
        got = 0
        for _ in range(self.max_datagrams + (UDP_DISCARD_PER_POLL if self.limited else 0)):
            try:
                data, addr = self.sock.recvfrom(65536)
            except OSError:  # BlockingIOError: nothing more; ECONNREFUSED from an earlier send: ignore
                break
            if got + len(data) > allow:  # over budget: discarded unparsed
                self.stats["discarded"] += 1
                allow = got  # nothing more this poll
                continue
            peer = self._peer_for(addr[:2], sink)
            if peer is None:
                self.stats["refused"] += 1
                continue
            got += len(data)
            peer.stats["in_bytes"] += len(data)
            sink.peer_data(peer, data)
        self.budget.spend(got)
        self.stats["in_bytes"] += got

    def close(self) -> None:
        for p in self.peers.values():
            p.closed = True
        self.sock.close()


class UdpListener(_UdpTransport):
    """``udpin:HOST:PORT``: listen; every sender is a peer the vehicle replies to (oldest forgotten past
    ``max_peers``)."""

    def __init__(self, url: LinkUrl, role: str, *, limited: bool = True, max_peers: int = MAX_UDP_PEERS,
                 shared: ReadBudget | None = None):
        super().__init__(url, role, limited, (url.host, url.port), shared)
        self.address = self.sock.getsockname()[:2]
        self.max_peers = max_peers

    def _peer_for(self, addr, sink) -> UdpPeer:
        peer = self.peers.get(addr)
        if peer is None:
            if len(self.peers) >= self.max_peers:
                gone = self.peers.pop(next(iter(self.peers)))
                gone.closed = True
                sink.peer_closed(gone)
            peer = self.peers[addr] = UdpPeer(self.sock, addr, self.role)
            sink.peer_opened(peer)
        return peer


class UdpOut(_UdpTransport):
    """``udp:HOST:PORT``: send to HOST:PORT from our own socket (ArduPilot's ``--out``); replies are accepted
    from that address only. The socket binds 127.0.0.1 for a loopback target; for another it is connected to the
    target (bound by the kernel to the route's own address, the datagrams of anyone else dropped by it)."""

    def __init__(self, url: LinkUrl, role: str, *, limited: bool = True, bind: str | None = None,
                 shared: ReadBudget | None = None):
        target = _resolve(url.host, url.port)
        local = bind if bind is not None else ("127.0.0.1" if is_loopback(target[0]) else "0.0.0.0")
        super().__init__(url, role, limited, (local, 0), shared)
        if not is_loopback(target[0]):
            try:
                self.sock.connect(target)
            except OSError:  # no route now: sends fail (counted) until there is one, as before
                pass
        self.target = target
        self.address = target
        self.local_address = self.sock.getsockname()[:2]
        self.peers[target] = UdpPeer(self.sock, target, role)

    def initial_peers(self) -> list[Peer]:
        return [self.peers[self.target]]

    def _peer_for(self, addr, sink) -> UdpPeer | None:
        return self.peers.get(addr)


def readable(transports) -> set | None:
    """The watched sockets of ``transports`` that have something to read (data, a connection, an end), found with
    one ``select`` (one system call, one release of the interpreter lock, where a read per socket would take as many:
    in real time each is a chance for another thread to make the clock late); None (poll everything) when it fails.
    A transport that watches nothing (a ``tcp:`` link still connecting) checks for itself."""
    socks = []
    for tr in transports:
        socks.extend(tr.watched() or ())
    if not socks:
        return set()
    try:
        r, _, _ = select.select(socks, [], [], 0)
    except (OSError, ValueError):  # a socket closed under us: poll each, which finds it
        return None
    return set(r)


def open_transport(url: LinkUrl, role: str, *, limited: bool = True, bind: str | None = None,
                   shared: ReadBudget | None = None) -> Transport:
    """The transport of ``url`` with ``role``; ``limited`` applies the ground-station read rate limit (per peer,
    and ``shared`` by every limited link of the vehicle)."""
    if url.kind == "tcpin":
        return TcpServer(url, role, limited=limited, shared=shared)
    if url.kind == "tcp":
        return TcpClient(url, role, limited=limited, shared=shared)
    if url.kind == "udpin":
        return UdpListener(url, role, limited=limited, shared=shared)
    return UdpOut(url, role, limited=limited, bind=bind, shared=shared)

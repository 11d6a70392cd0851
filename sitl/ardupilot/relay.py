"""A TCP relay from the harness's loopback to arducopter's MAVLink port, with a tap for the world log.

Each client accepted on ``127.0.0.1:port`` gets its own upstream connection from ``connect()`` (in the
loopback-only namespace that is a socket opened inside it and handed out, see :mod:`sitl.ardupilot.netns`);
bytes are piped both ways unchanged, and ``tap(direction, data)`` sees them: ``"in"`` towards the vehicle,
``"out"`` from it (the directions of the world log's raw MAVLink). At most ``max_clients`` (:data:`MAX_CLIENTS`,
as the SITL's own ``tcpin:`` servers) are relayed at once; more are accepted and closed at once (counted in
``refused``).
"""

from __future__ import annotations

import logging
import socket
import threading
import time
from collections.abc import Callable

log = logging.getLogger(__name__)

MAX_CLIENTS = 8  # sessions relayed at once (sitl.mavlink_transport.MAX_TCP_CLIENTS)


class TcpRelay:
    """Relay ``127.0.0.1:port`` to connections made by ``connect``.

    Parameters
    ----------
    port : int
        Port to listen on, on 127.0.0.1 (0 picks a free one).
    connect : callable
        Returns a connected socket to the vehicle's port; may raise ``OSError`` while the vehicle boots.
    tap : callable(direction, bytes), optional
        Sees every chunk relayed.
    connect_timeout : float
        How long a client waits for the vehicle's port to accept, s.
    max_clients : int
        Sessions relayed at once; a client beyond them is closed as soon as it is accepted.
    """

    def __init__(self, port: int, connect: Callable[[], socket.socket],
                 tap: Callable[[str, bytes], None] | None = None, connect_timeout: float = 60.0,
                 max_clients: int = MAX_CLIENTS) -> None:
        self.max_clients = int(max_clients)
        self.sessions = 0
        self.refused = 0
        self.connect = connect
        self.tap = tap
        self.connect_timeout = connect_timeout
        self._stop = threading.Event()
        self._conns: set[socket.socket] = set()
        self._lock = threading.Lock()
        listener = socket.socket(socket.AF_INET, socket.SOCK_STREAM)
        listener.setsockopt(socket.SOL_SOCKET, socket.SO_REUSEADDR, 1)
        try:
            listener.bind(("127.0.0.1", port))
        except OSError as exc:
            listener.close()
            raise OSError(exc.errno, f"MAVLink port 127.0.0.1:{port} is taken (another instance?): "
                                     f"{exc.strerror}") from exc
        listener.listen(8)
        listener.settimeout(0.2)
        self.listener = listener
        self.address = listener.getsockname()[:2]
        self._thread = threading.Thread(target=self._accept, name=f"mavlink-relay-{self.address[1]}", daemon=True)
        self._thread.start()

    def _accept(self) -> None:
        while not self._stop.is_set():
            try:
                client, _ = self.listener.accept()
            except TimeoutError:
                continue
            except OSError:
                return
            with self._lock:
                full = self.sessions >= self.max_clients
                if full:
                    self.refused += 1
                else:
                    self.sessions += 1
            if full:
                log.warning("mavlink relay %s: refusing a client, already %d", self.address, self.max_clients)
                client.close()
                continue
            client.settimeout(None)
            threading.Thread(target=self._session, args=(client,), daemon=True).start()

    def _session(self, client: socket.socket) -> None:
        try:
            self._serve(client)
        finally:
            with self._lock:
                self.sessions -= 1

    def _upstream(self) -> socket.socket | None:
        deadline = time.monotonic() + self.connect_timeout
        while not self._stop.is_set():
            try:
                return self.connect()
            except OSError as exc:
                if time.monotonic() > deadline:
                    log.warning("mavlink relay %s: vehicle port not reachable: %s", self.address, exc)
                    return None
                time.sleep(0.2)
        return None

    def _serve(self, client: socket.socket) -> None:
        upstream = self._upstream()
        if upstream is None:
            client.close()
            return
        upstream.settimeout(None)
        for s in (client, upstream):
            s.setsockopt(socket.IPPROTO_TCP, socket.TCP_NODELAY, 1)
        with self._lock:
            self._conns.update((client, upstream))
        back = threading.Thread(target=self._pump, args=(upstream, client, "out"), daemon=True)
        back.start()
        self._pump(client, upstream, "in")
        back.join()
        with self._lock:
            self._conns.difference_update((client, upstream))
        client.close()
        upstream.close()

    def _pump(self, src: socket.socket, dst: socket.socket, direction: str) -> None:
        try:
            while data := src.recv(65536):
                if self.tap is not None:
                    try:
                        self.tap(direction, data)
                    except Exception:  # noqa: BLE001 - a logging failure must not cut the link
                        log.exception("mavlink relay tap failed")
                dst.sendall(data)
        except OSError:
            pass
        finally:
            for s in (src, dst):
                try:
                    s.shutdown(socket.SHUT_RDWR)
                except OSError:
                    pass

    def close(self) -> None:
        self._stop.set()
        self.listener.close()
        with self._lock:
            conns = list(self._conns)
        for s in conns:
            try:
                s.shutdown(socket.SHUT_RDWR)
            except OSError:
                pass
        self._thread.join(timeout=2)

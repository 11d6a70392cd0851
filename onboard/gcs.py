"""Ground-station telemetry: a versioned JSON-over-UDP format, its sender, and ``onboard gcs`` (a live table).

Each datagram is one UTF-8 JSON object (≤ 64 KiB) with ``"v": 1`` (format version), ``"type"`` (``"status"``
every ``gcs.period_s`` of vehicle time, ``"final"`` once with the final estimates), ``"seq"``, ``"t"`` (vehicle
time, s), ``"mission"`` (name), ``"phase"``, ``"uav"`` (lat, lon, alt_m above home, east, north, vn, ve, vd m/s,
mode, armed), ``"battery"`` (remaining_pct, voltage_v), ``"link"`` (ok), and ``"ues"``: per UE ``id``, ``found``,
``n`` (measurements), ``estimate`` (the steering estimate: east, north, lat, lon), ``mean_shift``,
``path_loss`` (each east/north/lat/lon or null), ``cov`` (2×2 m², or null) and ``gamma_map`` (the sparse γ map,
``[[i, j, γ dB], …]`` on the grid of the top-level ``"gamma_grid"``: onboard.gamma_map). Full reference in
``docs/mission.md``. Receivers ignore datagrams that are not JSON or carry another major version.
"""

from __future__ import annotations

import ipaddress
import json
import logging
import socket
import sys
from collections.abc import Iterator

__all__ = ["FORMAT_VERSION", "GcsReceiver", "GcsSender", "parse_addr", "render_table", "status_message"]

FORMAT_VERSION = 1
MAX_DATAGRAM = 65507


def parse_addr(s: str, default_host: str = "127.0.0.1", allow_zero: bool = False) -> tuple[str, int]:
    """``HOST:PORT`` or ``PORT`` → (host, port); ValueError naming the problem (port 0 = any, to bind)."""
    host, _, port = s.rpartition(":")
    host = host or default_host
    try:
        p = int(port)
    except ValueError:
        raise ValueError(f"expected HOST:PORT, got {s!r}") from None
    if not (0 if allow_zero else 1) <= p < 65536:
        raise ValueError(f"port must be in 1..65535, got {p}")
    return host.strip("[]"), p


log = logging.getLogger(__name__)


def is_loopback(host: str) -> bool:
    """Whether ``host`` names this machine only (127.0.0.0/8, ::1, ``localhost``)."""
    if host == "localhost":
        return True
    try:
        return ipaddress.ip_address(host).is_loopback
    except ValueError:
        return False


def exposure(what: str, host: str, port: int) -> str | None:
    """The harness's one-line exposure warning ("… is exposed on HOST:PORT (not loopback); anyone on that network
    can reach it", as ``hil pluto-server --bind`` says it) for ``what`` at ``host``:``port``; None on loopback."""
    if is_loopback(host):
        return None
    return f"onboard gcs: {what} is exposed on {host}:{port} (not loopback); anyone on that network can reach it"


def _en(x):
    return None if x is None else {"east": round(x["east"], 3), "north": round(x["north"], 3),
                                   "lat": x["lat"], "lon": x["lon"]}  # fmt: skip


def status_message(kind: str, seq: int, t: float | None, mission: str, phase: str, vehicle, estimates: dict,
                   link_ok: bool = True, gamma: tuple | None = None) -> dict:  # fmt: skip
    """Build one telemetry datagram's object from the vehicle state and the UeEstimate dict; ``gamma`` is
    (``GammaGrid``, {ue_id: sparse cells}) for the γ maps, or None."""
    v = vehicle
    uav = None
    if v is not None and v.lat is not None:
        e, n, _ = v.enu
        uav = {"lat": v.lat, "lon": v.lon, "alt_m": round(v.rel_alt, 2), "east": round(e, 2), "north": round(n, 2),
               "vn": round(v.vel_ned[0], 2), "ve": round(v.vel_ned[1], 2), "vd": round(v.vel_ned[2], 2),
               "mode": v.mode, "armed": v.armed}  # fmt: skip
    ues = []
    for uid, est in estimates.items():
        d = est.to_dict()
        steer = d["path_loss"] if (est.steer == "path_loss" and d["path_loss"] is not None) else d["mean_shift"]
        ues.append({"id": uid, "found": est.found, "n": est.n_measurements, "estimate": _en(steer),
                    "mean_shift": _en(d["mean_shift"]), "path_loss": _en(d["path_loss"]), "cov": est.cov})  # fmt: skip
        if gamma is not None:
            ues[-1]["gamma_map"] = gamma[1].get(uid, [])
    out = {
        "v": FORMAT_VERSION, "type": kind, "seq": seq, "t": t, "mission": mission, "phase": phase, "uav": uav,
        "battery": None if v is None else {"remaining_pct": v.battery_pct, "voltage_v": v.voltage_v},
        "link": {"ok": link_ok}, "ues": ues,
    }  # fmt: skip
    if gamma is not None:
        out["gamma_grid"] = gamma[0].to_dict()
    return out


class GcsSender:
    """UDP sender of telemetry datagrams to ``HOST:PORT``; never raises on a network error (counts it).

    Its socket never listens on every interface: to a loopback address it binds 127.0.0.1 (or ::1); to another host
    it is connected to that host (bound by the kernel to the route's own address, datagrams from anyone else
    dropped) and the exposure warning is logged once (:attr:`exposure`).
    """

    def __init__(self, addr: str | tuple[str, int]):
        self.addr = parse_addr(addr) if isinstance(addr, str) else addr
        fam = socket.AF_INET6 if ":" in self.addr[0] else socket.AF_INET
        self.sock = socket.socket(fam, socket.SOCK_DGRAM)
        self.seq = 0
        self.errors = 0
        self.connected = False
        self.exposure = exposure("the telemetry sent to it", *self.addr)
        try:
            if self.exposure is None:
                self.sock.bind(("::1" if fam == socket.AF_INET6 else "127.0.0.1", 0))
            else:
                self.sock.connect(self.addr)
                self.connected = True
        except OSError:  # no route yet, name not resolved: sendto() later, each failure counted
            self.errors += 1
        if self.exposure is not None:
            log.warning(self.exposure)
        self.sock.setblocking(False)

    def send(self, obj: dict) -> bool:
        data = json.dumps(obj, separators=(",", ":")).encode()
        if len(data) > MAX_DATAGRAM and "gamma_grid" in obj:  # the γ maps go first
            obj = {**{k: v for k, v in obj.items() if k != "gamma_grid"},
                   "ues": [{k: v for k, v in u.items() if k != "gamma_map"} for u in obj["ues"]]}
            data = json.dumps(obj, separators=(",", ":")).encode()
        if len(data) > MAX_DATAGRAM:
            obj = dict(obj, ues=[{k: u[k] for k in ("id", "found", "n", "estimate")} for u in obj["ues"]])
            data = json.dumps(obj, separators=(",", ":")).encode()
        try:
            if self.connected:
                self.sock.send(data)
            else:
                self.sock.sendto(data, self.addr)
        except OSError:
            self.errors += 1
            return False
        self.seq += 1
        return True

    def close(self) -> None:
        self.sock.close()


class GcsReceiver:
    """Receives telemetry datagrams; garbage and other versions are counted in ``rejected`` and skipped."""

    def __init__(self, addr: str = "127.0.0.1:14600"):
        self.addr = parse_addr(addr, allow_zero=True)
        fam = socket.AF_INET6 if ":" in self.addr[0] else socket.AF_INET
        self.sock = socket.socket(fam, socket.SOCK_DGRAM)
        self.sock.bind(self.addr)
        self.addr = self.sock.getsockname()[:2]
        self.rejected = 0
        self.exposure = exposure("the telemetry listener", *self.addr[:2])
        if self.exposure is not None:
            log.warning(self.exposure)

    def receive(self, timeout: float | None = 1.0) -> dict | None:
        """The next valid datagram, or None on timeout."""
        self.sock.settimeout(timeout)
        while True:
            try:
                data, _ = self.sock.recvfrom(MAX_DATAGRAM + 1)
            except (TimeoutError, BlockingIOError):
                return None
            try:
                obj = json.loads(data.decode())
                if not isinstance(obj, dict) or obj.get("v") != FORMAT_VERSION or "type" not in obj:
                    raise ValueError("not a v1 telemetry object")
            except (UnicodeDecodeError, ValueError):
                self.rejected += 1
                continue
            return obj

    def messages(self, timeout: float | None = 1.0) -> Iterator[dict]:
        while True:
            m = self.receive(timeout)
            if m is None:
                return
            yield m

    def close(self) -> None:
        self.sock.close()


def _f(x, fmt="{:.1f}"):
    return "-" if x is None else fmt.format(x)


def render_table(msg: dict) -> str:
    """A text table of one telemetry object (what ``onboard gcs`` shows)."""
    u = msg.get("uav") or {}
    b = msg.get("battery") or {}
    lines = [
        f"{msg.get('mission', '')}  t={_f(msg.get('t'))} s  phase={msg.get('phase')}"
        f"  [{msg.get('type')} #{msg.get('seq')}]"
        f"  link={'ok' if (msg.get('link') or {}).get('ok', True) else 'LOST'}",
        f"UAV  E {_f(u.get('east'))} m  N {_f(u.get('north'))} m  alt {_f(u.get('alt_m'))} m  "
        f"v {_f(u.get('vn'))}/{_f(u.get('ve'))}/{_f(u.get('vd'))} m/s  mode {u.get('mode', '-')}  "
        f"battery {_f(b.get('remaining_pct'), '{:.0f}')} % {_f(b.get('voltage_v'), '{:.2f}')} V",
        f"{'UE':<10}{'found':>6}{'n':>7}{'east m':>10}{'north m':>10}{'lat':>13}{'lon':>13}{'σ m':>8}",
    ]
    for ue in msg.get("ues") or []:
        e = ue.get("estimate") or {}
        cov = ue.get("cov")
        sig = None
        if cov:
            try:
                sig = (max(float(cov[0][0]), 0.0) + max(float(cov[1][1]), 0.0)) ** 0.5
            except (TypeError, ValueError, IndexError):
                sig = None
        lines.append(
            f"{str(ue.get('id')):<10}{'yes' if ue.get('found') else 'MISS':>6}{ue.get('n', 0):>7}"
            f"{_f(e.get('east')):>10}{_f(e.get('north')):>10}{_f(e.get('lat'), '{:.6f}'):>13}"
            f"{_f(e.get('lon'), '{:.6f}'):>13}{_f(sig):>8}"
        )
    return "\n".join(lines)


def run_gcs(listen: str, count: int | None = None, timeout: float | None = None, out=sys.stdout) -> int:
    """``onboard gcs``: print a live table for each datagram; stop after ``count`` or ``timeout`` s of silence."""
    rx = GcsReceiver(listen)
    print(f"onboard gcs: listening on udp {rx.addr[0]}:{rx.addr[1]}", file=out, flush=True)
    tty = hasattr(out, "isatty") and out.isatty()
    n = 0
    try:
        while count is None or n < count:
            m = rx.receive(timeout if timeout is not None else None)
            if m is None:
                break
            n += 1
            if tty:
                out.write("\x1b[H\x1b[2J")
            print(render_table(m), file=out, flush=True)
            if not tty:
                print(file=out)
    except KeyboardInterrupt:
        pass
    finally:
        rx.close()
    if rx.rejected:
        print(f"onboard gcs: ignored {rx.rejected} datagram(s) that were not v{FORMAT_VERSION} telemetry", file=out)
    return 0

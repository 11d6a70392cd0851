"""Ground-station links of a run (``hil run --gcs``): the defaults per clock, the URL checks, the printed lines.

The links themselves are the vehicle's (``sitl.mavlink_transport``, ``sitl.mavlink_endpoint``); docs/rehearsal.md,
"Ground-station links", says what each URL does and how messages are routed.
"""

from __future__ import annotations

import argparse

#: Ground-station links of ``hil run`` when ``--gcs`` is not given, per clock: in real time those of ArduPilot SITL
#: (TCP 5760 served, UDP out to 14550 where QGroundControl listens); in lockstep none (a ground station's traffic
#: would make the run depend on it).
DEFAULT_GCS = {"realtime": ("tcpin:127.0.0.1:5760", "udp:127.0.0.1:14550"), "lockstep": ()}


def gcs_links(gcs, clock: str, autopilot: str = "builtin") -> list[str]:
    """The ground-station link URLs of a run: ``gcs`` (URLs, ``none`` for no link) or :data:`DEFAULT_GCS`; the
    arducopter autopilot gets none by default (a ground station talks to arducopter's own ports)."""
    from sitl.mavlink_transport import parse_link_url

    if gcs is None:
        return list(DEFAULT_GCS[clock]) if autopilot == "builtin" else []
    urls = [u for u in gcs if parse_link_url(u) is not None]  # ValueError on a malformed URL
    if len(urls) != len(gcs) and urls:
        raise ValueError(f"--gcs none cannot be combined with links ({', '.join(urls)})")
    return urls


def describe_gcs(url: str, addr: tuple[str, int]) -> str:
    """One line saying where a ground-station link is and how a ground station reaches it."""
    kind = url.split(":", 1)[0]
    host, port = addr
    how = {"tcpin": f"serving TCP on {host}:{port}: QGroundControl/MAVProxy/pymavlink tcp:{host}:{port}",
           "udp": f"sending to UDP {host}:{port} and accepting its replies (QGroundControl listens on 14550): "
                  f"MAVProxy --master udpin:{host}:{port}",
           "udpin": f"listening on UDP {host}:{port}, replying to senders: pymavlink/MAVProxy udpout:{host}:{port}",
           "tcp": f"connecting to TCP {host}:{port} (again every second until it answers)"}[kind]
    return f"hil run: ground-station link {url} — {how}"


def gcs_url_arg(text: str) -> str:
    """argparse type of ``--gcs``: the URL normalised, ``none`` kept; ArgumentTypeError naming the forms."""
    from sitl.mavlink_transport import parse_link_url

    try:
        url = parse_link_url(text)
    except ValueError as exc:
        raise argparse.ArgumentTypeError(str(exc)) from None
    return "none" if url is None else str(url)

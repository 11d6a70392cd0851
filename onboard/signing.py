"""MAVLink 2 signing of the onboard computer's link to the autopilot (``[mavlink] signing_key`` of mission.toml,
``onboard fly --signing-key FILE``; docs/mission.md).

The key file holds 64 hex digits or a passphrase, hashed with SHA-256 as MAVProxy's ``signing setup PASSPHRASE``
does, so the vehicle, the ground station and this computer share one passphrase (the harness reads the same file
format in ``sitl.mavlink_signing``; onboard never imports the harness, hence this small twin).

pymavlink does the signing (``setup_signing``). The timestamp starts at 0, never from the wall clock (onboard's logic
and logs never read it): the first signed message verified from the vehicle raises it to the vehicle's (GPS time on
ArduPilot, scenario time in the harness), as pymavlink's parser follows the newest timestamp it accepts; what is sent
before that is refused by the vehicle as a stream a minute behind and is sent again later (stream requests,
commands), as after any loss. Unsigned messages accepted: RADIO_STATUS and RADIO only, as ArduPilot does.
"""

from __future__ import annotations

import hashlib
import re
from pathlib import Path

from pymavlink.dialects.v20 import ardupilotmega as mav

__all__ = ["SigningKeyError", "enable_signing", "key_from_text", "load_signing_key", "refused"]

ACCEPT_UNSIGNED = frozenset({mav.MAVLINK_MSG_ID_RADIO_STATUS, mav.MAVLINK_MSG_ID_RADIO})
LINK_ID = 0  # fixed, so that lockstep logs repeat (pymavlink would number links per process)
_HEX_KEY = re.compile(r"[0-9a-fA-F]{64}")


class SigningKeyError(ValueError):
    """A key file that cannot be used; the message names the file and why."""


def key_from_text(text: str) -> bytes:
    """64 hex digits → those 32 bytes; another single word → SHA-256 of its ASCII bytes (MAVProxy's passphrase)."""
    text = text.strip()
    if not text:
        raise ValueError("empty: expected 64 hex digits or a passphrase")
    if any(c.isspace() for c in text):
        raise ValueError("expected one word: 64 hex digits or a passphrase without blanks, as MAVProxy's "
                         "'signing setup PASSPHRASE' takes")
    if _HEX_KEY.fullmatch(text):
        return bytes.fromhex(text)
    try:
        return hashlib.sha256(text.encode("ascii")).digest()
    except UnicodeEncodeError:
        raise ValueError("a signing passphrase must be ASCII (MAVProxy hashes its ASCII bytes)") from None


def load_signing_key(path) -> bytes:
    """The 32-byte key in file ``path``; :class:`SigningKeyError` names the file and the reason."""
    p = Path(path)
    try:
        text = p.read_text(encoding="utf-8")
    except (OSError, UnicodeDecodeError) as exc:
        raise SigningKeyError(f"signing key {p}: cannot read it: {getattr(exc, 'strerror', None) or exc}") from None
    try:
        return key_from_text(text)
    except ValueError as exc:
        raise SigningKeyError(f"signing key {p}: {exc}") from None


def _accept_unsigned(_mav, msg_id: int) -> bool:
    return msg_id in ACCEPT_UNSIGNED


def enable_signing(conn, key: bytes) -> None:
    """Sign what pymavlink connection ``conn`` sends with ``key`` and refuse unsigned input but RADIO_STATUS/RADIO."""
    conn.setup_signing(bytes(key), sign_outgoing=True, allow_unsigned_callback=_accept_unsigned, initial_timestamp=0,
                       link_id=LINK_ID)


def refused(conn) -> int:
    """Messages ``conn`` refused for their signature (unsigned, wrong key, old timestamp)."""
    return int(conn.mav.signing.reject_count)  # every refusal passes the unsigned callback, which counts it

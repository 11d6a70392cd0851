"""MAVLink 2 signing of the SITL vehicle's links, as ArduPilot 4.6 does it (``libraries/GCS_MAVLink/GCS_Signing.cpp``).

pymavlink's own signing does the work (``MAVLink.signing``: ``secret_key``, ``link_id``, ``sign_outgoing``,
``allow_unsigned_callback``, ``timestamp``); this module holds the vehicle's key store and the rules around it:

* the key: 32 bytes from a file the user names (:func:`load_signing_key`: 64 hex digits, or a passphrase hashed with
  SHA-256 exactly as MAVProxy's ``signing setup PASSPHRASE`` does, so a team types the same passphrase into both);
* once a key is set, every link signs what the vehicle sends (``MAVLINK_SIGNING_FLAG_SIGN_OUTGOING``) and refuses
  what arrives unsigned or badly signed, except RADIO_STATUS and RADIO (ArduPilot's ``accept_list``); an all-zero
  key with a zero timestamp turns signing off (ArduPilot's ``load_signing_key``). ArduPilot also accepts everything
  on channel 0 (USB on a flight controller, SERIAL0 = TCP 5760 in its SITL); the harness has no USB, so no link is
  exempt;
* timestamps are in 10 µs units since 2015-01-01 (the MAVLink 2 signing spec). ArduPilot raises every link's
  timestamp to GPS time (``update_signing_timestamp``); here GPS time is the scenario epoch plus sim time
  (:func:`signing_timestamp`), so lockstep logs stay byte for byte the same; a link's timestamp also follows the
  newest one it accepts (pymavlink, as the C library), and a received timestamp must grow per stream
  (link id, sysid, compid) and a new stream's may be at most a minute behind ours;
* the streams' last timestamps are shared by every link (ArduPilot's static ``signing_streams``): a message heard
  on one link and replayed on another is refused;
* SETUP_SIGNING (from a signed link once a key is set, since the parser refuses it otherwise) replaces the key on
  every link at once, refused while armed ("ERROR: Won't setup signing when armed"); the new key lasts for the rest
  of the run (ArduPilot keeps it in FRAM; the harness never rewrites the user's key file) and its timestamp starts a
  minute past SETUP_SIGNING's ``initial_timestamp``, as ArduPilot's does.

One deliberate difference from pymavlink 2.4: its ``check_signature`` stores a stream's timestamp before it compares
the signature, so a forged message carrying a far-future timestamp would lock that stream out; :class:`SignedMAVLink`
restores the stream's timestamp when the signature is wrong, as the C library (which checks the signature first).
"""

from __future__ import annotations

import hashlib
import re
from pathlib import Path

from pymavlink.dialects.v20 import ardupilotmega as mavlink

__all__ = ["ACCEPT_UNSIGNED", "SIGNING_EPOCH_UNIX_S", "SignedMAVLink", "Signing", "SigningKeyError",
           "key_from_text", "load_signing_key", "passphrase_to_key", "signing_timestamp"]

SIGNING_EPOCH_UNIX_S = 1_420_070_400  # 2015-01-01T00:00:00Z, the signing timestamp's origin
TICKS_PER_S = 100_000  # timestamp unit 10 µs
NEW_STREAM_SLACK = 6_000_000  # a new stream's timestamp may be one minute behind ours (pymavlink, C library)
SETUP_OFFSET = 60 * TICKS_PER_S  # ArduPilot starts a loaded key's timestamp a minute past the stored one
# unsigned (or badly signed) messages ArduPilot still takes from a signed link: a telemetry radio's own reports
ACCEPT_UNSIGNED = frozenset({mavlink.MAVLINK_MSG_ID_RADIO_STATUS, mavlink.MAVLINK_MSG_ID_RADIO})
_HEX_KEY = re.compile(r"[0-9a-fA-F]{64}")


class SigningKeyError(ValueError):
    """A key file that cannot be used; the message names the file and why."""


def passphrase_to_key(passphrase: str) -> bytes:
    """The 32-byte key of ``passphrase``: SHA-256 of its ASCII bytes (MAVProxy's ``signing setup``/``signing key``)."""
    try:
        raw = passphrase.encode("ascii")
    except UnicodeEncodeError:
        raise ValueError("a signing passphrase must be ASCII (MAVProxy hashes its ASCII bytes)") from None
    return hashlib.sha256(raw).digest()


def key_from_text(text: str) -> bytes:
    """64 hex digits → those 32 bytes; any other non-empty text (one line, surrounding blanks stripped) → the
    passphrase's key (:func:`passphrase_to_key`). MAVProxy passphrases have no blanks (``signing setup`` takes one
    word), nor then do these."""
    text = text.strip()
    if not text:
        raise ValueError("empty: expected 64 hex digits or a passphrase")
    if "\n" in text or any(c.isspace() for c in text):
        raise ValueError("expected one word: 64 hex digits or a passphrase without blanks, as MAVProxy's "
                         "'signing setup PASSPHRASE' takes")
    if _HEX_KEY.fullmatch(text):
        return bytes.fromhex(text)
    return passphrase_to_key(text)


def load_signing_key(path) -> bytes:
    """The 32-byte signing key in file ``path`` (see :func:`key_from_text`); :class:`SigningKeyError` names the file
    and the reason."""
    p = Path(path)
    try:
        text = p.read_text(encoding="utf-8")
    except (OSError, UnicodeDecodeError) as exc:
        raise SigningKeyError(f"signing key {p}: cannot read it: {getattr(exc, 'strerror', None) or exc}") from None
    try:
        return key_from_text(text)
    except ValueError as exc:
        raise SigningKeyError(f"signing key {p}: {exc}") from None


def signing_timestamp(unix_s: float) -> int:
    """The signing timestamp (10 µs units since 2015-01-01) of Unix time ``unix_s`` (s)."""
    return max(0, int(round((unix_s - SIGNING_EPOCH_UNIX_S) * TICKS_PER_S)))


def _accept_unsigned(_mav, msg_id: int) -> bool:
    return msg_id in ACCEPT_UNSIGNED


class SignedMAVLink(mavlink.MAVLink):
    """pymavlink's MAVLink with the reason of the last refused signature (``last_refusal``: "old_timestamp" or
    "bad_signature") and a bad signature's timestamp not kept for its stream (see the module text)."""

    last_refusal: str | None = None

    def check_signature(self, msgbuf, srcSystem, srcComponent):
        key = (msgbuf[-13], srcSystem, srcComponent)
        streams = self.signing.stream_timestamps
        had, before = key in streams, streams.get(key)
        tlow, thigh = self.mav_sign_unpacker.unpack(msgbuf[-12:-6])
        ts = tlow + (thigh << 32)
        old = ts <= before if had else ts + NEW_STREAM_SLACK < self.signing.timestamp
        ok = super().check_signature(msgbuf, srcSystem, srcComponent)
        if not ok:
            self.last_refusal = "old_timestamp" if old else "bad_signature"
            if had:
                streams[key] = before
            else:
                streams.pop(key, None)
        return ok


class Signing:
    """The vehicle's signing key store and counters, applied to each link's pymavlink parser.

    Parameters
    ----------
    key : 32 bytes, or None (no signing: every message accepted, nothing signed)
    initial_timestamp : the first timestamp (10 µs since 2015) of a link opened before sim time gives a later one

    Attributes
    ----------
    stats : dict
        ``signed_in`` messages with a good signature; ``unsigned_accepted`` (RADIO_STATUS/RADIO, or every message
        while no key is set); refused: ``unsigned_refused``, ``bad_signature``, ``old_timestamp``; ``key_changes``
        by SETUP_SIGNING and ``setup_refused`` (while armed).
    """

    def __init__(self, key: bytes | None = None, initial_timestamp: int = 0):
        self.key: bytes | None = None
        self.streams: dict = {}  # (link id, sysid, compid) -> newest timestamp; shared by every link
        self.base_timestamp = 0
        self.stats = {"signed_in": 0, "unsigned_accepted": 0, "unsigned_refused": 0, "bad_signature": 0,
                      "old_timestamp": 0, "key_changes": 0, "setup_refused": 0}
        self._next_link_id = 0
        self.set_key(key, initial_timestamp)

    @property
    def enabled(self) -> bool:
        return self.key is not None

    def set_key(self, key: bytes | None, initial_timestamp: int = 0) -> None:
        """Use ``key`` from now on (None, or all zero with timestamp 0: signing off); links are updated by
        :meth:`apply`."""
        if key is not None:
            key = bytes(key)
            if len(key) != 32:
                raise ValueError(f"a MAVLink signing key is 32 bytes, got {len(key)}")
            if initial_timestamp == 0 and not any(key):
                key = None
        self.key = key
        self.base_timestamp = int(initial_timestamp)

    def new_link_id(self) -> int:
        """The link id of the next link opened (0, 1, … in opening order, as ArduPilot numbers its channels)."""
        lid = self._next_link_id % 256
        self._next_link_id += 1
        return lid

    def apply(self, mav: mavlink.MAVLink, link_id: int, timestamp: int | None = None) -> None:
        """Configure one link's parser ``mav``: sign outgoing, accept unsigned only from :data:`ACCEPT_UNSIGNED`,
        the shared stream table; ``timestamp`` (default :attr:`base_timestamp`); no key: signing off."""
        s = mav.signing
        if self.key is None:
            s.secret_key = None
            s.sign_outgoing = False
            s.allow_unsigned_callback = None
            return
        s.secret_key = self.key
        s.link_id = int(link_id) % 256
        s.sign_outgoing = True
        s.allow_unsigned_callback = _accept_unsigned
        s.stream_timestamps = self.streams
        s.timestamp = self.base_timestamp if timestamp is None else int(timestamp)

    @staticmethod
    def advance(mav: mavlink.MAVLink, timestamp: int) -> None:
        """Raise ``mav``'s signing timestamp to ``timestamp`` (GPS time: ArduPilot's ``update_signing_timestamp``)."""
        s = mav.signing
        if s.sign_outgoing and s.timestamp < timestamp:
            s.timestamp = timestamp

    def setup(self, key: bytes, initial_timestamp: int) -> None:
        """SETUP_SIGNING's key and ``initial_timestamp`` (10 µs since 2015): ArduPilot's ``load_signing_key`` —
        all zero with timestamp 0 turns signing off, else links start a minute past ``initial_timestamp``."""
        self.set_key(key, initial_timestamp)
        if self.key is not None:
            self.base_timestamp = int(initial_timestamp) + SETUP_OFFSET
        self.stats["key_changes"] += 1

    def classify(self, mav: mavlink.MAVLink, msg) -> str:
        """One parse result ``msg`` of link parser ``mav``: "ok", "refused" (for its signature: counted in
        :attr:`stats`) or "bad" (garbage)."""
        if msg.get_type() != "BAD_DATA":
            if self.key is not None:
                self.stats["signed_in" if getattr(msg, "_signed", False) else "unsigned_accepted"] += 1
            return "ok"
        if self.key is None or getattr(msg, "reason", "") != "Invalid signature":
            return "bad"
        raw = bytes(msg.get_msgbuf())
        signed = len(raw) > 2 and raw[0] == mavlink.PROTOCOL_MARKER_V2 and bool(raw[2] & mavlink.MAVLINK_IFLAG_SIGNED)
        why = getattr(mav, "last_refusal", None) if signed else None
        self.stats[why or "unsigned_refused"] += 1
        if isinstance(mav, SignedMAVLink):
            mav.last_refusal = None
        return "refused"


class SigningProtocol:
    """Mixin of :class:`sitl.mavlink_endpoint.MavlinkEndpoint`: the signing clock and SETUP_SIGNING (ArduPilot's
    ``handle_setup_signing``). Needs ``signing`` (:class:`Signing`), ``epoch_unix_s``, ``t``, ``links``, ``ap``."""

    def signing_now(self) -> int:
        """The signing timestamp of the current sim time (scenario epoch + t: the vehicle's GPS time)."""
        return signing_timestamp(self.epoch_unix_s + self.t)

    def _on_setup_signing(self, link, msg) -> None:
        if self.ap.armed:
            self.signing.stats["setup_refused"] += 1
            self._text(link, mavlink.MAV_SEVERITY_WARNING, "ERROR: Won't setup signing when armed")
            return
        key = bytes(bytearray(msg.secret_key)).ljust(32, b"\0")[:32]
        self.signing.setup(key, int(msg.initial_timestamp))
        for lk in self.links:  # "activate it immediately on all links"
            self.signing.apply(lk.mav, lk.link_id)

"""ArduPilot SIM_JSON physics server: a real ``arducopter`` flies the JSBSim F450.

ArduPilot's SITL, started with ``--model JSON:127.0.0.1``, sends one binary *servo packet* per physics step to
UDP port 9002 (+10 per instance) and blocks until the physics answers with one line of JSON describing the
vehicle after that step. This module is the physics side of that exchange:

* :func:`parse_servo_packet` decodes the two packet layouts SIM_JSON sends, all little-endian::

      uint16 magic (18458) | uint16 frame_rate | uint32 frame_count | uint16 pwm[16]   (40 bytes)
      uint16 magic (29569) | uint16 frame_rate | uint32 frame_count | uint16 pwm[32]   (72 bytes, SERVO_32_ENABLE=1)

* :func:`format_reply` writes the reply: ``timestamp`` (s, physics time), ``imu.gyro`` (rad/s, body FRD),
  ``imu.accel_body`` (m/s², body FRD, specific force: ``[0,0,-9.8]`` at rest), ``position`` and ``velocity``
  (m, m/s, NED relative to home) and ``quaternion`` ``[w,x,y,z]`` (body to NED). ArduPilot's parser is a
  ``strstr``/``sscanf`` scanner, not a JSON parser: it skips exactly two characters after a key (``":``), so
  there must be no space after a colon, and booleans must be written ``1``/``0``.
* :class:`JsonBridge` is the protocol state machine without I/O: exactly one reply per accepted packet; a
  repeated ``frame_count`` gets the previous reply again without stepping (the reply was lost and ArduPilot
  re-sent its packet); a ``frame_count`` that goes back means a restarted ArduPilot, so the physics is reset.
  Replies are newline framed; the first reply of a session starts with an extra newline, because ArduPilot
  parses the text between the last two newlines it has received.
* :class:`JsonBridgeServer` serves it on UDP, bound to 127.0.0.1, and replies to the sender's address.

Lockstep: the physics advances by exactly ``1/frame_rate`` per new packet and the reply's timestamp is the
physics time, which is what drives ArduPilot's clock, so ArduPilot runs exactly as fast as the physics lets it.

PWM to motors (:func:`pwm_to_motors`): ArduCopter's quad-X order, SERVO1 front-right (CCW), SERVO2 rear-left
(CCW), SERVO3 front-left (CW), SERVO4 rear-right (CW), and the ESC range ``MOT_PWM_MIN``..``MOT_PWM_MAX``
(1000..2000 µs in our defaults) mapped linearly onto throttle 0..1.
"""

from __future__ import annotations

import logging
import math
import socket
import struct
import threading
import time
from collections.abc import Callable, Sequence
from dataclasses import dataclass, field
from typing import Protocol

import numpy as np

log = logging.getLogger(__name__)

MAGIC_16 = 18458
"""Magic of the 16-channel servo packet."""
MAGIC_32 = 29569
"""Magic of the 32-channel servo packet (ArduPilot parameter SERVO_32_ENABLE = 1)."""
_HEADER = struct.Struct("<HHI")
_PACKET_16 = struct.Struct("<HHI16H")
_PACKET_32 = struct.Struct("<HHI32H")

JSON_PORT_BASE = 9002
"""UDP port SIM_JSON sends its servo packets to, for instance 0."""
MAVLINK_TCP_PORT_BASE = 5760
"""ArduPilot SITL's first MAVLink TCP port (SERIAL0), for instance 0."""
INSTANCE_PORT_STRIDE = 10
"""ArduPilot SITL moves every port by 10 per ``--instance``."""
MAX_INSTANCE = 50

GRAVITY = 9.80665
"""Standard gravity, m/s²."""


def json_port(instance: int = 0) -> int:
    """UDP port of the physics server for an arducopter ``--instance`` (9002 + 10·instance)."""
    _check_instance(instance)
    return JSON_PORT_BASE + INSTANCE_PORT_STRIDE * instance


def mavlink_tcp_port(instance: int = 0) -> int:
    """First MAVLink TCP port of an arducopter ``--instance`` (5760 + 10·instance)."""
    _check_instance(instance)
    return MAVLINK_TCP_PORT_BASE + INSTANCE_PORT_STRIDE * instance


def _check_instance(instance: int) -> None:
    if not isinstance(instance, int) or isinstance(instance, bool) or not 0 <= instance <= MAX_INSTANCE:
        raise ValueError(f"instance must be an integer in 0..{MAX_INSTANCE}, got {instance!r}")


# --------------------------------------------------------------------------------------------------------------
# servo packets
# --------------------------------------------------------------------------------------------------------------


class ServoPacketError(ValueError):
    """A datagram that is not a SIM_JSON servo packet; the message says why."""


@dataclass(frozen=True)
class ServoPacket:
    """One decoded SIM_JSON servo packet.

    Attributes
    ----------
    frame_rate : int
        Physics rate ArduPilot asks for (SIM_RATE_HZ), Hz; the step is ``1/frame_rate`` s.
    frame_count : int
        ArduPilot's frame counter: +1 per reply it has received, 0 after a restart.
    pwm : tuple of int
        Servo outputs in µs, 16 or 32 of them, SERVO1 first.
    """

    frame_rate: int
    frame_count: int
    pwm: tuple[int, ...]

    @property
    def channels(self) -> int:
        return len(self.pwm)

    def encode(self) -> bytes:
        """The packet as ArduPilot sends it (used by test clients)."""
        if len(self.pwm) == 16:
            return _PACKET_16.pack(MAGIC_16, self.frame_rate, self.frame_count, *self.pwm)
        if len(self.pwm) == 32:
            return _PACKET_32.pack(MAGIC_32, self.frame_rate, self.frame_count, *self.pwm)
        raise ServoPacketError(f"a servo packet carries 16 or 32 PWM channels, not {len(self.pwm)}")


def parse_servo_packet(data: bytes) -> ServoPacket:
    """Decode a SIM_JSON servo packet.

    Raises
    ------
    ServoPacketError
        Wrong length for its magic, unknown magic, or a frame rate of 0.
    """
    if len(data) < _HEADER.size:
        raise ServoPacketError(f"servo packet too short: {len(data)} bytes, need at least {_HEADER.size}")
    magic, frame_rate, _ = _HEADER.unpack_from(data)
    if magic == MAGIC_16:
        layout = _PACKET_16
    elif magic == MAGIC_32:
        layout = _PACKET_32
    else:
        raise ServoPacketError(f"servo packet magic {magic} is neither {MAGIC_16} (16 ch) nor {MAGIC_32} (32 ch)")
    if len(data) != layout.size:
        raise ServoPacketError(
            f"servo packet with magic {magic} must be {layout.size} bytes, got {len(data)}"
        )
    if frame_rate == 0:
        raise ServoPacketError("servo packet frame_rate is 0 Hz; the physics step would be infinite")
    fields = layout.unpack(data)
    return ServoPacket(frame_rate=fields[1], frame_count=fields[2], pwm=tuple(fields[3:]))


# --------------------------------------------------------------------------------------------------------------
# PWM -> motors
# --------------------------------------------------------------------------------------------------------------


@dataclass(frozen=True)
class QuadMotor:
    """One motor of ArduCopter's quad-X frame (FRAME_CLASS 1, FRAME_TYPE 1).

    ``angle_deg`` is the arm's bearing from the nose, clockwise seen from above; ``spin`` is +1 for a
    propeller turning clockwise seen from above (its reaction torque yaws the frame counter-clockwise).
    """

    servo: int
    name: str
    angle_deg: float
    spin: int


QUAD_X_MOTORS: tuple[QuadMotor, ...] = (
    QuadMotor(1, "front-right", 45.0, -1),
    QuadMotor(2, "rear-left", -135.0, -1),
    QuadMotor(3, "front-left", -45.0, +1),
    QuadMotor(4, "rear-right", 135.0, +1),
)
"""ArduCopter quad-X motor order: SERVO1 front-right CCW, SERVO2 rear-left CCW, SERVO3 front-left CW,
SERVO4 rear-right CW (ArduPilot AP_MotorsMatrix, motor numbers 1..4)."""


@dataclass(frozen=True)
class EscRange:
    """ESC calibration: PWM ``pwm_min`` µs is throttle 0, ``pwm_max`` µs full throttle (MOT_PWM_MIN/MAX)."""

    pwm_min: int = 1000
    pwm_max: int = 2000

    def __post_init__(self) -> None:
        if not 0 <= self.pwm_min < self.pwm_max <= 65535:
            raise ValueError(
                f"ESC range needs 0 <= pwm_min < pwm_max <= 65535 µs (MOT_PWM_MIN/MAX), got {self.pwm_min}, "
                f"{self.pwm_max}"
            )


DEFAULT_ESC = EscRange()
"""PWM 1000..2000 µs, as in ``sitl/ardupilot/f450_quadx.parm``."""


def pwm_to_motors(pwm: Sequence[int], esc: EscRange = DEFAULT_ESC, motors: int = 4) -> tuple[float, ...]:
    """Throttle 0..1 of the first ``motors`` servo outputs, in ArduCopter motor order.

    PWM at or below ``esc.pwm_min`` (including 0, "no pulse") is 0; at or above ``esc.pwm_max`` it is 1.
    """
    if len(pwm) < motors:
        raise ValueError(f"need {motors} PWM channels for the motors, got {len(pwm)}")
    lo, span = esc.pwm_min, esc.pwm_max - esc.pwm_min
    return tuple(min(1.0, max(0.0, (pwm[i] - lo) / span)) for i in range(motors))


# --------------------------------------------------------------------------------------------------------------
# physics interface
# --------------------------------------------------------------------------------------------------------------


@dataclass(frozen=True)
class PhysicsState:
    """What SIM_JSON needs of the vehicle after a step, in ArduPilot's frames (tuples of float).

    Attributes
    ----------
    gyro : (3,) floats
        Body angular rate, rad/s, body FRD (roll, pitch, yaw rate).
    accel_body : (3,) floats
        Specific force (what an accelerometer measures), m/s², body FRD; ``(0, 0, -g)`` at rest level.
    position : (3,) floats
        Position of the vehicle, m, NED relative to home.
    velocity : (3,) floats
        Velocity, m/s, NED.
    quaternion : (4,) floats
        Attitude ``(w, x, y, z)``, rotating body FRD vectors into NED.
    """

    gyro: tuple[float, float, float]
    accel_body: tuple[float, float, float]
    position: tuple[float, float, float]
    velocity: tuple[float, float, float]
    quaternion: tuple[float, float, float, float]

    def __post_init__(self) -> None:
        for name, size in (("gyro", 3), ("accel_body", 3), ("position", 3), ("velocity", 3), ("quaternion", 4)):
            value = tuple(float(v) for v in getattr(self, name))
            if len(value) != size:
                raise ValueError(f"PhysicsState.{name} must have {size} components, got {len(value)}")
            if not all(math.isfinite(v) for v in value):
                raise ValueError(f"PhysicsState.{name} is not finite: {list(value)}")
            object.__setattr__(self, name, value)


class Physics(Protocol):
    """The physics the bridge serves: reset to the vehicle at rest at home, and step with motor commands."""

    def reset(self) -> PhysicsState:
        """Put the vehicle back at rest at home; return its state at time 0."""
        ...

    def step(self, dt: float, motors: Sequence[float]) -> PhysicsState:
        """Advance by ``dt`` seconds with ``motors`` (throttle 0..1, ArduCopter motor order); return the state."""
        ...


# --------------------------------------------------------------------------------------------------------------
# replies
# --------------------------------------------------------------------------------------------------------------


def format_reply(timestamp: float, state: PhysicsState, no_time_sync: bool = False) -> bytes:
    """One SIM_JSON reply line (without framing newlines): compact JSON, ASCII.

    The same text ``json.dumps(..., separators=(",", ":"))`` gives (shortest round-trip float repr), written
    out directly because it runs once per physics step.

    Parameters
    ----------
    timestamp : float
        Physics time, s (absolute, not the step).
    state : PhysicsState
        The vehicle after the step (finite by construction).
    no_time_sync : bool
        Ask ArduPilot not to pace its frame time to the physics' step (``"no_time_sync":1``).
    """
    if not math.isfinite(timestamp) or timestamp < 0:
        raise ValueError(f"timestamp must be finite and >= 0 s, got {timestamp!r}")
    g, a, p, v, q = state.gyro, state.accel_body, state.position, state.velocity, state.quaternion
    r = float.__repr__
    line = (f'{{"timestamp":{r(float(timestamp))},"imu":{{"gyro":[{r(g[0])},{r(g[1])},{r(g[2])}],'
            f'"accel_body":[{r(a[0])},{r(a[1])},{r(a[2])}]}},"position":[{r(p[0])},{r(p[1])},{r(p[2])}],'
            f'"velocity":[{r(v[0])},{r(v[1])},{r(v[2])}],"quaternion":[{r(q[0])},{r(q[1])},{r(q[2])},{r(q[3])}]')
    line += ',"no_time_sync":1}' if no_time_sync else "}"
    return line.encode("ascii")


# --------------------------------------------------------------------------------------------------------------
# protocol state machine (no I/O)
# --------------------------------------------------------------------------------------------------------------


@dataclass
class BridgeStats:
    """Counters of what the bridge has seen."""

    packets: int = 0
    steps: int = 0
    repeats: int = 0
    resets: int = 0
    skipped_frames: int = 0
    garbage: int = 0
    channels: int = 0
    frame_rate: int = 0


@dataclass(frozen=True)
class StepRecord:
    """Handed to the bridge's ``on_step`` hook after every physics step (for the world log)."""

    timestamp: float
    frame_count: int
    pwm: tuple[int, ...]
    motors: tuple[float, ...]
    state: PhysicsState


class JsonBridge:
    """SIM_JSON protocol logic: servo packet bytes in, reply bytes out (or ``None`` for no reply).

    Parameters
    ----------
    physics : Physics
        What is flown. ``reset()`` is called at construction and whenever ArduPilot restarts.
    esc : EscRange
        PWM range of the ESCs (MOT_PWM_MIN/MAX).
    no_time_sync : bool
        Send ``no_time_sync`` in every reply.
    on_step : callable, optional
        Called with a :class:`StepRecord` after each physics step.
    """

    def __init__(
        self,
        physics: Physics,
        esc: EscRange = DEFAULT_ESC,
        no_time_sync: bool = False,
        on_step: Callable[[StepRecord], None] | None = None,
    ) -> None:
        self.physics = physics
        self.esc = esc
        self.no_time_sync = no_time_sync
        self.on_step = on_step
        self.stats = BridgeStats()
        self._last_frame: int | None = None
        self._last_reply: bytes | None = None
        self._reset_clock()
        self.state = physics.reset()

    def _reset_clock(self) -> None:
        # time = base + steps_at_rate / rate: exact multiples of the step while the rate stays the same
        self._t_base = 0.0
        self._rate = 0
        self._steps_at_rate = 0
        self._new_session = True

    @property
    def timestamp(self) -> float:
        """Physics time, s."""
        return self._t_base + (self._steps_at_rate / self._rate if self._rate else 0.0)

    @property
    def last_frame_count(self) -> int | None:
        return self._last_frame

    def reset(self) -> None:
        """Reset the physics and the clock; the next reply starts a new session (leading newline)."""
        self.state = self.physics.reset()
        self._reset_clock()
        self._last_frame = None
        self._last_reply = None

    def handle(self, data: bytes) -> bytes | None:
        """Answer one datagram. Garbage gets ``None`` (logged and counted); a packet gets exactly one reply."""
        try:
            packet = parse_servo_packet(data)
        except ServoPacketError as exc:
            self.stats.garbage += 1
            if self.stats.garbage <= 10 or self.stats.garbage % 1000 == 0:
                log.warning("json bridge: ignoring datagram #%d: %s", self.stats.garbage, exc)
            return None
        return self.handle_packet(packet)

    def handle_packet(self, packet: ServoPacket) -> bytes:
        self.stats.packets += 1
        self.stats.channels = packet.channels
        last = self._last_frame
        if last is not None and packet.frame_count == last and self._last_reply is not None:
            self.stats.repeats += 1
            return self._last_reply
        if last is not None and packet.frame_count < last:
            log.info("json bridge: frame_count went back %d -> %d: ArduPilot restarted, resetting physics",
                     last, packet.frame_count)
            self.stats.resets += 1
            self.reset()
        elif last is not None and packet.frame_count > last + 1:
            self.stats.skipped_frames += packet.frame_count - last - 1
        if packet.frame_rate != self._rate:
            self._t_base = self.timestamp
            self._rate = packet.frame_rate
            self._steps_at_rate = 0
            self.stats.frame_rate = packet.frame_rate
        motors = pwm_to_motors(packet.pwm, self.esc)
        self.state = self.physics.step(1.0 / packet.frame_rate, motors)
        self._steps_at_rate += 1
        self.stats.steps += 1
        timestamp = self.timestamp
        line = format_reply(timestamp, self.state, self.no_time_sync)
        reply = (b"\n" if self._new_session else b"") + line + b"\n"
        self._new_session = False
        self._last_frame = packet.frame_count
        self._last_reply = reply
        if self.on_step is not None:
            self.on_step(StepRecord(timestamp, packet.frame_count, packet.pwm, motors, self.state))
        return reply


# --------------------------------------------------------------------------------------------------------------
# UDP server
# --------------------------------------------------------------------------------------------------------------


@dataclass
class JsonBridgeServer:
    """Serves a :class:`JsonBridge` over UDP and replies to whoever sent each packet.

    Parameters
    ----------
    bridge : JsonBridge
        The protocol state machine.
    host, port : str, int
        Where to bind (127.0.0.1 and :func:`json_port` by default); port 0 picks a free one.
    sock : socket.socket, optional
        An already bound UDP socket to serve on instead (e.g. one created inside arducopter's network
        namespace and passed to this process); ``host``/``port`` are then ignored.
    """

    bridge: JsonBridge
    host: str = "127.0.0.1"
    port: int = JSON_PORT_BASE
    sock: socket.socket | None = None
    _stop: threading.Event = field(default_factory=threading.Event, init=False, repr=False)
    _thread: threading.Thread | None = field(default=None, init=False, repr=False)
    peer: tuple[str, int] | None = field(default=None, init=False)

    def __post_init__(self) -> None:
        if self.sock is None:
            sock = socket.socket(socket.AF_INET, socket.SOCK_DGRAM)
            try:
                sock.bind((self.host, self.port))
            except OSError as exc:
                sock.close()
                raise OSError(exc.errno, f"json bridge cannot bind UDP {self.host}:{self.port}: {exc.strerror}") \
                    from exc
            self.sock = sock
        self.sock.setsockopt(socket.SOL_SOCKET, socket.SO_RCVBUF, 1 << 20)
        self.host, self.port = self.sock.getsockname()[:2]

    @property
    def address(self) -> tuple[str, int]:
        return self.host, self.port

    def poll(self, timeout: float | None = 0.1) -> int:
        """Wait up to ``timeout`` s for packets, answer every queued one; return how many were answered.

        Copies of a packet that queued up before it was answered (ArduPilot re-sends its packet when no reply
        came within about a second, e.g. while a lockstep harness held the physics) are collapsed into one, so
        ArduPilot never receives a reply it did not wait for.
        """
        assert self.sock is not None
        self.sock.settimeout(timeout)
        try:
            first = self.sock.recvfrom(65536)
        except (TimeoutError, BlockingIOError):
            return 0
        batch = [first]
        self.sock.setblocking(False)
        try:
            while True:
                batch.append(self.sock.recvfrom(65536))
        except BlockingIOError:
            pass
        answered = 0
        previous: bytes | None = None
        for data, addr in batch:
            if data == previous:
                continue  # an unanswered duplicate that queued behind its original
            previous = data
            reply = self.bridge.handle(data)
            if reply is None:
                continue
            if addr != self.peer:
                if self.peer is not None:
                    log.info("json bridge: servo packets now come from %s:%d", *addr)
                self.peer = addr
            try:
                self.sock.sendto(reply, addr)
            except OSError as exc:
                log.warning("json bridge: reply to %s:%d failed: %s", addr[0], addr[1], exc)
            answered += 1
        return answered

    def serve_until(self, timestamp: float, wall_timeout: float = 30.0) -> float:
        """Lockstep: answer packets until the physics time reaches ``timestamp`` s; return the physics time.

        Raises ``TimeoutError`` if no packet arrives for ``wall_timeout`` wall-clock seconds.
        """
        deadline = time.monotonic() + wall_timeout
        while self.bridge.timestamp < timestamp:
            if self.poll(timeout=0.1):
                deadline = time.monotonic() + wall_timeout
            elif time.monotonic() > deadline:
                raise TimeoutError(
                    f"json bridge on {self.host}:{self.port}: no servo packet for {wall_timeout} s "
                    f"(physics time {self.bridge.timestamp:.3f} s); is arducopter running with --model JSON?"
                )
        return self.bridge.timestamp

    def serve_forever(self) -> None:
        """Answer packets until :meth:`stop`."""
        while not self._stop.is_set():
            self.poll(timeout=0.1)

    def start(self) -> JsonBridgeServer:
        """Serve in a daemon thread."""
        self._stop.clear()
        self._thread = threading.Thread(target=self.serve_forever, name=f"json-bridge-{self.port}", daemon=True)
        self._thread.start()
        return self

    def stop(self) -> None:
        self._stop.set()
        if self._thread is not None:
            self._thread.join(timeout=5)
            self._thread = None

    def close(self) -> None:
        self.stop()
        if self.sock is not None:
            self.sock.close()

    def __enter__(self) -> JsonBridgeServer:
        return self

    def __exit__(self, *exc: object) -> None:
        self.close()


# --------------------------------------------------------------------------------------------------------------
# the JSBSim F450 as SIM_JSON physics
# --------------------------------------------------------------------------------------------------------------


class FlightModelPhysics:
    """Adapter from :class:`sitl.flight_model.FlightModel` (the JSBSim F450) to :class:`Physics`.

    The flight model's engines 0..3 are already in ArduCopter's quad-X motor order, so motors pass straight
    through. Its step is fixed by ``fm.dt`` (1/400 s); SIM_JSON asks for ``1/frame_rate`` (SIM_RATE_HZ,
    1200 Hz by default), so the adapter sets the JSBSim time step to what ArduPilot asks for before stepping.
    The state is read through the flight model's cheap property getters and its first-order local NED (< 1 cm
    from pymap3d within 2 km) rather than the full :meth:`~sitl.flight_model.FlightModel.state` snapshot, which
    costs a geodetic conversion per step.

    Parameters
    ----------
    fm : sitl.flight_model.FlightModel
        The flight model; :meth:`reset` calls ``fm.reset()`` (on the ground at home, t = 0).
    """

    def __init__(self, fm) -> None:
        self.fm = fm
        self._bind()

    @classmethod
    def create(cls, home: tuple[float, float, float], rng: np.random.Generator | None = None, **kwargs):
        """Build the JSBSim F450 at ``home`` (lat deg, lon deg, alt m AMSL) and wrap it."""
        from sitl.flight_model import FlightModel

        return cls(FlightModel(home, rng, **kwargs))

    @property
    def home(self) -> tuple[float, float, float]:
        """Origin of ``position`` (lat deg, lon deg, alt m AMSL): the resting CG at the take-off point; give
        arducopter this as ``--home`` so its altitudes agree with the truth."""
        return tuple(self.fm.home)

    def _bind(self) -> None:
        g = self.fm.getter
        self._lat = g("position/lat-geod-rad")
        self._lon = g("position/long-gc-rad")
        self._alt = g("position/h-sl-meters")
        self._vel = [g("velocities/v-north-fps"), g("velocities/v-east-fps"), g("velocities/v-down-fps")]
        self._pqr = [g("velocities/p-rad_sec"), g("velocities/q-rad_sec"), g("velocities/r-rad_sec")]
        self._acc = [g("accelerations/a-pilot-x-ft_sec2"), g("accelerations/a-pilot-y-ft_sec2"),
                     g("accelerations/a-pilot-z-ft_sec2")]
        self._euler = [g("attitude/phi-rad"), g("attitude/theta-rad"), g("attitude/psi-rad")]

    def reset(self) -> PhysicsState:
        self.fm.reset()
        self._bind()  # reset() builds a new JSBSim instance
        return self.state()

    def step(self, dt: float, motors: Sequence[float]) -> PhysicsState:
        if not 0.0 < dt <= 0.1:
            raise ValueError(f"physics step must be in (0, 0.1] s, got {dt}")
        fm = self.fm
        if dt != fm.dt:
            fm.dt = dt
            fm.fdm.set_dt(dt)
        fm.step(motors)
        return self.state()

    def state(self) -> PhysicsState:
        from sitl.flight_model import FT, euler_to_quaternion

        roll, pitch, yaw = (f() for f in self._euler)
        return PhysicsState(
            gyro=tuple(f() for f in self._pqr),
            accel_body=tuple(f() * FT for f in self._acc),
            position=self.fm.local_ned(self._lat(), self._lon(), self._alt()),
            velocity=tuple(f() * FT for f in self._vel),
            quaternion=euler_to_quaternion(roll, pitch, yaw),
        )

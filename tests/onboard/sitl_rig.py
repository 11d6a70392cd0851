"""The onboard flight software against the built-in SITL (``sitl.vehicle.SitlVehicle``) in lockstep, with a
ground station beside it, as the rehearsal runs it.

:class:`SitlRig` stands in for the harness's MAVLink router in these tests: one TCP link carries onboard and the
ground station to the vehicle (as MAVProxy multiplexes its outputs), everything the vehicle sends reaches onboard
(so onboard also sees the autopilot's answers to the ground station), the ground station's messages reach onboard
too, and what onboard sends is decoded as a ground station would see it (:attr:`SitlRig.gcs_view`).
:class:`SitlSdr` is the lockstep SDR: its ``rx()`` moves the bytes, steps the vehicle one capture interval and
moves the answers back (design.md, Time).
"""

from __future__ import annotations

import os
import socket
import time

import numpy as np
import pymap3d

os.environ.setdefault("MAVLINK20", "1")
from pymavlink.dialects.v20 import ardupilotmega as mav  # noqa: E402

from sitl.sensors import SensorConfig  # noqa: E402
from sitl.vehicle import SitlVehicle  # noqa: E402

HOME = (45.4642, 9.1900, 120.0)


class SitlRig:
    def __init__(self, seed: int = 3, params: dict | None = None):
        self.sent_bytes = 0
        self.v = SitlVehicle(HOME, np.random.default_rng(seed), tcp_port=0, params=params,
                             sensors=SensorConfig(fix_time_s=1.0, ekf_ready_s=3.0),
                             on_mavlink=self._count)  # fmt: skip
        self.listener = socket.socket(socket.AF_INET, socket.SOCK_STREAM)
        self.listener.bind(("127.0.0.1", 0))
        self.listener.listen(1)
        self.listener.setblocking(False)
        self.url = f"tcp:127.0.0.1:{self.listener.getsockname()[1]}"
        self.up = socket.create_connection(self.v.addresses["tcp"])
        self.up.setblocking(False)
        self.down: socket.socket | None = None
        self.gcs = mav.MAVLink(None, srcSystem=255, srcComponent=190)
        self._to_vehicle: list[bytes] = []
        self._to_onboard: list[bytes] = []
        self.onboard_parser = mav.MAVLink(None)
        self.onboard_parser.robust_parsing = True
        self.vehicle_parser = mav.MAVLink(None)
        self.vehicle_parser.robust_parsing = True
        self.gcs_view: list[tuple[float, object]] = []  # (sim t, message) onboard sent
        self.vehicle_msgs: list[tuple[float, object]] = []  # (sim t, message) the vehicle sent
        self._received = 0

    def _count(self, t, direction, buf):
        if direction == "out":
            self.sent_bytes += len(buf)

    @property
    def t(self) -> float:
        return self.v.time

    def send_gcs(self, msg, to_onboard: bool = True) -> None:
        """A ground-station message: to the vehicle and, routed, to onboard."""
        b = msg.pack(self.gcs)
        self._to_vehicle.append(b)
        if to_onboard:
            self._to_onboard.append(b)

    def pause_continue(self, p1: int) -> None:
        self.send_gcs(mav.MAVLink_command_long_message(1, 191, mav.MAV_CMD_DO_PAUSE_CONTINUE, 0, p1, 0, 0, 0, 0, 0, 0))

    def set_mode(self, mode: int) -> None:
        self.send_gcs(mav.MAVLink_command_long_message(1, 1, mav.MAV_CMD_DO_SET_MODE, 0, 1, mode, 0, 0, 0, 0, 0))

    def reposition(self, lat: float, lon: float, alt_rel: float) -> None:
        """QGroundControl's "fly here": DO_REPOSITION with MAV_DO_REPOSITION_FLAGS_CHANGE_MODE."""
        self.send_gcs(mav.MAVLink_command_int_message(1, 1, mav.MAV_FRAME_GLOBAL_RELATIVE_ALT_INT,
                                                      mav.MAV_CMD_DO_REPOSITION, 0, 0, -1, 1, 0, float("nan"),
                                                      int(lat * 1e7), int(lon * 1e7), alt_rel))  # fmt: skip

    def param_set(self, name: str, value: float) -> None:
        self.send_gcs(mav.MAVLink_param_set_message(1, 1, name.encode(), value, mav.MAV_PARAM_TYPE_REAL32), False)

    # --- lockstep ----------------------------------------------------------------------------------------------
    def to_vehicle(self) -> None:
        if self.down is None:
            try:
                self.down, _ = self.listener.accept()
                self.down.setblocking(False)
            except BlockingIOError:
                pass
        data = b""
        if self.down is not None:
            while True:
                try:
                    chunk = self.down.recv(65536)
                except BlockingIOError:
                    break
                if not chunk:
                    break
                data += chunk
        if data:
            for m in self.onboard_parser.parse_buffer(data) or []:
                self.gcs_view.append((self.t, m))
        data += b"".join(self._to_vehicle)
        self._to_vehicle.clear()
        if data:
            self.up.sendall(data)

    def from_vehicle(self) -> None:
        want = self.sent_bytes - self._received
        data = b""
        deadline = time.monotonic() + 2.0
        while len(data) < want and time.monotonic() < deadline:
            try:
                data += self.up.recv(want - len(data))
            except BlockingIOError:
                time.sleep(0.0005)
        self._received += len(data)
        for m in self.vehicle_parser.parse_buffer(data) or []:
            self.vehicle_msgs.append((self.t, m))
        data += b"".join(self._to_onboard)
        self._to_onboard.clear()
        if data and self.down is not None:
            self.down.sendall(data)

    def enu(self, centre) -> np.ndarray:
        """The vehicle's true (east, north, up) m about ``centre`` (lat, lon) at home altitude."""
        s = self.v.truth()
        e, n, u = pymap3d.geodetic2enu(s.lat, s.lon, s.alt_amsl, centre[0], centre[1], HOME[2])
        return np.array([e, n, u])

    def close(self) -> None:
        for s in (self.down, self.up, self.listener):
            if s is not None:
                s.close()
        self.v.close()


class SitlSdr:
    """pyadi-iio-like lockstep SDR over the rig: ``truth`` as :class:`tests.onboard.test_flight_peer.LockstepSdr`
    keeps it, for the synthetic receiver."""

    def __init__(self, rig: SitlRig, centre, interval_s: float = 1.0, n: int = 3840, fs: float = 3.84e6):
        self.rig, self.centre, self.interval, self.n, self.fs = rig, centre, interval_s, n, fs
        self.sample_rate, self.rx_lo, self.rx_rf_bandwidth = fs, 866e6, fs
        self.gain_control_mode_chan0 = self.gain_control_mode_chan1 = "manual"
        self.rx_hardwaregain_chan0 = self.rx_hardwaregain_chan1 = 50.0
        self.rx_enabled_channels, self.rx_buffer_size = [0, 1], n
        self.truth: list[tuple[float, np.ndarray]] = []
        self.rng = np.random.default_rng(7)
        self.t = 0.0

    def rx(self):
        self.rig.to_vehicle()
        self.t += self.interval
        self.rig.v.advance_to(self.t)
        self.rig.from_vehicle()
        self.truth.append((self.t - self.n / self.fs, self.rig.enu(self.centre)))
        z = (self.rng.integers(-8, 8, self.n) + 1j * self.rng.integers(-8, 8, self.n)).astype(np.complex64)
        return [z, z.copy()]

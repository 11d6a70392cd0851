"""`hil bench sitl`: real-time factor of the F450 flight model + autopilot in lockstep with MAVLink streams on.

A pymavlink client on TCP asks for every stream group at 4 Hz (as MAVProxy does), arms in GUIDED, takes off to
25 m and flies a 120 m leg; the vehicle is stepped in 0.1 s lockstep quanta and the client only drains the
bytes (its parsing is not the vehicle's cost).  ``realtime_factor`` = simulated s / wall s over the flight;
``cpu_realtime_factor`` = simulated s / CPU s of this process (steadier on a shared machine).
"""

from __future__ import annotations

import os
import socket
import time

import numpy as np


def run(quick: bool = False) -> dict:
    os.environ.setdefault("JSBSIM_DEBUG", "0")
    os.environ.setdefault("MAVLINK20", "1")
    from pymavlink.dialects.v20 import ardupilotmega as mavlink

    from sitl.sensors import SensorConfig
    from sitl.vehicle import SitlVehicle

    v = SitlVehicle((45.4642, 9.19, 120.0), np.random.default_rng(1), tcp_port=0,
                    sensors=SensorConfig(fix_time_s=1.0, ekf_ready_s=2.0))
    sock = socket.create_connection(v.addresses["tcp"])
    sock.setblocking(False)
    mav = mavlink.MAVLink(None, srcSystem=255, srcComponent=190)
    nbytes = 0

    def send(msg):
        sock.sendall(msg.pack(mav))

    def drain():
        nonlocal nbytes
        try:
            while True:
                d = sock.recv(1 << 16)
                if not d:
                    return
                nbytes += len(d)
        except BlockingIOError:
            pass

    t = 0.0

    def fly(seconds):
        nonlocal t
        end = t + seconds
        while t < end - 1e-9:
            if int(t * 10) % 10 == 0:
                send(mav.heartbeat_encode(6, 8, 0, 0, 0))
            t += 0.1
            v.advance_to(t)
            drain()

    send(mav.request_data_stream_encode(1, 1, 0, 4, 1))
    fly(3.0)
    send(mav.set_mode_encode(1, 1, 4))
    send(mav.command_long_encode(1, 1, 400, 0, 1, 0, 0, 0, 0, 0, 0))
    fly(0.2)
    send(mav.command_long_encode(1, 1, 22, 0, 0, 0, 0, 0, 0, 0, 25))
    t_start, w0, c0, n0 = t, time.perf_counter(), time.process_time(), v.endpoint.stats["out"]
    fly(10.0 if quick else 20.0)
    send(mav.set_position_target_local_ned_encode(0, 1, 1, 1, 0b110111111000, 120, 0, -25, 0, 0, 0, 0, 0, 0, 0, 0))
    fly(10.0 if quick else 40.0)
    wall = time.perf_counter() - w0
    cpu = time.process_time() - c0
    sim = t - t_start
    truth = v.truth()
    sent = v.endpoint.stats["out"] - n0
    sock.close()
    v.close()
    return {"realtime_factor": round(sim / wall, 1), "cpu_realtime_factor": round(sim / max(cpu, 1e-9), 1),
            "sim_s": round(sim, 1), "wall_s": round(wall, 3), "cpu_s": round(cpu, 3),
            "steps_per_s": round(sim * 400 / wall), "messages_out": sent, "bytes_out": nbytes,
            "final_north_m": round(truth.position_ned[0], 2), "final_alt_m": round(-truth.position_ned[2], 2)}


if __name__ == "__main__":
    import json

    print(json.dumps(run()))

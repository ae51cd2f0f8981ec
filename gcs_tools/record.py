"""Telemetry recording and reading: .tlog files as pymavlink, mavlogdump.py and MAVExplorer
read them (each message preceded by its 64-bit big-endian microsecond timestamp)."""
from __future__ import annotations

import struct
import time
from dataclasses import dataclass
from pathlib import Path

import numpy as np
from pymavlink import mavutil

from .link import GroundLink

__all__ = ["record", "Track", "read_tlog"]


def record(gl: GroundLink, path: str | Path, wall_seconds: float | None = None,
           sim_seconds: float | None = None) -> int:
    """Write everything the link receives to `path` until a time limit or Ctrl-C.

    Returns the number of messages recorded. At least one limit, or Ctrl-C, ends it.
    """
    path = Path(path)
    count = 0
    t_end = None if wall_seconds is None else time.monotonic() + wall_seconds
    sim_end = None
    # pymavlink's UDP connections do not log what they receive, so frames are written here,
    # stamped with the wall clock as MAVProxy and QGroundControl stamp theirs.
    with open(path, "wb") as f:
        try:
            while True:
                m = gl.poll(timeout=0.1)
                if m is not None:
                    f.write(struct.pack(">Q", int(time.time() * 1e6)) + m.get_msgbuf())
                    count += 1
                    if sim_seconds is not None and sim_end is None and gl.sim_time() > 0:
                        sim_end = gl.sim_time() + sim_seconds
                if t_end is not None and time.monotonic() > t_end:
                    break
                if sim_end is not None and gl.sim_time() >= sim_end:
                    break
        except KeyboardInterrupt:
            pass
    return count


@dataclass
class Track:
    """Telemetry read back from a log, in MAVLink's frames. Shapes (k,) or (k, 3)/(k, 4)."""

    t_pos: np.ndarray
    pos_ned: np.ndarray
    t_target: np.ndarray
    target_ned: np.ndarray
    t_att: np.ndarray
    att: np.ndarray  # roll, pitch, yaw (rad)
    t_pwm: np.ndarray
    pwm: np.ndarray  # microseconds, motors 1..4


def read_tlog(path: str | Path) -> Track:
    """Positions, targets, attitude and PWM from a .tlog, on the vehicle's simulated clock."""
    log = mavutil.mavlink_connection(str(path), dialect="common")
    pos, tgt, att, pwm = [], [], [], []
    while True:
        m = log.recv_match(type=["LOCAL_POSITION_NED", "POSITION_TARGET_LOCAL_NED", "ATTITUDE",
                                 "SERVO_OUTPUT_RAW"])
        if m is None:
            break
        k = m.get_type()
        if k == "LOCAL_POSITION_NED":
            pos.append((m.time_boot_ms / 1e3, m.x, m.y, m.z))
        elif k == "POSITION_TARGET_LOCAL_NED":
            tgt.append((m.time_boot_ms / 1e3, m.x, m.y, m.z))
        elif k == "ATTITUDE":
            att.append((m.time_boot_ms / 1e3, m.roll, m.pitch, m.yaw))
        else:
            pwm.append((m.time_usec / 1e6, m.servo1_raw, m.servo2_raw, m.servo3_raw, m.servo4_raw))

    def split(rows, width):
        a = np.array(rows, dtype=float).reshape(-1, width + 1)
        return a[:, 0], a[:, 1:]

    return Track(*split(pos, 3), *split(tgt, 3), *split(att, 3), *split(pwm, 4))

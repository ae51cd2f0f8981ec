"""A flight record to compare two trees by: a scripted flight, deterministic in simulated time.

    python benchmarks/flight_record.py fly OUTDIR [--speedup max|N] [--duration S] [--tick S]
    python benchmarks/flight_record.py compare DIR_A DIR_B

`fly` (run with the tree to record as the working directory, e.g. `cd OTHER && python
/path/to/flight_record.py fly ...`): an in-process vehicle with --log-dir OUTDIR and a client
on its API link (real UDP) that heartbeats, arms, takes off, sets a parameter, repositions,
flies an OFFBOARD circle with velocity feed-forward, changes a stream rate, asks for
AUTOPILOT_VERSION and the parameter list, and returns to launch. Each scripted datagram is sent
just before the vehicle's poll at its simulated time and the poll waits until the socket holds
it, so the record does not depend on the machine's speed or the speedup.

`compare`: the onboard .npz column by column (bit for bit) and the .tlog frame by frame
(message type and fields, in order; the boot heartbeats, 1 Hz of wall time while the loop
loads, and SYSTEM_TIME.time_unix_usec, wall-clock based, are left out).
Not a test: it prints what differs.
"""
import argparse
import glob
import math
import os
import select
import socket
import sys
import time
from collections import Counter
from pathlib import Path

import numpy as np
from pymavlink import mavutil

sys.path.insert(0, os.getcwd())


def _script(mavlink, pk, sysid: int, ltp, duration: float) -> list:
    """(simulated s, message) of the scripted flight, in time order."""
    nan = math.nan
    cmd = pk.command_long_encode
    lat, lon, _ = ltp.to_global(5.0, 3.0, -4.0)
    script = [(0.5 + k, pk.heartbeat_encode(mavlink.MAV_TYPE_GCS, mavlink.MAV_AUTOPILOT_INVALID,
                                             0, 0, 0)) for k in range(int(duration))]
    script += [
        (1.0, cmd(sysid, 1, mavlink.MAV_CMD_COMPONENT_ARM_DISARM, 0, 1, 0, 0, 0, 0, 0, 0)),
        (1.2, cmd(sysid, 1, mavlink.MAV_CMD_NAV_TAKEOFF, 0, nan, nan, nan, nan, nan, nan, nan)),
        (5.0, pk.param_set_encode(sysid, 1, b"MPC_XY_VEL_MAX", 3.0,
                                  mavlink.MAV_PARAM_TYPE_REAL32)),
        (8.0, pk.command_int_encode(sysid, 1, mavlink.MAV_FRAME_GLOBAL_RELATIVE_ALT_INT,
                                    mavlink.MAV_CMD_DO_REPOSITION, 0, 0, -1, 0, 0, 0.3,
                                    round(lat * 1e7), round(lon * 1e7), 4.0)),
        (15.0, cmd(sysid, 1, mavlink.MAV_CMD_DO_SET_MODE, 0, 129, 6, 0, 0, 0, 0, 0)),
        (20.0, cmd(sysid, 1, mavlink.MAV_CMD_SET_MESSAGE_INTERVAL, 0, 30, 20000, 0, 0, 0, 0, 0)),
        (22.0, cmd(sysid, 1, mavlink.MAV_CMD_REQUEST_MESSAGE, 0, 148, 0, 0, 0, 0, 0, 0)),
        (23.0, pk.param_request_list_encode(sysid, 1)),
        (33.0, cmd(sysid, 1, mavlink.MAV_CMD_NAV_RETURN_TO_LAUNCH, 0, 0, 0, 0, 0, 0, 0, 0)),
    ]
    for k in range(120):          # OFFBOARD: a circle with velocity feed-forward, 10 Hz
        t = 14.0 + 0.1 * k
        w = 0.05 * k
        script.append((t, pk.set_position_target_local_ned_encode(
            0, sysid, 1, mavlink.MAV_FRAME_LOCAL_NED, 3520, 5.0 + 2 * math.cos(w),
            3.0 + 2 * math.sin(w), -4.0, -math.sin(w), math.cos(w), 0.0, 0, 0, 0, 0, 0)))
    script.sort(key=lambda e: e[0])
    return script


def fly(a) -> None:
    from pymavlink.dialects.v20 import common as mavlink

    from gcs_tools.link import free_instance
    from vehicle.app import Vehicle, VehicleOptions
    from vehicle.ports import instance_ports
    n = free_instance(150, 249)
    ports = instance_ports(n)
    client = socket.socket(socket.AF_INET, socket.SOCK_DGRAM)
    client.bind(("127.0.0.1", ports.api_remote))
    client.setsockopt(socket.SOL_SOCKET, socket.SO_RCVBUF, 1 << 22)
    client.setblocking(False)
    pk = mavlink.MAVLink(None, srcSystem=245, srcComponent=190)
    v = Vehicle(VehicleOptions(instance=n, speedup=None if a.speedup == "max" else float(a.speedup),
                               duration=a.duration, gcs_remote=None, log_dir=a.out, tick=a.tick,
                               params={"COM_OF_LOSS_T": 1.0}))
    script = _script(mavlink, pk, v.opts.sysid, v.ltp, a.duration)
    addr = ("127.0.0.1", ports.api_bind)
    poll, pending = v.conn.poll, list(reversed(script))

    def scripted_poll():
        now = v.clock.t + 1e-9
        sent = 0
        while pending and pending[-1][0] <= now:
            client.sendto(pending.pop()[1].pack(pk), addr)
            sent += 1
        if sent:                   # the vehicle's poll at this simulated time gets them all
            select.select(v.conn.sockets, [], [], 1.0)
            time.sleep(0.002)
        while True:                # what the vehicle sent (the tlog has it)
            try:
                client.recv(65535)
            except BlockingIOError:
                break
        return poll()

    v.conn.poll = scripted_poll
    w0 = time.perf_counter()
    v.run()
    client.close()
    print(f"flown {a.duration:g} s in {time.perf_counter() - w0:.2f} s of wall time; "
          f"ends at {v.state.position}")


def load(d):
    """(onboard log, tlog messages) of a --log-dir."""
    npz = np.load(glob.glob(f"{d}/*.npz")[0], allow_pickle=True)
    m = mavutil.mavlink_connection(glob.glob(f"{d}/*.tlog")[0])
    msgs = []
    while (x := m.recv_msg()) is not None:
        if x.get_type() == "BAD_DATA":
            continue
        if x.get_type() == "HEARTBEAT" and x.system_status == mavutil.mavlink.MAV_STATE_BOOT:
            continue     # boot beats: 1 Hz of wall time while the loop loads
        f = x.to_dict()
        if x.get_type() == "SYSTEM_TIME":
            f.pop("time_unix_usec")
        msgs.append((x.get_srcSystem(), x.get_type(), repr(f)))    # repr: NaN equals NaN
    return npz, msgs


def compare(dir_a, dir_b) -> None:
    (a, ma), (b, mb) = load(dir_a), load(dir_b)
    cols = ["time_boot"] + list(a["columns"]) + ["mode", "armed"]
    print(f"onboard log: {a['time_boot'].shape[0]} vs {b['time_boot'].shape[0]} rows")
    differ = [c for c in cols if c in a.files and not (
        c in b.files and a[c].shape == b[c].shape and np.array_equal(a[c], b[c], equal_nan=True))]
    print("  columns differing:", differ or "none (bit for bit)")
    print(f"tlog: {len(ma)} vs {len(mb)} frames")
    ca, cb = Counter(t for _, t, _ in ma), Counter(t for _, t, _ in mb)
    if ca != cb:
        print("  counts differ:", {k: (ca[k], cb[k]) for k in set(ca) | set(cb) if ca[k] != cb[k]})
    nd = 0
    for i, (x, y) in enumerate(zip(ma, mb)):
        if x != y:
            nd += 1
            if nd <= 5:
                print(f"  difference at frame {i}: {x}\n   vs {y}")
    print(f"  frames differing (in order): {nd}")


def main() -> int:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    sub = ap.add_subparsers(dest="cmd", required=True)
    f = sub.add_parser("fly")
    f.add_argument("out", type=Path)
    f.add_argument("--speedup", default="max")
    f.add_argument("--duration", type=float, default=100.0)
    f.add_argument("--tick", type=float, default=None)
    c = sub.add_parser("compare")
    c.add_argument("a")
    c.add_argument("b")
    args = ap.parse_args()
    if args.cmd == "fly":
        fly(args)
    else:
        compare(args.a, args.b)
    return 0


if __name__ == "__main__":
    sys.exit(main())

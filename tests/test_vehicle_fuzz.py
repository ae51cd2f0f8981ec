"""Bad input while hovering: the vehicle keeps flying, heartbeating and answering.

Garbage datagrams (and a flood of them), truncated and CRC-broken frames, frames with unknown message ids, valid
messages with NaN/Inf fields, and commands for another system, all on the client's own link.
"""
import math
import random

import pytest

from conftest import LOITER, mavlink
from vehicle.limits import FORCE_ARM_MAGIC

NAN, INF = float("nan"), float("inf")


def frames(packer):
    """A few valid frames from another ground station to pick apart."""
    return [
        packer.heartbeat_encode(6, 8, 0, 0, 0).pack(packer),
        packer.command_long_encode(0, 0, 400, 0, 1, 0, 0, 0, 0, 0, 0).pack(packer),
        packer.param_set_encode(0, 0, b"MIS_TAKEOFF_ALT", 3.0, 9).pack(packer),
        packer.set_position_target_local_ned_encode(0, 0, 0, 1, 2552, 1, 2, -3, 0, 0, 0,
                                                    0, 0, 0, 0, 0).pack(packer),
    ]


def test_vehicle_keeps_hovering_and_heartbeating_through_bad_input(client):
    client.takeoff()
    client.sim_sleep(3.0)
    x0, y0, z0 = client.position()
    rng = random.Random(4)
    packer = mavlink.MAVLink(None, srcSystem=245, srcComponent=190)
    send = client.mav.write
    sysid = client.sysid
    client.heartbeats.clear()
    client.acks.clear()
    t_start = client.t

    for _ in range(200):                                      # garbage
        send(bytes(rng.randrange(256) for _ in range(rng.randrange(1, 300))))
        if rng.random() < 0.1:
            send(b"\xfd" + bytes(rng.randrange(256) for _ in range(rng.randrange(1, 40))))
    client.pump(0.1)
    junk = bytes(rng.randrange(256) for _ in range(200))
    for _ in range(5000):                                     # a flood
        send(junk)
    client.pump(0.1)
    send(bytes(60000))                                        # one huge datagram
    good = frames(packer)
    for _ in range(200):
        f = bytearray(rng.choice(good))
        kind = rng.randrange(3)
        if kind == 0:                                         # truncated
            send(bytes(f[:rng.randrange(1, len(f))]))
        elif kind == 1:                                       # CRC or payload broken
            i = rng.randrange(10, len(f))
            f[i] ^= 1 << rng.randrange(8)
            send(bytes(f))
        else:                                                 # unknown message id
            f[7:10] = rng.randrange(20000, 1 << 24).to_bytes(3, "little")
            send(bytes(f))
    client.pump(0.1)

    # Valid messages with non-finite fields: each is refused, none is applied.
    mav = client.mav.mav
    mav.command_long_send(sysid, 1, mavlink.MAV_CMD_COMPONENT_ARM_DISARM, 0, NAN, NAN, 0, 0, 0, 0, 0)
    mav.command_long_send(sysid, 1, mavlink.MAV_CMD_DO_SET_MODE, 0, NAN, 6, 0, 0, 0, 0, 0)
    mav.command_long_send(sysid, 1, mavlink.MAV_CMD_SET_MESSAGE_INTERVAL, 0, NAN, INF, 0, 0, 0, 0, 0)
    mav.command_long_send(sysid, 1, mavlink.MAV_CMD_DO_REPOSITION, 0, -1, 1, 0, NAN, INF, -INF, NAN)
    mav.command_long_send(sysid, 1, mavlink.MAV_CMD_NAV_TAKEOFF, 0, 0, 0, 0, 0, 0, 0, INF)
    mav.command_long_send(sysid, 1, mavlink.MAV_CMD_REQUEST_MESSAGE, 0, NAN, 0, 0, 0, 0, 0, 0)
    mav.param_set_send(sysid, 1, b"FOS_K3_Z", NAN, mavlink.MAV_PARAM_TYPE_REAL32)
    mav.param_set_send(sysid, 1, b"MPC_XY_VEL_MAX", INF, mavlink.MAV_PARAM_TYPE_REAL32)
    mav.param_set_send(sysid, 1, b"NO_SUCH_PARAM", 1.0, mavlink.MAV_PARAM_TYPE_REAL32)
    for _ in range(20):
        mav.set_position_target_local_ned_send(0, sysid, 1, 1, 2552, NAN, INF, -INF, 0, 0, 0,
                                               0, 0, 0, NAN, 0)
    # Commands for somebody else: never answered, never applied.
    mav.command_long_send(sysid + 1, 1, mavlink.MAV_CMD_COMPONENT_ARM_DISARM, 0, 0, FORCE_ARM_MAGIC,
                          0, 0, 0, 0, 0)
    mav.command_long_send(sysid + 1, 1, mavlink.MAV_CMD_NAV_LAND, 0, 0, 0, 0, 0, 0, 0, 0)
    mav.set_mode_send(sysid + 1, 1, 6 << 16)
    client.sim_sleep(5.0)

    assert client.v.alive()
    # Heartbeats went on at 1 Hz of simulated time the whole while.
    times = [t for t, _ in client.heartbeats]
    assert times and times[0] - t_start < 1.5
    assert max(b - a for a, b in zip(times, times[1:])) < 1.5
    hb = client.wait_type("HEARTBEAT")
    assert hb.custom_mode == LOITER
    assert hb.base_mode & mavlink.MAV_MODE_FLAG_SAFETY_ARMED
    x, y, z = client.position()
    assert math.dist((x, y, z), (x0, y0, z0)) < 0.05
    # Exactly the six commands addressed to us were answered, none accepted.
    assert len(client.acks) == 6, [(a.command, a.result) for a in client.acks]
    assert all(a.result != mavlink.MAV_RESULT_ACCEPTED for a in client.acks)
    # Params untouched, and the vehicle still answers.
    client.mav.mav.param_request_read_send(sysid, 1, b"FOS_K3_Z", -1)
    k3 = client.wait_type("PARAM_VALUE", lambda m: m.param_id == "FOS_K3_Z")
    assert k3.param_value == 5.0
    assert client.command(mavlink.MAV_CMD_NAV_LAND).result == mavlink.MAV_RESULT_ACCEPTED

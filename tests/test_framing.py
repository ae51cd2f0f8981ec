"""The vehicle's own framing (vehicle/framing.py) gives pymavlink's bytes, to the last bit, for
every message of the dialect, and pymavlink parses what the vehicle sends."""
import random
import struct

import pytest
from pymavlink.dialects.v20 import common as mavlink

from vehicle import framing

_INT_RANGES = {"int8_t": (-128, 127), "uint8_t": (0, 255), "int16_t": (-32768, 32767),
               "uint16_t": (0, 65535), "int32_t": (-2**31, 2**31 - 1),
               "uint32_t": (0, 2**32 - 1), "int64_t": (-2**63, 2**63 - 1),
               "uint64_t": (0, 2**64 - 1), "uint8_t_mavlink_version": (0, 255)}


def _value(rng: random.Random, ftype: str, n: int, zeros: bool):
    def one():
        if zeros and rng.random() < 0.6:
            return 0.0 if ftype in ("float", "double") else 0
        if ftype in ("float", "double"):
            return struct.unpack("<f", struct.pack("<f", rng.uniform(-1e6, 1e6)))[0] \
                if ftype == "float" else rng.uniform(-1e9, 1e9)
        lo, hi = _INT_RANGES[ftype]
        return rng.randint(lo, hi)

    if ftype == "char":
        k = rng.randint(0, n or 1)
        return bytes(rng.choice(b"abcXYZ_019") for _ in range(k))
    return [one() for _ in range(n)] if n else one()


def _random_message(cls, rng: random.Random, zeros: bool):
    lengths = dict(zip(cls.ordered_fieldnames, cls.array_lengths))
    types = dict(zip(cls.fieldnames, cls.fieldtypes))
    return cls(*[_value(rng, types[f], lengths.get(f, 0), zeros) for f in cls.fieldnames])


@pytest.mark.skipif(not framing.available, reason="pymavlink without fastcrc")
@pytest.mark.parametrize("zeros", [False, True], ids=["dense", "mostly-zero"])
def test_every_message_of_the_dialect_frames_exactly_as_pymavlink_does(zeros):
    rng = random.Random(20261215)
    packer = mavlink.MAVLink(None, srcSystem=37, srcComponent=1)
    checked = 0
    for msg_id, cls in sorted(mavlink.mavlink_map.items()):
        for _ in range(5):
            msg = _random_message(cls, rng, zeros)
            packer.seq = rng.randrange(256)
            seq = packer.seq
            expected = msg.pack(packer)
            ours = framing.frame(framing.payload_of(msg), msg.get_msgId(), msg.crc_extra, seq, 37, 1)
            assert ours == expected, f"{cls.__name__}: {ours.hex()} != {expected.hex()}"
            checked += 1
    assert checked == 5 * len(mavlink.mavlink_map) > 1000


@pytest.mark.skipif(not framing.available, reason="pymavlink without fastcrc")
def test_a_frame_of_ours_parses_back_to_the_same_fields():
    packer = mavlink.MAVLink(None, srcSystem=5, srcComponent=1)
    msg = packer.attitude_quaternion_encode(123456, 1.0, 0.0, -0.5, 0.25, 0.1, 0.2, 0.3,
                                            [0.0, 0.5, 0.0, 0.0])
    data = framing.frame(framing.payload_of(msg), msg.get_msgId(), msg.crc_extra, 9, 5, 1)
    parser = mavlink.MAVLink(None)
    got, = parser.parse_buffer(data)
    assert got.get_type() == "ATTITUDE_QUATERNION" and got.get_seq() == 9
    assert got.get_srcSystem() == 5 and got.time_boot_ms == 123456
    assert got.q3 == -0.5 and list(got.repr_offset_q) == [0.0, 0.5, 0.0, 0.0]


@pytest.mark.skipif(not framing.available, reason="pymavlink without fastcrc")
@pytest.mark.parametrize("zeros", [False, True], ids=["dense", "mostly-zero"])
def test_every_encoder_frames_exactly_as_pymavlinks_encode_does(zeros):
    """framing.encode.<name>(...) takes pymavlink's <name>_encode arguments; its frame is
    pymavlink's to the bit, and the message it stands for has the same fields."""
    rng = random.Random(20261216)
    packer = mavlink.MAVLink(None, srcSystem=37, srcComponent=1)
    checked = 0
    for msg_id, cls in sorted(mavlink.mavlink_map.items()):
        name = cls.msgname.lower()
        for _ in range(5):
            reference = _random_message(cls, rng, zeros)
            args = [getattr(reference, f"_{f}_raw", None) if t == "char" else getattr(reference, f)
                    for f, t in zip(cls.fieldnames, cls.fieldtypes)]
            packed = getattr(framing.encode, name)(*args)
            packer.seq = seq = rng.randrange(256)
            expected = getattr(packer, f"{name}_encode")(*args).pack(packer)
            ours = framing.frame(framing.payload_of(packed), packed.get_msgId(),
                                 packed.crc_extra, seq, 37, 1)
            assert ours == expected, f"{cls.__name__}: {ours.hex()} != {expected.hex()}"
            assert packed.to_dict() == reference.to_dict()
            checked += 1
    assert checked == 5 * len(mavlink.mavlink_map) > 1000


def test_an_encoders_defaults_are_pymavlinks():
    """Extension fields left out are pymavlink's defaults (HEARTBEAT mavlink_version 3,
    ATTITUDE_QUATERNION repr_offset_q zeros): the same bytes as its encode."""
    packer = mavlink.MAVLink(None, srcSystem=2, srcComponent=1)
    hb = framing.encode.heartbeat(2, 12, 1, 0, 3)
    assert hb.mavlink_version == 3
    assert framing.payload_of(hb) == framing.payload_of(packer.heartbeat_encode(2, 12, 1, 0, 3))
    q = framing.encode.attitude_quaternion(7, 1.0, 0.0, 0.0, 0.0, 0.1, 0.2, 0.3)
    assert list(q.repr_offset_q) == [0, 0, 0, 0]
    assert framing.payload_of(q) == framing.payload_of(
        packer.attitude_quaternion_encode(7, 1.0, 0.0, 0.0, 0.0, 0.1, 0.2, 0.3))


@pytest.mark.skipif(not framing.available, reason="pymavlink without fastcrc")
def test_the_vehicles_odometry_origin_and_flight_information_frame_as_pymavlinks():
    """The frames of the vehicle's own ODOMETRY (NaN covariances), GPS_GLOBAL_ORIGIN,
    FLIGHT_INFORMATION and HIGHRES_IMU builders are pymavlink's to the bit and parse back to
    their fields."""
    import dataclasses
    import math

    from inproc import InProcVehicle

    iv = InProcVehicle(speedup=None, run=False)
    try:
        v = iv.v
        v.state = dataclasses.replace(v.state, position=(1.5, -2.25, -7.0),
                                      velocity=(0.5, 1.0, -0.25), rates=(0.01, 0.02, -0.03))
        packer = mavlink.MAVLink(None, srcSystem=v.opts.sysid, srcComponent=1)
        parser = mavlink.MAVLink(None)
        for name in ("odometry", "gps_global_origin", "flight_information", "highres_imu"):
            packed = getattr(v.telemetry, name)()
            packer.seq = seq = 42
            expected = packed.message().pack(packer)
            ours = framing.frame(framing.payload_of(packed), packed.get_msgId(),
                                 packed.crc_extra, seq, v.opts.sysid, 1)
            assert ours == expected, f"{name}: {ours.hex()} != {expected.hex()}"
            got, = parser.parse_buffer(ours)
            assert got.get_type() == name.upper()
            for field in got.get_fieldnames():
                a, b = getattr(got, field), getattr(packed.message(), field)
                if isinstance(a, list):
                    assert [x for x in a if x == x] == [x for x in b if x == x], field
                    assert sum(math.isnan(x) for x in a) == sum(math.isnan(x) for x in b)
                elif isinstance(a, float):
                    assert a == pytest.approx(b, rel=1e-6, abs=1e-6), field
                else:
                    assert a == b, field
        assert math.isnan(parser.parse_buffer(framing.frame(
            framing.payload_of(v.telemetry.odometry()), 331,
            mavlink.MAVLink_odometry_message.crc_extra, 0, 1, 1))[0].pose_covariance[0])
    finally:
        iv.stop()


@pytest.mark.skipif(not framing.available, reason="pymavlink without fastcrc")
def test_ardupilots_own_messages_frame_with_their_dialects_crc_extra():
    """EKF_STATUS_REPORT and AHRS2 (ardupilotmega, not common) are encoded from ArduPilot's
    dialect: framing.encode.<name> gives its pymavlink frame to the bit, with that dialect's
    CRC extra, and ArduPilot's parser takes it (red before: no encoder, AttributeError)."""
    from pymavlink.dialects.v20 import ardupilotmega as apm
    rng = random.Random(20261225)
    packer = apm.MAVLink(None, srcSystem=9, srcComponent=1)
    parser = apm.MAVLink(None)
    for cls in (apm.MAVLink_ekf_status_report_message, apm.MAVLink_ahrs2_message):
        assert cls.id not in mavlink.mavlink_map
        name = cls.msgname.lower()
        for zeros in (False, True):
            reference = _random_message(cls, rng, zeros)
            args = [getattr(reference, f) for f in cls.fieldnames]
            packed = getattr(framing.encode, name)(*args)
            assert packed.crc_extra == cls.crc_extra and packed.get_msgId() == cls.id
            packer.seq = 7
            expected = getattr(packer, f"{name}_encode")(*args).pack(packer)
            ours = framing.frame(framing.payload_of(packed), cls.id, packed.crc_extra, 7, 9, 1)
            assert ours == expected
            got, = parser.parse_buffer(ours)
            assert got.get_type() == cls.msgname
    assert framing.message_class("EKF_STATUS_REPORT") is apm.MAVLink_ekf_status_report_message
    assert framing.message_class("ATTITUDE") is mavlink.MAVLink_attitude_message

"""Issue 8 §5: property-based fuzzing of every inbound handler over a real UDP socket.

One in-process vehicle (not flying: the test thread drives `conn.poll()`) takes hypothesis-made
frames of every message it handles (commands, offboard setpoints, params, missions, modes,
signing) with random field values, correctly framed so that they reach the handlers. Every
example must leave `handler_errors` at 0 and get no MAV_RESULT_FAILED, and an input the vehicle
refuses (not for us, a refusing ACK, a refused parameter, a mission NACK, a refused setpoint)
must leave the vehicle's state as it was.
"""
import math
import time

import pytest
from hypothesis import HealthCheck, example, given, settings
from hypothesis import strategies as st

from inproc import InProcVehicle, Peer
from vehicle.link import mavlink
from vehicle.signing import wall_timestamp

FUZZ = settings(max_examples=150, deadline=None, derandomize=True,
                suppress_health_check=list(HealthCheck))
KEY = bytes(range(7, 39))

_INTS = {"int8_t": (-128, 127), "uint8_t": (0, 255), "int16_t": (-32768, 32767),
         "uint16_t": (0, 65535), "int32_t": (-2**31, 2**31 - 1), "uint32_t": (0, 2**32 - 1),
         "int64_t": (-2**63, 2**63 - 1), "uint64_t": (0, 2**64 - 1)}
_SPECIAL = [math.nan, math.inf, -math.inf, 0.0, -0.0, 1e38, -1e38, 1e-38]


def _field(kind: str, length: int, name: str, sysid: int):
    if name == "target_system":
        return st.sampled_from([sysid, sysid, sysid, 0, sysid + 1, 255])
    if name == "target_component":
        return st.sampled_from([1, 1, 0, 190])
    if kind == "char":
        return st.binary(max_size=length or 1)
    if kind in ("float", "double"):
        one = st.one_of(st.sampled_from(_SPECIAL), st.integers(0, 6).map(float),
                        st.floats(-1e6, 1e6, width=32), st.floats(width=32))
    else:
        lo, hi = _INTS[kind]
        one = st.one_of(st.integers(lo, hi), st.sampled_from([lo, hi, 0, 1]))
    return st.lists(one, min_size=length, max_size=length) if length else one


def messages(name: str, sysid: int, **fixed):
    """Random instances of pymavlink's MAVLink_<name>_message, fields in range for their type."""
    cls = mavlink.mavlink_map[getattr(mavlink, f"MAVLINK_MSG_ID_{name}")]
    lengths = dict(zip(cls.ordered_fieldnames, cls.array_lengths))
    fields = []
    for fname, kind in zip(cls.fieldnames, cls.fieldtypes):
        fields.append(fixed[fname] if fname in fixed else
                      _field(kind, lengths.get(fname, 0), fname, sysid))
    return st.tuples(*fields).map(lambda values: cls(*values))


@pytest.fixture(scope="module")
def rig():
    v = InProcVehicle(run=False)
    peer = Peer(v)
    yield v, peer
    peer.close()
    v.stop()


def snapshot(v):
    V = v.v
    c = V.commander
    return (c.custom_mode, c.base_mode, V.plant.armed, tuple(p.value for p in V.table),
            tuple((i.command, i.x, i.y, i.z) for i in V.missions.items), V.missions.current,
            V.signing.key, V.offboard.last_valid_time,
            tuple(sorted((str(k), s.period) for lk, slots in V.telemetry._slots.items()
                         for k, s in slots.items())))


def deliver(v, peer, frame: bytes) -> list:
    """Send one datagram, dispatch it, return what the vehicle answered."""
    link = v.link
    before = link.rx_messages + link.rx_bad + link.rx_refused
    peer.send_raw(frame)
    end = time.monotonic() + 2.0
    while link.rx_messages + link.rx_bad + link.rx_refused == before:
        assert time.monotonic() < end, "the datagram never arrived"
        v.v.conn.wait(0.01)
        v.v.conn.poll()
    v.v.conn.flush()
    # Loopback delivers a datagram as it is sent: every reply flushed above is in the
    # socket now. A timed window alone missed them on a loaded machine (the thread came
    # back after it closed), and each reply was then read with the next message's.
    got = peer.pump(0.002) + peer.arrived()
    peer.got.clear()
    return got


def refused(v, msg, replies) -> bool:
    """Whether the vehicle said no (or ignored the message as not for it)."""
    if not v.v.conn.is_for_us(msg):
        return True
    kinds = {m.get_type(): m for m in replies}
    ack = kinds.get("COMMAND_ACK")
    if ack is not None:
        return ack.result not in (mavlink.MAV_RESULT_ACCEPTED, mavlink.MAV_RESULT_IN_PROGRESS)
    mack = kinds.get("MISSION_ACK")
    if mack is not None and mack.type != mavlink.MAV_MISSION_ACCEPTED:
        return True
    texts = [m.text for m in replies if m.get_type() == "STATUSTEXT"]
    return any(w in t for t in texts for w in ("refused", "Unknown", "denied", "out of range"))


STATS = {"refused": 0, "taken": 0}


def check(v, peer, msg) -> bool:
    """Deliver `msg`; True when the vehicle took it."""
    errors = v.v.conn.handler_errors
    setpoints_refused = v.v.offboard.refused
    before = snapshot(v)
    replies = deliver(v, peer, peer.frame(msg))
    assert v.v.conn.handler_errors == errors, f"a handler raised on {msg}"
    assert all(m.result != mavlink.MAV_RESULT_FAILED for m in replies
               if m.get_type() == "COMMAND_ACK"), msg
    if refused(v, msg, replies) or v.v.offboard.refused > setpoints_refused:
        STATS["refused"] += 1
        assert snapshot(v) == before, f"refused {msg} changed the vehicle"
        return False
    STATS["taken"] += 1
    return True


def _commands(v):
    return st.one_of(st.sampled_from(sorted(v.v.commands._handlers)), st.integers(0, 65535))


def _accepted_commands(sysid: int) -> list:
    """Commands a disarmed vehicle on the ground takes, whatever the random draws are: few
    random commands are valid (13 of 400 in one run, 0 in another, the draws depending on
    how pytest was invoked), so these make sure the taken branch is exercised."""
    def long(command, *p):
        return mavlink.MAVLink_command_long_message(sysid, 1, command, 0,
                                                    *(list(p) + [0.0] * (7 - len(p))))
    return [long(mavlink.MAV_CMD_REQUEST_MESSAGE, mavlink.MAVLINK_MSG_ID_AUTOPILOT_VERSION),
            long(mavlink.MAV_CMD_GET_MESSAGE_INTERVAL, mavlink.MAVLINK_MSG_ID_ATTITUDE),
            long(mavlink.MAV_CMD_SET_MESSAGE_INTERVAL, mavlink.MAVLINK_MSG_ID_ATTITUDE, 20000),
            long(mavlink.MAV_CMD_REQUEST_AUTOPILOT_CAPABILITIES, 1),
            long(mavlink.MAV_CMD_GET_HOME_POSITION),
            long(mavlink.MAV_CMD_DO_CHANGE_SPEED, 1, 2.0, -1)]


def test_commands_never_raise_and_refusals_change_nothing(rig):
    v, peer = rig

    @settings(FUZZ, max_examples=400)
    @given(st.one_of(messages("COMMAND_LONG", v.sysid, command=_commands(v)),
                     messages("COMMAND_INT", v.sysid, command=_commands(v))))
    def run(msg):
        if check(v, peer, msg) and any(msg is a for a in accepted):
            taken_valid.append(msg.command)
    accepted = _accepted_commands(v.sysid)
    taken_valid = []
    for msg in accepted:
        run = example(msg)(run)
    STATS.update(refused=0, taken=0)
    run()
    # both branches exercised: every valid command above taken, most random ones refused
    assert sorted(taken_valid) == sorted(a.command for a in accepted), taken_valid
    assert STATS["refused"] > 50, STATS


@pytest.mark.parametrize("name", ["SET_POSITION_TARGET_LOCAL_NED", "SET_MODE", "PARAM_SET",
                                  "PARAM_REQUEST_READ", "PARAM_REQUEST_LIST", "TIMESYNC",
                                  "PING", "HEARTBEAT", "MISSION_REQUEST_LIST",
                                  "MISSION_REQUEST_INT", "MISSION_REQUEST", "MISSION_CLEAR_ALL",
                                  "MISSION_SET_CURRENT", "MISSION_ACK", "MISSION_ITEM"])
def test_messages_never_raise_and_refusals_change_nothing(rig, name):
    v, peer = rig
    fixed = {}
    if name in ("PARAM_SET", "PARAM_REQUEST_READ"):
        # not the radio model's: a latency or a loss on this link delays or drops the very
        # datagrams the fuzz sends next, by design (they have their own tests)
        names = [p.name.encode() for p in v.v.table if not p.name.startswith("RAD_")]
        fixed["param_id"] = st.one_of(st.sampled_from(names), st.binary(max_size=16))

    @FUZZ
    @given(messages(name, v.sysid, **fixed))
    def run(msg):
        check(v, peer, msg)
    run()


def test_mission_uploads_never_raise_and_refusals_change_nothing(rig):
    v, peer = rig
    item_commands = st.sampled_from([16, 17, 19, 20, 21, 22, 177, 178, 0, 65535])

    @FUZZ
    @given(st.integers(0, 4),
           st.lists(messages("MISSION_ITEM_INT", v.sysid, command=item_commands,
                             target_system=st.just(v.sysid), target_component=st.just(1),
                             mission_type=st.sampled_from([0, 0, 0, 1, 255])), max_size=4))
    def run(count, items):
        check(v, peer, peer.mav.mission_count_encode(v.sysid, 1, count, 0))
        for seq, item in enumerate(items):
            item.seq = seq if seq % 3 else item.seq % 5
            check(v, peer, item)
    run()


def test_signing_refuses_every_frame_not_signed_with_the_key(tmp_path):
    keyfile = tmp_path / "key"
    keyfile.write_text(KEY.hex())
    v = InProcVehicle(run=False, signing_key=keyfile)
    peer = Peer(v)
    frames = st.one_of(messages("PARAM_SET", v.sysid), messages("COMMAND_LONG", v.sysid),
                       messages("SETUP_SIGNING", v.sysid), messages("HEARTBEAT", v.sysid),
                       messages("SET_POSITION_TARGET_LOCAL_NED", v.sysid))
    stamp = [wall_timestamp()]

    @FUZZ
    @given(frames, st.sampled_from(["unsigned", "other key", "replayed", "good"]),
           st.integers(0, 255),
           st.one_of(st.integers(0, 2**48 - 1),       # and near now, where a stream's are
                     st.integers(-10**8, 10**10).map(lambda d: max(0, wall_timestamp() + d))),
           st.binary(min_size=32, max_size=32))
    def run(msg, how, link_id, timestamp, other):
        signer = mavlink.MAVLink(None, srcSystem=245, srcComponent=190)
        if how != "unsigned":
            s = signer.signing
            s.secret_key = KEY if how in ("good", "replayed") else (other if other != KEY
                                                                      else bytes(32))
            s.sign_outgoing, s.link_id, s.timestamp = True, link_id, timestamp
            if how == "good":
                stamp[0] += 1
                s.timestamp = max(stamp[0], wall_timestamp())
                stamp[0] = s.timestamp
                if msg.get_type() == "SETUP_SIGNING":
                    msg = mavlink.MAVLink_heartbeat_message(6, 8, 0, 0, 0, 3)
            elif how == "replayed":
                s.timestamp = 0          # far behind every stream: a replay or a stale frame
        streams = dict(v.link.parser.signing.stream_timestamps)
        peers = set(v.link.peers)
        errors, before = v.v.conn.handler_errors, snapshot(v)
        refused_before = v.link.rx_refused
        deliver(v, peer, msg.pack(signer))
        assert v.v.conn.handler_errors == errors
        assert v.v.signing.key == KEY
        if how != "good":
            assert snapshot(v) == before
            assert v.link.parser.signing.stream_timestamps == streams
            assert set(v.link.peers) == peers
            if msg.get_type() != "HEARTBEAT":    # the allow-list lets HEARTBEAT in, no peer
                assert v.link.rx_refused == refused_before + 1
    try:
        run()
    finally:
        peer.close()
        v.stop()

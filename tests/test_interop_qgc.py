"""QGroundControl's connect sequence replayed with pymavlink on the vehicle's GCS link (PX4's
18570 + N, where QGC talks), each step timed in wall seconds against QGC's own timeouts; then
QGC-format .plan files flown as written through that link.

QGC's timeouts (QGroundControl src/Vehicle, ParameterManager, PlanManager):
- MAV_CMD COMMAND_ACK: 3000 ms per try (Vehicle::_mavCommandAckTimeoutMSecs), 3 tries;
- the first PARAM_VALUE after PARAM_REQUEST_LIST: 5000 ms (ParameterManager initial request);
  then it re-requests missing indices after 3000 ms without a new value;
- mission protocol: 1500 ms for MISSION_COUNT or an ack, 250 ms while requesting items
  (PlanManager _ackTimeoutMilliseconds, _retryTimeoutMilliseconds), 5 retries.
"""
import math
import time

import pytest
from pymavlink import mavutil

from gcs_tools.fly import fly_mission
from gcs_tools.link import GroundLink
from gcs_tools.mission import load_mission

from test_missions_flight import DATA, NAV_ACC_RAD, item

mavlink = mavutil.mavlink
HOME = (47.397742, 8.545594, 488.0)
ACK_TIMEOUT, PARAM_FIRST, PARAM_GAP = 3.0, 5.0, 3.0
MISSION_ACK_TIMEOUT, MISSION_ITEM_TIMEOUT = 1.5, 0.25


class Qgc:
    """A pymavlink connection behaving like QGC (sysid 255, compid 190) on the GCS link.

    Kept beside GroundLink on purpose: it replays QGC's exact sequence and times each step
    against QGC's own timeouts (module docstring), which a retrying client would hide."""

    def __init__(self, instance: int):
        self.sysid = 1 + instance
        self.mav = mavutil.mavlink_connection(f"udpout:127.0.0.1:{18570 + instance}",
                                              source_system=255, source_component=190)
        self.latency: dict[str, float] = {}

    def heartbeat(self):
        self.mav.mav.heartbeat_send(mavlink.MAV_TYPE_GCS, mavlink.MAV_AUTOPILOT_INVALID, 0, 0,
                                    mavlink.MAV_STATE_ACTIVE)

    def wait(self, cond, wall: float, what: str):
        """The first message from the vehicle meeting cond, and the wall seconds it took."""
        t0 = time.monotonic()
        while time.monotonic() - t0 < wall:
            m = self.mav.recv_match(blocking=True, timeout=0.05)
            if m is None or m.get_type() == "BAD_DATA" or m.get_srcSystem() != self.sysid:
                continue
            if cond(m):
                return m, time.monotonic() - t0
        raise AssertionError(f"no {what} within QGC's {wall} s")

    def command(self, cmd: int, *p: float, name: str):
        p = list(p) + [0.0] * (7 - len(p))
        self.mav.mav.command_long_send(self.sysid, 1, cmd, 0, *p)
        ack, dt = self.wait(lambda m: m.get_type() == "COMMAND_ACK" and m.command == cmd,
                            ACK_TIMEOUT, f"COMMAND_ACK for {name}")
        self.latency[name] = dt
        return ack

    def close(self):
        self.mav.close()


@pytest.fixture
def qgc(start_vehicle):
    v = start_vehicle("--param", "RTL_RETURN_ALT=6", client=False)
    q = Qgc(v.instance)
    end = time.monotonic() + 120.0      # QGC heartbeats at 1 Hz until the vehicle answers
    while True:
        q.heartbeat()
        try:
            q.wait(lambda m: m.get_type() == "HEARTBEAT", 1.0, "vehicle heartbeat")
            break
        except AssertionError:
            if time.monotonic() > end or not v.alive():
                raise AssertionError(f"vehicle never answered on its GCS link:\n{v.log()}")
    yield v, q
    q.close()


def test_qgc_connect_sequence_is_answered_within_qgc_timeouts(qgc):
    v, q = qgc
    # 1. A vehicle QGC accepts: compid 1, PX4, quadrotor, custom mode enabled.
    hb, _ = q.wait(lambda m: m.get_type() == "HEARTBEAT" and m.system_status != 0, 60.0,
                   "a flying-loop heartbeat")
    assert (hb.get_srcComponent(), hb.autopilot, hb.type) == (1, mavlink.MAV_AUTOPILOT_PX4,
                                                             mavlink.MAV_TYPE_QUADROTOR)
    assert hb.base_mode & mavlink.MAV_MODE_FLAG_CUSTOM_MODE_ENABLED

    # 2. AUTOPILOT_VERSION by REQUEST_MESSAGE (512), and the legacy 520.
    for cmd, p, name in ((mavlink.MAV_CMD_REQUEST_MESSAGE, (148,), "REQUEST_MESSAGE 148"),
                         (mavlink.MAV_CMD_REQUEST_AUTOPILOT_CAPABILITIES, (1,), "520")):
        q.heartbeat()
        ack = q.command(cmd, *p, name=name)
        assert ack.result == mavlink.MAV_RESULT_ACCEPTED
        av, dt = q.wait(lambda m: m.get_type() == "AUTOPILOT_VERSION", ACK_TIMEOUT,
                        "AUTOPILOT_VERSION")
        q.latency[f"AUTOPILOT_VERSION after {name}"] = dt
        assert av.capabilities & mavlink.MAV_PROTOCOL_CAPABILITY_MISSION_INT
        assert av.capabilities & mavlink.MAV_PROTOCOL_CAPABILITY_PARAM_ENCODE_BYTEWISE
        assert av.capabilities & mavlink.MAV_PROTOCOL_CAPABILITY_MISSION_FENCE   # QGC's fence plan

    # 3. Standard modes and component information: QGC needs an answer, a refusal will do.
    for msg_id, name in ((435, "AVAILABLE_MODES"), (397, "COMPONENT_METADATA"),
                         (395, "COMPONENT_INFORMATION")):
        ack = q.command(mavlink.MAV_CMD_REQUEST_MESSAGE, msg_id, name=name)
        assert ack.result in (mavlink.MAV_RESULT_ACCEPTED, mavlink.MAV_RESULT_UNSUPPORTED,
                              mavlink.MAV_RESULT_DENIED)

    # 4. PARAM_REQUEST_LIST to the end: every index once, the right count, no gap QGC re-asks.
    q.mav.mav.param_request_list_send(q.sysid, 1)
    first, dt = q.wait(lambda m: m.get_type() == "PARAM_VALUE", PARAM_FIRST, "a PARAM_VALUE")
    q.latency["first PARAM_VALUE"] = dt
    count, seen, worst_gap = first.param_count, {first.param_index}, 0.0
    while len(seen) < count:
        m, gap = q.wait(lambda m: m.get_type() == "PARAM_VALUE", PARAM_GAP, "the next PARAM_VALUE")
        worst_gap = max(worst_gap, gap)
        assert m.param_count == count
        seen.add(m.param_index)
    q.latency["worst PARAM_VALUE gap"] = worst_gap
    assert seen == set(range(count))

    # 5. Mission, fence and rally downloads (an empty vehicle: count 0 each), then a mission.
    for mtype in (mavlink.MAV_MISSION_TYPE_MISSION, mavlink.MAV_MISSION_TYPE_FENCE,
                  mavlink.MAV_MISSION_TYPE_RALLY):
        q.mav.mav.mission_request_list_send(q.sysid, 1, mtype)
        c, dt = q.wait(lambda m: m.get_type() == "MISSION_COUNT" and m.mission_type == mtype,
                       MISSION_ACK_TIMEOUT, f"MISSION_COUNT type {mtype}")
        q.latency[f"MISSION_COUNT type {mtype}"] = dt
        assert c.count == 0
    items = [item(mavlink.MAV_CMD_NAV_TAKEOFF, up=3.0), item(mavlink.MAV_CMD_NAV_WAYPOINT, 2, 0, 3),
             item(mavlink.MAV_CMD_NAV_LAND, 2, 0)]
    q.mav.mav.mission_count_send(q.sysid, 1, len(items), 0)
    worst = 0.0
    while True:
        m, dt = q.wait(lambda m: m.get_type() in ("MISSION_REQUEST_INT", "MISSION_ACK"),
                       MISSION_ACK_TIMEOUT, "MISSION_REQUEST_INT or MISSION_ACK")
        worst = max(worst, dt)
        if m.get_type() == "MISSION_ACK":
            assert m.type == mavlink.MAV_MISSION_ACCEPTED
            break
        cmd, frame, p, x, y, z = items[m.seq]
        q.mav.mav.mission_item_int_send(q.sysid, 1, m.seq, frame, cmd, 0, 1, *p, x, y, z, 0)
    q.latency["worst upload step"] = worst
    q.mav.mav.mission_request_list_send(q.sysid, 1, 0)
    c, dt = q.wait(lambda m: m.get_type() == "MISSION_COUNT", MISSION_ACK_TIMEOUT,
                   "MISSION_COUNT")
    assert c.count == len(items)
    worst = 0.0
    for seq in range(c.count):
        q.mav.mav.mission_request_int_send(q.sysid, 1, seq, 0)
        it, dt = q.wait(lambda m: m.get_type() == "MISSION_ITEM_INT" and m.seq == seq,
                        MISSION_ITEM_TIMEOUT, f"MISSION_ITEM_INT {seq}")
        worst = max(worst, dt)
        assert (it.command, it.x, it.y) == (items[seq][0], items[seq][3], items[seq][4])
    q.mav.mav.mission_ack_send(q.sysid, 1, mavlink.MAV_MISSION_ACCEPTED, 0)
    q.latency["worst MISSION_ITEM_INT"] = worst
    print("QGC sequence wall latencies (ms): " + ", ".join(
        f"{k} {1000 * dt:.1f}" for k, dt in q.latency.items()))
    print(f"{count} parameters")
    assert v.alive()


@pytest.mark.parametrize("plan,land_at", [("square.plan", (5.0, 5.0)),
                                          ("loiter_rtl.plan", (0.0, 0.0))])
def test_qgc_plan_files_fly_as_written_over_the_gcs_link(qgc, plan, land_at):
    v, q = qgc
    q.close()        # GroundLink takes the GCS link from here
    with GroundLink.connect(f"udpout:127.0.0.1:{18570 + v.instance}") as gl:
        gl.wait_heartbeat(60.0)
        gl.wait_health(60.0)
        items = load_mission(DATA / plan, HOME)
        summary = fly_mission(gl, items, progress=False, timeout=120.0)
        print(summary.table())
        assert summary.ok, summary.reason
        nav = [k for k, it in enumerate(items) if it.command in (16, 19)]
        assert [k for k, _ in summary.arrival_errors] == nav
        assert all(e <= NAV_ACC_RAD for _, e in summary.arrival_errors)
        north, east, down = gl.position_ned()
        # landed where the plan ends: square.plan lands at its last corner, RTL at home
        assert math.hypot(north - land_at[0], east - land_at[1]) <= 0.5 and down > -0.1
        assert not gl.armed
    if plan == "loiter_rtl.plan":
        log = v.log()
        assert "Mission finished, landed" in log

"""AUTO.MISSION flown by real vehicle processes at --speedup 10: `fosmc-gcs fly` on a QGC .plan,
MISSION_CURRENT / MISSION_ITEM_REACHED, pause (LOITER) and resume, DO_CHANGE_SPEED, an RTL item,
and refusals without a mission. Times are simulated seconds unless a name says wall."""
import math
import re
import subprocess
import sys
from pathlib import Path

import pytest
from pymavlink import mavutil

from conftest import LOITER, MISSION, ROOT, Client
from vehicle.frames import LocalTangentPlane

mavlink = mavutil.mavlink
HOME = (47.397742, 8.545594, 488.0)
LTP = LocalTangentPlane(*HOME)
DATA = Path(__file__).parent / "data"
NAV_ACC_RAD = 0.5      # the vehicle's default acceptance radius (param_defs.py)

TAKEOFF, WAYPOINT, LAND, RTL_ = (mavlink.MAV_CMD_NAV_TAKEOFF, mavlink.MAV_CMD_NAV_WAYPOINT,
                                 mavlink.MAV_CMD_NAV_LAND, mavlink.MAV_CMD_NAV_RETURN_TO_LAUNCH)
SPEED = mavlink.MAV_CMD_DO_CHANGE_SPEED
REL = mavlink.MAV_FRAME_GLOBAL_RELATIVE_ALT_INT


def item(command, north=0.0, east=0.0, up=0.0, p1=0.0, p2=0.0, frame=REL):
    """(command, frame, params, lat degE7, lon degE7, z) for a point `north`, `east` m from home."""
    lat, lon, _ = LTP.to_global(north, east, 0.0)
    return command, frame, (p1, p2, 0.0, math.nan), round(lat * 1e7), round(lon * 1e7), up


def upload(c: Client, items) -> None:
    """The mission protocol as a ground station speaks it (answer each MISSION_REQUEST_INT)."""
    c.mav.mav.mission_count_send(c.sysid, 1, len(items), 0)
    while True:
        m = c.wait(lambda m: m.get_type() in ("MISSION_REQUEST_INT", "MISSION_ACK"), 5.0,
                   "mission request or ack")
        if m.get_type() == "MISSION_ACK":
            assert m.type == mavlink.MAV_MISSION_ACCEPTED, m
            return
        cmd, frame, p, x, y, z = items[m.seq]
        c.mav.mav.mission_item_int_send(c.sysid, 1, m.seq, frame, cmd, 0, 1, *p, x, y, z, 0)


class Recorder:
    """Watches a flight: MISSION_CURRENT, MISSION_ITEM_REACHED, positions per current item."""

    def __init__(self, c: Client):
        self.c = c
        self.current: list[tuple[float, int, int]] = []   # (t, seq, mission_state)
        self.reached: list[int] = []
        self.landed_states: set[int] = set()
        self.positions: list[tuple[float, int, tuple]] = []  # (t, current seq, (n, e, d))

    def step(self):
        m = self.c.recv(0.2)
        if m is None or m.get_srcSystem() != self.c.sysid:
            return m
        typ = m.get_type()
        if typ == "MISSION_CURRENT":
            self.current.append((self.c.t, m.seq, m.mission_state))
        elif typ == "MISSION_ITEM_REACHED":
            self.reached.append(m.seq)
        elif typ == "EXTENDED_SYS_STATE":
            self.landed_states.add(m.landed_state)
        elif typ == "LOCAL_POSITION_NED":
            seq = self.current[-1][1] if self.current else -1
            self.positions.append((self.c.t, seq, (m.x, m.y, m.z, m.vx, m.vy)))
        return m

    def until(self, cond, wall: float, what: str):
        import time
        end = time.monotonic() + wall
        while time.monotonic() < end:
            self.step()
            if cond():
                return
        raise AssertionError(f"timed out waiting for {what} (sim t={self.c.t:.1f}); "
                             f"reached {self.reached}, texts {self.c.texts[-5:]}")

    def landed_disarmed(self) -> bool:
        hb, ext = self.c.last.get("HEARTBEAT"), self.c.last.get("EXTENDED_SYS_STATE")
        return (hb is not None and ext is not None
                and not hb.base_mode & mavlink.MAV_MODE_FLAG_SAFETY_ARMED
                and ext.landed_state == mavlink.MAV_LANDED_STATE_ON_GROUND)


def _start(c: Client) -> None:
    assert c.arm().result == mavlink.MAV_RESULT_ACCEPTED
    assert c.set_mode(4, 4).result == mavlink.MAV_RESULT_ACCEPTED


def test_qgc_square_plan_flies_with_fosmc_gcs_fly_and_ends_landed(start_vehicle):
    v = start_vehicle(client=False)
    out = subprocess.run([sys.executable, "-m", "gcs_tools.cli", "fly", str(DATA / "square.plan"),
                          "--instance", str(v.instance), "--quiet", "--wait", "60",
                          "--timeout", "120"],
                         cwd=ROOT, capture_output=True, text=True, timeout=180)
    print(out.stdout, out.stderr[-2000:])
    assert out.returncode == 0, out.stdout + out.stderr[-2000:]
    assert "flight: OK" in out.stdout
    errors = {int(k): float(e) for k, e in re.findall(r"item\s+(\d+) arrival error\s+([\d.]+)",
                                                      out.stdout)}
    assert sorted(errors) == [1, 2]            # the two waypoints of the square
    assert all(e <= NAV_ACC_RAD for e in errors.values()), errors
    log = v.log()
    assert "Mission finished, landed" in log and "Disarmed after landing" in log


def test_progress_is_reported_with_mission_current_and_item_reached(client):
    c = client
    # item 2 in AMSL altitude: 491 m is 3 m above the 488 m home
    items = [item(TAKEOFF, up=3.0), item(WAYPOINT, 3.0, 0.0, 3.0, p1=1.0),
             item(WAYPOINT, 3.0, 3.0, HOME[2] + 3.0, p1=1.0, frame=mavlink.MAV_FRAME_GLOBAL_INT),
             item(LAND, 3.0, 3.0)]
    upload(c, items)
    r = Recorder(c)
    r.until(lambda: r.current and r.current[-1][2] == mavlink.MISSION_STATE_NOT_STARTED, 5.0,
            "MISSION_CURRENT before the start")
    _start(c)
    r.until(lambda: r.reached == [0, 1, 2, 3] and r.landed_disarmed(), 90.0, "the landing")
    assert {mavlink.MAV_LANDED_STATE_TAKEOFF, mavlink.MAV_LANDED_STATE_IN_AIR,
            mavlink.MAV_LANDED_STATE_LANDING} <= r.landed_states
    states = [st for _, _, st in r.current]
    assert mavlink.MISSION_STATE_ACTIVE in states and mavlink.MISSION_STATE_COMPLETE in states
    done = states.index(mavlink.MISSION_STATE_COMPLETE)
    seqs = [s for _, s, _ in r.current[:done]]
    assert seqs == sorted(seqs) and set(seqs) == {0, 1, 2, 3}
    # As PX4, a mission flown to its landing starts over at item 0 once disarmed.
    r.until(lambda: r.current[-1][1:] == (0, mavlink.MISSION_STATE_NOT_STARTED), 5.0,
            "the mission reset after disarming")
    # MISSION_CURRENT at PX4's ~1 Hz (and more on changes): no gap above 1 s of simulated time
    times = [t for t, _, _ in r.current if t > 0]
    assert max(b - a for a, b in zip(times, times[1:])) <= 1.05
    # The hold of item 1: 1 s inside the radius before item 2 became current
    for seq, target in ((1, (3.0, 0.0, -3.0)), (2, (3.0, 3.0, -3.0))):
        inside = [t for t, s, p in r.positions
                  if s == seq and math.dist(p[:3], target) <= NAV_ACC_RAD]
        assert inside and inside[-1] - inside[0] >= 0.9, seq
    # Landed where the LAND item says
    x, y, z = c.position()
    assert math.hypot(x - 3.0, y - 3.0) <= NAV_ACC_RAD and z > -0.1


def test_loiter_pauses_and_mission_resumes_at_the_current_item(client):
    c = client
    items = [item(TAKEOFF, up=3.0), item(WAYPOINT, 12.0, 0.0, 3.0), item(LAND, 12.0, 0.0)]
    upload(c, items)
    r = Recorder(c)
    _start(c)
    r.until(lambda: r.positions and r.positions[-1][1] == 1 and r.positions[-1][2][0] > 4.0,
            60.0, "half the leg")
    assert c.set_mode(4, 3).result == mavlink.MAV_RESULT_ACCEPTED      # pause: LOITER
    c.sim_sleep(3.0)          # stop from 2 m/s
    p0 = c.position()
    c.sim_sleep(3.0)
    p1 = c.position()
    assert math.dist(p0, p1) < 0.1, (p0, p1)       # holding, not flying on
    assert p1[0] < 11.0
    paused = c.wait_type("MISSION_CURRENT")
    assert paused.seq == 1 and paused.mission_state == mavlink.MISSION_STATE_PAUSED
    assert c.set_mode(4, 4).result == mavlink.MAV_RESULT_ACCEPTED      # resume
    r.reached.clear()
    r.until(lambda: r.reached[:1] == [1], 60.0, "the waypoint after resuming")
    r.until(lambda: r.landed_disarmed(), 60.0, "the landing")
    assert r.reached == [1, 2]                      # continued, not restarted at item 0
    x, y, _ = c.position()
    assert math.hypot(x - 12.0, y) <= NAV_ACC_RAD


def test_do_change_speed_slows_the_next_leg(client):
    c = client
    items = [item(TAKEOFF, up=3.0), item(SPEED, p1=1.0, p2=0.6), item(WAYPOINT, 6.0, 0.0, 3.0),
             item(SPEED, p1=1.0, p2=-1.0), item(WAYPOINT, 0.0, 0.0, 3.0), item(LAND)]
    upload(c, items)
    r = Recorder(c)
    _start(c)
    r.until(lambda: r.landed_disarmed() and 5 in r.reached, 120.0, "the landing")

    def leg(seq):
        pts = [(t, p) for t, s, p in r.positions if s == seq]
        return max(math.hypot(p[3], p[4]) for _, p in pts), pts[-1][0] - pts[0][0]

    slow, t_slow = leg(2)
    fast, t_fast = leg(4)
    print(f"DO_CHANGE_SPEED 0.6 m/s leg: max {slow:.2f} m/s, {t_slow:.1f} s; "
          f"default leg: max {fast:.2f} m/s, {t_fast:.1f} s")
    assert slow <= 0.6 * 1.25            # the command filter overshoots the ramp a little
    assert t_slow >= 0.95 * (6.0 - NAV_ACC_RAD) / 0.6    # the leg at 0.6 m/s, to the radius
    assert fast >= 1.5                   # MPC_XY_VEL_MAX (2 m/s) again after speed -1


def test_rtl_item_returns_home_and_lands(start_vehicle):
    c = Client(start_vehicle("--param", "RTL_RETURN_ALT=5"))
    c.heartbeat()
    items = [item(TAKEOFF, up=3.0), item(WAYPOINT, 0.0, 5.0, 3.0), item(RTL_)]
    upload(c, items)
    r = Recorder(c)
    _start(c)
    r.until(lambda: r.landed_disarmed() and 2 in r.reached, 90.0, "the landing at home")
    assert r.reached == [0, 1, 2]
    climbed = max(-p[2] for _, s, p in r.positions if s == 2)
    assert climbed >= 5.0 - 0.3                    # RTL_RETURN_ALT before returning
    x, y, z = c.position()
    assert math.hypot(x, y) <= 0.5 and z > -0.1


def test_mission_mode_and_mission_start_are_refused_without_a_mission(client):
    c = client
    ack = c.set_mode(4, 4)
    assert ack.result == mavlink.MAV_RESULT_DENIED
    assert any("no mission" in t for t in c.texts)
    ack = c.command(mavlink.MAV_CMD_MISSION_START, 0, 0)
    assert ack.result == mavlink.MAV_RESULT_DENIED
    assert c.mode() == LOITER


def _upload_answer(c: Client, items):
    """Upload `items` as a ground station would; the vehicle's MISSION_ACK (whatever it says)."""
    c.mav.mav.mission_count_send(c.sysid, 1, len(items), 0)
    while True:
        m = c.wait(lambda m: m.get_type() in ("MISSION_REQUEST_INT", "MISSION_ACK"), 5.0,
                   "mission request or ack")
        if m.get_type() == "MISSION_ACK":
            return m
        cmd, frame, p, x, y, z = items[m.seq]
        c.mav.mav.mission_item_int_send(c.sysid, 1, m.seq, frame, cmd, 0, 1, *p, x, y, z, 0)


@pytest.mark.parametrize("far, result, text", [
    (item(WAYPOINT, 0.0, 0.0, 5000.0), mavlink.MAV_MISSION_INVALID_PARAM7,
     "Mission refused: item 1 alt 5000 m: out of range"),        # 5 km up: beyond 1000 m
    (item(WAYPOINT, 20_000.0, 0.0, 3.0), mavlink.MAV_MISSION_INVALID_PARAM5_X,
     "Mission refused: item 1 20 km off: out of range"),         # beyond 10 km north
    (item(WAYPOINT, 0.0, -30_000.0, 3.0), mavlink.MAV_MISSION_INVALID_PARAM6_Y,
     "Mission refused: item 1 30 km off: out of range"),
    (item(WAYPOINT, 3.0, 0.0, -3.0), mavlink.MAV_MISSION_INVALID_PARAM7,
     "Mission refused: item 1 alt -3 m: out of range"),          # under the ground
])
def test_an_item_out_of_range_is_refused_at_upload_naming_it(client, far, result, text):
    c = client
    ack = _upload_answer(c, [item(TAKEOFF, up=3.0), far, item(LAND)])
    assert ack.type == result
    c.wait_type("STATUSTEXT", lambda m: m.text == text, wall=5)
    assert c.set_mode(4, 4).result == mavlink.MAV_RESULT_DENIED      # nothing was stored


def test_a_negative_takeoff_is_refused_at_upload(client):
    ack = _upload_answer(client, [item(TAKEOFF, up=-3.0), item(WAYPOINT, 1.0, 1.0, 1.0)])
    assert ack.type == mavlink.MAV_MISSION_INVALID_PARAM7
    client.wait_type("STATUSTEXT", lambda m: m.text ==
                     "Mission refused: item 0 alt -3 m: out of range", wall=5)


def test_an_item_out_of_range_in_flight_is_not_flown_and_the_vehicle_holds(client):
    # In range at upload (995 m up); moving home 10 m up puts it 1005 m above the origin.
    c = client
    upload(c, [item(TAKEOFF, up=3.0), item(WAYPOINT, 0.0, 0.0, 3.0, p1=20.0),
               item(WAYPOINT, 0.0, 0.0, 995.0), item(LAND)])
    _start(c)
    c.wait_type("MISSION_CURRENT", lambda m: m.seq == 1, wall=30)
    assert c.command(mavlink.MAV_CMD_DO_SET_HOME, 0, 0, 0, 0, HOME[0], HOME[1],
                     HOME[2] + 10.0).result == mavlink.MAV_RESULT_ACCEPTED
    c.wait_type("STATUSTEXT", lambda m: m.text == "Mission item 2 out of range: holding",
                wall=30)
    c.wait_type("HEARTBEAT", lambda m: m.custom_mode == LOITER, wall=5)
    _, _, z = c.position()
    assert abs(z + 13.0) < 0.6                   # holding at item 1, 3 m above the new home
    assert c.v.alive()


def test_do_set_mission_current_moves_the_current_item(client):
    c = client
    upload(c, [item(TAKEOFF, up=3.0), item(WAYPOINT, 2.0, 0.0, 3.0), item(LAND)])
    ack = c.command(mavlink.MAV_CMD_DO_SET_MISSION_CURRENT, 2)
    assert ack.result == mavlink.MAV_RESULT_ACCEPTED
    c.wait_type("MISSION_CURRENT", lambda m: m.seq == 2)
    assert c.command(mavlink.MAV_CMD_DO_SET_MISSION_CURRENT, 3).result == \
        mavlink.MAV_RESULT_DENIED


def test_mission_start_at_an_item_that_does_not_exist_is_refused(client):
    c = client
    upload(c, [item(TAKEOFF, up=3.0), item(LAND)])
    ack = c.command(mavlink.MAV_CMD_MISSION_START, 7, 0)
    assert ack.result == mavlink.MAV_RESULT_DENIED
    assert c.mode() == LOITER
    ack = c.command(mavlink.MAV_CMD_MISSION_START, 0, 0)
    assert ack.result == mavlink.MAV_RESULT_ACCEPTED
    assert c.mode() == MISSION


class RunnerOnItems:
    """A MissionRunner (pure: no socket) over a mission of its own, applying the runner's events
    to it as the navigator (vehicle/nav/mission.py) applies them to the mission store."""

    def __init__(self, items=(), acceptance: float = NAV_ACC_RAD):
        from vehicle.missions import MissionRunner, YAW_TOWARDS_WAYPOINT
        self.runner = MissionRunner(LTP)
        self.items, self.seq, self.reached = list(items), 0, []
        self.acceptance, self.yaw_mode = acceptance, YAW_TOWARDS_WAYPOINT

    @property
    def finished(self) -> bool:
        return bool(self.items) and self.seq >= len(self.items)

    def start(self) -> bool:
        self.runner.start()
        return bool(self.items)

    def restart(self) -> None:
        self.runner.restart()
        self.seq = 0

    def set_current(self, seq: int) -> None:
        self.seq = seq

    def jumps_taken(self, seq: int) -> int:
        return self.runner.jumps_taken(seq)

    def update(self, position, t: float, landed: bool, home_down: float = 0.0):
        from vehicle.missions import Current, Reached
        step = self.runner.update(self.items, self.seq, position, t, landed, home_down,
                                  self.acceptance, self.yaw_mode)
        for event in step.events:
            if isinstance(event, Reached):
                self.reached.append(event.seq)
            elif isinstance(event, Current):
                self.seq = event.seq
        return step.action


def test_a_nan_hold_time_is_no_hold():
    """QGC and MAVSDK send NaN for unset params; a NaN hold must not stall the mission."""
    from vehicle.missions import Done, Item

    cmd, frame, _, x, y, z = item(WAYPOINT, 2.0, 0.0, 3.0)
    run = RunnerOnItems([Item(0, frame, cmd, 1, math.nan, math.nan, 0.0, math.nan, x, y, z)])
    assert run.start()
    assert run.update((2.0, 0.1, -3.0), 10.0, landed=False) == Done()
    assert run.reached == [0]


def _items(*rows):
    from vehicle.missions import Item
    return [Item(seq, frame, cmd, 1, *p, x, y, z)
            for seq, (cmd, frame, p, x, y, z) in enumerate(rows)]


def test_nav_delay_waits_its_seconds_where_it_began_and_camera_items_are_passed_over():
    """MAVSDK's loiter_time_s is a NAV_DELAY after the waypoint, its camera and gimbal actions
    DO items (PX4 takes all of them): the delay holds param1 simulated seconds where the
    vehicle is, the DO items are reached at once and flown as nothing."""
    from vehicle.missions import Done, Goto, Item
    mission = 2   # MAV_FRAME_MISSION, as MAVSDK sends items without a position
    run = RunnerOnItems(_items(
        item(WAYPOINT, 2.0, 0.0, 3.0),
        (mavlink.MAV_CMD_DO_GIMBAL_MANAGER_PITCHYAW, mission, (-30.0, 0.0, math.nan, math.nan),
         0, 0, 0.0),
        (mavlink.MAV_CMD_IMAGE_START_CAPTURE, mission, (0.0, 0.0, 1.0, 0.0), 0, 0, 0.0),
        (mavlink.MAV_CMD_NAV_DELAY, mission, (2.5, -1.0, -1.0, -1.0), 0, 0, 0.0),
        item(WAYPOINT, 4.0, 0.0, 3.0)))
    assert all(it.check() == mavlink.MAV_MISSION_ACCEPTED for it in run.items)
    assert run.start()
    at = (2.0, 0.05, -3.0)
    action = run.update(at, 10.0, landed=False)       # waypoint 0 reached: on to the delay
    assert run.reached == [0, 1, 2] and run.seq == 3
    assert action == Goto(at, math.nan, None)           # waits where it is, heading kept
    assert run.update((2.01, 0.05, -3.0), 12.4, landed=False) == Goto(at, math.nan, None)
    action = run.update((2.01, 0.05, -3.0), 12.5, landed=False)
    assert run.reached == [0, 1, 2, 3] and run.seq == 4
    assert isinstance(action, Goto) and action.position[0] == pytest.approx(4.0, abs=0.02)
    assert run.update((4.0, 0.0, -3.0), 20.0, landed=False) == Done()
    # a time-of-day delay (param1 -1) is not flown here: refused at upload
    bad = Item(0, mission, mavlink.MAV_CMD_NAV_DELAY, 1, -1.0, 12, 30, 0, 0, 0, 0.0)
    assert bad.check() == mavlink.MAV_MISSION_INVALID_PARAM1


def test_loiter_unlimited_holds_where_it_began_until_the_current_item_moves():
    from vehicle.missions import Goto
    run = RunnerOnItems(_items(
        (mavlink.MAV_CMD_NAV_LOITER_UNLIM, REL, (0.0, 0.0, 0.0, math.nan), 0, 0, 3.0),
        item(WAYPOINT, 4.0, 0.0, 3.0)))
    assert run.items[0].check() == mavlink.MAV_MISSION_ACCEPTED
    assert run.start()
    start = (1.0, 1.0, -3.0)
    for t, drift in ((0.0, 0.0), (100.0, 0.3), (1000.0, 0.6)):
        action = run.update((1.0 + drift, 1.0, -3.0), t, landed=False)
        assert isinstance(action, Goto) and action.position == pytest.approx(start)
    assert run.seq == 0 and run.reached == []
    run.set_current(1)
    assert run.update(start, 1001.0, landed=False).position[0] == pytest.approx(4.0, abs=0.02)


def test_a_relative_takeoff_item_climbs_above_home_once_when_home_is_above_the_origin():
    """The takeoff item's altitude is above home: with home 10 m above the local origin a 3 m
    takeoff is a Takeoff(3) (it counted home's height twice: 23 m above the origin)."""
    from vehicle.missions import Takeoff
    run = RunnerOnItems(_items(item(TAKEOFF, 0.0, 0.0, 3.0)))
    assert run.start()
    assert run.update((0.0, 0.0, -10.0), 0.0, landed=True, home_down=-10.0) == Takeoff(3.0)
    run = RunnerOnItems(_items(item(TAKEOFF, 0.0, 0.0, 3.0)))
    assert run.start()
    assert run.update((0.0, 0.0, 0.0), 0.0, landed=True) == Takeoff(3.0)   # home at the origin

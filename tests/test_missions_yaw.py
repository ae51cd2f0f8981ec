"""Heading in AUTO.MISSION as PX4 flies it. With MPC_YAW_MODE 0 (PX4's default) an item without
a yaw (param4 NaN) faces the point it flies to, and the heading is held once within the
acceptance radius (here at least 1 m), so the vehicle does not spin over the point; with 5
("yaw fixed") the heading never changes; a finite NAV_WAYPOINT param4 is held, in degrees as
MAVLink gives it. Real vehicles at --speedup 10; angles are ATTITUDE.yaw (MAVLink: 0 north,
+90 deg east)."""
import math

import pytest
from pymavlink import mavutil

from conftest import Client
from test_missions_flight import NAV_ACC_RAD, Recorder, RunnerOnItems, item, upload
from vehicle.frames import wrap_pi

mavlink = mavutil.mavlink
TAKEOFF, WAYPOINT, LAND = (mavlink.MAV_CMD_NAV_TAKEOFF, mavlink.MAV_CMD_NAV_WAYPOINT,
                           mavlink.MAV_CMD_NAV_LAND)
TOLERANCE = 5.0      # deg
HOLD_WITHIN = 1.0    # m: vehicle.missions.YAW_HOLD_WITHIN, the default radius being 0.5 m

# North 8 m, east 8 m, back home south-west: bearings 0, +90 and -135 deg.
LEGS = [(8.0, 0.0), (8.0, 8.0), (0.0, 0.0)]
BEARING = {1: 0.0, 2: 90.0, 3: -135.0}


def waypoint(north, east, up, yaw_deg=math.nan, hold=0.0):
    cmd, frame, _, x, y, z = item(WAYPOINT, north, east, up, p1=hold)
    return cmd, frame, (hold, 0.0, 0.0, yaw_deg), x, y, z


def off(yaw_rad: float, bearing_deg: float) -> float:
    """|yaw - bearing| in degrees, the short way round."""
    return abs(math.degrees(wrap_pi(yaw_rad - math.radians(bearing_deg))))


class YawRecorder(Recorder):
    """Recorder plus every ATTITUDE: (t, current seq, north, east, yaw) with the newest
    LOCAL_POSITION_NED (30 Hz: at most 7 cm old at 2 m/s)."""

    def __init__(self, c: Client):
        super().__init__(c)
        self.yaws: list[tuple[float, int, float, float, float]] = []

    def step(self):
        m = super().step()
        if m is not None and m.get_type() == "ATTITUDE" and m.get_srcSystem() == self.c.sysid \
                and self.positions and self.current:
            p = self.positions[-1][2]
            self.yaws.append((self.c.t, self.current[-1][1], p[0], p[1], m.yaw))
        return m

    def leg(self, seq: int, target, nearer: float, farther: float):
        """Yaws while item `seq` was current and the vehicle between `nearer` and `farther`
        metres (horizontally) from `target`."""
        return [y for _, s, n, e, y in self.yaws
                if s == seq and nearer <= math.hypot(n - target[0], e - target[1]) <= farther]


def fly(c: Client, items, last: int) -> tuple[YawRecorder, float]:
    """Upload, start, and record until item `last` is reached; (recorder, yaw before arming)."""
    upload(c, items)
    r = YawRecorder(c)
    yaw0 = c.wait_type("ATTITUDE").yaw
    assert c.arm().result == mavlink.MAV_RESULT_ACCEPTED
    assert c.set_mode(4, 4).result == mavlink.MAV_RESULT_ACCEPTED
    r.until(lambda: last in r.reached, 60.0, f"item {last} reached")
    return r, yaw0


def square_back_home():
    return [item(TAKEOFF, up=3.0)] + [waypoint(n, e, 3.0) for n, e in LEGS] + [item(LAND)]


def test_nan_yaw_faces_each_waypoint_and_holds_the_heading_on_arrival(client):
    r, yaw0 = fly(client, square_back_home(), last=3)
    for seq, target in zip((1, 2, 3), LEGS):
        # Away from the corner the turn is over (90 deg/s, MPC_YAWRAUTO_MAX); nearer than
        # HOLD_WITHIN the bearing is no longer followed but held.
        cruise = r.leg(seq, target, HOLD_WITHIN + 0.5, 4.5)
        arrival = r.leg(seq, target, 0.0, HOLD_WITHIN)
        assert len(cruise) >= 50 and len(arrival) >= 10, (seq, len(cruise), len(arrival))
        worst_cruise = max(off(y, BEARING[seq]) for y in cruise)
        worst_arrival = max(off(y, BEARING[seq]) for y in arrival)
        print(f"leg to item {seq} (bearing {BEARING[seq]:+.0f} deg): worst yaw error "
              f"{worst_cruise:.2f} deg cruising, {worst_arrival:.2f} deg within {HOLD_WITHIN} m")
        assert worst_cruise <= TOLERANCE and worst_arrival <= TOLERANCE, seq
    assert off(yaw0, 0.0) <= 1.0          # it started facing north: the east leg turned it


def test_yaw_mode_fixed_keeps_the_initial_heading_on_every_leg(start_vehicle):
    c = Client(start_vehicle("--param", "MPC_YAW_MODE=5"))
    c.heartbeat()
    r, yaw0 = fly(c, square_back_home(), last=3)
    flown = [y for _, s, _, _, y in r.yaws if s in (1, 2, 3)]
    assert len(flown) >= 500
    worst = max(off(y, math.degrees(yaw0)) for y in flown)
    print(f"MPC_YAW_MODE 5: worst heading change {worst:.2f} deg over {len(flown)} samples")
    assert worst <= TOLERANCE


def test_a_finite_param4_is_held_in_degrees_on_the_leg_and_at_the_waypoint(client):
    # -60 deg, not the bearing of the leg (+90); read as radians it would be +162 deg.
    items = [item(TAKEOFF, up=3.0), waypoint(0.0, 8.0, 3.0, yaw_deg=-60.0, hold=1.0),
             item(LAND, 0.0, 8.0)]
    r, _ = fly(client, items, last=1)
    cruise = r.leg(1, (0.0, 8.0), HOLD_WITHIN, 5.0)
    holding = r.leg(1, (0.0, 8.0), 0.0, NAV_ACC_RAD)
    assert len(cruise) >= 50 and len(holding) >= 50
    worst = max(off(y, -60.0) for y in cruise + holding)
    print(f"param4 -60 deg: worst yaw error {worst:.2f} deg")
    assert worst <= TOLERANCE


# --- the runner and the parameter, without a flight ---------------------------------------

@pytest.fixture
def runner():
    return RunnerOnItems()


def _store(run, *items):
    from vehicle.missions import Item

    run.items = [Item(k, frame, cmd, 1, *p, x, y, z)
                         for k, (cmd, frame, p, x, y, z) in enumerate(items)]
    run.restart()


def test_runner_heading_is_the_bearing_until_the_hold_distance(runner):
    from vehicle.missions import YAW_FIXED

    _store(runner, waypoint(8.0, 8.0, 3.0))

    def at(north, east):
        return runner.update((north, east, -3.0), 0.0, landed=False).yaw

    assert at(8.0, 0.0) == pytest.approx(math.pi / 2, abs=0.02)       # due east
    assert at(0.0, 8.0) == pytest.approx(0.0, abs=0.02)               # due north
    assert at(0.0, 0.0) == pytest.approx(math.pi / 4, abs=0.02)
    assert at(16.0, 16.0) == pytest.approx(-3 * math.pi / 4, abs=0.02)
    assert at(8.0, 8.0 - HOLD_WITHIN - 0.05) == pytest.approx(math.pi / 2, abs=0.02)
    assert math.isnan(at(8.0, 8.0 - HOLD_WITHIN + 0.05))             # held from 1 m in
    runner.yaw_mode = YAW_FIXED
    assert math.isnan(at(8.0, 0.0))


def test_runner_heading_obeys_param4_in_degrees_and_ignores_loiter_exit(runner):
    _store(runner, waypoint(8.0, 8.0, 3.0, yaw_deg=-60.0))
    for n, e in ((8.0, 0.0), (8.0, 7.4)):          # far, and where a NaN yaw is held
        assert runner.update((n, e, -3.0), 0.0, landed=False).yaw == pytest.approx(
            math.radians(-60.0))
    # QGC writes LOITER_TIME param4 = 1 (MAVLink: the loiter-exit "xtrack" flag), not a yaw
    cmd, frame, _, x, y, z = item(mavlink.MAV_CMD_NAV_LOITER_TIME, 8.0, 8.0, 3.0, p1=3.0)
    _store(runner, (cmd, frame, (3.0, 0.0, 0.0, 1.0), x, y, z))
    assert runner.update((8.0, 0.0, -3.0), 0.0, landed=False).yaw == pytest.approx(
        math.pi / 2, abs=0.02)


def test_runner_land_item_faces_its_point_then_its_param4(runner):
    _store(runner, item(LAND, 0.0, 8.0))
    land = runner.update((0.0, 0.0, -3.0), 0.0, landed=False)
    assert land.yaw == pytest.approx(math.pi / 2, abs=0.02)
    cmd, frame, _, x, y, z = item(LAND, 0.0, 8.0)
    _store(runner, (cmd, frame, (0.0, 0.0, 0.0, 30.0), x, y, z))
    assert runner.update((0.0, 0.0, -3.0), 0.0, landed=False).yaw == pytest.approx(
        math.radians(30.0))


@pytest.mark.parametrize("value, name", [(1, "towards home"), (2, "away from home"),
                                         (3, "along trajectory"), (4, "yaw first")])
def test_yaw_modes_px4_has_but_we_do_not_fly_are_refused_by_name(value, name):
    from vehicle.param_defs import build_table
    from vehicle.plant import Plant

    table = build_table(Plant(alpha=0.6, dt=1e-3))
    with pytest.raises(ValueError, match=f"MPC_YAW_MODE {value} .*{name}.* not simulated"):
        table.set("MPC_YAW_MODE", value)
    assert table["MPC_YAW_MODE"] == 0
    with pytest.raises(ValueError, match=r"outside \[0, 5\]"):
        table.set("MPC_YAW_MODE", 6)
    table.set("MPC_YAW_MODE", 5)
    assert table["MPC_YAW_MODE"] == 5

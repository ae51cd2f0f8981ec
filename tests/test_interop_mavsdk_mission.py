"""MAVSDK (PyPI `mavsdk`, the native core) flies a mission like it flies PX4 SITL: param plugin
read and set, mission upload, download, start, progress to the end, return and land, disarmed.
At --speedup 5 and 10: MAVSDK's own timeouts are wall time."""
import math
import threading
import time

import pytest
from conftest import poll

mavsdk = pytest.importorskip("mavsdk")
from mavsdk.plugins.mission import Mission, MissionItem, MissionPlan  # noqa: E402
from mavsdk.plugins.param import Param  # noqa: E402
from mavsdk.plugins.telemetry import Telemetry  # noqa: E402

from vehicle.frames import LocalTangentPlane  # noqa: E402

HOME = (47.397742, 8.545594, 488.0)
LTP = LocalTangentPlane(*HOME)
ALT = 3.0
CORNERS = [(0.0, 0.0), (4.0, 0.0), (4.0, 4.0)]     # north, east (m from home)


def _item(north, east, action):
    lat, lon, _ = LTP.to_global(north, east, 0.0)
    nan = float("nan")
    return MissionItem(latitude_deg=lat, longitude_deg=lon, relative_altitude_m=ALT,
                       speed_m_s=nan, is_fly_through=False, gimbal_pitch_deg=nan,
                       gimbal_yaw_deg=nan, camera_action=MissionItem.CameraAction.NONE,
                       loiter_time_s=nan, camera_photo_interval_s=nan,
                       acceptance_radius_m=0.3, yaw_deg=nan, camera_photo_distance_m=nan,
                       vehicle_action=action)


@pytest.mark.parametrize("drone", ["5", "10"], indirect=True)
def test_mavsdk_uploads_downloads_and_flies_a_mission_to_the_end(drone):
    v, system = drone
    tel, mission, param = Telemetry(system), Mission(system), Param(system)
    poll(tel.health_all_ok, 180, "health_all_ok")

    # Param plugin: read, set, read back (RTL low so that the return is quick).
    assert param.get_param_float("NAV_ACC_RAD") == pytest.approx(0.5)
    param.set_param_float("RTL_RETURN_ALT", 4.0)
    assert param.get_param_float("RTL_RETURN_ALT") == pytest.approx(4.0)

    actions = [MissionItem.VehicleAction.TAKEOFF, MissionItem.VehicleAction.NONE,
               MissionItem.VehicleAction.NONE]
    plan = MissionPlan([_item(n, e, a) for (n, e), a in zip(CORNERS, actions)])
    mission.set_return_to_launch_after_mission(True)
    mission.upload_mission(plan)

    back = mission.download_mission()
    assert mission.get_return_to_launch_after_mission()     # the RTL item came back
    assert len(back.mission_items) == len(CORNERS)
    for got, (n, e) in zip(back.mission_items, CORNERS):
        lat, lon, _ = LTP.to_global(n, e, 0.0)
        assert got.latitude_deg == pytest.approx(lat, abs=2e-7)
        assert got.longitude_deg == pytest.approx(lon, abs=2e-7)
        assert got.relative_altitude_m == pytest.approx(ALT)

    progress, lock = [], threading.Lock()

    def on_progress(p, _):
        with lock:
            progress.append((p.current, p.total))

    mission.subscribe_mission_progress(on_progress)
    from mavsdk.plugins.action import Action
    Action(system).arm()
    mission.start_mission()

    # Every corner within its 0.3 m acceptance radius while MAVSDK's progress moves on.
    closest = [math.inf] * len(CORNERS)

    def watch():
        p = tel.position_velocity_ned().position
        with lock:
            cur = progress[-1][0] if progress else 0
        for k, (n, e) in enumerate(CORNERS):
            if k <= cur:
                closest[k] = min(closest[k], math.dist((p.north_m, p.east_m, p.down_m),
                                                       (n, e, -ALT)))
        return mission.is_mission_finished()

    poll(watch, 120, "MAVSDK's is_mission_finished")
    poll(lambda: not tel.armed(), 60, "disarmed after the return")
    with lock:
        seen = list(progress)
    print("MAVSDK progress:", seen, "closest approach (m):",
          ", ".join(f"{c:.3f}" for c in closest))
    currents = [c for c, _ in seen]
    total = seen[-1][1]
    assert total == len(CORNERS)                # MAVSDK counts its items, not MAVLink's
    assert max(currents) == total               # MAVSDK counts a finished mission as total
    assert currents[:currents.index(total)] == sorted(currents[:currents.index(total)])
    assert max(closest) <= 0.3
    p = tel.position_velocity_ned().position
    assert math.hypot(p.north_m, p.east_m) < 0.5 and abs(p.down_m) < 0.1
    assert not tel.in_air()
    assert v.alive()


def test_mavsdk_pause_holds_and_start_resumes_the_mission(drone):
    from mavsdk.plugins.action import Action
    from mavsdk.plugins.telemetry import FlightMode

    v, system = drone
    tel, mission = Telemetry(system), Mission(system)
    poll(tel.health_all_ok, 180, "health_all_ok")
    plan = MissionPlan([_item(0.0, 0.0, MissionItem.VehicleAction.TAKEOFF),
                        _item(10.0, 0.0, MissionItem.VehicleAction.LAND)])
    mission.set_return_to_launch_after_mission(False)
    mission.upload_mission(plan)
    Action(system).arm()
    mission.start_mission()
    poll(lambda: tel.position_velocity_ned().position.north_m > 3.0, 60, "half the leg")
    mission.pause_mission()                       # PX4: HOLD (AUTO.LOITER)
    poll(lambda: tel.flight_mode() == FlightMode.HOLD, 10, "HOLD")
    time.sleep(0.6)                               # 3 s simulated at 5x: stopped
    p0 = tel.position_velocity_ned().position
    time.sleep(0.6)
    p1 = tel.position_velocity_ned().position
    print(f"paused at north {p0.north_m:.2f} m, drift {abs(p1.north_m - p0.north_m):.3f} m")
    assert abs(p1.north_m - p0.north_m) < 0.1 and p1.north_m < 9.0
    mission.start_mission()                       # resume at the current item
    poll(lambda: tel.flight_mode() == FlightMode.MISSION, 10, "MISSION again")
    poll(mission.is_mission_finished, 60, "the mission's end")
    poll(lambda: not tel.armed(), 60, "disarmed after landing")
    p = tel.position_velocity_ned().position
    assert math.hypot(p.north_m - 10.0, p.east_m) < 0.5 and abs(p.down_m) < 0.1


@pytest.mark.parametrize("drone", ["5"], indirect=True)
def test_mavsdk_loiter_time_camera_and_gimbal_items_upload_download_and_fly(drone):
    """MAVSDK writes loiter_time_s as a NAV_DELAY and a camera action and gimbal angles as DO
    items, all of which PX4 takes; the vehicle waits the delay out and passes the rest over."""
    from mavsdk.plugins.action import Action

    v, system = drone
    tel, mission = Telemetry(system), Mission(system)
    poll(tel.health_all_ok, 180, "health_all_ok")
    wait_s = 3.0                                            # simulated: 0.6 s of wall at 5x
    hold = _item(4.0, 0.0, MissionItem.VehicleAction.NONE)
    hold.loiter_time_s, hold.gimbal_pitch_deg, hold.gimbal_yaw_deg = wait_s, -30.0, 0.0
    hold.camera_action = MissionItem.CameraAction.TAKE_PHOTO
    plan = MissionPlan([_item(0.0, 0.0, MissionItem.VehicleAction.TAKEOFF), hold,
                        _item(4.0, 4.0, MissionItem.VehicleAction.LAND)])
    mission.set_return_to_launch_after_mission(False)
    mission.upload_mission(plan)
    back = mission.download_mission().mission_items[1]
    assert back.loiter_time_s == pytest.approx(wait_s)
    assert back.camera_action == MissionItem.CameraAction.TAKE_PHOTO
    assert back.gimbal_pitch_deg == pytest.approx(-30.0)

    Action(system).arm()
    mission.start_mission()
    near = []                                               # wall times at the held point

    def watch():
        p = tel.position_velocity_ned().position
        if math.hypot(p.north_m - 4.0, p.east_m) < 0.3 and abs(p.down_m + ALT) < 0.3:
            near.append(time.monotonic())
        return mission.is_mission_finished()

    poll(watch, 120, "MAVSDK's is_mission_finished")
    poll(lambda: not tel.armed(), 60, "disarmed after landing")
    stayed = near[-1] - near[0]
    print(f"at the held point for {stayed:.2f} s of wall ({wait_s / 5:.2f} s asked at 5x)")
    assert stayed >= 0.75 * wait_s / 5
    p = tel.position_velocity_ned().position
    assert math.hypot(p.north_m - 4.0, p.east_m - 4.0) < 0.5 and abs(p.down_m) < 0.1
    assert v.alive()

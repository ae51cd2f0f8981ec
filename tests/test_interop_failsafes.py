"""Fences and failure injection from real clients: MAVSDK's geofence plugin and MAVProxy's
`fence` module upload fences the vehicle stores and gives back on download; MAVSDK's failure
plugin turns the GPS off and on (SYS_FAILURE_EN 1)."""
import pytest
from conftest import poll
from test_interop_mavproxy import mavproxy  # noqa: F401 (a fixture)

from vehicle.frames import LocalTangentPlane

pytestmark = pytest.mark.serial   # dev.py test runs it alone (see pyproject.toml)

HOME = (47.397742, 8.545594, 488.0)
LTP = LocalTangentPlane(*HOME)


def _ll(north, east):
    lat, lon, _ = LTP.to_global(north, east, 0.0)
    return lat, lon


@pytest.mark.slow
def test_mavsdk_geofence_plugin_uploads_polygons_and_circles_the_vehicle_keeps(drone):
    pytest.importorskip("mavsdk")
    from mavsdk.plugins.geofence import (Circle, FenceType, Geofence, GeofenceData, Point,
                                         Polygon)
    from mavsdk.plugins.telemetry import Telemetry

    v, system = drone
    tel, fence = Telemetry(system), Geofence(system)
    poll(tel.health_all_ok, 180, "health_all_ok")
    square = Polygon([Point(*_ll(n, e)) for n, e in ((-6, -6), (6, -6), (6, 6), (-6, 6))],
                     FenceType.INCLUSION)
    keep_out = Circle(Point(*_ll(3, 3)), 1.5, FenceType.EXCLUSION)
    fence.upload_geofence(GeofenceData(polygons=[square], circles=[keep_out]))
    back = fence.download_geofence()
    assert len(back.polygons) == 1 and len(back.circles) == 1
    assert back.polygons[0].fence_type == FenceType.INCLUSION
    assert len(back.polygons[0].points) == 4
    got = back.polygons[0].points[1]
    assert (got.latitude_deg, got.longitude_deg) == pytest.approx(_ll(6, -6), abs=2e-7)
    assert back.circles[0].radius == pytest.approx(1.5)
    assert back.circles[0].fence_type == FenceType.EXCLUSION
    fence.clear_geofence()
    assert fence.download_geofence().polygons == []


@pytest.mark.slow
def test_mavproxy_fence_load_uploads_a_polygon_the_vehicle_stores_and_lists(mavproxy, tmp_path):
    v, mp = mavproxy
    mp.expect(rf"Detected vehicle {v.sysid}:1", wall=60)
    mp.expect(r"Received \d+ parameters", wall=60)   # settled: MAVProxy's own start-up done
    # MAVProxy reads a fence as mission items (QGC WPL 110): an inclusion polygon of 4
    # vertices (MAV_CMD_NAV_FENCE_POLYGON_VERTEX_INCLUSION, param1 the count), frame 0.
    rows = ["QGC WPL 110"] + [
        f"{k}\t0\t0\t5001\t4\t0\t0\t0\t{lat:.7f}\t{lon:.7f}\t0\t1"
        for k, (lat, lon) in enumerate(_ll(n, e) for n, e in ((-5, -5), (5, -5), (5, 5),
                                                                (-5, 5)))]
    path = tmp_path / "fence.txt"
    path.write_text("\n".join(rows) + "\n")
    mp.send(f"fence load {path}")
    mp.expect(r"Got MISSION_ACK: TYPE_FENCE: ACCEPTED", wall=30)
    mp.send("fence list")
    listed = [mp.expect(r"^5001 0 47\.39\d+ 8\.54\d+ 0\.0+ p1=4", wall=30) for _ in range(4)]
    assert len(listed) == 4


@pytest.mark.slow
def test_mavsdk_failure_plugin_turns_the_gps_off_and_on_with_sys_failure_en(drone):
    from mavsdk.plugins.failure import Failure, FailureError, FailureType, FailureUnit
    from mavsdk.plugins.param import Param
    from mavsdk.plugins.telemetry import Telemetry

    v, system = drone
    tel, param = Telemetry(system), Param(system)
    poll(tel.health_all_ok, 180, "health_all_ok")
    param.set_param_int("SYS_FAILURE_EN", 1)
    failure = Failure(system)

    def injected():
        try:
            failure.inject(FailureUnit.SENSOR_GPS, FailureType.OFF, 0)
        except FailureError as exc:            # until MAVSDK has the new SYS_FAILURE_EN
            assert "DISABLED" in str(exc), exc
            return False
        return True

    poll(injected, 20, "an accepted injection")
    poll(lambda: tel.gps_info().fix_type.name == "NO_FIX", 20, "GPS_RAW_INT fix_type 0")
    poll(lambda: not tel.health().is_global_position_ok, 20, "global position lost")
    failure.inject(FailureUnit.SENSOR_GPS, FailureType.OK, 0)
    poll(lambda: tel.gps_info().fix_type.name == "FIX_3D", 20, "fix back")

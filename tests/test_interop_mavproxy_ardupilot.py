"""Real MAVProxy against `--personality ardupilot`: what an ArduCopter SITL user types works
as typed (`mode GUIDED`, `arm throttle`, `takeoff 5`, `wp load` of a file whose item 0 is home,
`mode AUTO`, `mode RTL`, `param set RTL_ALT 1500`). MAVProxy runs headless as in
test_interop_mavproxy.py, on the vehicle's API link, and as ArduPilot SITL users start it,
`--master tcp:127.0.0.1:5760+10i` (SERIAL0); the plugin's own GroundLink (GCS link) reads
where the vehicle is."""
import math
import re
import time

import pytest

from test_interop_mavproxy import MAVPROXY, MavProxy
from vehicle.ports import instance_ports

pytestmark = [pytest.mark.serial,
              pytest.mark.skipif(MAVPROXY is None, reason="MAVProxy not installed"),
              pytest.mark.slow]

# ArduPilot's convention: item 0 is home (here put 200 m away: it must never be flown), then a
# waypoint 20 m north at 5 m above home and one back over home.
WAYPOINTS = """QGC WPL 110
0\t1\t0\t16\t0\t0\t0\t0\t47.399542\t8.545594\t488.0\t1
1\t0\t3\t16\t0\t0\t0\t0\t47.3979219\t8.545594\t5.0\t1
2\t0\t3\t16\t0\t0\t0\t0\t47.397742\t8.545594\t5.0\t1
"""


@pytest.fixture
def ardu(sitl, tmp_path):
    v = sitl(personality="ardupilot")
    mp = MavProxy(v.mavproxy_master, tmp_path)
    yield v, mp
    mp.stop()
    print("\n".join(mp.lines[-40:]))


def _local(mp) -> tuple[float, float, float, float]:
    """(north, east, down, vz) of the newest LOCAL_POSITION_NED MAVProxy holds (`status`)."""
    mp.send("status LOCAL_POSITION_NED")
    line = mp.expect(r"LOCAL_POSITION_NED \{").string
    f = {k: float(v) for k, v in re.findall(r"(\w+) : (-?[\d.e+-]+)", line)}
    return f["x"], f["y"], f["z"], f["vz"]


def _until(mp, cond, what: str, wall: float = 90.0):
    deadline = time.monotonic() + wall
    seen = []
    while time.monotonic() < deadline:
        seen.append(_local(mp))
        if cond(seen[-1]):
            return seen
        time.sleep(0.2)
    raise AssertionError(f"{what}: not reached; last LOCAL_POSITION_NED {seen[-1:]}")


def _guided_takeoff_5(mp) -> None:
    """`mode GUIDED`, `arm throttle`, `takeoff 5` as typed, until the vehicle holds 5 m."""
    mp.send("mode GUIDED")
    mp.expect(r"GUIDED>|Mode GUIDED")
    mp.send("arm throttle")
    mp.expect(r"^(\w+> )?ARMED")
    mp.send("takeoff 5")
    _until(mp, lambda p: abs(-p[2] - 5.0) < 0.1 and abs(p[3]) < 0.1, "5 m after `takeoff 5`")


def test_mavproxy_flies_an_ardupilot_session_as_typed(ardu, tmp_path):
    v, mp = ardu
    mp.expect(rf"Detected vehicle {v.sysid}:1", wall=60)
    mp.expect(r"Received \d+ parameters", wall=60)
    # the vehicle NAKs MAVProxy's FTP `@PARAM/param.pck` at once (vehicle/ftp.py): the list
    # came by PARAM_REQUEST_LIST before MAVProxy's FTP retries ran out
    assert not any("FTP: request timed out" in line for line in mp.lines)

    mp.send("param set RTL_ALT 1500")
    for _ in range(20):           # `param show` reads MAVProxy's cache: until the PARAM_VALUE
        mp.send("param show RTL_ALT")
        if float(mp.expect(r"RTL_ALT\s+([\d.]+)").group(1)) == 1500:
            break
        time.sleep(0.3)
    else:
        raise AssertionError("RTL_ALT set by MAVProxy never read back as 1500")
    mp.send("param show RTL_RETURN_ALT")
    assert float(mp.expect(r"RTL_RETURN_ALT\s+([\d.]+)").group(1)) == pytest.approx(15.0)

    _guided_takeoff_5(mp)

    wp = tmp_path / "ardupilot.txt"
    wp.write_text(WAYPOINTS)
    mp.send(f"wp load {wp}")
    mp.expect(r"Got MISSION_ACK: TYPE_MISSION: ACCEPTED")
    mp.send("mode AUTO")
    mp.expect(r"AUTO>|Mode AUTO")
    mp.send("wp list")                    # the download's item 0 is the vehicle's home
    assert mp.expect(r"^16 0 47\.(\d+)").group(1).startswith("3977")   # not 3995
    # items 1 and 2 flown (20 m north and back), never item 0's 200 m
    north = [p[0] for p in _until(mp, lambda p: any("Mission finished" in ln for ln in mp.lines),
                                  "the mission's end", wall=120)]
    mp.send("mode RTL")
    mp.expect(r"RTL>|Mode RTL")
    mp.expect(r"^(\w+> )?DISARMED", wall=120)
    x, y, z, _ = _local(mp)
    assert math.hypot(x, y) < 0.3 and abs(z) < 0.05       # landed at home
    # item 0 (home, 200 m) was not flown; item 1 is reached within WPNAV_RADIUS (ArduCopter's
    # 200 cm), the turn back starting there
    assert 17.5 < max(north) < 21.0
    assert v.alive()


def test_mavproxy_over_tcp_serial0_flies_guided_as_with_ardupilot_sitl(sitl, tmp_path):
    v = sitl(personality="ardupilot")
    port = instance_ports(v.instance).serial[0]          # 5760 + 10i, as `sim_vehicle.py -I i`
    mp = MavProxy(f"tcp:127.0.0.1:{port}", tmp_path)
    try:
        mp.expect(rf"Detected vehicle {v.sysid}:1", wall=60)
        _guided_takeoff_5(mp)
        # the UDP GCS link sees the same vehicle (its queue holds older positions first)
        v.link.wait(lambda: (p := v.link.position_ned()) is not None
                    and abs(-p[2] - 5.0) < 0.2 and math.hypot(p[0], p[1]) < 0.2,
                    timeout=30, what="5 m on the UDP GCS link")
    finally:
        mp.stop()
        print("\n".join(mp.lines[-40:]))


# MAVProxy's fence points file: the breach return point first, then the polygon closed on itself
FENCE_POINTS = """47.397742 8.545594
47.398742 8.544594
47.398742 8.546594
47.396742 8.546594
47.396742 8.544594
47.398742 8.544594
"""


def test_mavproxy_wp_changealt_and_fence_load_with_its_return_point(ardu, tmp_path):
    """`wp changealt` is a MISSION_WRITE_PARTIAL_LIST, which ArduPilot answers (it used to be
    ignored: "Changed alt" and nothing changed); `fence load` sends the return point as a
    FENCE_RETURN_POINT (5000), which used to refuse the whole fence (qa46)."""
    v, mp = ardu
    mp.expect(rf"Detected vehicle {v.sysid}:1", wall=60)
    mp.expect(r"Received \d+ parameters", wall=60)
    wp = tmp_path / "ardupilot.txt"
    wp.write_text(WAYPOINTS)
    mp.send(f"wp load {wp}")
    mp.expect(r"Got MISSION_ACK: TYPE_MISSION: ACCEPTED")
    # MAVProxy asks for 1..2 (its end is one past), items it has: the transfer completes
    mp.send("wp changealt 1 8")
    mp.expect(r"Changed alt for WPs 1:1 to 8")
    mp.expect(r"Got MISSION_ACK: TYPE_MISSION: ACCEPTED")
    mp.send("wp list")
    mp.expect(r"^16 3 47\.39792190* 8\.5455940+ 8\.0+ ")          # item 1 now at 8 m
    mp.expect(r"^16 3 47\.3977420+ 8\.5455940+ 5\.0+ ")          # item 2 kept
    fence = tmp_path / "fence.txt"
    fence.write_text(FENCE_POINTS)
    mp.send(f"fence load {fence}")
    mp.expect(r"Got MISSION_ACK: TYPE_FENCE: ACCEPTED")
    mp.send("fence list")
    mp.expect(r"Requesting 5 fence items")
    assert v.alive()

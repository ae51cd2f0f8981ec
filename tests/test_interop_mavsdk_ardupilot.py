"""MAVSDK (the native `mavsdk` package) on `--personality ardupilot`: its ArduPilot paths
(autopilot ArduPilot from HEARTBEAT, ArduCopter flight modes, C-cast parameters): discover,
telemetry, arm and take off (MAVSDK's ArduPilot takeoff: GUIDED, then NAV_TAKEOFF)."""
import pytest
from conftest import poll

mavsdk = pytest.importorskip("mavsdk")
from mavsdk.plugins.action import Action  # noqa: E402
from mavsdk.plugins.telemetry import FlightMode, Telemetry  # noqa: E402

pytestmark = pytest.mark.slow
ALT = 4.0


def test_mavsdk_connects_to_ardupilot_reads_telemetry_arms_and_takes_off(sitl):
    from mavsdk import ComponentType, Configuration, Mavsdk

    v = sitl(personality="ardupilot", speedup=5)
    m = Mavsdk(Configuration.create_with_component_type(ComponentType.GROUND_STATION))
    try:
        m.add_any_connection(v.mavsdk_url)
        system = m.first_autopilot(20.0)
        assert system is not None
        tel, action = Telemetry(system), Action(system)
        poll(tel.health_all_ok, 60, "health_all_ok")
        assert tel.flight_mode() == FlightMode.HOLD          # ArduCopter LOITER
        action.set_takeoff_altitude(ALT)
        action.arm()
        poll(tel.armed, 10, "armed")
        action.takeoff()
        poll(lambda: abs(-tel.position_velocity_ned().position.down_m - ALT) < 0.1, 60,
             f"{ALT} m")
        assert tel.in_air()
    finally:
        m.destroy()

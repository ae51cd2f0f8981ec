"""PARAM_SET of a fractional value for an integer parameter over real UDP (qa46): ArduPilot cuts
it as AP_Param::set_float does, PX4 refuses the type."""
import pytest
from pymavlink import mavutil

from served import Served, ground
from vehicle.params import INT32, REAL32, Param, ParamService, ParamTable

mavlink = mavutil.mavlink


@pytest.mark.parametrize("sent, expected", [(2000.7, 2000), (2000.995, 2001), (-3.995, -4),
                                            (1999.0, 1999)])
def test_ardupilot_cuts_a_fractional_integer_value_as_set_float_does(sent, expected):
    def make(conn):
        t = ParamTable()
        t.add(Param("RTL_ALT", 1500, -10_000, 10_000, "test", type=INT32))
        return ParamService(conn, t, c_cast=True)
    ep = Served(make)
    gl = ground(ep)
    try:
        gl.conn.mav.param_set_send(*gl.target, b"RTL_ALT", sent, mavlink.MAV_PARAM_TYPE_REAL32)
        p = gl.wait_message("PARAM_VALUE", 2.0)
        assert (p.param_id, p.param_value) == ("RTL_ALT", expected)
        assert ep.service.table["RTL_ALT"] == expected
    finally:
        gl.close()
        ep.close()


def test_px4_still_refuses_a_float_for_an_integer_parameter():
    def make(conn):
        t = ParamTable()
        t.add(Param("NAV_DLL_ACT", 0, 0, 10, "test", type=INT32))
        t.add(Param("MIS_TAKEOFF_ALT", 2.5, 0, 100, "test", type=REAL32))
        return ParamService(conn, t, c_cast=False)
    ep = Served(make)
    gl = ground(ep)
    try:
        gl.conn.mav.param_set_send(*gl.target, b"NAV_DLL_ACT", 2.7, mavlink.MAV_PARAM_TYPE_REAL32)
        assert gl.wait_message("STATUSTEXT", 2.0).text == "Param refused: NAV_DLL_ACT is INT32"
        assert ep.service.table["NAV_DLL_ACT"] == 0
    finally:
        gl.close()
        ep.close()

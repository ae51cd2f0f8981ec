"""The failsafe as a table of cases (as PX4's failsafe_test.cpp): inputs, parameters, the action.

Pure: no vehicle, no socket, no clock. Every failsafe the vehicle has is a row here; each also
has a flight over UDP (test_commander.py, test_vehicle_mavlink.py).
"""
import math

import pytest

from vehicle.failsafe import Failsafe, Inputs, Params, evaluate
from vehicle.nav import NavState

OFFB, LOITER, LAND, RTL = (NavState.OFFBOARD, NavState.AUTO_LOITER, NavState.AUTO_LAND,
                           NavState.AUTO_RTL)
P = Params(COM_OF_LOSS_T=1.0, COM_OBL_HOLD_T=5.0, COM_OBL_RC_ACT=4, COM_DL_LOSS_T=10.0,
           NAV_DLL_ACT=0, COM_LOW_BAT_ACT=0, GF_ACTION=2, NAV_RCL_ACT=2)
OK, LOW, CRIT, EMERG = 1, 2, 3, 4     # MAV_BATTERY_CHARGE_STATE
FLYING = dict(armed=True, landed=False)


def _with(**kw):
    return Params(**{**P.__dict__, **kw})


# (name, inputs, params, (failsafe after, mode switched to, first text) or None)
CASES = [
    ("sticks lost flying POSCTL: NAV_RCL_ACT 2 returns",
     Inputs(5.0, NavState.POSCTL, manual_lost=True, **FLYING), P,
     (Failsafe.MANUAL, RTL, "Manual control lost")),
    ("sticks lost, NAV_RCL_ACT 0: POSCTL holds (nothing here)",
     Inputs(5.0, NavState.POSCTL, manual_lost=True, **FLYING), _with(NAV_RCL_ACT=0), None),
    ("sticks lost but landed: nothing", Inputs(5.0, NavState.POSCTL, True, True,
                                               manual_lost=True), P, None),
    ("sticks lost in a mission: nothing (only POSCTL needs them)",
     Inputs(5.0, NavState.AUTO_MISSION, manual_lost=True, **FLYING), P, None),
    ("offboard streaming: nothing", Inputs(20.0, OFFB, offboard_last=19.5, **FLYING), P, None),
    ("offboard silent exactly COM_OF_LOSS_T: still fine",
     Inputs(20.0, OFFB, offboard_last=19.0, **FLYING), P, None),
    ("offboard silent past COM_OF_LOSS_T: hold",
     Inputs(20.01, OFFB, offboard_last=19.0, **FLYING), P,
     (Failsafe.OFFBOARD_HOLD, LOITER, "Failsafe: no offboard setpoint for 1 s, holding")),
    ("offboard never streamed: hold", Inputs(1.0, OFFB, **FLYING), P,
     (Failsafe.OFFBOARD_HOLD, LOITER, "Failsafe: no offboard setpoint for 1 s, holding")),
    ("COM_OF_LOSS_T follows the parameter",
     Inputs(20.01, OFFB, offboard_last=19.0, **FLYING), _with(COM_OF_LOSS_T=2.0), None),
    ("offboard silent but disarmed: nothing", Inputs(20.0, OFFB, False, True), P, None),
    ("holding, setpoints back: offboard again",
     Inputs(22.0, LOITER, active=Failsafe.OFFBOARD_HOLD, active_since=20.0, offboard_last=21.5,
            **FLYING), P, (Failsafe.NONE, OFFB, "Offboard setpoints back: offboard")),
    ("holding less than COM_OBL_HOLD_T: keep holding",
     Inputs(24.99, LOITER, active=Failsafe.OFFBOARD_HOLD, active_since=20.0, offboard_last=19.0,
            **FLYING), P, None),
    ("holding COM_OBL_HOLD_T: land",
     Inputs(25.0, LOITER, active=Failsafe.OFFBOARD_HOLD, active_since=20.0, offboard_last=19.0,
            **FLYING), P, (Failsafe.OFFBOARD_LAND, LAND, "Failsafe: offboard still lost, landing")),
    ("COM_OBL_RC_ACT 3: holding COM_OBL_HOLD_T, then return",
     Inputs(25.0, LOITER, active=Failsafe.OFFBOARD_HOLD, active_since=20.0, offboard_last=19.0,
            **FLYING), _with(COM_OBL_RC_ACT=3),
     (Failsafe.OFFBOARD_RETURN, RTL, "Failsafe: offboard still lost, returning")),
    ("COM_OBL_RC_ACT 3: lost, holding first",
     Inputs(20.01, OFFB, offboard_last=19.0, **FLYING), _with(COM_OBL_RC_ACT=3),
     (Failsafe.OFFBOARD_HOLD, LOITER, "Failsafe: no offboard setpoint for 1 s, holding")),
    *[(f"COM_OBL_RC_ACT {act}: holding on past COM_OBL_HOLD_T",
       Inputs(60.0, LOITER, active=Failsafe.OFFBOARD_HOLD, active_since=20.0, offboard_last=19.0,
              **FLYING), _with(COM_OBL_RC_ACT=act), None) for act in (0, 1, 2, 5)],
    ("COM_OBL_RC_ACT 5: holding, setpoints back: offboard again",
     Inputs(60.0, LOITER, active=Failsafe.OFFBOARD_HOLD, active_since=20.0, offboard_last=59.5,
            **FLYING), _with(COM_OBL_RC_ACT=5),
     (Failsafe.NONE, OFFB, "Offboard setpoints back: offboard")),
    ("COM_OBL_RC_ACT 6: terminate at once",
     Inputs(20.01, OFFB, offboard_last=19.0, **FLYING), _with(COM_OBL_RC_ACT=6),
     (Failsafe.OFFBOARD_OFF, None, "Failsafe: no offboard setpoint for 1 s, terminating")),
    ("COM_OBL_RC_ACT 7: disarm at once",
     Inputs(20.01, OFFB, offboard_last=19.0, **FLYING), _with(COM_OBL_RC_ACT=7),
     (Failsafe.OFFBOARD_OFF, None, "Failsafe: no offboard setpoint for 1 s, disarming")),
    ("landing after offboard loss: nothing more",
     Inputs(40.0, LAND, active=Failsafe.OFFBOARD_LAND, active_since=25.0, **FLYING), P, None),
    ("no ground station ever: no data-link failsafe", Inputs(100.0, LOITER, **FLYING), P, None),
    ("GCS silent COM_DL_LOSS_T but beat within the wall grace: not lost",
     Inputs(30.0, LOITER, gcs_seen=10.0, gcs_silent_wall=1.0, **FLYING), P, None),
    ("GCS silent in sim but not past COM_DL_LOSS_T: not lost",
     Inputs(20.0, LOITER, gcs_seen=10.0, gcs_silent_wall=9.0, **FLYING), P, None),
    ("GCS lost, NAV_DLL_ACT 0: report only",
     Inputs(20.01, LOITER, gcs_seen=10.0, gcs_silent_wall=2.0, **FLYING), P,
     (Failsafe.NONE, None, "Data link lost")),
    ("GCS lost, NAV_DLL_ACT 1: hold",
     Inputs(20.01, OFFB, offboard_last=20.0, gcs_seen=10.0, gcs_silent_wall=2.0, **FLYING),
     _with(NAV_DLL_ACT=1), (Failsafe.DATALINK, LOITER, "Data link lost")),
    ("GCS lost, NAV_DLL_ACT 2: return",
     Inputs(20.01, LOITER, gcs_seen=10.0, gcs_silent_wall=2.0, **FLYING), _with(NAV_DLL_ACT=2),
     (Failsafe.DATALINK, RTL, "Data link lost")),
    ("GCS lost, NAV_DLL_ACT 3: land",
     Inputs(20.01, LOITER, gcs_seen=10.0, gcs_silent_wall=2.0, **FLYING), _with(NAV_DLL_ACT=3),
     (Failsafe.DATALINK, LAND, "Data link lost")),
    ("GCS lost on the ground: report, no action",
     Inputs(20.01, LOITER, True, True, gcs_seen=10.0, gcs_silent_wall=2.0), _with(NAV_DLL_ACT=2),
     (Failsafe.NONE, None, "Data link lost")),
    ("GCS lost and already reported: nothing",
     Inputs(30.0, RTL, active=Failsafe.DATALINK, gcs_seen=10.0, gcs_silent_wall=5.0,
            link_lost=True, **FLYING), _with(NAV_DLL_ACT=2), None),
    ("GCS back: regained, the failsafe in force stays",
     Inputs(31.0, RTL, active=Failsafe.DATALINK, gcs_seen=31.0, gcs_silent_wall=0.0,
            link_lost=True, **FLYING), _with(NAV_DLL_ACT=2),
     (Failsafe.DATALINK, None, "Data link regained")),
    ("battery OK: nothing", Inputs(5.0, LOITER, battery=OK, **FLYING), P, None),
    ("battery low: warn whatever COM_LOW_BAT_ACT",
     Inputs(5.0, LOITER, battery=LOW, **FLYING), _with(COM_LOW_BAT_ACT=3),
     (Failsafe.NONE, None, "Low battery level! Return advised")),
    ("battery low already announced: nothing",
     Inputs(5.0, LOITER, battery=LOW, battery_warned=LOW, **FLYING), P, None),
    ("battery low while disarmed: nothing", Inputs(5.0, LOITER, False, True, battery=LOW), P,
     None),
    ("battery critical, COM_LOW_BAT_ACT 0: advise",
     Inputs(5.0, LOITER, battery=CRIT, battery_warned=LOW, **FLYING), P,
     (Failsafe.NONE, None, "Critical battery level!, landing advised")),
    ("battery critical, COM_LOW_BAT_ACT 1: return",
     Inputs(5.0, LOITER, battery=CRIT, battery_warned=LOW, **FLYING), _with(COM_LOW_BAT_ACT=1),
     (Failsafe.BATTERY, RTL, "Critical battery level!, executing RTL")),
    ("battery critical, COM_LOW_BAT_ACT 2: land",
     Inputs(5.0, LOITER, battery=CRIT, battery_warned=LOW, **FLYING), _with(COM_LOW_BAT_ACT=2),
     (Failsafe.BATTERY, LAND, "Critical battery level!, landing")),
    ("battery critical, COM_LOW_BAT_ACT 3: return",
     Inputs(5.0, OFFB, offboard_last=5.0, battery=CRIT, battery_warned=LOW, **FLYING),
     _with(COM_LOW_BAT_ACT=3), (Failsafe.BATTERY, RTL, "Critical battery level!, executing RTL")),
    ("battery critical, already returning: no second return",
     Inputs(5.0, RTL, battery=CRIT, battery_warned=LOW, **FLYING), _with(COM_LOW_BAT_ACT=3),
     (Failsafe.NONE, None, None)),
    ("battery emergency, COM_LOW_BAT_ACT 3: land even while returning",
     Inputs(5.0, RTL, battery=EMERG, battery_warned=CRIT, **FLYING), _with(COM_LOW_BAT_ACT=3),
     (Failsafe.BATTERY, LAND, "Dangerous battery level!, landing")),
    ("battery emergency, COM_LOW_BAT_ACT 1: keep returning",
     Inputs(5.0, RTL, battery=EMERG, battery_warned=CRIT, **FLYING), _with(COM_LOW_BAT_ACT=1),
     (Failsafe.NONE, None, None)),
    ("battery emergency, COM_LOW_BAT_ACT 0: please land",
     Inputs(5.0, LOITER, battery=EMERG, battery_warned=CRIT, **FLYING), P,
     (Failsafe.NONE, None, "Dangerous battery level!, please land!")),
    ("GPS lost in flight: land", Inputs(5.0, LOITER, gps_ok=False, **FLYING), P,
     (Failsafe.POSITION, LAND, "Failsafe: position lost (no GPS), landing")),
    ("GPS lost, already landing for it: nothing",
     Inputs(6.0, LAND, active=Failsafe.POSITION, gps_ok=False, **FLYING), P, None),
    ("GPS lost on the ground: nothing", Inputs(5.0, LOITER, True, True, gps_ok=False), P, None),
    ("battery critical while landing without GPS: no return, keep landing",
     Inputs(5.0, LAND, active=Failsafe.POSITION, gps_ok=False, battery=CRIT, battery_warned=LOW,
            **FLYING), _with(COM_LOW_BAT_ACT=3), (Failsafe.POSITION, None, None)),
    ("inside the fence: nothing", Inputs(5.0, LOITER, **FLYING), P, None),
    ("fence breached, GF_ACTION 0: nothing said or done",
     Inputs(5.0, LOITER, fence="outside the inclusion fence", **FLYING), _with(GF_ACTION=0),
     (Failsafe.NONE, None, None)),
    ("fence breached, GF_ACTION 1: warn",
     Inputs(5.0, LOITER, fence="outside the inclusion fence", **FLYING), _with(GF_ACTION=1),
     (Failsafe.NONE, None, "Geofence breached: outside the inclusion fence")),
    ("fence breached, GF_ACTION 2 (PX4's default): hold",
     Inputs(5.0, OFFB, offboard_last=5.0, fence="6 m from home (max 5)", **FLYING), P,
     (Failsafe.GEOFENCE, LOITER, "Geofence breached: 6 m from home (max 5)")),
    ("fence breached, GF_ACTION 3: return",
     Inputs(5.0, LOITER, fence="inside an exclusion fence", **FLYING), _with(GF_ACTION=3),
     (Failsafe.GEOFENCE, RTL, "Geofence breached: inside an exclusion fence")),
    ("fence breached, GF_ACTION 4: terminate",
     Inputs(5.0, LOITER, fence="6 m above home (max 5)", **FLYING), _with(GF_ACTION=4),
     (Failsafe.GEOFENCE, None, "Geofence breached: 6 m above home (max 5)")),
    ("fence breached, GF_ACTION 5: land",
     Inputs(5.0, LOITER, fence="6 m above home (max 5)", **FLYING), _with(GF_ACTION=5),
     (Failsafe.GEOFENCE, LAND, "Geofence breached: 6 m above home (max 5)")),
    ("fence breach already acted on: nothing",
     Inputs(6.0, RTL, active=Failsafe.GEOFENCE, fence="x", fence_warned=True, **FLYING),
     _with(GF_ACTION=3), None),
    ("back inside the fence: ready for the next breach",
     Inputs(9.0, RTL, active=Failsafe.GEOFENCE, fence_warned=True, **FLYING), _with(GF_ACTION=3),
     (Failsafe.GEOFENCE, None, None)),
    ("battery critical on the ground, armed: advise only",
     Inputs(5.0, LOITER, True, True, battery=CRIT), _with(COM_LOW_BAT_ACT=2),
     (Failsafe.NONE, None, "Critical battery level!, landing advised")),
]


@pytest.mark.parametrize("name, inputs, params, expected", CASES, ids=[c[0] for c in CASES])
def test_failsafe_table(name, inputs, params, expected):
    action = evaluate(inputs, params)
    got = None if action is None else (action.failsafe, action.nav,
                                       action.texts[0][1] if action.texts else None)
    assert got == expected


def test_a_data_link_action_names_the_mode_in_a_second_text():
    action = evaluate(Inputs(20.01, LOITER, gcs_seen=10.0, gcs_silent_wall=2.0, **FLYING),
                      _with(NAV_DLL_ACT=2))
    assert [t for _, t in action.texts] == ["Data link lost", "Failsafe: data link lost, AUTO_RTL"]
    assert action.link_lost is True


def test_the_data_link_failsafe_comes_before_the_offboard_one_in_the_same_tick():
    both = Inputs(20.01, OFFB, offboard_last=-math.inf, gcs_seen=10.0, gcs_silent_wall=2.0,
                  **FLYING)
    assert evaluate(both, _with(NAV_DLL_ACT=3)).nav is LAND


def test_terminate_says_so_and_asks_for_the_motors_off():
    action = evaluate(Inputs(5.0, LOITER, fence="x", **FLYING), _with(GF_ACTION=4))
    assert action.terminate and action.texts[1][1] == "Flight termination"
    assert evaluate(Inputs(5.0, LOITER, fence="x", **FLYING), _with(GF_ACTION=3)).terminate \
        is False


def test_data_link_loss_terminates_with_5_and_disarms_with_6_when_flying():
    lost = Inputs(20.01, LOITER, gcs_seen=10.0, gcs_silent_wall=2.0, **FLYING)
    terminate = evaluate(lost, _with(NAV_DLL_ACT=5))
    assert (terminate.failsafe, terminate.terminate, terminate.disarm) == \
        (Failsafe.DATALINK, True, False)
    assert [t for _, t in terminate.texts] == ["Data link lost", "Failsafe: data link lost, "
                                               "terminating", "Flight termination"]
    disarm = evaluate(lost, _with(NAV_DLL_ACT=6))
    assert (disarm.terminate, disarm.disarm, disarm.link_lost) == (False, True, True)
    on_ground = Inputs(20.01, LOITER, True, True, gcs_seen=10.0, gcs_silent_wall=2.0)
    for act in (5, 6):          # on the ground: reported only, as the other actions
        a = evaluate(on_ground, _with(NAV_DLL_ACT=act))
        assert (a.terminate, a.disarm, a.texts[0][1]) == (False, False, "Data link lost")


def test_offboard_loss_terminate_latches_and_disarm_does_not():
    lost = Inputs(20.01, OFFB, offboard_last=19.0, **FLYING)
    terminate = evaluate(lost, _with(COM_OBL_RC_ACT=6))
    assert (terminate.terminate, terminate.disarm) == (True, False)
    assert terminate.texts[1][1] == "Flight termination"
    disarm = evaluate(lost, _with(COM_OBL_RC_ACT=7))
    assert (disarm.terminate, disarm.disarm) == (False, True)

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
           NAV_DLL_ACT=0, COM_LOW_BAT_ACT=0, GF_ACTION=2, NAV_RCL_ACT=2,
           COM_FAIL_ACT_T=0.0)     # the table's actions at once; the hold first: its own tests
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
    ("battery critical, already returning: no second return, the level said (PX4's words)",
     Inputs(5.0, RTL, battery=CRIT, battery_warned=LOW, **FLYING), _with(COM_LOW_BAT_ACT=3),
     (Failsafe.NONE, None, "Critical battery level, land now")),
    ("battery emergency, COM_LOW_BAT_ACT 3: land even while returning",
     Inputs(5.0, RTL, battery=EMERG, battery_warned=CRIT, **FLYING), _with(COM_LOW_BAT_ACT=3),
     (Failsafe.BATTERY, LAND, "Dangerous battery level!, landing")),
    ("battery emergency, COM_LOW_BAT_ACT 1: keep returning, the level said",
     Inputs(5.0, RTL, battery=EMERG, battery_warned=CRIT, **FLYING), _with(COM_LOW_BAT_ACT=1),
     (Failsafe.NONE, None, "Emergency battery level, land immediately")),
    ("battery emergency, COM_LOW_BAT_ACT 0: please land",
     Inputs(5.0, LOITER, battery=EMERG, battery_warned=CRIT, **FLYING), P,
     (Failsafe.NONE, None, "Dangerous battery level!, please land!")),
    ("GPS lost in flight: PX4's Descend, flown as AUTO.LAND (HEARTBEAT 4/6, as PX4's)",
     Inputs(5.0, LOITER, gps_ok=False, **FLYING), P,
     (Failsafe.POSITION, LAND, "Failsafe activated: Autopilot disengaged, switching to Descend")),
    ("GPS lost, already landing for it: nothing",
     Inputs(6.0, LAND, active=Failsafe.POSITION, gps_ok=False, **FLYING), P, None),
    ("GPS lost on the ground: nothing", Inputs(5.0, LOITER, True, True, gps_ok=False), P, None),
    ("battery critical while landing without GPS: no return, keep landing, the level said",
     Inputs(5.0, LAND, active=Failsafe.POSITION, gps_ok=False, battery=CRIT, battery_warned=LOW,
            **FLYING), _with(COM_LOW_BAT_ACT=3),
     (Failsafe.POSITION, None, "Critical battery level, land now")),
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


# --- PX4's ranking (FailsafeBase::getSelectedAction): the most severe action in force wins ---

LOST = dict(gcs_seen=10.0, gcs_silent_wall=2.0)      # the data link lost at t 20.01


def _flown(action):
    return None if action is None else (action.failsafe, action.nav,
                                        [text for _, text in action.texts])


@pytest.mark.parametrize("name, inputs, params, expected", [
    ("landing after offboard loss, link lost with NAV_DLL_ACT 2: said, still landing (QA H1)",
     Inputs(20.01, LAND, active=Failsafe.OFFBOARD_LAND, active_since=15.0, **LOST, **FLYING),
     _with(NAV_DLL_ACT=2), (Failsafe.OFFBOARD_LAND, None, ["Data link lost"])),
    ("a user's landing (NAV_LAND), link lost with NAV_DLL_ACT 2: no return (QA t7)",
     Inputs(20.01, LAND, **LOST, **FLYING), _with(NAV_DLL_ACT=2),
     (Failsafe.NONE, None, ["Data link lost"])),
    ("a user's landing, link lost with NAV_DLL_ACT 1: PX4 ignores the loss while landing",
     Inputs(20.01, LAND, **LOST, **FLYING), _with(NAV_DLL_ACT=1),
     (Failsafe.NONE, None, ["Data link lost"])),
    ("battery return in force, link lost with NAV_DLL_ACT 1: the return goes on (QA t2)",
     Inputs(20.01, RTL, active=Failsafe.BATTERY, active_since=15.0, **LOST, **FLYING),
     _with(NAV_DLL_ACT=1), (Failsafe.BATTERY, None, ["Data link lost"])),
    ("position Descend, link lost with NAV_DLL_ACT 1: no hold without a position (QA t6)",
     Inputs(20.01, LAND, active=Failsafe.POSITION, gps_ok=False, descending=True, **LOST,
            **FLYING),
     _with(NAV_DLL_ACT=1), (Failsafe.POSITION, None, ["Data link lost"])),
    ("geofence hold during a battery landing: said, still landing",
     Inputs(5.0, LAND, active=Failsafe.BATTERY, fence="6 m from home (max 5)", **FLYING), P,
     (Failsafe.BATTERY, None, ["Geofence breached: 6 m from home (max 5)"])),
    ("geofence return during a position Descend: said, still descending",
     Inputs(5.0, LAND, active=Failsafe.POSITION, gps_ok=False, descending=True,
            fence="outside the inclusion fence", **FLYING), _with(GF_ACTION=3),
     (Failsafe.POSITION, None, ["Geofence breached: outside the inclusion fence"])),
    ("geofence land during a data-link hold: more severe, lands",
     Inputs(5.0, LOITER, active=Failsafe.DATALINK, fence="x", **FLYING), _with(GF_ACTION=5),
     (Failsafe.GEOFENCE, LAND, ["Geofence breached: x"])),
    ("geofence terminate during a battery landing: the most severe, terminates",
     Inputs(5.0, LAND, active=Failsafe.BATTERY, fence="x", **FLYING), _with(GF_ACTION=4),
     (Failsafe.GEOFENCE, None, ["Geofence breached: x", "Flight termination"])),
    ("battery return during an offboard-loss landing: the level said, still landing",
     Inputs(5.0, LAND, active=Failsafe.OFFBOARD_LAND, battery=CRIT, battery_warned=LOW,
            **FLYING), _with(COM_LOW_BAT_ACT=1),
     (Failsafe.OFFBOARD_LAND, None, ["Critical battery level, land now"])),
    ("battery emergency land during a data-link return: more severe, lands",
     Inputs(5.0, RTL, active=Failsafe.DATALINK, battery=EMERG, battery_warned=CRIT, **FLYING),
     _with(COM_LOW_BAT_ACT=3), (Failsafe.BATTERY, LAND, ["Dangerous battery level!, landing"])),
])
def test_a_failsafe_never_replaces_a_more_severe_one_in_force(name, inputs, params, expected):
    assert _flown(evaluate(inputs, params)) == expected


@pytest.mark.parametrize("act", [1, 2])
def test_a_hold_or_return_that_cannot_run_without_a_position_descends_instead(act):
    # the data link lost without GPS, the position failsafe taken over by a mode (modeCanRun)
    action = evaluate(Inputs(20.01, NavState.POSCTL, gps_ok=False, active=Failsafe.POSITION,
                             **LOST, **FLYING), _with(NAV_DLL_ACT=act))
    assert (action.failsafe, action.nav, action.descend) == (Failsafe.DATALINK, LAND, True)
    assert _flown(action)[2] == [
        "Data link lost", "Failsafe activated: Autopilot disengaged, switching to Descend"]


def test_a_descend_ranks_above_a_landing():
    # PX4's order: land < descend. A battery landing during the position loss's Descend is
    # only said (itself a Descend without GPS, not more severe): the Descend goes on
    descending = Inputs(5.0, LAND, active=Failsafe.POSITION, gps_ok=False, descending=True,
                        battery=CRIT, battery_warned=LOW, **FLYING)
    action = evaluate(descending, _with(COM_LOW_BAT_ACT=2))
    assert (action.failsafe, action.nav, action.descend) == (Failsafe.POSITION, None, False)
    # the fix back, the Descend still flown: a data-link landing is below it, said only
    back = Inputs(20.01, LAND, active=Failsafe.POSITION, descending=True, **LOST, **FLYING)
    landing = evaluate(back, _with(NAV_DLL_ACT=3))
    assert (landing.nav, landing.texts[0][1]) == (None, "Data link lost")


# --- COM_FAIL_ACT_T: hold first, then the action (PX4's default 5 s) -------------------------

HOLD5 = _with(NAV_DLL_ACT=2, COM_FAIL_ACT_T=5.0)


def test_a_data_link_return_holds_com_fail_act_t_first_with_px4s_words():
    action = evaluate(Inputs(20.01, OFFB, offboard_last=20.0, **LOST, **FLYING), HOLD5)
    assert _flown(action) == (Failsafe.DATALINK, LOITER, [
        "Data link lost", "Failsafe activated: entering Hold for 5 seconds"])
    assert action.delayed.nav is RTL and action.link_lost is True
    holding = Inputs(24.99, LOITER, active=Failsafe.DATALINK, active_since=20.01,
                     delayed=action.delayed, link_lost=True, **LOST, **FLYING)
    assert evaluate(holding, HOLD5) is None
    holding.t = 25.01
    assert _flown(evaluate(holding, HOLD5)) == (Failsafe.DATALINK, RTL, [
        "Failsafe: data link lost, AUTO_RTL"])


@pytest.mark.parametrize("name, inputs, params", [
    ("a hold (NAV_DLL_ACT 1)", Inputs(20.01, LOITER, **LOST, **FLYING),
     _with(NAV_DLL_ACT=1, COM_FAIL_ACT_T=5.0)),
    ("terminate (NAV_DLL_ACT 5)", Inputs(20.01, LOITER, **LOST, **FLYING),
     _with(NAV_DLL_ACT=5, COM_FAIL_ACT_T=5.0)),
    ("disarm (NAV_DLL_ACT 6)", Inputs(20.01, LOITER, **LOST, **FLYING),
     _with(NAV_DLL_ACT=6, COM_FAIL_ACT_T=5.0)),
    ("the offboard loss (its own COM_OBL_HOLD_T)",
     Inputs(25.0, LOITER, active=Failsafe.OFFBOARD_HOLD, active_since=20.0, offboard_last=19.0,
            **FLYING), _with(COM_FAIL_ACT_T=5.0)),
    ("the position loss (Hold cannot run)", Inputs(5.0, LOITER, gps_ok=False, **FLYING),
     _with(COM_FAIL_ACT_T=5.0)),
    ("COM_FAIL_ACT_T 0", Inputs(20.01, LOITER, **LOST, **FLYING), _with(NAV_DLL_ACT=2)),
    ("a return already more severe than a hold",
     Inputs(5.0, RTL, active=Failsafe.DATALINK, battery=EMERG, battery_warned=CRIT, **FLYING),
     _with(COM_LOW_BAT_ACT=3, COM_FAIL_ACT_T=5.0)),
])
def test_holds_terminate_disarm_and_some_failsafes_act_without_the_hold_first(name, inputs,
                                                                              params):
    action = evaluate(inputs, params)
    assert action.delayed is None and "Failsafe activated: entering Hold" not in str(
        action.texts)


def test_the_battery_and_geofence_returns_hold_first_too():
    battery = evaluate(Inputs(5.0, LOITER, battery=CRIT, battery_warned=LOW, **FLYING),
                       _with(COM_LOW_BAT_ACT=1, COM_FAIL_ACT_T=3.0))
    assert (battery.nav, battery.delayed.nav, battery.texts[1][1]) == (
        LOITER, RTL, "Failsafe activated: entering Hold for 3 seconds")
    fence = evaluate(Inputs(5.0, LOITER, fence="x", **FLYING),
                     _with(GF_ACTION=5, COM_FAIL_ACT_T=5.0))
    assert (fence.failsafe, fence.nav, fence.delayed.nav) == (Failsafe.GEOFENCE, LOITER, LAND)


def _holding(delayed, **kw):
    """Inputs held first since t 20.01 for `delayed`, at t 22 (the hold not over yet)."""
    return Inputs(22.0, LOITER, active=delayed.failsafe, active_since=20.01, delayed=delayed,
                  **FLYING, **kw)


def test_a_cause_cleared_during_the_hold_cancels_what_it_held_back():
    # the link back at t 22 ("Data link regained"): no return at t 25, the vehicle holds on
    # (PX4 selects its action from the conditions in force each cycle)
    lost = evaluate(Inputs(20.01, OFFB, offboard_last=20.0, **LOST, **FLYING), HOLD5)
    back = _holding(lost.delayed, link_lost=True, gcs_seen=22.0)
    regained = evaluate(back, HOLD5)
    assert _flown(regained) == (Failsafe.DATALINK, None, ["Data link regained"])
    assert regained.delayed is None and regained.link_lost is False
    back.t, back.delayed, back.link_lost = 25.01, None, False
    assert evaluate(back, HOLD5) is None
    # back inside the fence during a GF_ACTION 3 hold: no return
    fence_rtl = _with(GF_ACTION=3, COM_FAIL_ACT_T=5.0)
    breach = evaluate(Inputs(20.01, OFFB, offboard_last=20.0, fence="x", **FLYING), fence_rtl)
    assert (breach.nav, breach.delayed.nav) == (LOITER, RTL)
    inside = evaluate(_holding(breach.delayed, fence_warned=True, fence_acted=(3, "x")),
                      fence_rtl)
    assert (inside.failsafe, inside.nav, inside.delayed) == (Failsafe.GEOFENCE, None, None)
    # the sticks fresh again during a manual-control hold: no return either
    sticks = evaluate(Inputs(20.01, NavState.POSCTL, manual_lost=True, **FLYING),
                      _with(COM_FAIL_ACT_T=5.0))
    assert sticks.delayed.nav is RTL
    fresh = evaluate(_holding(sticks.delayed), _with(COM_FAIL_ACT_T=5.0))
    assert (fresh.failsafe, fresh.nav, fresh.texts, fresh.delayed) == (
        Failsafe.MANUAL, None, (), None)


def test_a_cause_still_in_force_flies_what_the_hold_held_back():
    # the same hold, the fence still breached at its end: the return
    fence_rtl = _with(GF_ACTION=3, COM_FAIL_ACT_T=5.0)
    breach = evaluate(Inputs(20.01, OFFB, offboard_last=20.0, fence="x", **FLYING), fence_rtl)
    held = _holding(breach.delayed, fence="x", fence_warned=True, fence_acted=(3, "x"))
    assert evaluate(held, fence_rtl) is None
    held.t = 25.01
    assert evaluate(held, fence_rtl).nav is RTL


# --- the geofence's action follows GF_ACTION and a new kind of breach (PX4's checkFailsafe) ---

def test_a_raised_gf_action_acts_on_the_breach_in_force():
    # QA t8: held for a horizontal breach (GF_ACTION 2), then GF_ACTION 4: terminate
    held = Inputs(9.0, LOITER, active=Failsafe.GEOFENCE, fence="outside the inclusion fence",
                  fence_warned=True, fence_acted=(2, "outside the inclusion fence"), **FLYING)
    assert evaluate(held, P) is None
    raised = evaluate(held, _with(GF_ACTION=4))
    assert raised.terminate and raised.fence_acted == (4, "outside the inclusion fence")


def test_a_vertical_breach_after_a_horizontal_one_is_said_and_acted_on():
    held = Inputs(9.0, LOITER, active=Failsafe.GEOFENCE, fence="7 m above home (max 6)",
                  fence_warned=True, fence_acted=(3, "outside the inclusion fence"), **FLYING)
    action = evaluate(held, _with(GF_ACTION=3))
    assert _flown(action) == (Failsafe.GEOFENCE, RTL, ["Geofence breached: 7 m above home (max 6)"])
    assert action.fence_acted == (3, "vertical")
    # the same vertical breach, its height changing: nothing more
    held.fence_acted, held.fence = (3, "vertical"), "9 m above home (max 6)"
    held.nav = RTL
    assert evaluate(held, _with(GF_ACTION=3)) is None


def test_the_battery_landing_texts_go_out_critical_as_px4s_failsafe_notification():
    for level, act, warned in ((CRIT, 2, LOW), (EMERG, 3, CRIT)):
        action = evaluate(Inputs(5.0, LOITER, battery=level, battery_warned=warned, **FLYING),
                          _with(COM_LOW_BAT_ACT=act))
        assert action.nav is LAND and action.texts[0][0] == 2, action.texts


def test_the_ardupilot_personality_still_lands_on_a_position_loss():
    # PX4's Descend is the PX4 personality's: ArduCopter's table (BATT_FS_*) keeps the landing
    ardupilot = _with(BATT_FS_LOW_ACT=0, BATT_FS_CRT_ACT=0)
    action = evaluate(Inputs(5.0, LOITER, gps_ok=False, **FLYING), ardupilot)
    assert (_flown(action), action.descend) == (
        (Failsafe.POSITION, LAND, ["Failsafe: position lost (no GPS), landing"]), False)

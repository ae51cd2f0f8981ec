"""The simulated battery (vehicle/battery.py), PX4 SITL's battery simulator.

With PX4's defaults (SIM_BAT_DRAIN 60 s, SIM_BAT_MIN_PCT 50 %, BAT1_V_EMPTY 3.6 V,
BAT1_V_CHARGED 4.05 V, 4 cells): 16.2 V and 100 % disarmed; armed, the charge falls by 100/60 %
per simulated second (PX4 drains a whole pack in SIM_BAT_DRAIN; the pack voltage by 1.8 V per
60 s), 75 % and 15.75 V after 15 s, then holds at 50 % and 15.3 V from 30 s on. The current
proxy is 0.5 A + 4 x 4 A x (thrust fraction)^1.5: 3.82 A in hover (1 kg, 4 x 7 N rotors: thrust
fraction 9.81 / 28).

First the Battery class alone in simulated time, then a real vehicle over loopback UDP at
--speedup 20 seen by a pymavlink ground station in SYS_STATUS, BATTERY_STATUS and PARAM_VALUE.
"""
import math

import numpy as np
import pytest

from conftest import Client, mavlink
from vehicle.battery import Battery, BatteryConfig, ChargeState

pytestmark = pytest.mark.serial   # dev.py test runs it alone (see pyproject.toml)

SPEEDUP = "20"
FULL_V, FLOOR_V = 4 * 4.05, 4 * (3.6 + 0.5 * 0.45)    # 16.2 V, 15.3 V
HOVER_FRACTION = 9.81 / 28.0
HOVER_A = 0.5 + 16.0 * HOVER_FRACTION ** 1.5           # 3.82 A


def px4_defaults():
    return {"SIM_BAT_DRAIN": 60.0, "SIM_BAT_MIN_PCT": 50.0}


def fly(battery, t_from, t_to, armed=True, thrust=HOVER_FRACTION, dt=0.01):
    """Update `battery` every `dt` simulated seconds up to `t_to`."""
    for k in range(1, round((t_to - t_from) / dt) + 1):
        battery.update(t_from + k * dt, armed, thrust)


# -- the Battery class ---------------------------------------------------------------------------
def test_disarmed_battery_is_full_at_the_charged_voltage():
    b = Battery(px4_defaults())
    fly(b, 0.0, 5.0, armed=False)
    assert b.remaining == 1.0
    assert b.cell_voltage == pytest.approx(4.05) and b.voltage == pytest.approx(FULL_V)
    assert b.current == pytest.approx(0.5)                 # avionics only, motors stopped
    assert b.charge_state is ChargeState.OK and b.time_remaining is None


def test_armed_charge_falls_by_a_whole_pack_per_sim_bat_drain():
    b = Battery(px4_defaults())
    fly(b, 0.0, 15.0)
    assert b.remaining == pytest.approx(1.0 - 15 / 60, abs=1e-9)
    assert b.voltage == pytest.approx(4 * (3.6 + 0.75 * 0.45), abs=1e-9)   # 15.75 V
    assert b.time_remaining == pytest.approx(0.75 * 60.0)


def test_charge_is_held_at_sim_bat_min_pct():
    b = Battery(px4_defaults())
    fly(b, 0.0, 29.0)
    assert b.remaining > 0.5
    fly(b, 29.0, 120.0)
    assert b.remaining == 0.5 and b.voltage == pytest.approx(FLOOR_V)


def test_disarming_puts_back_a_full_pack_and_clears_its_counters():
    b = Battery(px4_defaults())
    fly(b, 0.0, 20.0)
    assert b.consumed_mah > 0.0
    fly(b, 20.0, 20.01, armed=False)
    assert (b.remaining, b.consumed_mah, b.energy_j) == (1.0, 0.0, 0.0)


def test_a_new_drain_time_changes_the_slope_without_a_jump():
    params = px4_defaults()
    b = Battery(params)
    fly(b, 0.0, 6.0)                                       # 1 - 6/60 = 0.9
    params["SIM_BAT_DRAIN"] = 120.0
    b.update(6.01, True, HOVER_FRACTION)
    assert b.remaining == pytest.approx(0.9 - 0.01 / 120.0, abs=1e-9)
    fly(b, 6.01, 30.01)
    assert b.remaining == pytest.approx(0.9 - 24.01 / 120.0, abs=1e-9)


def test_raising_the_floor_lifts_the_charge_at_once():
    params = px4_defaults()
    b = Battery(params)
    fly(b, 0.0, 60.0)
    params["SIM_BAT_MIN_PCT"] = 80.0
    b.update(60.01, True, HOVER_FRACTION)
    assert b.remaining == 0.8


def test_current_is_idle_plus_motors_at_thrust_to_the_power_1_5():
    b = Battery(px4_defaults())
    for fraction, amps in [(0.0, 0.5), (HOVER_FRACTION, HOVER_A), (1.0, 16.5),
                           (1.7, 16.5), (-0.2, 0.5)]:          # outside 0..1: clamped
        b.update(b.t + 0.01, True, fraction)
        assert b.current == pytest.approx(amps), fraction
    b.update(b.t + 0.01, False, 1.0)                       # disarmed: the motors draw nothing
    assert b.current == pytest.approx(0.5)


def test_consumed_charge_and_energy_integrate_the_current_in_simulated_time():
    b = Battery({"SIM_BAT_DRAIN": 60.0, "SIM_BAT_MIN_PCT": 100.0})   # voltage held at 16.2 V
    fly(b, 0.0, 36.0)
    assert b.consumed_mah == pytest.approx(HOVER_A * 36.0 / 3.6, rel=1e-9)   # 38.2 mAh
    assert b.energy_j == pytest.approx(FULL_V * HOVER_A * 36.0, rel=1e-9)


def test_charge_state_follows_px4s_battery_thresholds():
    b = Battery({"SIM_BAT_DRAIN": 100.0, "SIM_BAT_MIN_PCT": 0.0})    # 1 % per second
    seen = {}
    for k in range(1, 10_001):
        b.update(k * 0.01, True, HOVER_FRACTION)
        seen.setdefault(b.charge_state, b.t)
    # Below BAT_LOW_THR 0.15, BAT_CRIT_THR 0.07, BAT_EMERGEN_THR 0.05: at 85, 93 and 95 s.
    assert list(seen) == [ChargeState.OK, ChargeState.LOW, ChargeState.CRITICAL,
                          ChargeState.EMERGENCY]
    assert [seen[s] for s in list(seen)[1:]] == pytest.approx([85.0, 93.0, 95.0], abs=0.011)
    assert b.remaining == pytest.approx(0.0, abs=1e-9)


def test_a_threshold_set_at_run_time_counts_from_the_next_look():
    """The thresholds are re-read after a parameter changed (the commander asks every tick):
    BAT_LOW_THR raised above the charge makes the state LOW at once, and back below, OK."""
    from vehicle.params import Param, ParamTable
    table = ParamTable()
    for name, value in (("SIM_BAT_DRAIN", 100.0), ("SIM_BAT_MIN_PCT", 0.0)):
        table.add(Param(name, value, 0.0, 1000.0, name))
    table.add(Param("BAT_LOW_THR", 0.15, 0.12, 0.5, "low"))
    b = Battery(table)
    fly(b, 0.0, 60.0)                       # 1 % per second: 40 % left
    assert b.remaining == pytest.approx(0.40)
    assert b.charge_state is ChargeState.OK
    table.set("BAT_LOW_THR", 0.45)
    assert b.charge_state is ChargeState.LOW
    table.set("BAT_LOW_THR", 0.30)
    assert b.charge_state is ChargeState.OK


def test_charge_state_follows_the_charge_with_the_parameters_unchanged():
    """With the vehicle's table (whose version does not move while nothing is set) the state
    still follows the charge from one update to the next: LOW from 85 s at 1 % per second."""
    from vehicle.params import Param, ParamTable
    table = ParamTable()
    for name, value in (("SIM_BAT_DRAIN", 100.0), ("SIM_BAT_MIN_PCT", 0.0)):
        table.add(Param(name, value, 0.0, 1000.0, name))
    b = Battery(table)
    fly(b, 0.0, 84.9)
    assert b.charge_state is ChargeState.OK
    fly(b, 84.9, 85.1)
    assert b.charge_state is ChargeState.LOW
    fly(b, 85.1, 93.1)
    assert b.charge_state is ChargeState.CRITICAL


def test_time_going_back_is_refused():
    b = Battery(px4_defaults())
    b.update(1.0, True, 0.3)
    with pytest.raises(ValueError, match="must not go back"):
        b.update(0.5, True, 0.3)


def test_inconsistent_cell_voltages_are_refused():
    with pytest.raises(ValueError, match="empty < charged"):
        BatteryConfig(v_empty=4.2, v_charged=4.05)


# -- a real vehicle over UDP -----------------------------------------------------------------------
@pytest.fixture
def gcs(start_vehicle):
    """A ready vehicle at --speedup 20 and a pymavlink Client on its API link."""
    c = Client(start_vehicle(speedup=SPEEDUP))
    c.heartbeat()
    return c


def arm_and_hover(c):
    """Arm, take off to MIS_TAKEOFF_ALT, hover in AUTO.LOITER; the simulated time of arming:
    the client's clock when the arm's ACK arrives (the vehicle's time as it armed, within a
    stream period). The clock before sending lags it by the command's trip: up to 0.5 s
    simulated at 20x on a loaded machine (CI with two test workers)."""
    assert c.arm().result == mavlink.MAV_RESULT_ACCEPTED
    t_arm = c.t
    c.takeoff()                       # armed already: the arm in it is accepted at once
    return t_arm


def sys_status_until(c, t_end):
    """Every SYS_STATUS as (simulated time, message) until simulated time t_end."""
    samples = []

    def keep(m):
        if m.get_type() == "SYS_STATUS":
            samples.append((c.t, m))
        return c.t >= t_end
    c.wait(keep, 60.0, f"sim t >= {t_end:.1f}")
    return samples


def set_param(c, name, value):
    c.mav.mav.param_set_send(c.sysid, 1, name.encode(), value, mavlink.MAV_PARAM_TYPE_REAL32)
    return c.wait_type("PARAM_VALUE", lambda m: m.param_id == name).param_value


def test_disarmed_vehicle_reports_a_full_pack_at_the_charged_voltage(gcs):
    ss = gcs.wait_type("SYS_STATUS")
    assert ss.voltage_battery / 1000 == pytest.approx(FULL_V, abs=0.05)
    assert ss.battery_remaining == 100
    battery = mavlink.MAV_SYS_STATUS_SENSOR_BATTERY
    assert ss.onboard_control_sensors_present & ss.onboard_control_sensors_enabled \
        & ss.onboard_control_sensors_health & battery
    bs = gcs.wait_type("BATTERY_STATUS")
    cells = [v for v in bs.voltages if v != 65535]
    assert len(cells) == 4 and sum(cells) / 1000 == pytest.approx(FULL_V, abs=0.05)
    assert bs.battery_remaining == 100 and bs.charge_state == mavlink.MAV_BATTERY_CHARGE_STATE_OK
    assert (bs.current_consumed, bs.energy_consumed, bs.time_remaining) == (0, 0, 0)


def test_hovering_drains_to_75_percent_in_15_s_and_never_below_the_floor(gcs):
    t_arm = arm_and_hover(gcs)
    samples = sys_status_until(gcs, t_arm + 120.0)
    at = {s: next(m for t, m in samples if t >= t_arm + s) for s in (15.0, 30.0)}
    last = samples[-1][1]
    print(f"remaining at 15 s: {at[15.0].battery_remaining} %, at 30 s: "
          f"{at[30.0].battery_remaining} %, at 120 s: {last.battery_remaining} % "
          f"({last.voltage_battery} mV)")
    assert at[15.0].battery_remaining == pytest.approx(100 - 100 * 15 / 60, abs=3)
    assert at[30.0].battery_remaining == pytest.approx(50, abs=3)
    assert min(m.battery_remaining for _, m in samples) >= 50
    assert last.battery_remaining == 50
    assert last.voltage_battery / 1000 == pytest.approx(FLOOR_V, abs=0.05)


def test_sim_bat_drain_120_halves_the_drain_rate_at_once(gcs):
    def volts_per_second(t_from, t_to):
        samples = [(t, m.voltage_battery / 1000) for t, m in sys_status_until(gcs, t_to)
                   if t >= t_from]
        t, v = np.array(samples).T
        return np.polyfit(t, v, 1)[0]

    t_arm = arm_and_hover(gcs)
    before = volts_per_second(t_arm + 2.0, t_arm + 12.0)    # 97 % .. 80 %: above the floor
    assert set_param(gcs, "SIM_BAT_DRAIN", 120.0) == 120.0
    t_set = gcs.t
    after = volts_per_second(t_set + 0.5, t_set + 10.5)     # 80 % .. 71 %
    print(f"pack voltage slope: {before * 60:.3f} V/min with SIM_BAT_DRAIN 60 s, "
          f"{after * 60:.3f} V/min with 120 s")
    assert before == pytest.approx(-1.8 / 60.0, rel=0.03)
    assert after / before == pytest.approx(0.5, rel=0.03)


def test_hover_draws_more_current_than_idle_and_counts_it(gcs):
    idle = gcs.wait_type("SYS_STATUS").current_battery / 100
    t_arm = arm_and_hover(gcs)
    hover = sys_status_until(gcs, t_arm + 10.0)[-1][1].current_battery / 100
    bs = gcs.wait_type("BATTERY_STATUS")
    print(f"current: idle {idle:.2f} A, hover {hover:.2f} A; consumed {bs.current_consumed} mAh, "
          f"{bs.energy_consumed} hJ")
    assert 0.0 < idle < hover
    assert hover == pytest.approx(HOVER_A, rel=0.05)
    assert bs.current_battery / 100 == pytest.approx(HOVER_A, rel=0.05)
    assert bs.current_consumed > 0 and bs.energy_consumed > 0


def test_a_ci_run_can_drain_the_pack_to_low_critical_and_emergency(gcs):
    assert set_param(gcs, "SIM_BAT_MIN_PCT", 0.0) == 0.0
    assert set_param(gcs, "SIM_BAT_DRAIN", 20.0) == 20.0
    ack = gcs.command(mavlink.MAV_CMD_SET_MESSAGE_INTERVAL, mavlink.MAVLINK_MSG_ID_BATTERY_STATUS,
                      1e5)                                  # 10 Hz of simulated time
    assert ack.result == mavlink.MAV_RESULT_ACCEPTED
    t_arm = arm_and_hover(gcs)
    states = {}
    while gcs.t < t_arm + 21.0:
        m = gcs.wait_type("BATTERY_STATUS")
        states.setdefault(m.charge_state, round(gcs.t - t_arm, 2))
    print("charge states reached at (s after arming):", states)
    assert list(states) == [mavlink.MAV_BATTERY_CHARGE_STATE_OK,
                            mavlink.MAV_BATTERY_CHARGE_STATE_LOW,
                            mavlink.MAV_BATTERY_CHARGE_STATE_CRITICAL,
                            mavlink.MAV_BATTERY_CHARGE_STATE_EMERGENCY]
    assert states[mavlink.MAV_BATTERY_CHARGE_STATE_LOW] == pytest.approx(17.0, abs=0.3)
    assert m.battery_remaining == 0


def test_out_of_range_battery_parameters_are_refused_unchanged(gcs):
    for name, value, default in [("SIM_BAT_MIN_PCT", 150.0, 50.0), ("SIM_BAT_MIN_PCT", -1.0, 50.0),
                                 ("SIM_BAT_MIN_PCT", math.nan, 50.0),
                                 ("SIM_BAT_DRAIN", 0.0, 60.0)]:
        gcs.texts.clear()
        assert set_param(gcs, name, value) == default, (name, value)
        gcs.sim_sleep(0.1)
        assert any(t.startswith("Param refused") for t in gcs.texts), (name, value, gcs.texts)

"""The parameter table against the real ClosedLoop: every parameter applies, or is refused
with a ValueError that leaves the table unchanged; PX4's bytewise integer encoding."""
import dataclasses
import math
import struct

import pytest

from vehicle.param_defs import build_table
from vehicle.params import INT32, decode_value, encode_value
from vehicle.plant import Plant


@pytest.fixture
def plant():
    return Plant(alpha=0.6, dt=1e-3)


def test_names_fit_mavlink_and_defaults_are_in_range(plant):
    table = build_table(plant)
    for p in table:
        assert 1 <= len(p.name) <= 16 and p.name == p.name.upper(), p.name
        assert p.min <= p.value <= p.max


# Parameters the vehicle reads itself (commander, navigator, battery, links): a set changes the table,
# never the loop's configuration.
VEHICLE_SIDE = {"MIS_TAKEOFF_ALT", "COM_OF_LOSS_T", "COM_OBL_HOLD_T", "COM_DL_LOSS_T",
                "NAV_DLL_ACT", "COM_DISARM_LAND", "COM_DISARM_PRFLT", "NAV_ACC_RAD",
                "MPC_LAND_SPEED", "RTL_RETURN_ALT", "SIM_BAT_DRAIN", "SIM_BAT_MIN_PCT",
                "MPC_YAW_MODE", "BAT_LOW_THR", "BAT_CRIT_THR", "BAT_EMERGEN_THR",
                "COM_LOW_BAT_ACT", "SYS_FAILURE_EN", "GF_ACTION", "GF_MAX_HOR_DIST",
                "GF_MAX_VER_DIST", "MAV_0_RATE", "MAV_1_RATE",   # the links read these
                "RAD_0_LAT_MS", "RAD_1_LAT_MS", "RAD_0_LOSS_PCT", "RAD_1_LOSS_PCT", "RAD_SEED",
                "COM_OBL_RC_ACT", "COM_OBL_ACT", "MPC_XY_CRUISE", "COM_RC_IN_MODE",
                "COM_RC_LOSS_T", "NAV_RCL_ACT", "CBRK_SUPPLY_CHK", "MIS_DIST_1WP", "RTL_DESCEND_ALT",
                "COM_FAIL_ACT_T", "RTL_LAND_DELAY", "COM_RCL_EXCEPT", "COM_ARM_WO_GPS"}
# Values in the parameter's range that the science or the vehicle refuses, and why.
REFUSED = [("FOS_R2_X", 1.6, "r1 > r2 is required"),       # twisting: r1 (0.6) > r2
           ("FOS_R1_PHI", 7.0, "r1 > r2 is required"),     # below r2 (7.5)
           ("MPC_YAW_MODE", 3, "is not simulated")]


def _in_force(cfg):
    """The configuration with the defaults picked by alpha written out: setting FOS_EPS_X to
    its default and back leaves boundary=(0.01,)*6 where None was, the same loop."""
    return dataclasses.replace(
        cfg, gains=dataclasses.replace(cfg.gains, boundary=cfg.gains.boundary_in_force(cfg.alpha)),
        shaping=dataclasses.replace(cfg.shaping, attitude_omega=cfg.shaping.attitude_omega_in_force(
            cfg.alpha, cfg.controller)))


def _target(p):
    if p.type == INT32:                 # the other end when the default is the maximum
        return int(p.max if p.value != p.max else p.min)
    target = p.min + 0.37 * (min(p.max, p.value * 2 + 1) - p.min)
    return int(target) if p.type == INT32 else target


def test_every_parameter_applies_to_the_running_loop(plant):
    """A set changes the loop's configuration (and setting it back restores it), or is one of
    the vehicle's own parameters, which leave the configuration alone."""
    table = build_table(plant)
    for axis in ("X", "Y", "Z", "PHI", "THE", "PSI"):   # amplitude and omega act on a term
        table.set(f"DIST_{axis}_KIND", 2)                 # that is on: a sinusoid
    writable = [p for p in table if p.min != p.max]
    assert VEHICLE_SIDE <= {p.name for p in writable}
    for p in writable:
        before, config = p.value, _in_force(plant.loop.config)
        target = _target(p)
        assert target != before, p.name
        table.set(p.name, target)
        assert p.value == target, p.name
        assert (_in_force(plant.loop.config) == config) == (p.name in VEHICLE_SIDE), p.name
        table.set(p.name, before)
        assert _in_force(plant.loop.config) == config, p.name
    plant.step(10)


@pytest.mark.parametrize("name, value, why", REFUSED)
def test_values_the_loop_cannot_fly_are_refused_and_change_nothing(plant, name, value, why):
    table = build_table(plant)
    before, config = table[name], plant.loop.config
    with pytest.raises(ValueError, match=why):
        table.set(name, value)
    assert table[name] == before and plant.loop.config == config


def test_gain_change_reaches_the_loop(plant):
    table = build_table(plant)
    table.set("FOS_K3_Z", 7.25)
    assert plant.loop.config.gains.k3[2] == 7.25
    table.set("MPC_TILTMAX_AIR", 20.0)
    assert plant.loop.config.limits.max_tilt == pytest.approx(math.radians(20.0))
    table.set("DIST_X_KIND", 2)
    table.set("DIST_X_AMP", 0.5)
    (term,) = plant.loop.config.disturbances.x
    assert (term.kind, term.amplitude) == ("sinusoid", 0.5)


def test_refused_values_leave_the_table_and_loop_unchanged(plant):
    table = build_table(plant)
    k3 = plant.loop.config.gains.k3
    with pytest.raises(ValueError, match="outside"):
        table.set("FOS_K3_Z", -1.0)
    with pytest.raises(ValueError, match="finite"):
        table.set("FOS_K3_Z", float("nan"))
    with pytest.raises(ValueError, match="integer"):
        table.set("FOS_CTRL", 0.5)
    assert plant.loop.config.gains.k3 == k3
    r2 = table["FOS_R2_Z"]
    with pytest.raises(ValueError):                   # the science: r1 > r2 is required
        table.set("FOS_R2_Z", 1e3)
    assert table["FOS_R2_Z"] == r2 == plant.loop.config.gains.r2[2]


def test_int_params_travel_bytewise():
    assert struct.pack("<f", encode_value(_int_param(4001))) == struct.pack("<i", 4001)
    assert decode_value(struct.unpack("<f", struct.pack("<i", 3))[0], INT32) == 3.0


def _int_param(v):
    from vehicle.params import Param
    return Param("X", v, v, v, "", type=INT32)


def test_float32_of_a_value_in_force_or_a_bound_means_that_value(plant):
    """MAVLink carries float32: 0.6 comes back as 0.60000002384185791. Set back, it is the
    vehicle's own 0.6 (FOS_ALPHA is fixed at 0.6; FOS_K1_PHI keeps its float64 gain, not the
    float32's; a bound such as BAT_EMERGEN_THR's 0.03 is taken)."""
    table = build_table(plant)
    f32 = lambda x: struct.unpack("<f", struct.pack("<f", x))[0]
    for name in ("FOS_ALPHA", "FOS_K1_PHI", "FOS_BETA_Z", "MPC_LAND_SPEED"):
        before = table[name]
        assert f32(before) != before, name      # the case that matters: not exact in float32
        assert table.set(name, f32(before)).value == before, name
    lo = table.param("BAT_EMERGEN_THR").min     # 0.03: its float32 is below it
    assert f32(lo) < lo
    assert table.set("BAT_EMERGEN_THR", f32(lo)).value == lo
    with pytest.raises(ValueError, match=r"FOS_ALPHA is fixed at 0.6 for this run "
                                         r"\(0.9 asked\); set it with --alpha"):
        table.set("FOS_ALPHA", 0.9)
    assert table["FOS_ALPHA"] == 0.6


def test_the_vehicles_own_parameters_saved_as_qgc_does_load_back(start_vehicle, tmp_path):
    """A real round trip: every PARAM_VALUE of a running vehicle (pymavlink over UDP), written
    as QGC's full-precision parameter file, is taken by `fosmc-sitl --params`."""
    import subprocess
    import sys

    from conftest import ROOT, Client, free_instance
    client = Client(start_vehicle())
    client.heartbeat()
    client.mav.mav.param_request_list_send(client.sysid, 1)
    params, count = {}, None
    while count is None or len(params) < count:
        m = client.wait_type("PARAM_VALUE", wall=10.0)
        count = m.param_count
        params[m.param_id] = m
    lines = ["# Onboard parameters for Vehicle 1", "#", "# Vehicle-Id Component-Id Name Value Type"]
    for name, m in params.items():
        if m.param_type == INT32:        # PX4 bytewise: QGC writes the integer
            value = str(struct.unpack("<i", struct.pack("<f", m.param_value))[0])
        else:
            value = f"{m.param_value:.17g}"
        lines.append(f"{client.sysid}\t1\t{name}\t{value}\t{m.param_type}")
    assert f"{client.sysid}\t1\tFOS_ALPHA\t0.60000002384185791\t9" in lines
    dump = tmp_path / "dump.params"
    dump.write_text("\n".join(lines) + "\n")
    out = subprocess.run([sys.executable, "-m", "vehicle", "--instance", str(free_instance()),
                          "--gcs-remote", "off", "--api-remote", "off", "--speedup", "max",
                          "--duration", "0.1", "--params", str(dump)],
                         cwd=ROOT, timeout=120, capture_output=True, text=True)
    assert out.returncode == 0, out.stderr[-2000:]
    assert "fosmc-sitl:" not in out.stderr       # no refusal line

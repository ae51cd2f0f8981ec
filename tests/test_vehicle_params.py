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
                "RAD_0_LAT_MS", "RAD_1_LAT_MS", "RAD_0_LOSS_PCT", "RAD_1_LOSS_PCT", "RAD_SEED"}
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
    target = p.max if p.type == INT32 else p.min + 0.37 * (min(p.max, p.value * 2 + 1) - p.min)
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

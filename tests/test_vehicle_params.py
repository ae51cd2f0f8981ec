"""The parameter table against the real ClosedLoop: every parameter applies, or is refused
with a ValueError that leaves the table unchanged; PX4's bytewise integer encoding."""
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


def test_every_parameter_applies_to_the_running_loop(plant):
    table = build_table(plant)
    for p in table:
        if p.min == p.max:
            continue                                  # read-only
        target = p.max if p.type == INT32 else p.min + 0.37 * (min(p.max, p.value * 2 + 1) - p.min)
        target = int(target) if p.type == INT32 else target
        before = p.value
        try:
            table.set(p.name, target)
        except ValueError as exc:                     # the science refused: table unchanged
            assert p.value == before, p.name
            assert str(exc)
            continue
        assert p.value == target, p.name
        table.set(p.name, before)                     # and back
    plant.step(10)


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

"""Science parameters: one rule for the vehicle's PARAM_SET and `fosmc-sim --param`."""
import json

import numpy as np
import pytest

from fosmc_sitl import cli
from fosmc_sitl.parameters import apply_params, format_params, param_values, \
    parse_params_text
from fosmc_sitl.scenarios import run_scenario, scenario_config
from fosmc_sitl.sim import LoopConfig
from vehicle.__main__ import options_from, parser
from vehicle.param_defs import build_table
from vehicle.plant import Plant


def _sim(capsys, *argv):
    rc = cli.main(list(argv))
    out, err = capsys.readouterr()
    return rc, out, err


@pytest.mark.parametrize("name, value", [("UNC_MASS", 3.0), ("FOS_K3_Z", -1.0),
                                         ("DIST_Z_KIND", 2.5), ("DIST_X_T0", -1.0)])
def test_fosmc_sim_refuses_a_value_with_the_vehicles_message(capsys, name, value):
    table = build_table(Plant(alpha=0.6, dt=1e-3))
    with pytest.raises(ValueError) as vehicle_err:
        table.set(name, value)
    rc, out, err = _sim(capsys, "hover", "--duration", "0.01", "--param", f"{name}={value}")
    assert rc == 2 and out == ""
    assert err == f"fosmc-sim: error: {vehicle_err.value}\n"
    assert name in err


def test_unknown_parameter_is_refused_by_name(capsys):
    rc, out, err = _sim(capsys, "hover", "--duration", "0.01", "--param", "FOS_K9_Z=1")
    assert rc == 2 and "FOS_K9_Z: no such parameter" in err and err.count("\n") == 1


def test_hover_disturbances_are_the_dist_defaults_and_a_param_scales_one():
    base = scenario_config("hover", duration=30.0)
    values = param_values(base)
    assert [values[f"DIST_{c}_T0"] for c in "XYZ"] == [10.0, 15.0, 20.0]
    assert [values[f"DIST_{c}_AMP"] for c in "XYZ"] == [0.2, 0.2, 0.2]
    scaled = scenario_config("hover", duration=30.0, params={"DIST_Z_AMP": 1.0})
    (z,) = scaled.disturbances.z
    assert (z.kind, z.amplitude, z.omega, z.start, z.phase) == ("sinusoid", 1.0, 1.0, 20.0, -20.0)
    assert scaled.disturbances.x == base.disturbances.x
    assert scaled.disturbances.y == base.disturbances.y


def test_a_disturbance_start_moves_where_the_flights_part():
    a = run_scenario("hover", duration=2.0, params={"DIST_Z_T0": 1.0})
    b = run_scenario("hover", duration=2.0, params={"DIST_Z_T0": 1.0, "DIST_Z_AMP": 3.0})
    t = a.t
    early, late = t < 1.0, t > 1.01
    assert np.array_equal(a.error("z")[early], b.error("z")[early])
    assert np.abs(a.error("z")[late] - b.error("z")[late]).max() > 1e-6


def test_json_params_lists_only_values_that_differ_from_the_scenarios(capsys):
    rc, out, _ = _sim(capsys, "hover", "--duration", "0.05", "--json")
    assert rc == 0 and json.loads(out)["params"] == {}
    rc, out, _ = _sim(capsys, "hover", "--duration", "0.05", "--json", "--param",
                      "DIST_Z_AMP=1.0", "--param", "DIST_X_T0=10", "--param", "UNC_MASS=1.1")
    assert rc == 0 and json.loads(out)["params"] == {"DIST_Z_AMP": 1.0, "UNC_MASS": 1.1}


def test_params_file_flies_as_the_same_params_given_one_by_one(capsys, tmp_path):
    f = tmp_path / "best.params"
    f.write_text(format_params({"FOS_K3_Z": 7.5, "UNC_INERTIA": 1.2}, comment="tuned"))
    rc, by_file, _ = _sim(capsys, "hover", "--duration", "0.2", "--json", "--params", str(f))
    rc2, by_arg, _ = _sim(capsys, "hover", "--duration", "0.2", "--json", "--param",
                          "FOS_K3_Z=7.5", "--param", "UNC_INERTIA=1.2")
    assert rc == rc2 == 0 and json.loads(by_file) == json.loads(by_arg)
    assert json.loads(by_file)["params"] == {"FOS_K3_Z": 7.5, "UNC_INERTIA": 1.2}


def test_a_qgc_file_of_float32_values_flies_the_values_in_force(capsys, tmp_path):
    # A ground station's file holds what MAVLink carried: float32. The scenario's own alpha and
    # hover disturbance, read back that way, are those values (as the vehicle reads them), and
    # a float32 value of something else is flown as written.
    f32 = lambda x: float(np.float32(x))   # noqa: E731
    f = tmp_path / "qgc.params"
    f.write_text(f"1 1 FOS_ALPHA {f32(0.6)!r} 9\n1 1 DIST_Z_AMP {f32(0.2)!r} 9\n"
                 f"1 1 UNC_MASS {f32(1.1)!r} 9\n")
    assert f32(0.6) != 0.6 and f32(0.2) != 0.2
    rc, by_file, _ = _sim(capsys, "hover", "--duration", "0.2", "--json", "--params", str(f))
    rc2, plain, _ = _sim(capsys, "hover", "--duration", "0.2", "--json", "--param",
                         f"UNC_MASS={f32(1.1)!r}")
    assert rc == rc2 == 0 and json.loads(by_file) == json.loads(plain)
    assert json.loads(by_file)["params"] == {"UNC_MASS": f32(1.1)}


def test_params_file_reads_qgc_lines_and_names_a_bad_line():
    text = "# Onboard parameters\n1 1 FOS_K1_X 2.5 9\nUNC_MASS 1.25\n"
    assert parse_params_text(text) == {"FOS_K1_X": 2.5, "UNC_MASS": 1.25}
    with pytest.raises(ValueError, match="line 2"):
        parse_params_text("UNC_MASS 1\nUNC_MASS one two\n")


def test_vehicle_takes_dist_t0_and_a_params_file(tmp_path):
    plant = Plant(alpha=0.6, dt=1e-3)
    table = build_table(plant)
    table.set("DIST_X_KIND", 2)
    table.set("DIST_X_T0", 4.0)
    (term,) = plant.loop.config.disturbances.x
    assert (term.start, term.phase) == (4.0, -4.0)
    f = tmp_path / "p.params"
    f.write_text("FOS_K3_Z 7.5\nMIS_TAKEOFF_ALT 3\n")
    opts = options_from(parser().parse_args(["--params", str(f), "--param", "MIS_TAKEOFF_ALT=4"]))
    assert opts.params == {"FOS_K3_Z": 7.5, "MIS_TAKEOFF_ALT": 4.0}


def test_alpha_and_controller_apply_before_what_depends_on_them():
    cfg = apply_params(LoopConfig(alpha=0.6), {"FOS_EPS_X": 0.5, "FOS_ALPHA": 1.0})
    # the other channels' boundary layers are those in force at the new alpha (0.1 at 1)
    assert cfg.alpha == 1.0 and cfg.gains.boundary == (0.5, 0.1, 0.1, 0.1, 0.1, 0.1)


def test_gains_set_together_are_checked_together():
    # each alone breaks r1 > r2 against the other's default (0.6, 0.3); together they hold
    cfg = apply_params(LoopConfig(), {"FOS_R1_Z": 0.2, "FOS_R2_Z": 0.1})
    assert (cfg.gains.r1[2], cfg.gains.r2[2]) == (0.2, 0.1)
    with pytest.raises(ValueError, match="r1 > r2"):
        apply_params(LoopConfig(), {"FOS_R1_Z": 0.2})

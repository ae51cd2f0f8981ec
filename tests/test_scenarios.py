"""Scenario runner, metrics and the fosmc-sim command line (its JSON is a contract)."""
import json
import math
import threading

import numpy as np
import pytest

from fosmc_sitl import scenarios
from fosmc_sitl.cli import main, result_json
from fosmc_sitl.metrics import Scratch, _first_above, input_metrics, settling_time, \
    tracking_metrics
from fosmc_sitl.model import Disturbance, Disturbances
from fosmc_sitl.references import spiral_trajectory
from fosmc_sitl.scenarios import hover_disturbances, run_scenario, run_scenario_metrics
from fosmc_sitl.sim import ExitStatus

AXES = ["x", "y", "z", "phi", "theta", "psi"]
INPUTS = ["u_mu", "u_phi", "u_theta", "u_psi"]


def test_tracking_metrics_of_a_known_error():
    t = np.arange(0.0, 10.0, 1e-3)
    e = np.where(t < 4.0, 0.5, 0.001)
    m = tracking_metrics(t, e, band=0.01)
    assert m["max_error"] == 0.5
    assert m["iae"] == pytest.approx(0.5 * 4.0 + 0.001 * 6.0, rel=1e-3)
    assert m["rmse"] == pytest.approx(math.sqrt((0.25 * 4 + 1e-6 * 6) / 10), rel=1e-3)
    assert m["itae"] == pytest.approx(0.5 * 8.0 + 0.001 * (50 - 8) / 1, rel=1e-3)
    assert m["settling_time"] == pytest.approx(4.0)


def test_settling_time_is_none_when_the_error_ends_outside_the_band():
    t = np.linspace(0, 1, 11)
    assert settling_time(t, np.ones(11), 0.1) is None


def test_input_metrics_of_a_sine_and_a_square_wave():
    t = np.arange(0.0, 10.0, 1e-3)
    slow = input_metrics(t, 2.0 + np.sin(2 * np.pi * 1.0 * t))
    fast = input_metrics(t, np.sign(np.sin(2 * np.pi * 50.0 * t)))
    assert slow["tv"] == pytest.approx(4 * 10, rel=1e-3)  # 4 amplitudes per period
    assert slow["energy"] == pytest.approx((4 + 0.5) * 10, rel=1e-3)
    assert slow["hf_share"] < 1e-6 and fast["hf_share"] > 0.99


def test_hover_disturbances_start_at_zero_at_their_onset():
    D = hover_disturbances().packed()
    assert D[0, 0, 3] == -10.0 and D[1, 0, 4] == 15.0 and D[2, 0, 4] == 20.0


def test_spiral_reference_is_the_flyable_reading():
    tr = spiral_trajectory()
    t = np.array([0.0, 10.0, 60.0])
    np.testing.assert_allclose(tr.position(t)[:, 0], np.sin(0.15 * t))
    np.testing.assert_allclose(tr.position(t)[:, 1], 2 * np.cos(0.2 * t), atol=1e-12)
    np.testing.assert_allclose(tr.position(t)[:, 2], 1.5 + 0.1 * t)


def test_late_from_restricts_the_metrics_window():
    r = run_scenario("hover", alpha=1.0, duration=12.0)
    whole, late = r.metrics(), r.metrics(late_from=10.0)
    assert late["metrics"]["z"]["max_error"] < 0.01 < whole["metrics"]["z"]["max_error"]
    with pytest.raises(ValueError, match="late_from=50.0"):
        r.metrics(late_from=50.0)


def test_cli_json_has_the_documented_schema(capsys):
    rc = main(["spiral", "--alpha", "1", "--duration", "25", "--late-from", "20", "--json"])
    assert rc == 0
    obj = json.loads(capsys.readouterr().out)
    assert set(obj) == {"scenario", "controller", "surface", "alpha", "dt", "duration",
                        "late_from", "exit_status", "metrics", "inputs", "final", "params"}
    assert (obj["scenario"], obj["controller"], obj["surface"]) == ("spiral", "fosmc",
                                                                    "corrected")
    assert obj["alpha"] == 1.0 and obj["dt"] == 1e-3 and obj["duration"] == 25.0
    assert obj["params"] == {}
    assert obj["late_from"] == 20.0 and obj["exit_status"] == "OK"
    assert list(obj["metrics"]) == AXES and list(obj["final"]) == AXES
    for ax in AXES:
        assert set(obj["metrics"][ax]) == {"rmse", "iae", "itae", "max_error", "settling_time"}
    assert list(obj["inputs"]) == INPUTS
    for name in INPUTS:
        assert set(obj["inputs"][name]) == {"tv", "energy", "hf_share"}
    assert obj["metrics"]["y"]["rmse"] < 0.01
    assert obj["final"]["z"] == pytest.approx(1.5 + 0.1 * 25.0, abs=0.01)


def test_cli_table_and_plot(tmp_path, capsys):
    png = tmp_path / "hover.png"
    rc = main(["hover", "--alpha", "0.6", "--duration", "8", "--compare", "--plot", str(png)])
    out = capsys.readouterr().out
    assert rc == 0 and "fosmc" in out and "twisting" in out and "settling_time" in out
    assert png.stat().st_size > 20000


@pytest.mark.parametrize("argv, title", [
    (["spiral", "--duration", "2", "--compare"],
     "spiral: fosmc (corrected surface) OK vs twisting OK, alpha = 0.6, dt = 0.001 s"),
    (["demo", "--duration", "3"],
     "spiral: fosmc (corrected surface) OK vs twisting OK, alpha = 0.6, dt = 0.001 s"),
    (["hover", "--duration", "2"],
     "hover: fosmc (corrected surface), alpha = 0.6, dt = 0.001 s, OK"),
])
def test_the_figure_draws_every_controller_flown(tmp_path, capsys, argv, title):
    """QA: --compare --plot and demo drew the first controller only, although --help says
    "write the figures" and demo's usage "FO-SMC vs twisting, one figure". One figure, each
    run in its colour: the title (kept in the PNG) and every panel name both."""
    from PIL import Image

    from fosmc_sitl import plots
    png = tmp_path / "f.png"
    assert main([*argv, "--plot", str(png)]) == 0
    assert Image.open(png).text["Title"] == title
    runs = [run_scenario(argv[0] if argv[0] != "demo" else "spiral", controller=c, duration=2.0)
            for c in (("fosmc", "twisting") if "vs" in title else ("fosmc",))]
    fig, _ = plots._figure(runs if len(runs) > 1 else runs[0])
    x_panel = fig.axes[1]
    want = ["x_d", "fosmc", "twisting"] if len(runs) > 1 else ["x_d", "x"]
    assert [line.get_label() for line in x_panel.get_lines()] == want
    if len(runs) > 1:   # the twisting line is the twisting flight's x
        np.testing.assert_array_equal(x_panel.get_lines()[2].get_ydata(), runs[1].column("x"))


def test_cli_rejects_an_invalid_order_with_the_accepted_range(capsys):
    assert main(["hover", "--alpha", "1.5"]) == 2
    assert "0 < alpha <= 1" in capsys.readouterr().err


@pytest.fixture
def flights(monkeypatch):
    """The ClosedLoop.run calls made (the real ones): what flew."""
    from fosmc_sitl.sim import ClosedLoop
    calls = []
    real = ClosedLoop.run

    def run(self, *args, **kwargs):
        calls.append(args)
        return real(self, *args, **kwargs)
    monkeypatch.setattr(ClosedLoop, "run", run)
    return calls


@pytest.mark.parametrize("argv, message", [
    (["hover", "--dt", "0"], "dt=0.0 s is outside the accepted range (0, 0.02]"),
    (["hover", "--dt", "nan"], "dt=nan s is outside the accepted range (0, 0.02]"),
    (["hover", "--duration", "inf"], "duration=inf s: expected a finite number of seconds > 0"),
    (["hover", "--duration", "-1"], "duration=-1.0 s: expected a finite number of seconds"),
    (["hover", "--late-from", "100", "--duration", "2"],
     "late_from=100.0 s is outside [0, 1.998]: the metrics need 2 samples at or after it"),
    (["hover", "--late-from", "nan"], "late_from=nan s is outside [0, 29.998]"),
    (["spiral", "--compare", "--late-from", "-1", "--duration", "1"],
     "late_from=-1.0 s is outside [0, 0.998]"),
    # a demo's own late_from is t >= 20 s or the last two thirds: only a run of fewer than 3
    # periods has no window, and is refused for its --duration (QA: "late_from=20.0 s is
    # outside [0, 2.998]" for --duration 3, an option never given)
    (["demo", "--duration", "0.002"],
     "--duration 0.002: the demo needs at least 3 periods of dt=0.001 s (0.003 s)"),
    (["demo", "--duration", "5", "--late-from", "20"], "late_from=20.0 s is outside [0, 4.998]"),
    (["hover", "--plot", "{tmp}/nodir/x.png"], "--plot {tmp}/nodir/x.png: no such directory"),
    (["hover", "--plot", "{tmp}/x.txt"], "--plot {tmp}/x.txt: matplotlib cannot write .txt "
                                         "figures (accepted: "),
    (["demo", "--plot", "{tmp}"], "--plot {tmp}: is a directory"),
    (["hover", "--duration", "1e9"], "duration=1e+09 s: at most 9.99e+07 s"),
    # an option and a parameter of the same thing that disagree: neither is dropped silently
    (["hover", "--alpha", "0.8", "--param", "FOS_ALPHA=0.5"],
     "--alpha 0.8 and FOS_ALPHA=0.5 disagree: give one of them"),
    (["hover", "--controller", "fosmc", "--param", "FOS_CTRL=1"],
     "--controller fosmc and FOS_CTRL=1 disagree"),
])
def test_cli_refuses_bad_options_in_one_line_before_anything_flies(tmp_path, capsys, flights,
                                                                   argv, message):
    argv = [a.replace("{tmp}", str(tmp_path)) for a in argv]
    assert main(argv) == 2
    out, err = capsys.readouterr()
    assert out == "" and err.count("\n") == 1
    assert err.startswith("fosmc-sim: error: " + message.replace("{tmp}", str(tmp_path)))
    assert flights == [] and list(tmp_path.iterdir()) == []


def test_the_last_late_from_the_cli_accepts_leaves_two_samples(capsys):
    """late_from = (steps - 2) dt is accepted (and its metrics are over 2 samples); the next
    float up is refused."""
    assert main(["hover", "--duration", "0.501", "--dt", "0.003", "--late-from",
                 repr(165 * 0.003), "--json"]) == 0
    obj = json.loads(capsys.readouterr().out)
    assert obj["duration"] == 167 * 0.003 and obj["metrics"]["z"]["rmse"] is not None
    assert main(["hover", "--duration", "0.501", "--dt", "0.003", "--late-from",
                 repr(float(np.nextafter(165 * 0.003, 1.0)))]) == 2
    assert "is outside [0, 0.495]" in capsys.readouterr().err


def test_help_shows_the_default_durations_readably():
    from fosmc_sitl.cli import _parser
    from fosmc_sitl.scenarios import DEFAULT_DURATION
    text = " ".join(_parser().format_help().split())
    assert "{" not in text.split("--duration DURATION")[1].split("--dt")[0]
    assert (f"seconds (default: hover {DEFAULT_DURATION['hover']:g} s, spiral "
            f"{DEFAULT_DURATION['spiral']:g} s, demo 60 s)") in text


def test_demo_prints_the_comparison_and_writes_the_figure(tmp_path, capsys):
    png = tmp_path / "demo.png"
    assert main(["demo", "--duration", "25", "--plot", str(png)]) == 0
    out = capsys.readouterr().out
    # 25 s is shorter than the 60 s whose t >= 20 s the demo reports: its last two thirds
    assert "fosmc" in out and "twisting" in out and "t >= 8.33333 s" in out
    assert png.stat().st_size > 20000


# ---- the metrics-only flight (fosmc-sim without --plot) equals the logged one bit for bit ----
@pytest.fixture
def small_chunks(monkeypatch):
    """Chunks of 700 periods: a 3 s run crosses four chunk boundaries and ends mid-chunk."""
    monkeypatch.setattr(scenarios, "_CHUNK", 700)


@pytest.mark.parametrize("scenario, alpha, late", [("spiral", 0.6, None), ("spiral", 0.6, 1.3),
                                                   ("hover", 1.0, None), ("hover", 0.8, 2.0)])
def test_metrics_only_flight_equals_the_logged_one_bit_for_bit(small_chunks, scenario, alpha,
                                                               late):
    full = run_scenario(scenario, alpha=alpha, duration=3.0)
    lean = run_scenario_metrics(scenario, alpha=alpha, duration=3.0)
    assert lean.status is full.status is ExitStatus.OK and lean.steps == full.steps == 3000
    assert result_json(lean, late) == result_json(full, late)  # == on floats: every bit
    np.testing.assert_array_equal(lean.t, full.t)
    np.testing.assert_array_equal(lean.inputs[2], full.column("u_theta"))


@pytest.mark.parametrize("config, status", [
    (dict(disturbances=Disturbances(z=(Disturbance("constant", 1e6),))), ExitStatus.DIVERGED),
    (dict(horizon=2.2), ExitStatus.HORIZON)])
def test_metrics_only_flight_stops_where_the_logged_one_does(small_chunks, config, status):
    full = run_scenario("hover", alpha=1.0, duration=3.0, **config)
    lean = run_scenario_metrics("hover", alpha=1.0, duration=3.0, **config)
    assert lean.status is full.status is status
    assert 2 <= lean.steps == full.steps < 3000
    assert result_json(lean, None) == result_json(full, None)


def test_a_non_finite_chunk_makes_the_whole_run_non_finite():
    ok, nf = ExitStatus.OK, ExitStatus.NONFINITE_CONTROL
    assert scenarios._run_status(ok, False) is ok
    assert scenarios._run_status(ok, True) is nf
    assert scenarios._run_status(nf, False) is nf
    assert scenarios._run_status(ExitStatus.DIVERGED, True) is ExitStatus.DIVERGED


def test_cli_json_is_the_logged_runs_json(capsys):
    """fosmc-sim --json (the metrics-only flight) prints run_scenario's result_json."""
    assert main(["spiral", "--duration", "4", "--late-from", "1", "--json"]) == 0
    printed = json.loads(capsys.readouterr().out)
    logged = json.loads(json.dumps(result_json(run_scenario("spiral", duration=4.0), 1.0)))
    assert printed == logged


@pytest.mark.parametrize("n, dt", [(600000, 1e-3), (1001, 1e-3), (6, 0.1), (999, 0.0025),
                                   (20, 0.3)])
def test_first_bin_above_the_cut_is_rfftfreqs_searchsorted(n, dt):
    freq = np.fft.rfftfreq(n, dt)
    # every bin itself (the boundary cases), its neighbours, and cuts outside the bins
    cuts = [*freq, *np.nextafter(freq, np.inf), *np.nextafter(freq, -np.inf), 5.0, -1.0,
            1e9, float("nan")]
    got = [_first_above(n, dt, f) for f in cuts]
    want = [int(np.searchsorted(freq, f, side="right")) for f in cuts]
    assert got == want


def test_metrics_with_scratch_equal_metrics_without():
    rng = np.random.default_rng(3)
    t = np.arange(5000) * 1e-3
    scratch = Scratch(t.size)
    for _ in range(3):  # the scratch holds the previous signal's values: they must not leak
        e, u = rng.normal(size=t.size), rng.normal(size=t.size) + 2.0
        assert tracking_metrics(t, e, 0.5, scratch) == tracking_metrics(t, e, 0.5)
        assert input_metrics(t, u, scratch=scratch) == input_metrics(t, u)


def test_scratch_of_another_length_is_refused():
    t = np.arange(100) * 1e-3
    with pytest.raises(ValueError, match="scratch for 99 samples given for a signal of 100"):
        tracking_metrics(t, np.ones(100), 0.1, Scratch(99))


def test_fosmc_sim_process_prints_the_json_and_exits_with_mains_code():
    """`python -m fosmc_sitl.cli` runs cli.console (the fosmc-sim entry point) as a process."""
    import subprocess
    import sys
    cmd = [sys.executable, "-m", "fosmc_sitl.cli", "hover"]
    ok = subprocess.run(cmd + ["--duration", "2", "--json"], capture_output=True, text=True,
                        timeout=120)
    assert ok.returncode == 0
    assert json.loads(ok.stdout) == json.loads(json.dumps(
        result_json(run_scenario("hover", duration=2.0), None)))
    bad = subprocess.run(cmd + ["--alpha", "2"], capture_output=True, text=True, timeout=120)
    assert bad.returncode == 2 and "0 < alpha <= 1" in bad.stderr


@pytest.mark.parametrize("late", [None, 1.3])
def test_metrics_computed_with_the_helper_thread_equal_those_of_one_thread(monkeypatch, late):
    """_metrics hands a long run's input metrics to a helper thread (70 s: 70,000 samples,
    past _THREADED_FROM): every number has the bits one thread gives."""
    run = run_scenario_metrics("spiral", duration=70.0)
    assert run.steps >= scenarios._THREADED_FROM
    shared = run.metrics(late)
    monkeypatch.setattr(scenarios, "_THREADED_FROM", 10 ** 9)
    alone = run.metrics(late)
    assert json.dumps(shared) == json.dumps(alone)  # key order and every bit


def test_an_error_in_the_helper_thread_reaches_the_caller(monkeypatch):
    """An input the helper thread fails on raises in the caller, as it would in one thread
    (the caller's tracking metrics wait here until the helper has taken an input)."""
    monkeypatch.setattr(scenarios, "_THREADED_FROM", 2)
    t = np.arange(1000) * 1e-3
    taken = threading.Event()

    def inputs(j):
        if threading.current_thread() is not threading.main_thread():
            taken.set()
            raise FloatingPointError(f"input {j} is unreadable")
        return np.sin(t)

    def error(i, out):
        assert taken.wait(30.0)
        return np.cos(t)

    with pytest.raises(FloatingPointError, match="input 0 is unreadable"):
        scenarios._metrics(t, error, inputs, np.zeros(6), None)


def test_fosmc_sim_process_writes_its_whole_figure_before_it_exits(tmp_path):
    """A flight process ends with os._exit once its output is flushed: the figure it wrote
    and its table are whole (stdout a pipe, block-buffered as in a user's shell)."""
    import os
    import subprocess
    import sys
    png = tmp_path / "hover.png"
    env = {k: v for k, v in os.environ.items() if k != "PYTHONUNBUFFERED"}
    done = subprocess.run([sys.executable, "-m", "fosmc_sitl.cli", "hover", "--duration", "2",
                           "--plot", str(png)], capture_output=True, text=True, timeout=300,
                          env=env)
    assert done.returncode == 0, done.stderr
    assert done.stdout.startswith("hover fosmc (corrected) alpha=0.6 dt=0.001: OK")
    assert done.stdout.rstrip().splitlines()[-1].startswith("u_psi")
    data = png.read_bytes()
    assert data[:8] == b"\x89PNG\r\n\x1a\n" and data[-8:] == b"IEND\xaeB`\x82"
    assert len(data) > 20000


@pytest.mark.parametrize("argv", [["hover", "--param", "UNC_MASS=abc"],
                                  ["hover", "--controller", "xx"], ["sweep", "spec.yaml"]])
def test_cli_argument_errors_are_one_line_too(capsys, argv):
    """argparse's own errors (a bad type, a bad choice, a missing option) print one line, not
    the usage block above it."""
    with pytest.raises(SystemExit) as info:
        main(argv)
    assert info.value.code == 2
    err = capsys.readouterr().err
    assert err.count("\n") == 1 and err.startswith("fosmc-sim") and "--help" in err


def test_an_option_and_its_parameter_that_agree_fly(capsys):
    assert main(["hover", "--alpha", "0.5", "--param", "FOS_ALPHA=0.5", "--duration", "0.05",
                 "--json"]) == 0
    assert json.loads(capsys.readouterr().out)["alpha"] == 0.5


# ---- QA round 41 (fosmc-sim's flags) ----
def test_a_duration_whose_signals_cannot_fit_is_refused_before_anything_is_allocated(
        capsys, flights, monkeypatch):
    """9e7 s (under the 9.99e7 s horizon) at dt = 1 ms is 9e10 periods: more than any
    machine's memory. Refused in one line with the longest duration that fits, before a loop
    is built or an array allocated (QA: numpy's ArrayMemoryError after the flight's set-up)."""
    import os
    import time

    from fosmc_sitl.sim import ClosedLoop
    built = []
    real_init = ClosedLoop.__init__
    monkeypatch.setattr(ClosedLoop, "__init__",
                        lambda self, *a, **k: built.append(a) or real_init(self, *a, **k))
    memory = os.sysconf("SC_PHYS_PAGES") * os.sysconf("SC_PAGE_SIZE")
    for argv, per_period, what in (
            (["hover", "--duration", "9e7"], 180, "(its metrics' signals)"),
            (["spiral", "--duration", "9e7", "--compare"], 360, "(2 runs' metrics' signals)"),
            (["hover", "--duration", "9e7", "--plot", "x.png"], 380, "(its log)"),
            (["demo", "--duration", "9e7"], 760, "(2 runs' logs)")):
        t0 = time.monotonic()
        assert main(argv) == 2
        assert time.monotonic() - t0 < 1.0
        out, err = capsys.readouterr()
        assert out == "" and err.count("\n") == 1
        assert err.startswith(f"fosmc-sim: error: duration=9e+07 s at dt=0.001 s needs "
                              f"{9e10 * per_period / 2**30:.3g} GiB {what} and this machine "
                              f"has {memory / 2**30:.3g} GiB: at most "
                              f"{memory // per_period * 1e-3:.4g} s at this dt"), err
    assert flights == [] and built == []
    # the longest stated fits, a period more does not (the numbers the message gives)
    longest = memory // 180 * 1e-3
    scenarios.check_memory(longest, 1e-3)
    with pytest.raises(ValueError, match="at most"):
        scenarios.check_memory(longest + 2e-3, 1e-3)


def test_the_memory_check_leaves_a_duration_that_is_no_run_to_its_own_message(capsys):
    for argv, message in ((["hover", "--duration", "1e9"], "duration=1e+09 s: at most"),
                          (["hover", "--duration", "9e7", "--dt", "0"], "dt=0.0 s is outside")):
        assert main(argv) == 2
        assert capsys.readouterr().err.startswith("fosmc-sim: error: " + message)


@pytest.mark.parametrize("choose", [["--param", "FOS_CTRL=1"], ["--params", "{file}"],
                                    ["--controller", "twisting"]])
def test_compare_flies_the_other_controller_however_the_first_is_chosen(tmp_path, capsys,
                                                                        choose):
    """twisting chosen by --controller, by --param FOS_CTRL=1 or by a --params file's
    FOS_CTRL 1: --compare flies fosmc beside it (QA: FOS_CTRL=1 --compare flew twisting
    twice), each run equal to its own standalone flight."""
    f = tmp_path / "ctrl.params"
    f.write_text("FOS_CTRL 1\n")
    choose = [a.replace("{file}", str(f)) for a in choose]
    assert main(["hover", "--duration", "1.5", "--compare", "--json", *choose]) == 0
    both = json.loads(capsys.readouterr().out)
    assert [o["controller"] for o in both] == ["twisting", "fosmc"]
    for obj, controller in zip(both, ("twisting", "fosmc")):
        assert main(["hover", "--duration", "1.5", "--json", "--controller", controller]) == 0
        alone = json.loads(capsys.readouterr().out)
        assert obj["metrics"] == alone["metrics"] and obj["inputs"] == alone["inputs"]
    assert both[1]["params"] == {}      # the other run flies without the chosen FOS_CTRL


def test_a_qgc_file_saved_from_the_vehicle_loads_its_science_part(tmp_path, capsys):
    """The vehicle's own names in a --params file (QGC's SYSID COMPID NAME VALUE TYPE lines:
    MAV_SYS_ID, PX4's COM_*, the ArduPilot personality's SYSID_THISMAV and SR0_*) are passed
    over silently, as fosmc-sitl passes over MAV_SYS_ID; a name neither knows is refused
    (QA: "MAV_SYS_ID: no such parameter")."""
    qgc = tmp_path / "qgc.params"
    qgc.write_text("# Onboard parameters for Vehicle 1\n"
                   "1\t1\tFOS_K1_Z\t2.5\t9\n1\t1\tMAV_SYS_ID\t1\t6\n"
                   "1\t1\tCOM_DL_LOSS_T\t10\t9\n1\t1\tSYSID_THISMAV\t1\t6\n"
                   "1\t1\tSR0_POSITION\t50\t6\n1\t1\tCOM_OBL_ACT\t0\t6\n")
    assert main(["hover", "--duration", "0.05", "--json", "--params", str(qgc)]) == 0
    out, err = capsys.readouterr()
    assert json.loads(out)["params"] == {"FOS_K1_Z": 2.5} and err == ""
    bad = tmp_path / "bad.params"
    bad.write_text("FOS_K1_Z 2.5\nMAV_SYS_ID 1\nNOSUCH_NAME 1\n")
    assert main(["hover", "--duration", "0.05", "--params", str(bad)]) == 2
    err = capsys.readouterr().err
    assert err.startswith("fosmc-sim: error: NOSUCH_NAME: no such parameter") and \
        err.count("\n") == 1
    # --param is the science's only: a vehicle name there is still refused
    assert main(["hover", "--duration", "0.05", "--param", "MAV_SYS_ID=1"]) == 2
    assert "MAV_SYS_ID: no such parameter" in capsys.readouterr().err


@pytest.mark.parametrize("argv, message", [
    (["hover", "--plot", ""], "--plot '': an empty path; give a file name such as FILE.png"),
    (["demo", "--plot", ""], "--plot '': an empty path; give a file name such as FILE.png"),
    (["hover", "--params", ""], "--params '': an empty path; give a parameter file"),
])
def test_an_empty_path_is_refused_and_nothing_is_written(tmp_path, monkeypatch, capsys,
                                                         flights, argv, message):
    """QA: --plot "" flew, wrote nothing and exited 0."""
    monkeypatch.chdir(tmp_path)
    assert main(argv + ["--duration", "0.05"]) == 2
    out, err = capsys.readouterr()
    assert out == "" and err == f"fosmc-sim: error: {message}\n"
    assert flights == [] and list(tmp_path.iterdir()) == []


@pytest.mark.parametrize("option", [["--alpha", "1"], ["--json"], ["--controller", "fosmc"],
                                    ["--surface", "printed"], ["--compare"],
                                    ["--param", "UNC_MASS=1.1"]])
def test_demo_refuses_the_options_it_does_not_use(tmp_path, capsys, option):
    """QA: demo --alpha 1 --json flew alpha = 0.6 and printed its table, exit 0 (only --param
    was refused). Every option demo does not use is one line and exit 2, nothing flown."""
    png = tmp_path / "demo.png"
    assert main(["demo", "--duration", "3", *option, "--plot", str(png)]) == 2
    out, err = capsys.readouterr()
    name = "--param/--params apply" if option[0] == "--param" else f"{option[0]} applies"
    assert out == "" and err == (
        f"fosmc-sim: error: {name} to hover and spiral, not demo (it flies FO-SMC against "
        "twisting at alpha = 0.6; demo takes --duration, --dt, --late-from, --plot)\n")
    assert not png.exists()


def test_a_short_demo_reports_its_last_two_thirds(tmp_path, capsys):
    """As fosmc-gcs demo (gcs_tools.demo.late_from): t >= 20 s, or the last two thirds of a
    shorter spiral: 1 s of a 3 s one, the metrics of that window."""
    png = tmp_path / "demo.png"
    assert main(["demo", "--duration", "3", "--plot", str(png)]) == 0
    out = capsys.readouterr().out
    assert "metrics over t >= 1 s\n" in out and png.exists()
    fo = run_scenario("spiral", alpha=0.6, duration=3.0)
    assert f"{fo.metrics(1.0)['metrics']['x']['rmse']:.3e}" in out


@pytest.mark.parametrize("argv", [["hover", "--duration", "1"], ["spiral", "--duration", "1"],
                                  ["demo", "--duration", "3"]])
def test_a_reader_that_goes_away_ends_fosmc_sim_quietly(tmp_path, argv):
    """QA: fosmc-sim hover | head -1 ended with BrokenPipeError's traceback, exit 1. As a
    Unix tool killed by SIGPIPE: nothing on stderr, exit 141 (128 + SIGPIPE). The pipe's
    reader is closed before the flight ends, so every write meets it closed."""
    import subprocess
    import sys
    if argv[0] == "demo":
        argv = argv + ["--plot", str(tmp_path / "demo.png")]
    p = subprocess.Popen([sys.executable, "-m", "fosmc_sitl.cli", *argv],
                         stdout=subprocess.PIPE, stderr=subprocess.PIPE)
    p.stdout.close()
    err = p.stderr.read().decode()
    assert p.wait(timeout=120) == 141 and err == ""


def test_help_states_the_dt_default():
    from fosmc_sitl.cli import _parser
    text = " ".join(_parser().format_help().split())
    assert "--dt DT control period = step (s, default 0.001)" in text


def test_a_binary_params_file_is_named_and_said_not_to_be_text(tmp_path, capsys):
    """QA: "'utf-8' codec can't decode byte 0xff..." without the file's name."""
    f = tmp_path / "blob.params"
    f.write_bytes(b"FOS_K1_Z 2\n\xff\xfe\x00\x01")
    assert main(["hover", "--params", str(f)]) == 2
    assert capsys.readouterr().err == (f"fosmc-sim: error: --params {f}: not a text "
                                       "parameter file (byte 0xff at offset 11 is not "
                                       "UTF-8)\n")


def test_a_run_of_one_period_is_refused_where_its_config_is_made():
    """Review: scenario_config stopped checking the two periods a run needs (the CLI still
    refused it later), so scenario_defaults took a one-period hover."""
    from fosmc_sitl.scenarios import scenario_config
    with pytest.raises(ValueError, match="shorter than two steps"):
        scenario_config("hover", duration=0.001)

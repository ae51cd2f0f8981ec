"""fosmc-sim sweep / tune on a real Dask LocalCluster, with real files (short flights)."""
import csv
import json
import math
import os
import re
import subprocess
import sys
import textwrap
import time

import numpy as np
import pytest
import xarray as xr

from fosmc_sitl import __version__, cli
from fosmc_sitl.sweep import VARIABLES

pytestmark = pytest.mark.serial   # dev.py test runs it alone (see pyproject.toml)

SPEC = textwrap.dedent("""\
    scenario: hover
    duration: 2
    late_from: 1.5
    fixed: {FOS_ALPHA: 0.6}
    grid:
      UNC_MASS: [0.9, 1.2]
      DIST_Z_AMP: [0.2, 2.0]
    random:
      samples: 2
      seed: 5
      UNC_INERTIA: {uniform: [0.7, 1.3]}
    success_m: 0.328   # between the late z errors of the two masses (0.3274, 0.3293 m)
    """)


@pytest.fixture(scope="module")
def scheduler():
    """A real two-process LocalCluster (one thread each), shared by this module's tests."""
    from distributed import LocalCluster
    with LocalCluster(n_workers=2, threads_per_worker=1, processes=True,
                      dashboard_address=":0") as lc:
        yield lc.scheduler_address


def _write(tmp_path, text, name="spec.yaml"):
    p = tmp_path / name
    p.write_text(text)
    return str(p)


def _sweep(spec_path, out, scheduler, *extra):
    return cli.main(["sweep", spec_path, "--out", str(out), "--scheduler", scheduler,
                     "--no-progress", *extra])


@pytest.fixture(scope="module")
def swept(scheduler, tmp_path_factory):
    d = tmp_path_factory.mktemp("sweep")
    spec = _write(d, SPEC)
    assert _sweep(spec, d / "out", scheduler, "--chunk", "3") == 0
    return d / "out", xr.open_dataset(d / "out" / "results.nc", engine="scipy").load()


def test_results_have_the_documented_dims_coords_variables_and_attributes(swept):
    _, ds = swept
    assert list(ds["rmse_x"].dims) == ["UNC_MASS", "DIST_Z_AMP", "sample"]
    assert ds["rmse_x"].shape == (2, 2, 2)
    assert list(ds["UNC_MASS"].values) == [0.9, 1.2]
    assert list(ds["DIST_Z_AMP"].values) == [0.2, 2.0]
    draws = ds["UNC_INERTIA"]
    assert draws.dims == ("sample",) and np.all((draws > 0.7) & (draws < 1.3))
    expected = {f"{m}_{a}" for m in ("rmse", "iae", "itae", "max_error", "settling_time")
                for a in ("x", "y", "z", "phi", "theta", "psi")} | \
        {f"{m}_{i}" for m in ("tv", "energy", "hf_share")
         for i in ("u_mu", "u_phi", "u_theta", "u_psi")} | {"exit_status", "success"}
    assert set(ds.data_vars) == expected
    assert ds["success"].dtype == bool and set(np.unique(ds["exit_status"])) == {"OK"}
    assert ds.attrs["spec"] == SPEC and ds.attrs["fosmc_sitl_version"] == __version__


def test_the_units_of_results_are_those_of_the_metrics(swept):
    """QA: the torque energies (the integral of u^2 dt, u in N m) said N m^2 s."""
    _, ds = swept
    units = {v: ds[v].attrs["units"] for v in VARIABLES}
    assert units["energy_u_mu"] == "N^2 s"
    assert units["energy_u_phi"] == units["energy_u_theta"] == units["energy_u_psi"] == \
        "N^2 m^2 s"
    assert units["tv_u_psi"] == "N m" and units["itae_z"] == "m s^2"
    assert units["iae_phi"] == "rad s" and units["settling_time_x"] == "s"
    assert units["hf_share_u_mu"] == "1"


def test_success_is_ok_and_the_late_max_error_under_success_m(swept):
    _, ds = swept
    err = np.maximum(np.maximum(ds.max_error_x, ds.max_error_y), ds.max_error_z)
    assert np.array_equal(ds["success"].values, (err < 0.328).values & (ds.exit_status == "OK"))
    assert 0 < int(ds["success"].sum()) < ds["success"].size   # the threshold splits this grid


def test_a_sweep_point_equals_the_standalone_fosmc_sim(swept):
    _, ds = swept
    point = ds.sel(UNC_MASS=1.2, DIST_Z_AMP=2.0, sample=1)
    inertia = float(point["UNC_INERTIA"])
    proc = subprocess.run(
        [sys.executable, "-m", "fosmc_sitl.cli", "hover", "--json", "--duration", "2",
         "--late-from", "1.5", "--param", "FOS_ALPHA=0.6", "--param", "UNC_MASS=1.2",
         "--param", "DIST_Z_AMP=2.0", "--param", f"UNC_INERTIA={inertia!r}"],
        capture_output=True, text=True, check=True)
    obj = json.loads(proc.stdout)
    assert obj["params"]["UNC_INERTIA"] == inertia
    assert str(point["exit_status"].values) == obj["exit_status"]
    compared = 0
    for var in VARIABLES:
        metric, target = _split(var)
        ref = (obj["metrics"] if target in obj["metrics"] else obj["inputs"])[target][metric]
        got = float(point[var])
        if ref is None:
            assert math.isnan(got), var
        else:
            assert got == pytest.approx(ref, rel=1e-12, abs=0.0), var
            compared += 1
    assert compared >= 40


def _split(var):
    for m in ("max_error", "settling_time", "hf_share", "rmse", "iae", "itae", "tv", "energy"):
        if var.startswith(m + "_"):
            return m, var[len(m) + 1:]
    raise AssertionError(var)


def test_a_rerun_flies_only_the_missing_runs(swept, scheduler, tmp_path):
    out, before = swept
    parts = sorted((out / "parts").glob("part-*.npz"))
    assert len(parts) == 3                              # 8 runs in chunks of 3
    victim = parts[1]
    kept = {p.name: p.stat().st_mtime_ns for p in parts if p != victim}
    with np.load(victim) as z:
        lost = sorted(z["index"].tolist())
    victim.unlink()
    assert _sweep(_write(tmp_path, SPEC), out, scheduler, "--chunk", "3") == 0
    now = sorted((out / "parts").glob("part-*.npz"))
    new = [p for p in now if p.name not in kept]
    assert {p.name: p.stat().st_mtime_ns for p in now if p.name in kept} == kept
    assert len(new) == 1
    with np.load(new[0]) as z:
        assert sorted(z["index"].tolist()) == lost
    after = xr.open_dataset(out / "results.nc", engine="scipy").load()
    for var in VARIABLES:
        np.testing.assert_array_equal(after[var].values, before[var].values)


def test_a_part_cut_short_is_flown_again_and_its_temp_file_is_never_read(scheduler,
                                                                         tmp_path, capsys):
    """QA: a kill during np.savez left part-...-N.tmp.npz, which the resume's part-*.npz
    matched: BadZipFile, a traceback, exit 1. The temp name is one resume does not read
    (and removes), and a part that is not whole is removed in one line and flown again."""
    from fosmc_sitl import sweep
    text = "scenario: hover\nduration: 1\ngrid: {UNC_MASS: [0.8, 0.9, 1.0, 1.1]}\n"
    out = tmp_path / "out"
    assert _sweep(_write(tmp_path, text), out, scheduler, "--chunk", "2") == 0
    before = xr.open_dataset(out / "results.nc", engine="scipy").load()
    parts = out / "parts"
    first, second = sorted(parts.glob("part-*.npz"))
    # an interrupt between the write and the rename: the writer's own temp file is left
    with np.load(first) as z:
        saved = (z["index"], z["values"], list(z["status"]))
    with pytest.MonkeyPatch.context() as mp:
        mp.setattr(sweep.os, "replace", lambda *a: (_ for _ in ()).throw(KeyboardInterrupt))
        with pytest.raises(KeyboardInterrupt):
            sweep._save_part(parts, *saved)
    left = [p for p in parts.iterdir() if p.name not in (first.name, second.name)]
    assert len(left) == 1 and not left[0].match("part-*.npz")
    # the QA's case: the old temp name, 300 bytes of a part, and the part itself gone
    (parts / (second.stem + ".tmp.npz")).write_bytes(second.read_bytes()[:300])
    second.unlink()
    (out / "results.nc").unlink()
    capsys.readouterr()
    assert _sweep(_write(tmp_path, text), out, scheduler, "--chunk", "2") == 0
    err = capsys.readouterr().err
    assert err == (f"fosmc-sim sweep: {parts / (second.stem + '.tmp.npz')} is not a whole "
                   "part (BadZipFile: File is not a zip file); removed, its runs fly again\n")
    assert sorted(p.name for p in parts.iterdir()) == [first.name, second.name]
    after = xr.open_dataset(out / "results.nc", engine="scipy").load()
    for var in VARIABLES:
        np.testing.assert_array_equal(after[var].values, before[var].values)


def test_a_dir_of_another_spec_is_refused(swept, scheduler, tmp_path, capsys):
    out, _ = swept
    rc = _sweep(_write(tmp_path, SPEC.replace("seed: 5", "seed: 6")), out, scheduler)
    err = capsys.readouterr().err
    assert rc == 2 and "holds a sweep of another SPEC" in err and err.count("\n") == 1


def test_failed_flights_are_data_and_compare_adds_the_twisting_runs(scheduler, tmp_path):
    # r1 <= r2 is refused by the science: REFUSED runs, exit 0 (r2 = 2 is refused with the
    # default r1 = 0.6 alone, yet flies with r1 = 5: a grid may pair values valid together)
    spec = _write(tmp_path, textwrap.dedent("""\
        scenario: hover
        duration: 1
        compare: true
        grid:
          FOS_R1_Z: [0.4, 5.0]
          FOS_R2_Z: [0.3, 0.5, 2.0]
        """))
    assert _sweep(spec, tmp_path / "out", scheduler) == 0
    ds = xr.open_dataset(tmp_path / "out" / "results.nc", engine="scipy").load()
    assert list(ds["controller"].values) == ["fosmc", "twisting"]
    assert ds["success"].dims == ("controller", "FOS_R1_Z", "FOS_R2_Z")
    status = ds["exit_status"].sel(FOS_R1_Z=0.4, FOS_R2_Z=0.5).values
    assert list(status) == ["REFUSED", "REFUSED"]
    assert not ds["success"].sel(FOS_R1_Z=0.4, FOS_R2_Z=0.5).any()
    assert np.isnan(ds["rmse_z"].sel(FOS_R1_Z=0.4, FOS_R2_Z=0.5)).all()
    assert (ds["exit_status"].sel(FOS_R1_Z=5.0) == "OK").all()
    assert (ds["exit_status"].sel(FOS_R1_Z=0.4, FOS_R2_Z=2.0) == "REFUSED").all()
    # twisting flies with other inputs than FO-SMC on the same point
    tw, fo = (float(ds["tv_u_mu"].sel(controller=c, FOS_R1_Z=5.0, FOS_R2_Z=0.3))
              for c in ("twisting", "fosmc"))
    assert tw != fo
    assert (tmp_path / "out" / "robustness.png").stat().st_size > 10_000


def test_a_flight_that_diverges_before_late_from_is_diverged_not_refused(scheduler,
                                                                        tmp_path):
    """QA: twisting at mass 0.5 diverges after 406 s (fosmc-sim hover --controller twisting
    --param UNC_MASS=0.5 --duration 420 --late-from 410 says so, exit 1): the sweep stored
    it as REFUSED (the late_from check's ValueError taken for the science's refusal). Its
    status is DIVERGED, its metrics NaN (none over t >= 410 s)."""
    spec = _write(tmp_path, "scenario: hover\nduration: 420\nlate_from: 410\n"
                            "controller: twisting\ngrid: {UNC_MASS: [0.5, 1.0]}\n")
    assert _sweep(spec, tmp_path / "out", scheduler) == 0
    ds = xr.open_dataset(tmp_path / "out" / "results.nc", engine="scipy").load()
    assert list(ds["exit_status"].values) == ["DIVERGED", "OK"]
    assert np.isnan(ds["rmse_z"].sel(UNC_MASS=0.5)) and ds["rmse_z"].sel(UNC_MASS=1.0) < 0.01
    assert list(ds["success"].values) == [False, True]


@pytest.mark.parametrize("text", [
    "scenario: hover\nduration: 1\ngrid: {UNC_MASS: [0.8, 1.0, 1.2]}\n",
    "scenario: hover\nduration: 1\ngrid: {UNC_MASS: [1.0]}\n",
    "scenario: spiral\nduration: 1\ncompare: true\ngrid: {UNC_MASS: [0.8, 1.2]}\n",
])
def test_a_sweep_of_one_grid_dimension_draws_its_figure_and_prints_its_summary(
        scheduler, tmp_path, capsys, text):
    """The most basic sweep: one grid name (even one value), nothing else to reduce over."""
    from fosmc_sitl.sweep import _by_param, load_sweep_spec, position_error
    out = tmp_path / "out"
    if "0.8, 1.0, 1.2" in text:   # as the user runs it: an embedded cluster of one worker
        rc = cli.main(["sweep", _write(tmp_path, text), "--out", str(out), "--workers", "1",
                       "--no-progress"])
    else:
        rc = _sweep(_write(tmp_path, text), out, scheduler)
    assert rc == 0
    printed = capsys.readouterr().out
    assert (out / "robustness.png").stat().st_size > 10_000
    ds = xr.open_dataset(out / "results.nc", engine="scipy").load()
    spec = load_sweep_spec(text)
    for controller in spec.controllers:
        sub = ds.sel(controller=controller) if spec.compare else ds
        x, rate, q50, q90 = _by_param(sub, "UNC_MASS", list(sub["success"].dims))
        err = position_error(sub).values
        assert list(x) == spec.grid["UNC_MASS"]
        assert np.array_equal(rate, sub["success"].values.astype(float))
        assert np.array_equal(q50, err) and np.array_equal(q90, err)
        lines = printed.splitlines()
        block = lines.index(next(r for r in lines if r.startswith(f"{controller} ")))
        for k, (v, e) in enumerate(zip(x, err)):   # the controller's row of each value
            row = lines[block + 1 + k].split()
            assert row[:2] == [f"UNC_MASS={v:g}", "1"] and row[4:7] == [f"{e:.3e}"] * 3
    assert f"wrote {out / 'results.nc'} and {out / 'robustness.png'}" in printed


@pytest.mark.parametrize("text, message", [
    ("scenario: hover\ngrid: {UNC_MASS: [1.0]}\nsamplez: 3\n", "unknown key 'samplez'"),
    ("scenario: hover\ngrid: {UNC_MAS: [1.0]}\n", "UNC_MAS: no such parameter"),
    ("scenario: hover\ngrid: {UNC_MASS: [1.0, 3.0]}\n", "UNC_MASS: 3 outside [0.5, 2]"),
    ("scenario: hover\nfixed: {FOS_K3_Z: -1}\ngrid: {UNC_MASS: [1.0]}\n",
     "FOS_K3_Z: -1 outside [0, 10000]"),
    ("scenario: hover\nfixed: {FOS_R2_Z: 2.0}\ngrid: {UNC_MASS: [1.0]}\n",
     "fixed: twisting gains r1[z]=0.6 and r2[z]=2.0: r1 > r2 is required"),
    ("scenario: hover\ngrid: {}\n", "grid is empty"),
    ("scenario: hover\ngrid: {UNC_MASS: []}\n", "expected a non-empty list"),
    ("scenario: hover\nrandom: {samples: 2000000, UNC_MASS: {uniform: [0.9, 1.1]}}\n",
     "2,000,000 runs is more than 1,000,000; pass --yes"),
    ("scenario: hover\nrandom: {samples: 50, seed: 1, UNC_MASS: {normal: [1.0, 1.0]}}\n",
     "outside [0.5, 2]"),
    ("scenario: hoover\ngrid: {UNC_MASS: [1.0]}\n", "scenario 'hoover' is not one of"),
    ("scenario: hover\nduration: 2\nlate_from: 1.999\ngrid: {UNC_MASS: [1.0]}\n",
     "late_from=1.999 s is outside [0, 1.998]: the metrics need 2 samples at or after it"),
    ("scenario: hover\nlate_from: .nan\ngrid: {UNC_MASS: [1.0]}\n",
     "late_from: nan is not a finite number"),
    ("scenario: hover\ngrid:\n  UNC_MASS: [%s]\n  UNC_INERTIA: [%s]\n"
     % (", ".join(str(0.5 + i * 1e-3) for i in range(1001)),
        ", ".join(str(0.5 + i * 1e-3) for i in range(1000))),
     "1,001,000 runs is more than 1,000,000; pass --yes"),
    # FOS_CTRL flies its controller whatever the run is labelled: only a value that agrees
    # with `controller` (as fosmc-sim --controller with --param FOS_CTRL) (QA)
    ("scenario: hover\ncontroller: twisting\nfixed: {FOS_CTRL: 0}\ngrid: {UNC_MASS: [1.0]}\n",
     "SPEC: controller: twisting and fixed FOS_CTRL=0 disagree: give one of them "
     "(controller: fosmc | twisting; compare: true for both)"),
    ("scenario: hover\nfixed: {FOS_CTRL: 1}\ngrid: {UNC_MASS: [1.0]}\n",
     "SPEC: controller: fosmc (the default) and fixed FOS_CTRL=1 disagree"),
    ("scenario: hover\ngrid: {FOS_CTRL: [0, 1]}\n",
     "SPEC: controller: fosmc (the default) and grid FOS_CTRL=1 disagree"),
    ("scenario: hover\ncompare: true\ngrid: {FOS_CTRL: [0, 1]}\n",
     "SPEC: compare: true and grid FOS_CTRL=0 disagree: give one of them"),
    ("scenario: hover\ncompare: true\nfixed: {FOS_CTRL: 0}\ngrid: {UNC_MASS: [1.0]}\n",
     "SPEC: compare: true and fixed FOS_CTRL=0 disagree"),
    ("scenario: hover\nrandom: {samples: 2, FOS_CTRL: {uniform: [0, 1]}}\n",
     "SPEC: random: FOS_CTRL is not drawn: set the controller with controller: fosmc | "
     "twisting; compare: true for both"),
    # a flight is deterministic: samples with nothing drawn is one run N times (it flew them
    # all, then plot_robustness crashed on a figure of no columns, exit 1) (QA)
    ("scenario: hover\nrandom: {samples: 2, seed: 1}\n",
     "SPEC: random: no parameter to draw: give NAME: {uniform: [low, high]} or {normal: "
     "[mean, std]}"),
    ("scenario: hover\ngrid: {UNC_MASS: [1.0]}\nrandom: {samples: 2}\n",
     "SPEC: random: no parameter to draw"),
    # a key given twice was taken last, silently: this swept UNC_INERTIA alone (QA)
    ("scenario: hover\ngrid: {UNC_MASS: [1.0]}\ngrid: {UNC_INERTIA: [1.0]}\n",
     "SPEC: 'grid' is given twice (lines 2 and 3): give it once"),
    ("scenario: hover\ngrid:\n  UNC_MASS: [1.0]\n  UNC_MASS: [0.8]\n",
     "SPEC: 'UNC_MASS' is given twice (lines 3 and 4): give it once"),
])
def test_a_bad_spec_gets_one_line_and_exit_2_and_nothing_runs(tmp_path, capsys, text,
                                                              message):
    out = tmp_path / "out"
    rc = cli.main(["sweep", _write(tmp_path, text), "--out", str(out), "--no-progress"])
    captured = capsys.readouterr()
    assert rc == 2 and captured.out == ""
    assert captured.err.startswith("fosmc-sim sweep: error: SPEC")
    assert captured.err.count("\n") == 1 and message in captured.err
    assert not out.exists()


def test_a_reader_that_goes_away_ends_a_sweep_quietly_with_its_files_written(scheduler,
                                                                            tmp_path):
    """QA: fosmc-sim sweep ... | head gave BrokenPipeError's traceback, exit 1 (the files were
    written). As a Unix tool: nothing on stderr, exit 141 (128 + SIGPIPE)."""
    spec = _write(tmp_path, "scenario: hover\nduration: 1\ngrid: {UNC_MASS: [1.0]}\n")
    p = subprocess.Popen([sys.executable, "-m", "fosmc_sitl.cli", "sweep", spec, "--out",
                          str(tmp_path / "o"), "--scheduler", scheduler, "--no-progress"],
                         stdout=subprocess.PIPE, stderr=subprocess.PIPE)
    p.stdout.close()
    err = p.stderr.read().decode()
    assert p.wait(timeout=120) == 141 and err == ""
    assert (tmp_path / "o" / "results.nc").exists()


@pytest.mark.parametrize("command", ["sweep", "tune"])
def test_a_spec_that_is_not_utf8_is_one_line_and_exit_2(tmp_path, capsys, command):
    """QA: a Latin-1 SPEC gave UnicodeDecodeError's traceback and exit 1."""
    spec = tmp_path / "latin1.yaml"
    spec.write_bytes(b"scenario: hov\xe9r\n")
    rc = cli.main([command, str(spec), "--out", str(tmp_path / "o"), "--no-progress"])
    captured = capsys.readouterr()
    assert rc == 2 and captured.out == "" and captured.err == (
        f"fosmc-sim {command}: error: {spec}: not a text SPEC (byte 0xe9 at offset 13 is not "
        "UTF-8)\n")
    assert not (tmp_path / "o").exists()


@pytest.mark.parametrize("command", ["sweep", "tune"])
def test_an_out_that_is_a_file_is_refused_in_one_line(tmp_path, capsys, command):
    spec = _write(tmp_path, "scenario: hover\nduration: 1\ngrid: {UNC_MASS: [1.0]}\n"
                  if command == "sweep" else TUNE)
    afile = tmp_path / "afile"
    afile.write_text("keep me\n")
    for out, message in ((afile, f"--out {afile}: exists and is not a directory"),
                         (afile / "sub", f"--out {afile / 'sub'}: {afile} is not a directory")):
        rc = cli.main([command, spec, "--out", str(out), "--no-progress"])
        captured = capsys.readouterr()
        assert rc == 2 and captured.out == "" and captured.err.count("\n") == 1
        assert captured.err.startswith(f"fosmc-sim {command}: error: {message}")
    assert afile.read_text() == "keep me\n"


@pytest.mark.parametrize("command, unreachable", [("sweep", "bound"), ("tune", "notaurl")])
def test_a_scheduler_that_cannot_be_reached_is_one_line_and_exit_2(tmp_path, command,
                                                                   unreachable):
    """As the user's process (a Client that failed to connect leaves distributed's IO loop
    behind in a process that goes on, e.g. pytest's, and the next Client can miss it)."""
    import socket
    spec = _write(tmp_path, "scenario: hover\nduration: 1\ngrid: {UNC_MASS: [1.0]}\n"
                  if command == "sweep" else TUNE)
    # a loopback port of our own, bound and not listening: connections are refused
    with socket.socket(socket.AF_INET, socket.SOCK_STREAM) as sock:
        sock.bind(("127.0.0.1", 0))
        scheduler, message = (f"tcp://127.0.0.1:{sock.getsockname()[1]}",
                              "Connection refused") if unreachable == "bound" else \
            ("notaurl", "missing port number in address 'notaurl'")
        t0 = time.monotonic()
        done = subprocess.run([sys.executable, "-m", "fosmc_sitl.cli", command, spec, "--out",
                               str(tmp_path / "out"), "--scheduler", scheduler,
                               "--no-progress"], capture_output=True, text=True, timeout=120)
        waited = time.monotonic() - t0
    assert done.returncode == 2 and done.stdout == "" and done.stderr.count("\n") == 1
    assert done.stderr.startswith(f"fosmc-sim {command}: error: --scheduler {scheduler}: "
                                  "could not connect to the scheduler")
    assert message in done.stderr
    assert waited < 8.0     # a refused port is said at once, not after the 10 s connect timeout
    assert not (tmp_path / "out").exists()


TUNE = textwrap.dedent("""\
    scenario: hover
    duration: 2
    fixed: {FOS_ALPHA: 0.6}
    gains:
      FOS_K3_Z: [1, 10]
      FOS_K4_Z: [0.5, 5]
    samples:
      n: 2
      seed: 1
      UNC_MASS: {uniform: [0.9, 1.1]}
    lambda: 1.0e-3
    trials: 5
    seed: 3
    batch: 1
    held_out: 1
    """)


def test_tune_is_reproducible_with_its_seed_and_writes_loadable_best_params(scheduler,
                                                                            tmp_path, capsys):
    spec = _write(tmp_path, TUNE)
    rc1 = cli.main(["tune", spec, "--out", str(tmp_path / "a"), "--workers", "1",
                    "--no-progress"])
    rc2 = cli.main(["tune", spec, "--out", str(tmp_path / "b"), "--scheduler", scheduler,
                    "--no-progress"])
    capsys.readouterr()
    assert rc1 == rc2 == 0
    a = list(csv.DictReader(open(tmp_path / "a" / "trials.csv")))
    b = list(csv.DictReader(open(tmp_path / "b" / "trials.csv")))
    assert len(a) == 5 and a == b
    assert len({r["FOS_K3_Z"] for r in a}) == 5                 # five different trials
    best = min(a, key=lambda r: float(r["cost"]))
    text = (tmp_path / "a" / "best.params").read_text()
    assert f"FOS_K3_Z {best['FOS_K3_Z']}" in text and f"FOS_K4_Z {best['FOS_K4_Z']}" in text
    # the cost of a trial is its flights' ITAE(x+y+z) + lambda TV(u), reproduced by fosmc-sim
    assert cli.main(["hover", "--json", "--duration", "2", "--params",
                     str(tmp_path / "a" / "best.params")]) == 0
    obj = json.loads(capsys.readouterr().out)
    assert obj["params"] == {"FOS_K3_Z": float(best["FOS_K3_Z"]),
                             "FOS_K4_Z": float(best["FOS_K4_Z"])}
    assert (tmp_path / "a" / "convergence.png").exists()
    held = list(csv.DictReader(open(tmp_path / "a" / "heldout.csv")))
    assert [h["gains"] for h in held] == ["default", "tuned"]


def test_tune_cost_is_the_mean_itae_plus_lambda_tv(scheduler, tmp_path, capsys):
    spec = _write(tmp_path, TUNE.replace("trials: 5", "trials: 1"))
    assert cli.main(["tune", spec, "--out", str(tmp_path / "c"), "--scheduler", scheduler,
                     "--no-progress"]) == 0
    capsys.readouterr()
    (row,) = csv.DictReader(open(tmp_path / "c" / "trials.csv"))
    from fosmc_sitl.sweep import load_tune_spec
    samples = load_tune_spec(TUNE).samples
    costs = []
    for s in samples:
        params = {"FOS_ALPHA": 0.6, **s, "FOS_K3_Z": float(row["FOS_K3_Z"]),
                  "FOS_K4_Z": float(row["FOS_K4_Z"])}
        argv = ["hover", "--json", "--duration", "2"]
        for k, v in params.items():
            argv += ["--param", f"{k}={v!r}"]
        assert cli.main(argv) == 0
        obj = json.loads(capsys.readouterr().out)
        itae = sum(obj["metrics"][a]["itae"] for a in "xyz")
        tv = sum(obj["inputs"][i]["tv"] for i in ("u_mu", "u_phi", "u_theta", "u_psi"))
        costs.append(itae + 1e-3 * tv)
    assert float(row["cost"]) == pytest.approx(np.mean(costs), rel=1e-12)


def test_yaml_12_floats_in_a_spec_are_numbers_and_other_strings_stay_strings():
    """`1e-4` and `1e1` are YAML 1.2 floats (YAML 1.1, PyYAML's, reads them as strings)."""
    from fosmc_sitl.sweep import SpecError, load_sweep_spec, load_tune_spec
    spec = load_sweep_spec("scenario: hover\nduration: 2E0\nlate_from: 5e-1\n"
                           "grid: {UNC_MASS: [8e-1, 1e0, 1.25E+0, .9e0]}\n")
    assert spec.grid["UNC_MASS"] == [0.8, 1.0, 1.25, 0.9]
    assert (spec.flight.duration, spec.flight.late_from) == (2.0, 0.5)
    assert load_sweep_spec("scenario: hover\ngrid: {DIST_Z_AMP: [1e1, 2e1]}\n"
                           ).grid["DIST_Z_AMP"] == [10.0, 20.0]
    tune = load_tune_spec(TUNE.replace("lambda: 1.0e-3", "lambda: 1e-4")
                          .replace("FOS_K3_Z: [1, 10]", "FOS_K3_Z: [1e0, 1e1]"))
    assert tune.lam == 1e-4 and tune.bounds["FOS_K3_Z"] == (1.0, 10.0)
    # integers stay integers (samples must be one), words stay words
    assert load_sweep_spec("scenario: hover\nrandom: {samples: 3, seed: 0x10, "
                           "UNC_MASS: {uniform: [0.9, 1.1]}}\n").samples == 3
    for text, message in (("grid: {UNC_MASS: [1e-1x]}", "UNC_MASS='1e-1x' is not a number"),
                          ("grid: {UNC_MASS: [e1]}", "UNC_MASS='e1' is not a number"),
                          ("duration: 1e\ngrid: {UNC_MASS: [1]}", "'1e' is not a finite")):
        with pytest.raises(SpecError, match=re.escape(message)):
            load_sweep_spec("scenario: hover\n" + text + "\n")


def test_a_fos_ctrl_that_agrees_with_the_controller_is_taken():
    from fosmc_sitl.sweep import load_sweep_spec, load_tune_spec
    spec = load_sweep_spec("scenario: hover\ncontroller: twisting\nfixed: {FOS_CTRL: 1}\n"
                           "grid: {UNC_MASS: [1.0]}\n")
    assert spec.controllers == ("twisting",) and spec.run(0) == (0, "twisting", {
        "FOS_CTRL": 1, "UNC_MASS": 1.0})
    one = load_sweep_spec("scenario: hover\ngrid: {FOS_CTRL: [0]}\n")
    assert one.grid == {"FOS_CTRL": [0]} and one.controllers == ("fosmc",)
    tune = load_tune_spec(TUNE.replace("fixed: {FOS_ALPHA: 0.6}", "fixed: {FOS_CTRL: 0}"))
    assert tune.flight.controller == "fosmc" and tune.flight.fixed == {"FOS_CTRL": 0}


def test_a_random_parameter_drawn_all_equal_is_one_point_of_the_figure(scheduler, tmp_path):
    """One sample, or a normal of std 0: the draws' quantile bins have one edge, and the
    figure's column was empty (zero bins)."""
    from fosmc_sitl.sweep import _by_param, load_sweep_spec, position_error
    text = "scenario: hover\nduration: 1\nrandom: {samples: 2, UNC_MASS: {normal: [1.1, 0]}}\n"
    out = tmp_path / "out"
    assert _sweep(_write(tmp_path, text), out, scheduler) == 0
    ds = xr.open_dataset(out / "results.nc", engine="scipy").load()
    x, rate, q50, q90 = _by_param(ds, "UNC_MASS", list(ds["success"].dims))
    err = np.sort(position_error(ds).values)
    assert list(x) == [1.1] and list(rate) == [float(ds["success"].mean())]
    assert list(q50) == [err[0]] and list(q90) == [err[1]]   # "nearest" of two runs
    assert load_sweep_spec(text).samples == 2
    assert (out / "robustness.png").stat().st_size > 10_000


@pytest.mark.parametrize("text, message", [
    (TUNE.replace("FOS_K3_Z: [1, 10]", "UNC_MASS: [0.9, 1.1]"), "UNC_MASS is not an FO-SMC gain"),
    (TUNE.replace("FOS_K3_Z: [1, 10]", "FOS_K3_Z: [10, 1]"), "needs low < high"),
    (TUNE.replace("lambda:", "lamda:"), "unknown key 'lamda'"),
    # gains the controller does not fly with: every trial would cost the same (QA)
    (TUNE.replace("scenario: hover", "scenario: hover\ncontroller: twisting"),
     "FOS_K3_Z is not a gain the twisting controller flies with"),
    (TUNE.replace("FOS_K3_Z: [1, 10]", "FOS_R1_Z: [0.5, 2]"),
     "FOS_R1_Z is not a gain the fosmc controller flies with"),
    (TUNE.replace("scenario: hover", "scenario: hover\ncontroller: twisting").replace(
        "FOS_K3_Z: [1, 10]\n  FOS_K4_Z: [0.5, 5]", "FOS_R1_Z: [0.2, 1]\n  FOS_R2_Z: [0.2, 1]"),
     "FOS_R1_Z [0.2, ...] and FOS_R2_Z [..., 1] overlap: r1 > r2 is required"),
    # FOS_CTRL=1 flew twisting and every trial of the FO-SMC gain cost the same (QA)
    (TUNE.replace("fixed: {FOS_ALPHA: 0.6}", "fixed: {FOS_CTRL: 1}"),
     "SPEC: controller: fosmc (the default) and fixed FOS_CTRL=1 disagree: give one of them "
     "(controller: fosmc | twisting)\n"),
    (TUNE.replace("UNC_MASS: {uniform: [0.9, 1.1]}", "FOS_CTRL: {uniform: [0, 1]}"),
     "SPEC: samples: FOS_CTRL is not drawn: set the controller with controller: fosmc | "
     "twisting\n"),
    (TUNE.replace("UNC_MASS: {uniform: [0.9, 1.1]}", "DIST_Z_KIND: {uniform: [0, 1]}"),
     "DIST_Z_KIND is an integer parameter; draw only real ones (put it in fixed)"),
    # each trial flew the same flight n times
    (TUNE.replace("  UNC_MASS: {uniform: [0.9, 1.1]}\n", ""),
     "SPEC: samples: n: 2 and no parameter to draw"),
    # the held-out flights were the tuning run again, printed as "not seen by tuning"
    (TUNE.replace("  n: 2\n", "  n: 1\n").replace("  UNC_MASS: {uniform: [0.9, 1.1]}\n", ""),
     "SPEC: held_out: 1 and no parameter drawn in samples: every held-out flight would be "
     "the tuning run itself; give samples a parameter to draw, or leave held_out out\n"),
    (TUNE + "trials: 7\n", "SPEC: 'trials' is given twice (lines "),
])
def test_a_bad_tune_spec_gets_one_line_and_exit_2(tmp_path, capsys, text, message):
    rc = cli.main(["tune", _write(tmp_path, text), "--out", str(tmp_path / "o"),
                   "--no-progress"])
    err = capsys.readouterr().err
    assert rc == 2 and err.count("\n") == 1 and message in err
    assert not (tmp_path / "o").exists()


def test_a_tune_whose_trials_all_fail_writes_no_best_and_exits_1(tmp_path, capsys):
    """Every r2 above twisting's r1 (0.6 on z): no gains fly, so there is no best.params to
    load (one was written from a failed trial, and fosmc-sitl --params refused it)."""
    text = TUNE.replace("scenario: hover", "scenario: hover\ncontroller: twisting").replace(
        "FOS_K3_Z: [1, 10]\n  FOS_K4_Z: [0.5, 5]", "FOS_R2_Z: [0.7, 1]").replace(
        "trials: 5", "trials: 2")
    out = tmp_path / "o"
    rc = cli.main(["tune", _write(tmp_path, text), "--out", str(out), "--no-progress"])
    err = capsys.readouterr().err
    assert rc == 1 and "no trial's flights ended OK (2 trials" in err
    assert (out / "trials.csv").exists() and not (out / "best.params").exists()


@pytest.mark.slow
def test_ctrl_c_stops_a_sweep_in_one_line_and_the_rerun_finishes_it(tmp_path):
    """Ctrl-C reaches the whole process group, Dask's worker processes included: they ignore
    it (each printed a traceback), the sweep says it was interrupted in one line, exit 130,
    and the same command finishes the runs that were missing."""
    import signal
    import time
    spec = _write(tmp_path, "scenario: hover\nduration: 20\nlate_from: 10\n"
                            "grid:\n  UNC_MASS: [0.8, 0.9, 1.0, 1.1, 1.2, 1.3]\n")
    out = tmp_path / "o"
    cmd = [sys.executable, "-m", "fosmc_sitl.cli", "sweep", spec, "--out", str(out),
           "--no-progress", "--chunk", "1"]
    p = subprocess.Popen(cmd, start_new_session=True, stdout=subprocess.PIPE,
                         stderr=subprocess.PIPE, text=True)
    try:
        deadline = time.monotonic() + 120
        while not list((out / "parts").glob("*")) and time.monotonic() < deadline:
            time.sleep(0.2)                   # the cluster is up and a first chunk is saved
        os.killpg(p.pid, signal.SIGINT)
        _, err = p.communicate(timeout=60)
    finally:
        if p.poll() is None:
            os.killpg(p.pid, signal.SIGKILL)
    assert p.returncode == 130, err
    assert err.strip().splitlines() == [
        f"fosmc-sim sweep: interrupted (finished chunks are in {out / 'parts'}: the same "
        "command continues)"], err
    done = subprocess.run(cmd, capture_output=True, text=True, timeout=300)
    assert done.returncode == 0, done.stderr
    assert (out / "results.nc").exists()


def _children(pid):
    """The pids of `pid`'s child processes (Linux /proc)."""
    out = []
    for d in os.listdir("/proc"):
        try:
            with open(f"/proc/{d}/stat") as f:
                if d.isdigit() and int(f.read().rsplit(")", 1)[1].split()[1]) == pid:
                    out.append(int(d))
        except (OSError, IndexError, ValueError):
            pass
    return out


def _numpy_loaded(pid):
    try:
        with open(f"/proc/{pid}/maps") as f:
            return "_multiarray_umath" in f.read()
    except OSError:
        return False


@pytest.mark.skipif(not sys.platform.startswith("linux"), reason="reads /proc")
@pytest.mark.parametrize("moment", ["imports", "cluster start"])
def test_ctrl_c_at_any_moment_is_one_line_and_exit_130_and_nothing_written(tmp_path, moment):
    """QA: a Ctrl-C while the embedded cluster started was ignored (SIGINT set to SIG_IGN
    then) and the whole sweep ran, exit 0; one while the modules imported was a
    KeyboardInterrupt traceback. Both are one line and exit 130, with no results. The
    moments are seen, not guessed: numpy mapped in the process (it imports the sweep), and
    the cluster's first worker process started (before DIR is made)."""
    import signal
    spec = _write(tmp_path, "scenario: hover\nduration: 1\n"
                            "grid: {UNC_MASS: [0.8, 0.9, 1.0, 1.1]}\n")
    out = tmp_path / "o"
    p = subprocess.Popen([sys.executable, "-m", "fosmc_sitl.cli", "sweep", spec, "--out",
                          str(out), "--workers", "2", "--no-progress"],
                         start_new_session=True, stdout=subprocess.PIPE,
                         stderr=subprocess.PIPE, text=True)
    try:
        ready = (lambda: _numpy_loaded(p.pid)) if moment == "imports" else \
            (lambda: _children(p.pid))
        deadline = time.monotonic() + 60
        while not ready() and p.poll() is None and time.monotonic() < deadline:
            time.sleep(0.005)
        assert p.poll() is None and not out.exists()
        os.killpg(p.pid, signal.SIGINT)     # as a terminal's Ctrl-C: the whole group
        got, err = p.communicate(timeout=60)
    finally:
        if p.poll() is None:
            os.killpg(p.pid, signal.SIGKILL)
    assert p.returncode == 130, err
    assert err.splitlines() == ["fosmc-sim sweep: interrupted"], err
    assert got == ""
    assert not (out / "results.nc").exists() and not (out / "parts").exists()


def test_the_embedded_cluster_listens_on_loopback_only_its_dashboard_too():
    """QA: the dashboard listened on 0.0.0.0 (dashboard_address=":0"), the scheduler and the
    workers on 127.0.0.1."""
    import psutil

    from fosmc_sitl.sweep import cluster
    with cluster(None, 1) as client:
        info = client.scheduler_info()
        port = info["services"]["dashboard"]
        listening = {c.laddr.port: c.laddr.ip for c in psutil.Process().net_connections("tcp")
                     if c.status == psutil.CONN_LISTEN}
        assert listening[port] == "127.0.0.1"
        assert client.scheduler.address.startswith("tcp://127.0.0.1:")
        assert all(w.startswith("tcp://127.0.0.1:") for w in info["workers"])


def test_on_the_embedded_cluster_a_flight_must_fit_in_a_workers_share(tmp_path, capsys):
    """Review: the embedded cluster gives each worker its share of this machine's memory
    (distributed's memory_limit "auto"), and its nanny stops a worker that goes over, but a
    flight was checked against the whole machine's. A flight needing 60 % of it,
    on two workers: refused once the cluster is up, with the limit it used, and nothing
    written."""
    from fosmc_sitl import scenarios
    per_second = 180 * 1000                       # bytes a simulated second at dt 1 ms
    duration = int(0.6 * scenarios._memory() / per_second)
    spec = _write(tmp_path, f"scenario: hover\nduration: {duration}\n"
                            "grid: {UNC_MASS: [1.0]}\n")
    assert cli.main(["sweep", spec, "--out", str(tmp_path / "out"), "--workers", "2",
                     "--no-progress"]) == 2
    err = capsys.readouterr().err
    assert err.startswith(f"fosmc-sim sweep: error: SPEC: duration={duration} s "), err
    assert "the smallest worker memory_limit the scheduler reports is" in err, err
    assert not (tmp_path / "out").exists()


@pytest.mark.parametrize("port", [99999, 0])
def test_a_scheduler_port_outside_1_65535_is_said_so(tmp_path, capsys, port):
    """QA: tcp://127.0.0.1:99999 was reported as "Connection refused"."""
    spec = _write(tmp_path, "scenario: hover\nduration: 1\ngrid: {UNC_MASS: [1.0]}\n")
    assert _sweep(spec, tmp_path / "out", f"tcp://127.0.0.1:{port}") == 2
    captured = capsys.readouterr()
    assert captured.out == "" and captured.err == (
        f"fosmc-sim sweep: error: --scheduler tcp://127.0.0.1:{port}: port {port} is outside "
        "1..65535\n")
    assert not (tmp_path / "out").exists()


def test_workers_with_a_scheduler_is_one_line_and_exit_2(tmp_path, capsys):
    spec = _write(tmp_path, "scenario: hover\nduration: 1\ngrid: {UNC_MASS: [1.0]}\n")
    assert _sweep(spec, tmp_path / "out", "tcp://127.0.0.1:9", "--workers", "500") == 2
    assert capsys.readouterr().err == (
        "fosmc-sim sweep: error: --workers 500 is for the embedded cluster; with --scheduler "
        "the flights fly on that cluster's own workers\n")


def test_with_a_scheduler_the_memory_check_is_the_workers_memory_limit(tmp_path, monkeypatch,
                                                                        capsys):
    """--scheduler: the flights fly on its workers, so a SPEC's flights are checked against
    the smallest worker memory_limit the scheduler reports, not this machine's memory (QA:
    a SPEC this machine could not hold was refused although the workers held it, and one the
    workers cannot hold went to them). A real LocalCluster of one 400 MiB worker."""
    from distributed import LocalCluster

    from fosmc_sitl import scenarios
    limit = 400 * 2 ** 20
    with LocalCluster(n_workers=1, threads_per_worker=1, processes=True, memory_limit=limit,
                      dashboard_address=":0") as lc:
        # this machine "has" 1 MiB: a 1 s flight (about 0.2 MB here) flies on the worker
        monkeypatch.setattr(scenarios, "_memory", lambda: 2 ** 20)
        small = _write(tmp_path, "scenario: hover\nduration: 1\ngrid: {UNC_MASS: [1.0]}\n",
                       "small.yaml")
        assert _sweep(small, tmp_path / "small", lc.scheduler_address) == 0
        capsys.readouterr()
        monkeypatch.undo()
        # 3000 s needs 0.503 GiB: this machine has it, the worker does not
        big = _write(tmp_path, "scenario: hover\nduration: 3000\ngrid: {UNC_MASS: [1.0]}\n",
                     "big.yaml")
        assert scenarios._memory() > 3e6 * 180
        t0 = time.monotonic()
        assert _sweep(big, tmp_path / "big", lc.scheduler_address) == 2
        assert time.monotonic() - t0 < 10.0
        captured = capsys.readouterr()
        assert captured.out == "" and captured.err == (
            f"fosmc-sim sweep: error: SPEC: duration=3000 s at dt=0.001 s needs "
            f"{3e6 * 180 / 2 ** 30:.3g} GiB (its metrics' signals) and the smallest worker "
            f"memory_limit the scheduler reports is {limit / 2 ** 30:.3g} GiB: at most "
            f"{limit // 180 * 1e-3:.4g} s at this dt\n")
        assert not (tmp_path / "big").exists()
        tune = TUNE.replace("duration: 2", "duration: 3000")
        assert cli.main(["tune", _write(tmp_path, tune, "tune.yaml"), "--out",
                         str(tmp_path / "tune"), "--scheduler", lc.scheduler_address,
                         "--no-progress"]) == 2
        assert "the smallest worker memory_limit the scheduler reports is 0.391 GiB" in \
            capsys.readouterr().err

"""The paper's two scenarios, run headless on the ClosedLoop, with their metrics.

hover (§7.1): take off from rest on the ground at the origin to z_d = 1.25 m (a step at t = 0,
as in the paper) and hold; 0.2 sin(t - t0) m/s^2 disturbances enter x at 10 s, y at 15 s and
z at 20 s. spiral (§7.2): x_d = sin(0.15 t), y_d = 2 cos(0.2 t), z_d = 1.5 + 0.1 t from rest
at the origin (see references.spiral_trajectory for why not 1.5 t).

A scenario's own disturbances are the defaults of its DIST_* parameters
(fosmc_sitl.parameters), so `params={"DIST_Z_AMP": 1.0}` scales the hover's own z disturbance
and leaves its onset at 20 s.
"""
from __future__ import annotations

import dataclasses
import itertools
import math
import os
import threading
from dataclasses import dataclass

import numpy as np

from .metrics import AXES, INPUTS, Scratch, input_metrics, tracking_metrics
from .model import Disturbances
from .parameters import SUFFIX, apply_params, as_given, param_values
from .references import hover_trajectory, spiral_trajectory
from .sim import MAX_HORIZON, REC_COLUMNS, ClosedLoop, ExitStatus, LoopConfig

__all__ = ["SCENARIOS", "ScenarioResult", "ScenarioMetrics", "run_scenario",
           "run_scenario_metrics", "scenario_config", "scenario_defaults", "changed_params",
           "check_late_from", "check_memory", "hover_disturbances"]

SCENARIOS = ("hover", "spiral")
DEFAULT_DURATION = {"hover": 30.0, "spiral": 60.0}
# Settling bands: 1 cm and 0.01 rad.
_BAND = {"x": 0.01, "y": 0.01, "z": 0.01, "phi": 0.01, "theta": 0.01, "psi": 0.01}


def hover_disturbance_params(amplitude=0.2, starts=(10.0, 15.0, 20.0)) -> dict:
    """The hover's DIST_* values: amplitude sin(t - t0) in x, y, z from t0 = starts (s)."""
    out = {}
    for sfx, t0 in zip(SUFFIX, starts):
        out.update({f"DIST_{sfx}_KIND": 2, f"DIST_{sfx}_AMP": amplitude,
                    f"DIST_{sfx}_OMEGA": 1.0, f"DIST_{sfx}_T0": t0})
    return out


def hover_disturbances(amplitude=0.2, starts=(10.0, 15.0, 20.0)) -> Disturbances:
    """amplitude sin(t - t0) in x, y, z from t0 = starts (s), zero at onset."""
    return apply_params(LoopConfig(), hover_disturbance_params(amplitude, starts)).disturbances


@dataclass
class ScenarioResult:
    """A logged run: log (steps, len(REC_COLUMNS)), its status and the config flown."""

    scenario: str
    config: LoopConfig
    status: ExitStatus
    log: np.ndarray

    def column(self, name: str) -> np.ndarray:
        return self.log[:, REC_COLUMNS.index(name)]

    @property
    def t(self) -> np.ndarray:
        return self.column("t")

    def error(self, axis: str) -> np.ndarray:
        """Tracking error q - q_d of one axis."""
        return self.column(axis) - self.column(axis + "_d")

    @property
    def steps(self) -> int:
        """Control periods flown (rows of the log)."""
        return int(self.log.shape[0])

    def metrics(self, late_from: float | None = None) -> dict:
        """{"metrics": {AXIS: ...}, "inputs": {INPUT: ...}, "final": {AXIS: value}} over
        t >= late_from (all of the run when None)."""
        def error(i, out):
            return np.subtract(self.column(AXES[i]), self.column(AXES[i] + "_d"), out=out)

        final = [self.column(ax)[-1] for ax in AXES] if self.steps else ()
        return _metrics(self.t, error, lambda j: self.column(_INPUT_COLUMNS[j]), final,
                        late_from)


# the log columns of the inputs whose metrics are reported (metrics.INPUTS names them)
_INPUT_COLUMNS = ("u_mu", "u_phi", "u_theta", "u_psi")


@dataclass(eq=False)  # arrays: compare the metrics, not the objects
class ScenarioMetrics:
    """A run flown for its metrics only (run_scenario_metrics): ScenarioResult.metrics'
    numbers, bit for bit, from the signals they are defined on instead of the whole log.

    t (steps,) s; errors (6, steps) q - q_d of AXES; inputs (4, steps) the commands of
    metrics.INPUTS; final (6,) the last logged q of AXES."""

    scenario: str
    config: LoopConfig
    status: ExitStatus
    t: np.ndarray
    errors: np.ndarray
    inputs: np.ndarray
    final: np.ndarray

    @property
    def steps(self) -> int:
        return int(self.t.size)

    def metrics(self, late_from: float | None = None) -> dict:
        """As ScenarioResult.metrics."""
        return _metrics(self.t, lambda i, out: self.errors[i], lambda j: self.inputs[j],
                        self.final, late_from)


# Samples from which the inputs' metrics run in a second thread (see _metrics); below it a
# thread's start costs more than it saves.
_THREADED_FROM = 1 << 16


def _metrics(t, error, inputs, final, late_from) -> dict:
    """The metrics dict of a run (ScenarioResult.metrics): error(i, out) the error of AXES[i]
    (into out, a (steps,) work array, or its own), inputs(j) the samples of INPUTS[j], final
    the last q of AXES; over t >= late_from (all when None).

    A long run's inputs' metrics (half of the time: an FFT per input) are taken one by one
    by a helper thread with work arrays of its own, while this one computes the tracking
    metrics and then takes the inputs left: numpy's FFT and array loops release the GIL, so
    on two cores the metrics take 0.03 s of wall time instead of 0.07 (a 10-minute run).
    Each number comes from the same operations on the same arrays as in one thread: the
    same bits, whichever thread computes it."""
    sel = None if late_from is None else t >= late_from
    ts = t if sel is None else t[sel]
    if ts.size < 2:
        raise ValueError(f"late_from={late_from!r} s leaves fewer than 2 samples of a "
                         f"{t[-1] if t.size else 0.0:.3g} s run")
    scratch = Scratch(ts.size)
    done, failed = [None] * len(INPUTS), []
    todo = itertools.count()  # the next input to do: next() on it is atomic under the GIL

    def input_part(work):
        for j in todo:
            if j >= len(INPUTS):
                return
            u = inputs(j)
            done[j] = input_metrics(ts, u if sel is None else u[sel], scratch=work)

    def helper():
        try:
            input_part(Scratch(ts.size))
        except BaseException as exc:  # re-raised below, in the caller's thread
            failed.append(exc)

    worker = None
    if ts.size >= _THREADED_FROM:
        worker = threading.Thread(target=helper, name="fosmc-input-metrics", daemon=True)
        worker.start()
    out = {"metrics": {}, "inputs": {}, "final": {}}
    try:
        work = np.empty(t.size)
        for i, ax in enumerate(AXES):
            e = error(i, work)
            out["metrics"][ax] = tracking_metrics(ts, e if sel is None else e[sel],
                                                  _BAND[ax], scratch)
            out["final"][ax] = float(final[i])
        input_part(scratch)  # the inputs the helper has not taken yet
    finally:
        if worker is not None:
            worker.join()
    if failed:
        raise failed[0]
    for name, m in zip(INPUTS, done):
        out["inputs"][name] = m
    return out


def _steps(duration, dt) -> int:
    n = int(round(duration / dt))
    if n < 2:
        raise ValueError(f"duration={duration!r} s is shorter than two steps of dt={dt!r} s")
    return n


# Bytes a run needs per control period, at its peak (measured with tracemalloc, 200 s hovers,
# with and without late_from: 154-177 and 354-377): run_scenario_metrics keeps 11 float64
# signals (t, errors, inputs: 88 B) and its metrics' work arrays take about as much again;
# run_scenario keeps the whole log (len(REC_COLUMNS) float64: 296 B) and the same work arrays.
_BYTES_PER_PERIOD = {False: 180, True: 380}


def _memory() -> int | None:
    """Bytes of this machine's memory (physical; None where the system does not say)."""
    try:
        return os.sysconf("SC_PHYS_PAGES") * os.sysconf("SC_PAGE_SIZE")
    except (AttributeError, ValueError, OSError):  # pragma: no cover - not POSIX
        return None


def check_memory(duration: float, dt: float, log: bool = False, runs: int = 1,
                 memory: int | None = None, has: str = "this machine has") -> None:
    """Refuse, before anything is allocated or flies, a run whose signals cannot fit in this
    machine's memory: `runs` runs of `duration` s at `dt` kept at once, each its whole log
    (`log`: run_scenario) or its metrics' signals only (run_scenario_metrics). ValueError
    says the longest duration that fits at this dt. A duration or dt that is no run at all
    is left to the checks that say what is wrong with it (scenario_config's). `memory`
    (bytes) and `has` (its words in the message): where the run flies instead of here (a
    Dask worker's memory_limit: fosmc-sim sweep --scheduler)."""
    if memory is None:
        memory = _memory()
    if memory is None or not (isinstance(dt, (int, float)) and dt > 0.0
                              and 0.0 < duration and duration * 1.001 <= MAX_HORIZON):
        return
    per_period = _BYTES_PER_PERIOD[bool(log)] * runs
    need = round(duration / dt) * per_period
    if need > memory:
        longest = memory // per_period * dt
        what = ("logs" if log else "metrics' signals") if runs > 1 else \
            ("its log" if log else "its metrics' signals")
        runs_ = f"{runs} runs' " if runs > 1 else ""
        raise ValueError(f"duration={duration:g} s at dt={dt!r} s needs {need / 2**30:.3g} GiB "
                         f"({runs_}{what}) and {has} {memory / 2**30:.3g} GiB: at "
                         f"most {longest:.4g} s at this dt")


def check_late_from(late_from, duration: float, dt: float) -> None:
    """Refuse, before a run flies, a `late_from` (s) whose window t >= late_from would hold
    fewer than the 2 samples the metrics need: the samples are at t = k dt, k < steps."""
    if late_from is None:
        return
    last = (_steps(duration, dt) - 2) * dt   # the second-to-last sample
    if not (isinstance(late_from, (int, float)) and 0.0 <= late_from <= last):
        raise ValueError(f"late_from={late_from!r} s is outside [0, {last:g}]: the metrics "
                         f"need 2 samples at or after it, of a {duration:g} s run at "
                         f"dt={dt!r} s")


def scenario_config(scenario: str, alpha: float = 0.6, controller: str = "fosmc",
                    surface: str = "corrected", duration: float | None = None,
                    dt: float = 1e-3, params: dict | None = None, memory_check: bool = True,
                    **config) -> LoopConfig:
    """The LoopConfig `run_scenario` flies: the scenario's own (hover: its disturbances, unless
    `disturbances` is given), then the science parameters `params` {NAME: value} over it
    (ValueError names an unknown parameter or a value out of range). memory_check False: the
    run flies elsewhere (on a Dask scheduler's workers), whose memory the caller checks."""
    if scenario not in SCENARIOS:
        raise ValueError(f"scenario={scenario!r} is not one of {SCENARIOS}")
    duration = DEFAULT_DURATION[scenario] if duration is None else float(duration)
    if not (math.isfinite(duration) and duration > 0.0):
        raise ValueError(f"duration={duration!r} s: expected a finite number of seconds > 0")
    if duration * 1.001 > MAX_HORIZON:      # the horizon's margin, below
        raise ValueError(f"duration={duration:g} s: at most {MAX_HORIZON / 1.001:.4g} s")
    config.setdefault("horizon", max(duration, dt) * 1.001)
    # LoopConfig checks dt (its range) before _steps divides by it
    cfg = LoopConfig(alpha=alpha, dt=dt, controller=controller, surface=surface, **config)
    _steps(duration, dt)          # at least the two periods a run's metrics need
    if memory_check:
        check_memory(duration, dt)    # the least a run keeps: its metrics' signals
    if scenario == "hover" and "disturbances" not in config:
        cfg = apply_params(cfg, hover_disturbance_params())
    return apply_params(cfg, params) if params else cfg


def scenario_defaults(scenario: str, **kwargs) -> dict:
    """Every science parameter's value in `scenario` before any `params` (same keywords as
    scenario_config)."""
    kwargs.pop("params", None)
    return param_values(scenario_config(scenario, **kwargs))


def changed_params(defaults: dict, params: dict | None) -> dict:
    """The entries of `params` that differ from `defaults` (what a result reports as set), as
    they are flown (parameters.as_given)."""
    return {k: v for k, v in as_given(params or {}, defaults).items() if v != defaults[k]}


def _duration(scenario, duration) -> float:
    return DEFAULT_DURATION[scenario] if duration is None else float(duration)


def _flight(scenario, alpha, controller, surface, duration, dt, params, config):
    """The configured loop of a scenario, armed on its trajectory, and its period count."""
    cfg = scenario_config(scenario, alpha, controller, surface, duration, dt, params, **config)
    duration = _duration(scenario, duration)
    if scenario == "hover":
        traj = hover_trajectory(1.25)
    else:
        traj = spiral_trajectory()
    loop = ClosedLoop(cfg)
    loop.reset(position=(0.0, 0.0, 0.0), yaw=0.0)
    loop.set_trajectory(traj)
    loop.armed = True
    return cfg, loop, _steps(duration, dt)


def run_scenario(scenario: str, alpha: float = 0.6, controller: str = "fosmc",
                 surface: str = "corrected", duration: float | None = None,
                 dt: float = 1e-3, params: dict | None = None, **config) -> ScenarioResult:
    """Fly `scenario` ("hover" or "spiral") and return the log. `params`: science parameters
    {NAME: value} (fosmc_sitl.parameters) over the scenario's own; extra keyword arguments go
    to LoopConfig (e.g. gains=..., ground=False); hover gets its disturbances unless given."""
    cfg, loop, n = _flight(scenario, alpha, controller, surface, duration, dt, params, config)
    check_memory(_duration(scenario, duration), dt, log=True)   # the whole log, before it flies
    status, log = loop.run(n)
    return ScenarioResult(scenario, dataclasses.replace(cfg), status, log)


def _run_status(last: ExitStatus, any_nonfinite: bool) -> ExitStatus:
    """The status of a run flown in chunks from its last chunk's, as one ClosedLoop.run would
    say it: a non-finite command in any chunk makes an OK run NONFINITE_CONTROL (each call's
    status counts only its own periods)."""
    return ExitStatus.NONFINITE_CONTROL if last is ExitStatus.OK and any_nonfinite else last


# Periods per ClosedLoop.run call of run_scenario_metrics: its (N_REC, chunk) log is freed and
# allocated again per chunk, so the allocator hands back the same, already mapped, pages. Not
# a power of two: the kernel writes one sample to each of the log's rows per period, and rows
# an odd number of cache lines apart (16392 * 8 bytes) fall in different cache sets (2**14
# periods per chunk made them share one and cost about 0.04 s more per 10-minute run).
_CHUNK = 16392


def run_scenario_metrics(scenario: str, alpha: float = 0.6, controller: str = "fosmc",
                         surface: str = "corrected", duration: float | None = None,
                         dt: float = 1e-3, params: dict | None = None,
                         **config) -> ScenarioMetrics:
    """run_scenario (same arguments) for its metrics only: the same flight, whose log is read
    a chunk of periods at a time and keeps only the signals the metrics are defined on (t,
    errors, inputs: 11 of the log's len(REC_COLUMNS) columns), so a long run maps a third of
    the memory. Its .metrics() equal run_scenario's bit for bit."""
    cfg, loop, n = _flight(scenario, alpha, controller, surface, duration, dt, params, config)
    t, errors, inputs = np.empty(n), np.empty((6, n)), np.empty((4, n))
    cols = {name: REC_COLUMNS.index(name) for name in REC_COLUMNS}
    status, k, last, nonfinite = ExitStatus.OK, 0, None, False
    while k < n:
        # a chunk's OK only says that chunk was finite: the run's status remembers any
        status, log = loop.run(min(_CHUNK, n - k))
        m = log.shape[0]
        nonfinite |= status is ExitStatus.NONFINITE_CONTROL
        t[k:k + m] = log[:, cols["t"]]
        for i, ax in enumerate(AXES):
            np.subtract(log[:, cols[ax]], log[:, cols[ax + "_d"]], out=errors[i, k:k + m])
        for j, name in enumerate(_INPUT_COLUMNS):
            inputs[j, k:k + m] = log[:, cols[name]]
        if m:
            last = log[-1, [cols[ax] for ax in AXES]]
        k += m
        if status not in (ExitStatus.OK, ExitStatus.NONFINITE_CONTROL):
            break
    status = _run_status(status, nonfinite)
    if last is None:  # pragma: no cover - _steps asks for at least two periods
        last = np.full(6, np.nan)
    return ScenarioMetrics(scenario, dataclasses.replace(cfg), status, t[:k], errors[:, :k],
                           inputs[:, :k], last)

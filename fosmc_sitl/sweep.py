"""fosmc-sim sweep / tune: thousands of closed-loop flights as Dask tasks.

    fosmc-sim sweep SPEC.yaml --out DIR [--scheduler ADDRESS] [--workers N] [--yes]
    fosmc-sim tune SPEC.yaml --out DIR [--scheduler ADDRESS] [--workers N]

Every flight is the standalone `fosmc-sim SCENARIO --json --param ... --duration ...
--late-from ...` (the same function, `fly`), so a sweep point equals that command's output.
Flights go to Dask in chunks (`run_chunk`, the one place a batched loop will plug in); the
workers import this module by name, and numba's on-disk cache (cache=True) lets each worker
process load the compiled loop instead of compiling it again (numba#3026: a dispatcher
is pickled as source and compiled again in every worker otherwise).
"""
from __future__ import annotations

import argparse
import contextlib
import csv
import logging
import math
import os
import re
import signal
import sys
import zipfile
from dataclasses import dataclass, field
from pathlib import Path

import numpy as np
import yaml

from .cli import OneLineParser, hold_sigint
from .metrics import AXES, INPUTS
from .parameters import apply_params, check_value, definition, format_params
from .scenarios import DEFAULT_DURATION, SCENARIOS, changed_params, check_late_from, \
    check_memory, scenario_config, scenario_defaults

__all__ = ["SweepSpec", "TuneSpec", "load_sweep_spec", "load_tune_spec", "fly", "run_chunk",
           "VARIABLES", "main"]

TRACKING = ("rmse", "iae", "itae", "max_error", "settling_time")
INPUT_METRICS = ("tv", "energy", "hf_share")
# The float variables of a run, in the order run_chunk returns them.
VARIABLES = tuple(f"{m}_{a}" for m in TRACKING for a in AXES) + \
    tuple(f"{m}_{i}" for m in INPUT_METRICS for i in INPUTS)
MAX_RUNS = 10 ** 6
_PENALTY = 1e6   # tune: the cost of a flight that did not end OK

SWEEP_DOC = """SPEC (YAML):

  scenario: hover          # hover | spiral
  duration: 30             # s (default: the scenario's)
  late_from: 10            # metrics and success over t >= late_from (default: whole run)
  controller: fosmc        # optional, as fosmc-sim
  compare: false           # true: every run also with the other controller (dimension
                           #   "controller", first)
  success_m: 0.05          # success: status OK and max error < success_m on x, y and z
  fixed: {FOS_ALPHA: 0.6}  # --param values for every run
  grid:                    # full factorial: one dimension per name, in this order
    UNC_MASS: [0.8, 1.0, 1.25]
    DIST_Z_AMP: [0.2, 1.0, 3.0]
  random:                  # optional Monte Carlo: dimension "sample"
    samples: 200           # and at least one NAME to draw (a flight is deterministic)
    seed: 1
    UNC_INERTIA: {uniform: [0.7, 1.3]}
    DIST_X_AMP: {normal: [0.2, 0.05]}

Names are fosmc-sim's --param names (the vehicle's), with their ranges; numbers may be
written 1e-4 or 1e1 (YAML 1.2 floats); a key given twice is refused. FOS_CTRL may only
repeat `controller` (as fosmc-sim --controller with --param FOS_CTRL): choose the
controller there, both with compare: true.
DIR/results.nc (netCDF, xarray) has dimensions
[controller,] grid names, [sample]; variables
<rmse|iae|itae|max_error|settling_time>_<x|y|z|phi|theta|psi>,
<tv|energy|hf_share>_<u_mu|u_phi|u_theta|u_psi>, exit_status, success, and each random
parameter's draws on "sample"; the SPEC text and the package version are attributes.
DIR/robustness.png draws success rate and error quantiles against each swept parameter.
Re-run with the same SPEC and DIR, a sweep flies only the runs that are missing (DIR/parts/;
a part that is not whole is removed with one line and flown again). exit_status: OK,
DIVERGED, HORIZON, NONFINITE_CONTROL, or REFUSED (values the science refuses together, e.g.
r1 <= r2); a flight that stopped before late_from has NaN metrics.
Exit 0 when the sweep ran (failed flights are data), 2 for a bad SPEC (nothing runs)."""

TUNE_DOC = """SPEC (YAML):

  scenario: hover
  duration: 20
  late_from: null          # ITAE and TV(u) over t >= late_from (default: whole run)
  fixed: {FOS_ALPHA: 0.6}
  gains:                   # the FO-SMC parameters searched, NAME: [low, high]
    FOS_K3_Z: [0.5, 20]
    FOS_K4_Z: [0.1, 10]
  samples:                 # the uncertainty and disturbance samples a trial's cost averages
    n: 4                   # n > 1 needs a NAME to draw (default n: 1, nothing drawn)
    seed: 1
    UNC_MASS: {uniform: [0.8, 1.25]}
    DIST_Z_AMP: {uniform: [0.1, 1.0]}
  lambda: 1e-4             # cost = mean over samples of ITAE(x)+ITAE(y)+ITAE(z) + lambda TV(u)
  trials: 40
  seed: 1                  # Optuna TPE seed
  batch: null              # trials in flight at once (default: the cluster's workers)
  held_out: 16             # samples (drawn with seed + 1; needs a parameter drawn above) to
                           # compare tuned and default gains

TV(u) is the sum of the four inputs' total variations. A flight that does not end OK costs
1e6. `controller: twisting` (default fosmc) tunes FOS_R1_/R2_ gains; FOS_CTRL in fixed may
only repeat it. Writes DIR/best.params (NAME VALUE lines: fosmc-sim --params, fosmc-sitl
--params), DIR/trials.csv, DIR/convergence.png, DIR/heldout.csv. The same SPEC and batch
size give the same trials (batch 1 on one worker is fully sequential)."""


class SpecError(ValueError):
    """A SPEC that cannot run: the message is the one line the user reads."""


# ---------------------------------------------------------------------------------------
# SPEC parsing: everything is checked before anything runs
# ---------------------------------------------------------------------------------------
def _mapping(value, where):
    if not isinstance(value, dict):
        raise SpecError(f"{where}: expected a mapping NAME: ..., got {value!r}")
    return value


def _number(value, where, lo=-math.inf, hi=math.inf, integer=False):
    if isinstance(value, bool) or not isinstance(value, (int, float)) or not math.isfinite(value):
        raise SpecError(f"{where}: {value!r} is not a finite number")
    if integer and value != int(value):
        raise SpecError(f"{where}: {value!r} is not an integer")
    if not lo <= value <= hi:
        raise SpecError(f"{where}: {value!r} outside [{lo:g}, {hi:g}]")
    return int(value) if integer else float(value)


def _keys(spec, allowed, where):
    bad = [k for k in spec if k not in allowed]
    if bad:
        raise SpecError(f"{where}: unknown key {bad[0]!r} (accepted: {', '.join(allowed)})")


def _known(name, where):
    try:
        return definition(name)
    except ValueError as exc:
        raise SpecError(f"{where}: {exc}") from None


def _param_value(name, value, where):
    """A value checked by the parameter's own rule (the vehicle's range and message).

    The science's joint checks (e.g. r1 > r2) are left to each run: a grid may pair values
    that are valid only together, and a refused pair is the run's status REFUSED."""
    d = _known(name, where)
    if isinstance(value, bool) or not isinstance(value, (int, float)):
        raise SpecError(f"{where}: {name}={value!r} is not a number")
    try:
        return check_value(name, value, d.min, d.max, d.integer)
    except ValueError as exc:
        raise SpecError(f"{where}: {exc}") from None


@dataclass
class Flight:
    """What every run of a spec shares (the standalone fosmc-sim options)."""

    scenario: str
    duration: float
    late_from: float | None
    controller: str
    fixed: dict


def _flight(spec: dict, where: str, compare: bool | None = None, here: bool = True) -> Flight:
    """The shared options; `compare`: the sweep's (None: a tune SPEC, which has none); `here`:
    the flights fly on this machine (False: on a scheduler's workers, whose memory
    check_workers_memory checks once connected)."""
    if "scenario" not in spec:
        raise SpecError(f"{where}: 'scenario' is required ({' | '.join(SCENARIOS)})")
    scenario = spec["scenario"]
    if scenario not in SCENARIOS:
        raise SpecError(f"{where}: scenario {scenario!r} is not one of {' | '.join(SCENARIOS)}")
    duration = spec.get("duration")
    duration = DEFAULT_DURATION[scenario] if duration is None else \
        _number(duration, f"{where}: duration", 0.002, 1e5)
    late = spec.get("late_from")
    late = None if late is None else _number(late, f"{where}: late_from")
    try:   # the metrics need 2 samples at or after it (the rule of fosmc-sim --late-from)
        dt = scenario_config(scenario, memory_check=here).dt
        check_late_from(late, duration, dt)
        if here:
            check_memory(duration, dt)   # a flight's signals must fit where it flies
    except ValueError as exc:
        raise SpecError(f"{where}: {exc}") from None
    controller = spec.get("controller", "fosmc")
    if controller not in ("fosmc", "twisting"):
        raise SpecError(f"{where}: controller {controller!r} is not one of fosmc | twisting")
    fixed = {n: _param_value(n, v, f"{where}: fixed")
             for n, v in _mapping(spec.get("fixed") or {}, f"{where}: fixed").items()}
    if "FOS_CTRL" in fixed:
        _controller_agrees(controller, "controller" in spec, compare, "fixed",
                           [fixed["FOS_CTRL"]])
    try:   # every run has all of fixed: they must be valid together
        apply_params(scenario_config(scenario, controller=controller, duration=duration,
                                     memory_check=here), fixed)
    except ValueError as exc:
        raise SpecError(f"{where}: fixed: {exc}") from None
    return Flight(scenario, duration, late, controller, fixed)


def _controller_agrees(controller: str, given: bool, compare: bool | None, section: str,
                       values: list) -> None:
    """FOS_CTRL in a SPEC: only a value the SPEC's controller already is (the rule of
    fosmc-sim --controller with --param FOS_CTRL). A run's FOS_CTRL flies that controller
    whatever the run is labelled: a disagreeing value, a grid of both, or either with
    compare (its other controller's runs would fly this one) gave numbers under the wrong
    name."""
    index = ("fosmc", "twisting").index(controller)
    for v in values:
        if compare or v != index:
            who = "compare: true" if compare else \
                f"controller: {controller}{'' if given else ' (the default)'}"
            both = "" if compare is None else "; compare: true for both"
            raise SpecError(f"SPEC: {who} and {section} FOS_CTRL={v:g} disagree: give one of "
                            f"them (controller: fosmc | twisting{both})")


def _draws(section: dict, where: str, count_key: str):
    """{NAME: array of draws} of a random section ({count, seed, NAME: {dist: [a, b]}})."""
    if count_key not in section:
        raise SpecError(f"{where}: '{count_key}' is required")
    n = _number(section[count_key], f"{where}: {count_key}", 1, 10 * MAX_RUNS, integer=True)
    seed = _number(section.get("seed", 0), f"{where}: seed", 0, 2 ** 63 - 1, integer=True)
    rng = np.random.default_rng(seed)
    draws = {}
    for name, law in section.items():
        if name in (count_key, "seed"):
            continue
        d = _known(name, where)
        if name == "FOS_CTRL":
            raise SpecError(f"{where}: FOS_CTRL is not drawn: set the controller with "
                            "controller: fosmc | twisting"
                            + ("; compare: true for both" if count_key == "samples" else ""))
        if d.integer:
            raise SpecError(f"{where}: {name} is an integer parameter; draw only real ones "
                            f"(put it in {'grid' if count_key == 'samples' else 'fixed'})")
        law = _mapping(law, f"{where}: {name}")
        if len(law) != 1 or next(iter(law)) not in ("uniform", "normal"):
            raise SpecError(f"{where}: {name}: expected {{uniform: [low, high]}} or "
                            f"{{normal: [mean, std]}}, got {law!r}")
        (kind, args), = law.items()
        if not (isinstance(args, list) and len(args) == 2):
            raise SpecError(f"{where}: {name}: {kind} takes [a, b], got {args!r}")
        a, b = (_number(x, f"{where}: {name}: {kind}") for x in args)
        if kind == "uniform" and not a < b:
            raise SpecError(f"{where}: {name}: uniform [{a:g}, {b:g}] needs low < high")
        if kind == "normal" and not b >= 0:
            raise SpecError(f"{where}: {name}: normal std {b:g} must be >= 0")
        x = rng.uniform(a, b, n) if kind == "uniform" else rng.normal(a, b, n)
        out = x[(x < d.min) | (x > d.max)]
        if out.size:
            raise SpecError(f"{where}: {name}: {kind} {[a, b]} drew {out[0]:g} outside "
                            f"[{d.min:g}, {d.max:g}] ({out.size} of {n} draws)")
        draws[name] = x
    return n, seed, draws


@dataclass
class SweepSpec:
    """A parsed sweep SPEC: the runs are the product of the dimensions."""

    text: str
    flight: Flight
    grid: dict = field(default_factory=dict)          # NAME -> list of values
    samples: int = 0                                    # 0: no random section
    draws: dict = field(default_factory=dict)           # NAME -> (samples,) draws
    compare: bool = False
    success_m: float = 0.05

    @property
    def controllers(self) -> tuple:
        c = self.flight.controller
        return (c, "twisting" if c == "fosmc" else "fosmc") if self.compare else (c,)

    @property
    def dims(self) -> tuple:
        return (("controller",) if self.compare else ()) + tuple(self.grid) + \
            (("sample",) if self.samples else ())

    @property
    def shape(self) -> tuple:
        return (((len(self.controllers),) if self.compare else ())
                + tuple(len(v) for v in self.grid.values())
                + ((self.samples,) if self.samples else ()))

    @property
    def n_runs(self) -> int:
        return int(np.prod(self.shape, dtype=np.int64))

    def run(self, index: int) -> tuple[int, str, dict]:
        """Run `index` (C order over dims): (index, controller, {NAME: value})."""
        pos = dict(zip(self.dims, np.unravel_index(index, self.shape)))
        params = dict(self.flight.fixed)
        for name, values in self.grid.items():
            params[name] = values[pos[name]]
        for name, x in self.draws.items():
            params[name] = float(x[pos["sample"]])
        controller = self.controllers[pos["controller"]] if self.compare else \
            self.flight.controller
        return int(index), controller, params


def load_sweep_spec(text: str, yes: bool = False, here: bool = True) -> SweepSpec:
    """Parse and check a sweep SPEC (SWEEP_DOC); SpecError says the first thing wrong. `here`
    False: the flights fly on a scheduler's workers (their memory: check_workers_memory)."""
    spec = _yaml(text)
    _keys(spec, ("scenario", "duration", "late_from", "controller", "fixed", "grid", "random",
                 "compare", "success_m"), "SPEC")
    compare = spec.get("compare", False)
    if not isinstance(compare, bool):
        raise SpecError(f"SPEC: compare: {compare!r} is not true or false")
    flight = _flight(spec, "SPEC", compare, here)
    grid = {}
    raw_grid = _mapping(spec.get("grid") or {}, "SPEC: grid")
    if "grid" in spec and not raw_grid:
        raise SpecError("SPEC: grid is empty: give NAME: [values, ...]")
    for name, values in raw_grid.items():
        if not isinstance(values, list) or not values:
            raise SpecError(f"SPEC: grid: {name}: expected a non-empty list of values, got "
                            f"{values!r}")
        if name in flight.fixed:
            raise SpecError(f"SPEC: grid: {name} is also in fixed")
        grid[name] = [_param_value(name, v, "SPEC: grid") for v in values]
        if len(set(grid[name])) != len(grid[name]):
            raise SpecError(f"SPEC: grid: {name} repeats a value: {values!r}")
        if name == "FOS_CTRL":
            _controller_agrees(flight.controller, "controller" in spec, compare, "grid",
                               grid[name])
    samples, draws = 0, {}
    if spec.get("random") is not None:
        section = _mapping(spec["random"], "SPEC: random")
        for name in section:
            if name in grid or name in flight.fixed:
                raise SpecError(f"SPEC: random: {name} is also in "
                                f"{'grid' if name in grid else 'fixed'}")
        samples, _, draws = _draws(section, "SPEC: random", "samples")
        if not draws:   # a flight is deterministic: every sample would be the same run
            raise SpecError("SPEC: random: no parameter to draw: give NAME: {uniform: [low, "
                            "high]} or {normal: [mean, std]} (without one, every sample flies "
                            "the same run)")
    if not grid and not samples:
        raise SpecError("SPEC: nothing to sweep: give a grid or a random section")
    success = _number(spec.get("success_m", 0.05), "SPEC: success_m", 1e-9, 1e6)
    out = SweepSpec(text, flight, grid, samples, draws, compare, success)
    if out.n_runs > MAX_RUNS and not yes:
        raise SpecError(f"SPEC: {out.n_runs:,} runs is more than {MAX_RUNS:,}; pass --yes "
                        "to run them anyway")
    return out


class _SpecLoader(yaml.SafeLoader):
    """yaml.SafeLoader reading the YAML 1.2 floats that YAML 1.1 leaves strings: `1e-4`,
    `1e1`, `1.5e3`, `.5e-2` (1.1 wants a dot and a signed exponent). Only that: a string that
    is no decimal number stays a string, and integers stay integers. A key given twice in a
    mapping is refused (SafeLoader keeps the last one silently; YAML 1.2 forbids it)."""

    def construct_mapping(self, node, deep=False):
        seen = {}
        for key_node, _ in node.value:
            if key_node.tag == "tag:yaml.org,2002:merge":   # <<: *anchor may be overridden
                continue
            key = self.construct_object(key_node, deep=True)
            line = key_node.start_mark.line + 1
            try:
                if key in seen:
                    raise SpecError(f"SPEC: {key!r} is given twice (lines {seen[key]} and "
                                    f"{line}): give it once")
                seen[key] = line
            except TypeError:   # an unhashable key: SafeLoader's own message says so
                pass
        return super().construct_mapping(node, deep)


_FLOAT = "tag:yaml.org,2002:float"
_SpecLoader.yaml_implicit_resolvers = {
    first: [r for r in resolvers if r[0] != _FLOAT]
    for first, resolvers in yaml.SafeLoader.yaml_implicit_resolvers.items()}
# 1.1's forms (underscores, 1:30.5 sexagesimal, .inf, .nan) and 1.2's: a dot, an exponent
# (sign optional) or both; no dot and no exponent is an integer (the int resolver's)
_SpecLoader.add_implicit_resolver(_FLOAT, re.compile(r"""^(?:
     [-+]?(?:[0-9][0-9_]*)\.[0-9_]*(?:[eE][-+]?[0-9]+)?
    |[-+]?\.[0-9][0-9_]*(?:[eE][-+]?[0-9]+)?
    |[-+]?[0-9][0-9_]*[eE][-+]?[0-9]+
    |[-+]?[0-9][0-9_]*(?::[0-5]?[0-9])+\.[0-9_]*
    |[-+]?\.(?:inf|Inf|INF)
    |\.(?:nan|NaN|NAN))$""", re.X), list("-+0123456789."))


def _load(text: str):
    return yaml.load(text, Loader=_SpecLoader)


def _yaml(text: str) -> dict:
    try:
        spec = _load(text)
    except yaml.YAMLError as exc:
        raise SpecError(f"SPEC is not YAML: {str(exc).splitlines()[0]}") from None
    return _mapping(spec, "SPEC")


# ---------------------------------------------------------------------------------------
# The flights (what the workers run)
# ---------------------------------------------------------------------------------------
def fly(scenario: str, controller: str, params: dict, duration: float,
        late_from: float | None) -> dict:
    """One flight: exactly `fosmc-sim SCENARIO --json --controller C --param ...
    --duration D --late-from L` (the JSON object it prints)."""
    from .cli import result_json
    result, changed = _flown(scenario, controller, params, duration)
    return result_json(result, late_from, changed)


def _flown(scenario: str, controller: str, params: dict, duration: float):
    """(the flight's ScenarioMetrics, the params that differ from the scenario's own);
    ValueError only for what the science refuses before flying (e.g. r1 <= r2)."""
    from .scenarios import run_scenario_metrics  # as fosmc-sim --json flies (no log kept)
    defaults = scenario_defaults(scenario, controller=controller, duration=duration)
    result = run_scenario_metrics(scenario, controller=controller, duration=duration,
                                  params=params)
    return result, changed_params(defaults, params)


def _row(obj: dict) -> np.ndarray:
    out = np.empty(len(VARIABLES))
    k = 0
    for m in TRACKING:
        for a in AXES:
            out[k] = _nan(obj["metrics"][a][m])
            k += 1
    for m in INPUT_METRICS:
        for i in INPUTS:
            out[k] = _nan(obj["inputs"][i][m])
            k += 1
    return out


def _nan(v):
    return math.nan if v is None else float(v)


def run_chunk(flight: dict, runs: list) -> tuple[np.ndarray, np.ndarray, list]:
    """Fly `runs` [(index, controller, params)] of `flight` (Flight fields as a dict): the
    indices (k,), the VARIABLES (k, len(VARIABLES)) and the exit statuses (k strings).

    A combination of values the science refuses (e.g. r1 <= r2) is the status "REFUSED",
    and only that: a flight that stopped (DIVERGED, HORIZON) before late_from keeps its
    status, its metrics NaN (there are none over t >= late_from; fosmc-sim says so and exits
    1). This is the one place a batched loop (many vehicles per compiled call) goes."""
    from .cli import result_json
    idx = np.array([r[0] for r in runs], dtype=np.int64)
    rows = np.full((len(runs), len(VARIABLES)), math.nan)
    status = []
    for k, (_, controller, params) in enumerate(runs):
        try:
            result, changed = _flown(flight["scenario"], controller, params,
                                     flight["duration"])
        except ValueError:
            status.append("REFUSED")
            continue
        status.append(result.status.name)
        try:
            rows[k] = _row(result_json(result, flight["late_from"], changed))
        except ValueError:   # no samples at or after late_from: the status says why
            pass
    return idx, rows, status


def _flight_dict(f: Flight) -> dict:
    return {"scenario": f.scenario, "duration": f.duration, "late_from": f.late_from}


# ---------------------------------------------------------------------------------------
# The cluster
# ---------------------------------------------------------------------------------------
@contextlib.contextmanager
def cluster(scheduler: str | None = None, workers: int | None = None):
    """A distributed.Client: on `scheduler` (an address), or on an embedded LocalCluster of
    `workers` processes (default: one per core), one thread each."""
    from distributed import Client, LocalCluster
    if scheduler:
        try:
            _refuse_fast(scheduler)
            if _scheme(scheduler) == "tcp":   # tls:// needs the dask config's security
                _handshake(scheduler)
            client = Client(scheduler, timeout=_CONNECT_TIMEOUT)
        except (ValueError, OSError) as exc:   # a bad address; nothing listening there
            raise SpecError(f"--scheduler {scheduler}: could not connect to the scheduler: "
                            f"{exc}") from None
        with client:
            yield client
        return
    n = workers or os.cpu_count() or 1
    # Ctrl-C reaches the whole process group: the worker processes ignore it (started while
    # SIGINT is ignored, which a spawned Python keeps), so only this process stops, says so in
    # one line and closes the cluster, instead of every worker printing its traceback. A
    # Ctrl-C while the cluster starts is held and raised once it is up (cli.hold_sigint;
    # ignored alone, it was lost and the whole sweep ran). multiprocessing's resource
    # tracker is started first: starting it unblocks SIGINT in the thread that does (the
    # nanny's, inside the hold), and the threads that thread starts would take the held one.
    # Their logs are silenced below CRITICAL: a worker that loses the scheduler while the
    # cluster closes after Ctrl-C logs an ERROR ("Failed to communicate with scheduler during
    # heartbeat", seen on a loaded machine), and a flight's own failure comes back through
    # its future as data, never through a log.
    if hasattr(signal, "pthread_sigmask"):
        from multiprocessing import resource_tracker
        resource_tracker.ensure_running()
    with contextlib.ExitStack() as stack:
        held = hold_sigint()
        try:
            # the dashboard on loopback, as the scheduler and the workers are (":0" is every
            # interface: anyone on the network could see and drive the cluster)
            lc = stack.enter_context(LocalCluster(
                n_workers=n, threads_per_worker=1, processes=True,
                dashboard_address="127.0.0.1:0", silence_logs=logging.CRITICAL))
            client = stack.enter_context(Client(lc))
        finally:
            held()   # a Ctrl-C held meanwhile is raised here: the stack closes the cluster
        yield client


# Bytes a worker process of the embedded cluster takes (resident, measured: 124 MiB idle with
# this module imported, 193 MiB after a 2 s hover, which loads the compiled loop), rounded up;
# a flight's own signals come on top (scenarios.check_memory). --workers is refused above
# what this machine's memory holds of them.
WORKER_BYTES = 200 * 2 ** 20


def max_workers() -> int | None:
    """The most worker processes this machine's memory holds (None: the system does not say)."""
    from .scenarios import _memory
    memory = _memory()
    return None if memory is None else max(1, memory // WORKER_BYTES)


def check_workers(workers: int | None) -> None:
    """SpecError unless `workers` (--workers) is 1 or more and fits in this machine's memory."""
    if workers is None:
        return
    if workers < 1:
        raise SpecError(f"--workers {workers}: use 1 or more")
    most = max_workers()
    if most is not None and workers > most:
        from .scenarios import _memory
        raise SpecError(f"--workers {workers}: this machine holds at most {most} (its "
                        f"{_memory() / 2 ** 30:.3g} GiB of memory / {WORKER_BYTES // 2 ** 20} "
                        "MiB, what a worker process takes)")


# seconds to connect to --scheduler (distributed's default is 30)
_CONNECT_TIMEOUT = 10


def _scheme(scheduler: str) -> str | None:
    """The address's protocol as distributed reads it ("tcp" when none is given), or None."""
    from distributed.comm.addressing import parse_address
    try:
        return parse_address(scheduler)[0]
    except ValueError:
        return None


def _check_port(scheduler: str) -> None:
    """SpecError when a TCP or TLS `scheduler` address has a port outside 1..65535 (which
    a connection to it reported as "Connection refused"; fosmc-gcs --connect checks the
    same). Any other fault of the address is left to Client, which says what it is."""
    from distributed.comm.addressing import parse_address, parse_host_port
    try:
        scheme, loc = parse_address(scheduler)
        if scheme not in ("tcp", "tls"):
            return
        port = parse_host_port(loc)[1]
    except ValueError:
        return
    if not 1 <= port <= 65535:
        raise SpecError(f"--scheduler {scheduler}: port {port} is outside 1..65535")


def _refuse_fast(scheduler: str) -> None:
    """Raise ConnectionRefusedError at once when `scheduler` is a TCP address whose port
    refuses connections (a typo, a scheduler not started yet): distributed's Client retries
    such a port until its timeout, 10 s of waiting for nothing. Anything else (another
    protocol, a name that does not resolve, a host that does not answer) is left to Client,
    which says what is wrong with it."""
    import socket
    from distributed.comm.addressing import parse_address, parse_host_port
    try:
        scheme, loc = parse_address(scheduler)
        if scheme != "tcp":
            return
        host, port = parse_host_port(loc)
    except ValueError:
        return
    try:
        socket.create_connection((host, port), timeout=_CONNECT_TIMEOUT).close()
    except ConnectionRefusedError:
        raise
    except OSError:
        return


def _handshake(scheduler: str) -> None:
    """Connect to `scheduler` and exchange distributed's handshake, all within
    _CONNECT_TIMEOUT: OSError (TimeoutError) when something there accepts the connection and
    never answers, or closes it (distributed's connect bounds its attempts to connect, not the
    handshake that follows, and Client waits for that forever: a port of another service, a
    scheduler stopped in a debugger), ValueError for a bad address (as Client says it)."""
    import asyncio

    from distributed.comm import connect

    async def probe():
        comm = await connect(scheduler, timeout=_CONNECT_TIMEOUT)
        await comm.close()

    try:
        asyncio.run(asyncio.wait_for(probe(), _CONNECT_TIMEOUT))
    except asyncio.TimeoutError:
        raise TimeoutError(f"no answer within {_CONNECT_TIMEOUT} s") from None
    except (ValueError, OSError):
        raise
    except Exception as exc:   # e.g. a peer that answers with what is not distributed's
        raise OSError(f"{type(exc).__name__}: {exc}") from None


def check_workers_memory(client, flight: Flight) -> None:
    """SpecError when a flight's signals cannot fit in the smallest memory_limit the
    scheduler reports for its workers: where the flights fly (for --scheduler this machine's
    memory has nothing to do with them; the embedded cluster gives each worker its share of
    it, and its nanny stops a worker that goes over). Nothing to check when no worker reports
    a limit."""
    try:
        workers = client.scheduler_info(n_workers=-1).get("workers", {})
    except TypeError:    # a distributed before n_workers: every worker
        workers = client.scheduler_info().get("workers", {})
    limits = [w.get("memory_limit") for w in workers.values()]
    limits = [int(m) for m in limits if m]
    if not limits:
        return
    try:
        dt = scenario_config(flight.scenario, memory_check=False).dt
        check_memory(flight.duration, dt, memory=min(limits),
                     has="the smallest worker memory_limit the scheduler reports is")
    except ValueError as exc:
        raise SpecError(f"SPEC: {exc}") from None


def _n_workers(client) -> int:
    return max(1, len(client.scheduler_info().get("workers", {})))


# ---------------------------------------------------------------------------------------
# sweep: resume from DIR/parts, results.nc, robustness.png, summary
# ---------------------------------------------------------------------------------------
def _done(parts: Path) -> dict[int, tuple]:
    """{index: (values, status)} of the runs saved in `parts`. A part that cannot be read
    whole (a disk that filled, a file copied in part) is removed, said in one line on
    stderr, and its runs are missing: they fly again."""
    done = {}
    for f in sorted(parts.glob("part-*.npz")):
        try:
            with np.load(f) as z:
                got = {int(i): (row, str(st))
                       for i, row, st in zip(z["index"], z["values"], z["status"])}
        except (OSError, ValueError, KeyError, EOFError, zipfile.BadZipFile) as exc:
            print(f"fosmc-sim sweep: {f} is not a whole part ({type(exc).__name__}: {exc}); "
                  "removed, its runs fly again", file=sys.stderr)
            f.unlink()
            continue
        done.update(got)
    return done


def _save_part(parts: Path, idx, rows, status) -> None:
    name = parts / f"part-{int(idx[0]):09d}-{len(idx)}.npz"
    # written under a name _done does not read (np.savez given a file object adds no .npz)
    tmp = parts / f".{name.name}.tmp"
    with open(tmp, "wb") as f:
        np.savez(f, index=idx, values=rows, status=np.array(status, dtype="U32"))
    os.replace(tmp, name)   # a part is there whole or not at all (an interrupt mid-write)


def chunk_size(n_missing: int, n_workers: int) -> int:
    """Runs per task: about 8 tasks per worker for load balance, at most 50 runs."""
    return max(1, min(50, math.ceil(n_missing / (8 * n_workers))))


def run_sweep(spec: SweepSpec, out: Path, client, progress=True, chunk: int | None = None):
    """Fly the missing runs of `spec` into `out`/parts and return the Dataset."""
    from distributed import as_completed
    from tqdm import tqdm
    parts = out / "parts"
    parts.mkdir(parents=True, exist_ok=True)
    for tmp in parts.glob(".part-*.tmp"):   # a write an interrupt or a kill cut short
        tmp.unlink()
    done = _done(parts)
    missing = [i for i in range(spec.n_runs) if i not in done]
    if missing:
        size = chunk or chunk_size(len(missing), _n_workers(client))
        fl = client.scatter(_flight_dict(spec.flight), broadcast=True)
        futures = [client.submit(run_chunk, fl, [spec.run(i) for i in missing[k:k + size]],
                                 pure=False)
                   for k in range(0, len(missing), size)]
        with tqdm(total=spec.n_runs, initial=spec.n_runs - len(missing), unit="flight",
                  disable=not progress, file=sys.stderr, desc="sweep") as bar:
            for fut in as_completed(futures):
                idx, rows, status = fut.result()
                _save_part(parts, idx, rows, status)
                bar.update(len(idx))
        done = _done(parts)
    return _dataset(spec, done)


def _dataset(spec: SweepSpec, done: dict):
    import xarray as xr

    from . import __version__
    n = spec.n_runs
    values = np.full((n, len(VARIABLES)), math.nan)
    status = np.empty(n, dtype=object)
    for i in range(n):
        values[i], status[i] = done[i]
    shape, dims = spec.shape, spec.dims
    data = {name: (dims, values[:, k].reshape(shape)) for k, name in enumerate(VARIABLES)}
    data["exit_status"] = (dims, status.reshape(shape).astype(str))
    ok = status == "OK"
    pos = [VARIABLES.index(f"max_error_{a}") for a in ("x", "y", "z")]
    with np.errstate(invalid="ignore"):
        within = np.all(values[:, pos] < spec.success_m, axis=1)
    data["success"] = (dims, (ok & within).reshape(shape))
    coords = {name: values_ for name, values_ in spec.grid.items()}
    if spec.compare:
        coords["controller"] = list(spec.controllers)
    if spec.samples:
        coords["sample"] = np.arange(spec.samples)
        for name, x in spec.draws.items():
            coords[name] = ("sample", x)
    ds = xr.Dataset(data, coords=coords)
    ds.attrs.update({"spec": spec.text, "fosmc_sitl_version": __version__,
                     "scenario": spec.flight.scenario, "success_m": spec.success_m,
                     "late_from": "none" if spec.flight.late_from is None
                     else spec.flight.late_from})
    for name in VARIABLES:
        ds[name].attrs["units"] = _unit(name)
    return ds


def _unit(var: str) -> str:
    metric, _, target = var.partition("_")
    if var.startswith("max_error_"):
        metric, target = "max_error", var[len("max_error_"):]
    elif var.startswith("settling_time_"):
        metric, target = "settling_time", var[len("settling_time_"):]
    elif var.startswith("hf_share_"):
        return "1"
    base = "m" if target in ("x", "y", "z") else ("rad" if target in AXES else
                                                 ("N" if target == "u_mu" else "N m"))
    squared = " ".join(f"{u}^2" for u in base.split())   # (N m)^2 is N^2 m^2
    return {"rmse": base, "max_error": base, "iae": f"{base} s", "itae": f"{base} s^2",
            "settling_time": "s", "tv": base, "energy": f"{squared} s"}[metric]


def position_error(ds):
    """Largest max error of x, y, z per run (m)."""
    return np.maximum(np.maximum(ds["max_error_x"], ds["max_error_y"]), ds["max_error_z"])


def _by_param(ds, name, reduce_dims):
    """(values, success rate, error q50, q90) of the runs grouped by parameter `name`."""
    err = position_error(ds)
    if name in ds.dims:
        other = [d for d in reduce_dims if d != name]
        x = ds[name].values
        # a failed flight counts as an infinite error; "nearest" keeps inf out of arithmetic
        err = err.fillna(np.inf).transpose(name, ...)
        if not other:
            # `name` is the only dimension: each value is one run, its own quantiles
            # (xarray's quantile and mean over dim=[] reduce over every dimension instead)
            e = err.values
            return x, ds["success"].values.astype(float), e, e
        rate = ds["success"].mean(other).values
        q = err.quantile([0.5, 0.9], dim=other, method="nearest").values
        return x, rate, q[0], q[1]
    # a random parameter: quantile bins of its draws
    draws = ds[name].values
    edges = np.unique(np.quantile(draws, np.linspace(0, 1, 9)))
    # draws all equal (one sample, a normal of std 0): one edge, and one bin holds them all
    bins = max(1, len(edges) - 1)
    which = np.clip(np.searchsorted(edges, draws, side="right") - 1, 0, bins - 1)
    xs, rates, q50, q90 = [], [], [], []
    succ = ds["success"].transpose(..., "sample").values
    e = err.fillna(np.inf).transpose(..., "sample").values
    for b in range(bins):
        sel = which == b
        if not sel.any():
            continue
        xs.append(draws[sel].mean())
        rates.append(succ[..., sel].mean())
        q50.append(np.quantile(e[..., sel], 0.5, method="nearest"))
        q90.append(np.quantile(e[..., sel], 0.9, method="nearest"))
    return np.array(xs), np.array(rates), np.array(q50), np.array(q90)


def plot_robustness(ds, spec: SweepSpec, path: Path) -> None:
    """Success rate (top) and error quantiles (bottom) against each swept parameter."""
    import matplotlib
    matplotlib.use("Agg")
    import matplotlib.pyplot as plt
    names = list(spec.grid) + list(spec.draws)
    # at least 8 inches wide: one swept parameter's column also holds the title
    fig, axes = plt.subplots(2, len(names), figsize=(max(8.0, 4.2 * len(names)), 6.5),
                             squeeze=False, constrained_layout=True)
    for controller in spec.controllers:
        sub = ds.sel(controller=controller) if spec.compare else ds
        dims = [d for d in sub["success"].dims]
        for j, name in enumerate(names):
            x, rate, q50, q90 = _by_param(sub, name, dims)
            line, = axes[0, j].plot(x, rate, "o-", label=controller)
            axes[1, j].semilogy(x, np.where(np.isfinite(q50), q50, np.nan), "o-",
                                color=line.get_color(), label=f"{controller} median")
            axes[1, j].semilogy(x, np.where(np.isfinite(q90), q90, np.nan), "s--",
                                color=line.get_color(), label=f"{controller} 90 %")
            axes[0, j].set_title(name)
            axes[1, j].set_xlabel(name)
    axes[0, 0].set_ylabel("success rate")
    late = spec.flight.late_from
    axes[1, 0].set_ylabel("max position error (m)" + ("" if late is None else f", t >= {late:g} s"))
    for ax in axes[0]:
        ax.set_ylim(-0.05, 1.05)
        ax.axhline(1.0, color="0.8", lw=0.8)
    for ax in axes[1]:
        ax.axhline(spec.success_m, color="r", lw=0.8, ls=":")
    axes[0, 0].legend()
    axes[1, 0].legend(fontsize=7)
    fig.suptitle(f"{spec.flight.scenario}, {spec.flight.duration:g} s, fixed "
                 f"{spec.flight.fixed or '{}'}: success = OK and max error < "
                 f"{spec.success_m:g} m on x, y, z")
    with _replacing(path) as tmp:
        fig.savefig(tmp, dpi=110)
    plt.close(fig)


def summary(ds, spec: SweepSpec) -> str:
    """The table printed after a sweep: per controller, then per grid value."""
    lines = [f"{spec.n_runs} runs of {spec.flight.scenario} ({spec.flight.duration:g} s), "
             f"success = OK and max |error| < {spec.success_m:g} m on x, y, z"
             + ("" if spec.flight.late_from is None else
                f" over t >= {spec.flight.late_from:g} s")]
    head = f"{'':24s}{'runs':>7s}{'success':>9s}{'not OK':>8s}{'err q50':>11s}" \
           f"{'err q90':>11s}{'err max':>11s}{'itae_z q50':>12s}"
    lines.append(head)

    def row(label, sub):
        err = position_error(sub).values.ravel()
        n = err.size
        bad = int((sub["exit_status"].values != "OK").sum())
        fin = np.where(np.isfinite(err), err, np.inf)
        itae = np.nanmedian(sub["itae_z"].values) if np.isfinite(sub["itae_z"].values).any() \
            else math.nan
        lines.append(f"{label:24s}{n:7d}{float(sub['success'].mean()):9.1%}{bad:8d}"
                     f"{np.quantile(fin, 0.5, method='nearest'):11.3e}"
                     f"{np.quantile(fin, 0.9, method='nearest'):11.3e}"
                     f"{fin.max():11.3e}{itae:12.3e}")

    for controller in spec.controllers:
        sub = ds.sel(controller=controller) if spec.compare else ds
        row(controller, sub)
        for name, values in spec.grid.items():
            for v in values:
                row(f"  {name}={v:g}", sub.sel({name: v}))
    return "\n".join(lines)


def _write_nc(ds, path: Path) -> None:
    with _replacing(path) as tmp:
        ds.to_netcdf(tmp, engine="scipy")   # netCDF3 needs no HDF5; xarray reads it back


@contextlib.contextmanager
def _replacing(path: Path):
    """A temporary path beside `path` (its suffix kept: matplotlib reads the format from it),
    renamed to `path` when the block ends: an interrupt leaves the old file or none, never
    half of one."""
    tmp = path.with_name(f".{path.stem}.tmp{path.suffix}")
    try:
        yield tmp
        os.replace(tmp, path)
    finally:
        tmp.unlink(missing_ok=True)


def _check_out(out: Path) -> None:
    """--out is a directory, or a path that does not exist yet (made when the cluster is up)."""
    if out.exists() and not out.is_dir():
        raise SpecError(f"--out {out}: exists and is not a directory; give a directory or a "
                        "path that does not exist")
    parent = next((p for p in out.absolute().parents if p.exists()), None)
    where = out if out.exists() else parent
    if where is not None and not where.is_dir():
        raise SpecError(f"--out {out}: {where} is not a directory")
    if where is not None and not os.access(where, os.W_OK | os.X_OK):
        raise SpecError(f"--out {out}: {where} is not writable")


def _same_spec(out: Path, spec_text: str) -> None:
    """Refuse a DIR that holds a sweep of another SPEC."""
    saved = out / "spec.yaml"
    if saved.exists() and _load(saved.read_text()) != _load(spec_text):
        raise SpecError(f"{out} holds a sweep of another SPEC ({saved}); use another --out "
                        "or remove it")


def _make_out(out: Path, spec_text: str | None) -> None:
    try:
        out.mkdir(parents=True, exist_ok=True)
        if spec_text is not None and not (out / "spec.yaml").exists():
            (out / "spec.yaml").write_text(spec_text)
    except OSError as exc:
        raise SpecError(f"--out {out}: {exc.strerror}") from None


# ---------------------------------------------------------------------------------------
# tune
# ---------------------------------------------------------------------------------------
@dataclass
class TuneSpec:
    text: str
    flight: Flight
    bounds: dict             # NAME -> (low, high)
    samples: list            # [{NAME: value}] the cost averages over
    held_out: list           # [{NAME: value}] for the final comparison
    lam: float
    trials: int
    seed: int
    batch: int | None


def load_tune_spec(text: str, here: bool = True) -> TuneSpec:
    """Parse and check a tune SPEC (TUNE_DOC); SpecError says the first thing wrong. `here`:
    as load_sweep_spec's."""
    spec = _yaml(text)
    _keys(spec, ("scenario", "duration", "late_from", "controller", "fixed", "gains",
                 "samples", "lambda", "trials", "seed", "batch", "held_out"), "SPEC")
    flight = _flight(spec, "SPEC", here=here)
    gains = _mapping(spec.get("gains") or {}, "SPEC: gains")
    if not gains:
        raise SpecError("SPEC: gains is empty: give NAME: [low, high] for the gains to tune")
    bounds = {}
    for name, b in gains.items():
        if not name.startswith("FOS_") or name in ("FOS_ALPHA", "FOS_CTRL", "FOS_SURFACE"):
            raise SpecError(f"SPEC: gains: {name} is not an FO-SMC gain (FOS_<GAIN>_<ch>, "
                            "FOS_EPS_<ch>, FOS_POS_/ATT_OMEGA/ZETA)")
        twisting_gain = name.startswith(("FOS_R1_", "FOS_R2_"))
        shaping = name.startswith(("FOS_POS_", "FOS_ATT_"))
        if not shaping and twisting_gain != (flight.controller == "twisting"):
            used = ("FOS_R1_<ch>, FOS_R2_<ch>" if flight.controller == "twisting"
                    else "not FOS_R1_/R2_")
            raise SpecError(f"SPEC: gains: {name} is not a gain the {flight.controller} "
                            f"controller flies with ({used}; FOS_POS_/ATT_OMEGA/ZETA): every "
                            "trial would cost the same")
        if name in flight.fixed:
            raise SpecError(f"SPEC: gains: {name} is also in fixed")
        if not (isinstance(b, list) and len(b) == 2):
            raise SpecError(f"SPEC: gains: {name}: expected [low, high], got {b!r}")
        lo, hi = (_param_value(name, v, "SPEC: gains") for v in b)
        if not lo < hi:
            raise SpecError(f"SPEC: gains: {name}: [{lo:g}, {hi:g}] needs low < high")
        bounds[name] = (lo, hi)
    for name, (lo, _) in bounds.items():     # twisting needs r1 > r2 on every channel
        other = name.replace("FOS_R1_", "FOS_R2_")
        if name.startswith("FOS_R1_") and other in bounds and not lo > bounds[other][1]:
            raise SpecError(f"SPEC: gains: {name} [{lo:g}, ...] and {other} [..., "
                            f"{bounds[other][1]:g}] overlap: r1 > r2 is required, so "
                            f"{name}'s low must be above {other}'s high")
    section = _mapping(spec.get("samples") or {"n": 1}, "SPEC: samples")
    for name in section:
        if name in bounds or name in flight.fixed:
            raise SpecError(f"SPEC: samples: {name} is also in gains or fixed")
    n, seed, draws = _draws(section, "SPEC: samples", "n")
    if n > 1 and not draws:   # a flight is deterministic: n copies of one cost
        raise SpecError(f"SPEC: samples: n: {n} and no parameter to draw: give NAME: "
                        "{uniform: [low, high]} or {normal: [mean, std]}, or n: 1 (without "
                        "one, every sample flies the same run)")
    held = _number(spec.get("held_out", 0), "SPEC: held_out", 0, 10 ** 5, integer=True)
    held_draws = {}
    if held and not draws:   # the same deterministic flight: nothing the tuning did not see
        raise SpecError(f"SPEC: held_out: {held} and no parameter drawn in samples: every "
                        "held-out flight would be the tuning run itself; give samples a "
                        "parameter to draw, or leave held_out out")
    if held:
        _, _, held_draws = _draws({**section, "n": held, "seed": seed + 1},
                                  "SPEC: held_out", "n")
    lam = _number(spec.get("lambda", 0.0), "SPEC: lambda", 0.0, 1e9)
    trials = _number(spec.get("trials", 20), "SPEC: trials", 1, 10 ** 5, integer=True)
    tseed = _number(spec.get("seed", 0), "SPEC: seed", 0, 2 ** 32 - 1, integer=True)
    batch = spec.get("batch")
    batch = None if batch is None else _number(batch, "SPEC: batch", 1, 10 ** 4, integer=True)

    def rows(d, k):
        return [{name: float(x[i]) for name, x in d.items()} for i in range(k)]
    return TuneSpec(text, flight, bounds, rows(draws, n), rows(held_draws, held), lam,
                    trials, tseed, batch)


def _cost(rows, status, lam) -> tuple[float, float, float]:
    """(cost, mean ITAE x+y+z, mean TV(u)) of a trial's flights."""
    itae = rows[:, [VARIABLES.index(f"itae_{a}") for a in ("x", "y", "z")]].sum(axis=1)
    tv = rows[:, [VARIABLES.index(f"tv_{i}") for i in INPUTS]].sum(axis=1)
    per = itae + lam * tv
    per = np.where((np.array(status) == "OK") & np.isfinite(per), per, _PENALTY)
    return float(per.mean()), _finite_mean(itae), _finite_mean(tv)


def _finite_mean(x: np.ndarray) -> float:
    """The mean of the finite values (NaN when none is: a trial none of whose flights ran)."""
    x = x[np.isfinite(x)]
    return float(x.mean()) if x.size else math.nan


def _trial_runs(spec: TuneSpec, gains: dict, samples: list) -> list:
    return [(k, spec.flight.controller, {**spec.flight.fixed, **s, **gains})
            for k, s in enumerate(samples)]


def run_tune(spec: TuneSpec, client, progress=True):
    """Optuna TPE over spec.bounds, `batch` trials at a time on the cluster; returns
    (study, trial records, best gains, held-out table rows)."""
    import optuna
    from tqdm import tqdm
    optuna.logging.set_verbosity(optuna.logging.WARNING)
    sampler = optuna.samplers.TPESampler(seed=spec.seed)
    study = optuna.create_study(direction="minimize", sampler=sampler)
    batch = spec.batch or _n_workers(client)
    fl = client.scatter(_flight_dict(spec.flight), broadcast=True)
    records = []
    with tqdm(total=spec.trials, unit="trial", disable=not progress, file=sys.stderr,
              desc="tune") as bar:
        while len(records) < spec.trials:
            asked = [study.ask() for _ in range(min(batch, spec.trials - len(records)))]
            gains = [{n: t.suggest_float(n, lo, hi) for n, (lo, hi) in spec.bounds.items()}
                     for t in asked]
            futures = [client.submit(run_chunk, fl, _trial_runs(spec, g, spec.samples),
                                     pure=False) for g in gains]
            # told in the order asked: the same SPEC and batch give the same study
            for t, g, fut in zip(asked, gains, futures):
                _, rows, status = fut.result()
                cost, itae, tv = _cost(rows, status, spec.lam)
                study.tell(t, cost)
                records.append({"trial": t.number, "cost": cost, "itae_xyz": itae,
                                "tv_u": tv, "ok": sum(s == "OK" for s in status), **g})
                bar.update(1)
    best = dict(study.best_trial.params)
    held = []
    if spec.held_out:
        futs = {label: client.submit(run_chunk, fl, _trial_runs(spec, g, spec.held_out),
                                     pure=False)
                for label, g in (("default", {}), ("tuned", best))}
        for label, fut in futs.items():
            _, rows, status = fut.result()
            cost, itae, tv = _cost(rows, status, spec.lam)
            held.append({"gains": label, "cost": cost, "itae_xyz": itae, "tv_u": tv,
                         "ok": sum(s == "OK" for s in status), "n": len(status)})
    return study, records, best, held


def _write_csv(path: Path, records: list) -> None:
    with _replacing(path) as tmp, open(tmp, "w", newline="") as f:
        w = csv.DictWriter(f, fieldnames=list(records[0]))
        w.writeheader()
        w.writerows(records)


def plot_convergence(records: list, path: Path) -> None:
    import matplotlib
    matplotlib.use("Agg")
    import matplotlib.pyplot as plt
    cost = np.array([r["cost"] for r in records])
    fig, ax = plt.subplots(figsize=(7, 4), constrained_layout=True)
    ax.semilogy(np.arange(len(cost)), cost, ".", color="0.6", label="trial")
    ax.semilogy(np.arange(len(cost)), np.minimum.accumulate(cost), "-", label="best so far")
    ax.set_xlabel("trial")
    ax.set_ylabel("cost (mean over samples)")
    ax.set_title("ITAE(x) + ITAE(y) + ITAE(z) + lambda TV(u)")
    ax.legend()
    with _replacing(path) as tmp:
        fig.savefig(tmp, dpi=110)
    plt.close(fig)


# ---------------------------------------------------------------------------------------
# CLI
# ---------------------------------------------------------------------------------------
def _parser(command: str) -> argparse.ArgumentParser:
    doc = SWEEP_DOC if command == "sweep" else TUNE_DOC
    what = ("robustness sweep: a grid and/or Monte Carlo of closed-loop flights on Dask"
            if command == "sweep" else "tune FO-SMC gains with Optuna TPE on Dask")
    p = OneLineParser(prog=f"fosmc-sim {command}", description=what, epilog=doc,
                                formatter_class=argparse.RawDescriptionHelpFormatter)
    p.add_argument("spec", metavar="SPEC.yaml")
    p.add_argument("--out", metavar="DIR", required=True, help="output directory")
    p.add_argument("--scheduler", metavar="ADDRESS", default=None,
                   help="run on this Dask scheduler (e.g. tcp://host:8786) instead of an "
                        "embedded LocalCluster")
    most = max_workers()
    bound = "" if most is None else \
        f"; at most {most}: this machine's memory / {WORKER_BYTES // 2 ** 20} MiB a worker takes"
    p.add_argument("--workers", type=int, default=None,
                   help=f"embedded cluster: worker processes (default: one per core{bound})")
    p.add_argument("--no-progress", action="store_true", help="no progress bar")
    if command == "sweep":
        p.add_argument("--yes", action="store_true",
                       help=f"run a SPEC of more than {MAX_RUNS:,} flights")
        p.add_argument("--chunk", type=int, default=None,
                       help="flights per Dask task (default: about 8 tasks per worker, <= 50)")
    return p


def main(argv: list[str]) -> int:
    command, rest = argv[0], argv[1:]
    args = _parser(command).parse_args(rest)
    try:
        try:
            text = Path(args.spec).read_text(encoding="utf-8")
        except OSError as exc:
            raise SpecError(f"{args.spec}: {exc.strerror}") from None
        except UnicodeDecodeError as exc:   # as fosmc-sim --params says it
            raise SpecError(f"{args.spec}: not a text SPEC (byte 0x{exc.object[exc.start]:02x} "
                            f"at offset {exc.start} is not UTF-8)") from None
        if args.scheduler is not None and args.workers is not None:
            raise SpecError(f"--workers {args.workers} is for the embedded cluster; with "
                            "--scheduler the flights fly on that cluster's own workers")
        check_workers(args.workers)
        # an empty value is no directory and no address (Path("") is the current directory,
        # and an empty address would quietly start the embedded cluster)
        if not args.out:
            raise SpecError("--out '': an empty path; give a directory")
        args.out = Path(args.out)
        if args.scheduler is not None and not args.scheduler.strip():
            raise SpecError(f"--scheduler {args.scheduler!r}: an empty address; give one "
                            "such as tcp://host:8786, or no --scheduler for the embedded "
                            "cluster")
        if args.scheduler is not None:
            _check_port(args.scheduler)
        here = args.scheduler is None     # where the flights fly, whose memory they need
        if command == "sweep":
            spec = load_sweep_spec(text, yes=args.yes, here=here)
            if args.chunk is not None and args.chunk < 1:
                raise SpecError(f"--chunk {args.chunk}: use 1 or more")
        else:
            spec = load_tune_spec(text, here=here)
        _check_out(args.out)
        if command == "sweep":
            _same_spec(args.out, text)
    except SpecError as exc:
        print(f"fosmc-sim {command}: error: {exc}", file=sys.stderr)
        return 2
    try:
        with contextlib.ExitStack() as stack:
            try:   # DIR is made once the cluster is up: a bad --scheduler leaves nothing
                client = stack.enter_context(cluster(args.scheduler, args.workers))
                # where the flights fly: a scheduler's workers, and the embedded cluster's
                # too, each of which has its share of this machine's memory
                check_workers_memory(client, spec.flight)
                _make_out(args.out, text if command == "sweep" else None)
            except SpecError as exc:
                print(f"fosmc-sim {command}: error: {exc}", file=sys.stderr)
                return 2
            if command == "sweep":
                return _sweep(spec, args, client)
            return _tune(spec, args, client)
    except KeyboardInterrupt:
        saved = f" (finished chunks are in {args.out / 'parts'}: the same command " \
            "continues)" if command == "sweep" and (args.out / "parts").is_dir() else ""
        print(f"fosmc-sim {command}: interrupted{saved}", file=sys.stderr)
        return 130


def _sweep(spec: SweepSpec, args, client) -> int:
    ds = run_sweep(spec, args.out, client, progress=not args.no_progress, chunk=args.chunk)
    _write_nc(ds, args.out / "results.nc")
    plot_robustness(ds, spec, args.out / "robustness.png")
    print(summary(ds, spec))
    print(f"wrote {args.out / 'results.nc'} and {args.out / 'robustness.png'}")
    return 0


def _tune(spec: TuneSpec, args, client) -> int:
    out = args.out
    study, records, best, held = run_tune(spec, client, progress=not args.no_progress)
    _write_csv(out / "trials.csv", records)
    plot_convergence(records, out / "convergence.png")
    if not any(r["ok"] for r in records):     # no gains flew: there is no best to load
        print(f"fosmc-sim tune: no trial's flights ended OK ({len(records)} trials, see "
              f"{out / 'trials.csv'}): widen or move the gain bounds", file=sys.stderr)
        return 1
    with _replacing(out / "best.params") as tmp:
        tmp.write_text(format_params(
            best, comment=f"fosmc-sim tune: best of {len(records)} trials (trial "
                          f"{study.best_trial.number}), cost {study.best_value:.6g}\n"
                          f"scenario {spec.flight.scenario}, {spec.flight.duration:g} s; "
                          "load with fosmc-sim --params FILE or fosmc-sitl --params FILE"))
    print(f"best of {len(records)} trials: cost {study.best_value:.6g} (trial "
          f"{study.best_trial.number})")
    for name, v in best.items():
        print(f"  {name} {v:.6g}")
    if held:
        print(f"held-out samples ({held[0]['n']}, not seen by tuning):")
        print(f"{'gains':10s}{'cost':>12s}{'ITAE x+y+z':>13s}{'TV(u)':>12s}{'OK':>6s}")
        for h in held:
            print(f"{h['gains']:10s}{h['cost']:12.5g}{h['itae_xyz']:13.5g}{h['tv_u']:12.5g}"
                  f"{h['ok']:6d}")
        _write_csv(out / "heldout.csv", held)
    print(f"wrote {out / 'best.params'}, {out / 'trials.csv'}, {out / 'convergence.png'}")
    return 0

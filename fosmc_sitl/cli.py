"""fosmc-sim: run the paper's scenarios headless and print their metrics.

    fosmc-sim hover|spiral [--controller fosmc|twisting] [--surface corrected|printed]
              [--alpha A] [--duration T] [--dt H] [--late-from T0] [--plot FILE.png]
              [--json] [--compare] [--param NAME=VALUE ...] [--params FILE]
    fosmc-sim demo [--duration T] [--dt H] [--late-from T0] [--plot FILE.png]
                                       # spiral at alpha = 0.6, FO-SMC vs twisting, one figure
    fosmc-sim sweep SPEC.yaml --out DIR   # robustness sweep on Dask (fosmc-sim sweep --help)
    fosmc-sim tune SPEC.yaml --out DIR    # gain tuning with Optuna on Dask (tune --help)

The exit code is 0 when the run ended OK, 1 when it diverged or reached its horizon, 2 on a
usage error, 130 on Ctrl-C, 141 when stdout's reader went away (| head). --json prints one
object (schema in the issue, documented in main's help).
"""
from __future__ import annotations

import argparse
import gc
import json
import math
import os
import sys

# Only the standard library at import: console() sets up the process (see _fast_start)
# before numpy and numba load; the science is imported where it is used.

__all__ = ["main", "console", "metrics_table", "result_json", "read_params_file"]

_JSON_DOC = """fosmc-sim sweep SPEC.yaml --out DIR and fosmc-sim tune SPEC.yaml --out DIR run
robustness sweeps and gain tuning on Dask: `fosmc-sim sweep --help`, `fosmc-sim tune --help`.

--json prints {"scenario", "controller", "surface", "alpha", "dt", "duration",
"late_from", "exit_status", "metrics": {AXIS: {"rmse", "iae", "itae", "max_error",
"settling_time"}}, "inputs": {INPUT: {"tv", "energy", "hf_share"}}, "final": {AXIS: value},
"params": {NAME: value}} with AXIS in x, y, z, phi, theta, psi (m, rad) and INPUT in u_mu,
u_phi, u_theta, u_psi; settling_time (1 cm / 0.01 rad band) is null when the error never
settles, any non-finite number is null; "params" holds every --param/--params value that
differs from the scenario's own ({} when none does).

--param NAME=VALUE takes the vehicle's science parameters with its ranges and messages:
FOS_ALPHA, FOS_CTRL, FOS_SURFACE, FOS_<K1|K2|K3|K4|BETA|GAMMA|DELTA1|DELTA2|R1|R2|EPS>_<ch>,
FOS_POS_OMEGA/ZETA, FOS_ATT_OMEGA/ZETA, MPC_XY_VEL_MAX, MPC_Z_VEL_MAX, MPC_TILTMAX_AIR,
MPC_YAWRAUTO_MAX, UNC_MASS, UNC_INERTIA, UNC_MOTOR_TAU, DIST_<ch>_<KIND|AMP|OMEGA|T0>, ch in
X Y Z PHI THE PSI. The scenario's own disturbances are the DIST_* defaults (hover: 0.2 sin in
x, y, z from 10, 15, 20 s), so DIST_Z_AMP=1.0 scales the hover's z disturbance. --params FILE
reads NAME VALUE lines (QGC's parameter files too, the vehicle's own names in them passed
over; what `fosmc-sim tune` writes); --param values override the file's."""


# demo: the spiral's default length, and its metrics over t >= 20 s (past the transient), or
# over the last two thirds of a shorter spiral (as fosmc-gcs demo: gcs_tools.demo.late_from)
_DEMO_DURATION, _DEMO_LATE_FROM = 60.0, 20.0


def _finite(v):
    if isinstance(v, dict):
        return {k: _finite(x) for k, x in v.items()}
    if isinstance(v, float) and not math.isfinite(v):
        return None
    return v


def result_json(result, late_from, params: dict | None = None) -> dict:
    """The --json object of one run (a ScenarioResult or ScenarioMetrics); `params`: the
    values set that differ from the scenario's own (scenarios.changed_params)."""
    cfg = result.config
    m = result.metrics(late_from)
    return _finite({
        "scenario": result.scenario, "controller": cfg.controller, "surface": cfg.surface,
        "alpha": cfg.alpha, "dt": cfg.dt, "duration": float(result.steps * cfg.dt),
        "late_from": late_from, "exit_status": result.status.name,
        "metrics": m["metrics"], "inputs": m["inputs"], "final": m["final"],
        "params": dict(params or {}),
    })


def read_params_file(path) -> dict[str, float]:
    """{NAME: value} of a parameter file (parameters.parse_params_text); ValueError on a bad
    line, an unreadable file or one that is not text (UTF-8)."""
    from .parameters import parse_params_text
    if not str(path):
        raise ValueError("--params '': an empty path; give a parameter file")
    try:
        with open(path, encoding="utf-8") as f:
            text = f.read()
    except OSError as exc:
        raise ValueError(f"--params {path}: {exc.strerror}") from None
    except UnicodeDecodeError as exc:
        raise ValueError(f"--params {path}: not a text parameter file (byte "
                         f"0x{exc.object[exc.start]:02x} at offset {exc.start} is not UTF-8)") \
            from None
    return parse_params_text(text, source=f"--params {path}")


def vehicle_only_names() -> frozenset[str]:
    """The names of fosmc-sitl's parameters that are not the science's (PX4's own, the radio,
    the battery..., and each personality's: ArduPilot's aliases, extras and stream rates):
    what a parameter file saved from the vehicle (QGC's) holds beside the science's. Read
    from the vehicle's table (vehicle/param_defs.py) over a default loop configuration,
    without starting anything (0.2 s of imports: only when a file has such a name)."""
    import types

    from vehicle.param_defs import build_table
    from vehicle.personality import PERSONALITIES
    from vehicle.stream_rates import _SERIALS

    from .parameters import DEFINITIONS
    from .sim import LoopConfig
    table = build_table(types.SimpleNamespace(loop=types.SimpleNamespace(config=LoopConfig())))
    names = {p.name for p in table}
    for who in PERSONALITIES.values():
        names.update(a.name for a in who.aliases)
        if who.extra_params is not None:
            names.update(p.name for p in who.extra_params(1))
        names.update(f"SR{n}_{g.name}" for n in range(_SERIALS) for g in who.stream_groups)
    return frozenset(names - set(DEFINITIONS))


def _science_only(values: dict, path) -> dict:
    """A --params file's values without the vehicle's own names (MAV_SYS_ID, COM_*, ...):
    fosmc-sitl takes such a file whole, fosmc-sim its science part, silently (as fosmc-sitl
    skips the saved MAV_SYS_ID). A name neither knows is left in, and refused as it flies."""
    from .parameters import DEFINITIONS
    if all(name in DEFINITIONS for name in values):
        return values
    vehicle = vehicle_only_names()
    return {k: v for k, v in values.items() if k not in vehicle}


class OneLineParser(argparse.ArgumentParser):
    """A bad option refused in one line and exit 2 (argparse's usage block above the error
    buries it): the rule of every command here (fosmc-sim, fosmc-sitl, fosmc-gcs)."""

    def error(self, message):
        self.exit(2, f"{self.prog}: error: {message} (see {self.prog} --help)\n")


def _param_arg(text: str) -> tuple[str, float]:
    name, sep, value = text.partition("=")
    try:
        if not sep:
            raise ValueError
        return name.strip(), float(value)
    except ValueError:
        raise argparse.ArgumentTypeError(f"--param {text!r}: expected NAME=NUMBER") from None


# FOS_CTRL's values, in order
_CONTROLLERS = ("fosmc", "twisting")

# An option and the parameter that sets the same thing: (option, parameter, default, value the
# parameter takes for the option's value)
_BOTH_WAYS = (("alpha", "FOS_ALPHA", 0.6, float),
              ("controller", "FOS_CTRL", "fosmc", _CONTROLLERS.index),
              ("surface", "FOS_SURFACE", "corrected", ("corrected", "printed").index))


def _options_agree(args, params: dict) -> None:
    """Fill in the defaults of --alpha, --controller, --surface; ValueError when one is given
    and a --param/--params value of the same parameter says otherwise (one of them would be
    silently dropped)."""
    for option, name, default, as_param in _BOTH_WAYS:
        given = getattr(args, option)
        if given is not None and name in params and as_param(given) != params[name]:
            raise ValueError(f"--{option} {given} and {name}={params[name]:g} disagree: "
                             "give one of them")
        setattr(args, option, default if given is None else given)


def check_plot_path(path: str, option: str = "--plot") -> None:
    """Refuse, before anything flies, a figure path matplotlib could not write: its folder
    must exist and its extension be a format matplotlib writes (none: PNG). `option` names
    the path in the refusal."""
    if not path:
        raise ValueError(f"{option} '': an empty path; give a file name such as FILE.png")
    folder = os.path.dirname(path) or "."
    if not os.path.isdir(folder):
        raise ValueError(f"{option} {path}: no such directory {folder!r}")
    if not os.access(folder, os.W_OK):
        raise ValueError(f"{option} {path}: directory {folder!r} is not writable")
    if os.path.isdir(path):
        raise ValueError(f"{option} {path}: is a directory; give a file name such as FILE.png")
    ext = os.path.splitext(path)[1][1:].lower()
    if ext:
        from matplotlib.backend_bases import FigureCanvasBase
        formats = FigureCanvasBase.get_supported_filetypes()
        if ext not in formats:
            raise ValueError(f"{option} {path}: matplotlib cannot write .{ext} figures "
                             f"(accepted: {', '.join('.' + f for f in sorted(formats))})")


def _duration(scenario: str, duration: float | None) -> float:
    from .scenarios import DEFAULT_DURATION
    return DEFAULT_DURATION[scenario] if duration is None else float(duration)


def _fmt(v):
    return "-" if v is None else f"{v:.3e}"


def metrics_table(named: list[tuple[str, dict]]) -> str:
    """Text table of one or more metric sets side by side ({"metrics", "inputs", "final"})."""
    from .metrics import AXES, INPUTS
    lines = []
    head = f"{'':10s}{'':12s}" + "".join(f"{name:>14s}" for name, _ in named)
    lines.append(head)
    for key in ("rmse", "iae", "itae", "max_error", "settling_time"):
        for ax in AXES:
            row = f"{ax:10s}{key:12s}" + "".join(f"{_fmt(m['metrics'][ax][key]):>14s}"
                                                 for _, m in named)
            lines.append(row)
    for key in ("tv", "energy", "hf_share"):
        for name in INPUTS:
            row = f"{name:10s}{key:12s}" + "".join(f"{_fmt(m['inputs'][name][key]):>14s}"
                                                   for _, m in named)
            lines.append(row)
    return "\n".join(lines)


def _parser() -> argparse.ArgumentParser:
    from .controllers import CONTROLLERS, SURFACES
    from .scenarios import DEFAULT_DURATION, SCENARIOS
    p = OneLineParser(prog="fosmc-sim", description=__doc__.split("\n")[0],
                                epilog=_JSON_DOC,
                                formatter_class=argparse.RawDescriptionHelpFormatter)
    p.add_argument("scenario", choices=SCENARIOS + ("demo",))
    p.add_argument("--controller", choices=CONTROLLERS, default=None, help="default fosmc")
    p.add_argument("--surface", choices=SURFACES, default=None, help="default corrected")
    p.add_argument("--alpha", type=float, default=None,
                   help="Caputo order, 0 < A <= 1 (default 0.6)")
    p.add_argument("--duration", type=float, default=None,
                   help="seconds (default: " + ", ".join(
                       f"{name} {t:g} s" for name, t in DEFAULT_DURATION.items()) +
                   f", demo {_DEMO_DURATION:g} s)")
    p.add_argument("--dt", type=float, default=1e-3,
                   help="control period = step (s, default 0.001)")
    p.add_argument("--late-from", type=float, default=None,
                   help="metrics over t >= T0 only (default: the whole run; demo: t >= "
                        f"{_DEMO_LATE_FROM:g} s of its {_DEMO_DURATION:g} s, the last two "
                        "thirds of a shorter --duration)")
    p.add_argument("--plot", metavar="FILE.png", default=None, help="write the figures")
    p.add_argument("--json", action="store_true",
                   help="print JSON instead: one object, a list of two with --compare")
    p.add_argument("--compare", action="store_true",
                   help="also fly the other controller (twisting beside fosmc, fosmc beside "
                        "twisting, however chosen) at the same dt, table side by side")
    p.add_argument("--param", type=_param_arg, action="append", default=[],
                   metavar="NAME=VALUE", help="set a science parameter (repeatable; see below)")
    p.add_argument("--params", metavar="FILE", default=None,
                   help="read parameters from FILE (NAME VALUE lines, e.g. tune's best.params)")
    return p


def main(argv=None) -> int:
    argv = sys.argv[1:] if argv is None else list(argv)
    if argv and argv[0] in ("sweep", "tune"):
        from . import sweep
        return sweep.main(argv)
    args = _parser().parse_args(argv)
    from .scenarios import changed_params, check_late_from, check_memory, run_scenario, \
        run_scenario_metrics, scenario_defaults
    out = sys.stdout
    try:
        if args.scenario == "demo":
            _demo_options(args)
        params = _science_only(read_params_file(args.params), args.params) \
            if args.params is not None else {}
        params.update(dict(args.param))
        _options_agree(args, params)
        if args.plot is not None:
            check_plot_path(args.plot)
        if args.scenario == "demo":
            return _demo(args, out)
        flight = dict(alpha=args.alpha, surface=args.surface, duration=args.duration,
                      dt=args.dt)
        # (controller, params) of each run: the one chosen (by --controller, or by FOS_CTRL,
        # which then flies whatever the controller keyword says) and with --compare the other
        runs = [(args.controller, params)]
        if args.compare:
            ctrl = params.get("FOS_CTRL")   # a value out of range is refused as it flies
            chosen = _CONTROLLERS[int(ctrl)] if ctrl in (0, 1) else args.controller
            other = {k: v for k, v in params.items() if k != "FOS_CTRL"}
            runs.append(("twisting" if chosen == "fosmc" else "fosmc", other))
        # only a figure needs the whole log; the metrics need a third of its columns. Every
        # run's memory and configuration are checked (scenario_defaults) before the first flies
        duration = _duration(args.scenario, args.duration)
        check_memory(duration, args.dt, log=args.plot is not None, runs=len(runs))
        defaults = [scenario_defaults(args.scenario, controller=c, **flight) for c, _ in runs]
        check_late_from(args.late_from, duration, args.dt)
        fly = run_scenario if args.plot is not None else run_scenario_metrics
        results, set_params = [], []
        for (controller, values), default in zip(runs, defaults):
            results.append(fly(args.scenario, controller=controller, params=values, **flight))
            set_params.append(changed_params(default, values))
        result = results[0]
    except ValueError as err:
        print(f"fosmc-sim: error: {err}", file=sys.stderr)
        return 2
    late = args.late_from
    try:
        if args.json:
            obj = result_json(result, late, set_params[0])
            if args.compare:
                obj = [result_json(r, late, p) for r, p in zip(results, set_params)]
            text = json.dumps(obj, indent=1) + "\n"
        else:
            table = metrics_table([(r.config.controller, r.metrics(late)) for r in results])
    except ValueError as err:
        # a run that stopped (diverged, horizon) before late_from has no metrics over it
        stops = ", ".join(f"{r.config.controller} {r.status.name} after "
                          f"{r.steps * r.config.dt:g} s" for r in results)
        print(f"fosmc-sim: error: {err} ({stops})", file=sys.stderr)
        return 1
    if args.json:
        out.write(text)
    else:
        for r in results:
            out.write(f"{r.scenario} {r.config.controller} ({r.config.surface}) alpha="
                      f"{r.config.alpha} dt={r.config.dt}: {r.status.name} - "
                      f"{r.status.message}\n")
        span = "the whole run" if late is None else f"t >= {late:g} s"
        out.write(f"metrics over {span}\n")
        out.write(table)
        out.write("\n")
    if args.plot is not None:
        from .plots import plot_result
        plot_result(results, args.plot)   # with --compare both, one figure
    return 0 if result.status.name in ("OK", "NONFINITE_CONTROL") else 1


def _demo_options(args) -> None:
    """ValueError for an option demo does not use (it was silently dropped: --json printed
    the table): demo flies FO-SMC against twisting at alpha = 0.6, corrected surface."""
    given = [name for name, on in (
        ("--controller", args.controller is not None), ("--surface", args.surface is not None),
        ("--alpha", args.alpha is not None), ("--json", args.json),
        ("--compare", args.compare),
        ("--param/--params", bool(args.param) or args.params is not None)) if on]
    if given:
        verb = "apply" if "/" in given[0] else "applies"
        raise ValueError(f"{given[0]} {verb} to hover and spiral, not demo (it flies FO-SMC "
                         "against twisting at alpha = 0.6; demo takes --duration, --dt, "
                         "--late-from, --plot)")


def _demo(args, out) -> int:
    """Spiral at alpha = 0.6: FO-SMC (corrected surface) against twisting, one figure."""
    from .scenarios import check_late_from, run_scenario, scenario_config
    from .scenarios import check_memory
    duration = _DEMO_DURATION if args.duration is None else args.duration
    check_memory(duration, args.dt, log=True, runs=2)     # both logs are kept
    scenario_config("spiral", alpha=0.6, duration=duration, dt=args.dt)  # before flying
    late = min(_DEMO_LATE_FROM, duration / 3.0) if args.late_from is None else args.late_from
    try:
        check_late_from(late, duration, args.dt)
    except ValueError:
        if args.late_from is not None:
            raise
        raise ValueError(f"--duration {duration:g}: the demo needs at least 3 periods of "
                         f"dt={args.dt!r} s ({3 * args.dt:g} s)") from None
    fo = run_scenario("spiral", alpha=0.6, duration=duration, dt=args.dt)
    tw = run_scenario("spiral", alpha=0.6, controller="twisting", duration=duration, dt=args.dt)
    out.write("spiral x = sin(0.15 t), y = 2 cos(0.2 t), z = 1.5 + 0.1 t at alpha = 0.6, "
              f"dt = {args.dt} s; FO-SMC {fo.status.name}, twisting {tw.status.name}\n")
    out.write(f"metrics over t >= {late:g} s\n")
    out.write(metrics_table([("fosmc", fo.metrics(late)), ("twisting", tw.metrics(late))]))
    out.write("\n")
    path = args.plot or "fosmc-demo.png"
    from .plots import plot_result
    plot_result([fo, tw], path)
    out.write(f"figure: {path}\n")
    return 0 if fo.status.name == "OK" else 1


def console() -> None:
    """The `fosmc-sim` command: main() as a process, which exits with main's code.

    The cyclic garbage collector is what makes such a process slow to start and to end: the
    modules imported (numba's object graph: 55,000 objects, 110,000 once the loop has loaded;
    20-40 ms per walk) are walked by the collections their own allocation triggers while
    they load, and again by the collections of the interpreter's shutdown (0.15-0.17 s of a
    10-minute spiral's 1.9 s, measured on a shared 2-core machine). sweep and tune (a Dask
    cluster, Optuna) freeze what is imported and keep collecting what the run allocates. A
    flight turns the collector off: all it allocates while it flies is arrays, freed by
    reference counting, and a figure or two with --plot (another 0.05-0.07 s of a warm
    10-minute spiral, against freezing). main() itself, called by a process that goes on
    (tests, notebooks), leaves the collector alone.

    A flight also starts lighter (_fast_start) and, once its output is flushed, ends with
    os._exit: the interpreter's teardown (freeing numba's and numpy's module graphs) has
    nothing left to do for it: nothing on that path registers an atexit handler that writes
    anything (numba writes its cache, and soe.py its tables, when they are built), and no
    thread or child process is left."""
    argv = sys.argv[1:]
    flight = not (argv and argv[0] in ("sweep", "tune"))
    if not flight:
        gc.freeze()
        rc = _main_or_interrupted(argv)
        gc.freeze()
        try:
            sys.stdout.flush()
        except BrokenPipeError:
            rc = _reader_gone()
        sys.exit(rc)
    gc.disable()
    _fast_start()
    rc = _main_or_interrupted(argv)
    try:
        sys.stdout.flush()
    except BrokenPipeError:
        rc = _reader_gone()
    try:
        sys.stderr.flush()
    except BaseException:  # e.g. a closed pipe: let the interpreter report it as it would
        sys.exit(rc)
    os._exit(rc)


def _main_or_interrupted(argv: list[str]) -> int:
    """main(argv); a Ctrl-C its own handling does not see (a SPEC being read, a flight
    flying) is one line and exit 130, as the shell's, not a traceback. The heavy imports are
    done first with SIGINT held (hold_sigint): numpy turns a KeyboardInterrupt in its import
    into an ImportError and its traceback, and the threads they start (OpenBLAS's) keep
    SIGINT blocked, so none of them takes one held later (sweep.cluster)."""
    sweeping = bool(argv) and argv[0] in ("sweep", "tune")
    try:
        release = hold_sigint()
        try:
            if sweeping:
                import distributed  # noqa: F401

                from . import sweep  # noqa: F401
            else:
                from . import scenarios  # noqa: F401
        finally:
            release()
        return main(argv)
    except KeyboardInterrupt:
        print(f"fosmc-sim {argv[0]}: interrupted" if sweeping else "fosmc-sim: interrupted",
              file=sys.stderr)
        return 130
    except BrokenPipeError:
        return _reader_gone()


# The exit code of a Unix tool whose reader went away (128 + SIGPIPE, what a shell shows for
# `yes | head -1`'s yes)
_EXIT_PIPE = 141


def _reader_gone() -> int:
    """stdout's reader went away (fosmc-sim hover | head -1): exit quietly, as a Unix tool
    killed by SIGPIPE does, instead of BrokenPipeError's traceback. stdout is pointed at
    /dev/null so that the interpreter's own last flush has nothing left to fail on. (Python
    ignores SIGPIPE, which the sockets of a sweep's cluster need: it is not made fatal.)"""
    try:
        devnull = os.open(os.devnull, os.O_WRONLY)
        os.dup2(devnull, sys.stdout.fileno())
    except (OSError, ValueError):
        pass
    return _EXIT_PIPE


def hold_sigint():
    """Ignore SIGINT and block it in this thread (what the threads it starts inherit), and
    return the function that restores both, raising KeyboardInterrupt for a SIGINT that came
    meanwhile: Linux keeps a blocked signal pending although it is ignored, as long as no
    thread of the process that does not block it takes it. Processes started meanwhile keep
    the ignore (a spawned Python does), not the block. Without pthread_sigmask (Windows):
    ignored only, and one that came meanwhile is lost."""
    import signal
    previous = signal.signal(signal.SIGINT, signal.SIG_IGN)
    if not hasattr(signal, "pthread_sigmask"):
        return lambda: signal.signal(signal.SIGINT, previous)
    mask = signal.pthread_sigmask(signal.SIG_BLOCK, {signal.SIGINT})

    def release():
        signal.signal(signal.SIGINT, previous)
        signal.pthread_sigmask(signal.SIG_SETMASK, mask)   # a held SIGINT is raised here
    return release


def _fast_start() -> None:
    """Process set-up of a flight, before numpy and numba load (each saves 0.05-0.1 s of a
    warm 10-minute spiral on a shared 2-core machine, none changes a number):

    - one OpenBLAS thread (unless the user set OPENBLAS_NUM_THREADS): numpy's and scipy's
      OpenBLAS each start a worker thread per core when they load, and it spins for tens of
      ms of CPU the compiled loop would use. Nothing on a flight calls a threaded BLAS
      routine (the loop is numba, the metrics numpy's own sums and FFT), and a SOE table
      built with one thread has the same bits as with two (checked on 105 tables);
    - fosmc_sitl.startup.light_blas_check: numba's first cache load checks that
      scipy.linalg.cython_blas imports, which imports all of scipy.linalg (0.1 s)."""
    os.environ.setdefault("OPENBLAS_NUM_THREADS", "1")
    from .startup import light_blas_check
    light_blas_check()


if __name__ == "__main__":  # pragma: no cover
    console()

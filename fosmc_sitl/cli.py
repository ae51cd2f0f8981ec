"""fosmc-sim: run the paper's scenarios headless and print their metrics.

    fosmc-sim hover|spiral [--controller fosmc|twisting] [--surface corrected|printed]
              [--alpha A] [--duration T] [--dt H] [--late-from T0] [--plot FILE.png]
              [--json] [--compare]
    fosmc-sim demo [--plot FILE.png]   # spiral at alpha = 0.6, FO-SMC vs twisting, one figure

The exit code is 0 when the run ended OK, 1 when it diverged or reached its horizon, 2 on a
usage error. --json prints one object (schema in the issue, documented in main's help).
"""
from __future__ import annotations

import argparse
import json
import math
import sys

from .controllers import CONTROLLERS, SURFACES
from .metrics import AXES, INPUTS
from .scenarios import DEFAULT_DURATION, SCENARIOS, run_scenario

__all__ = ["main", "metrics_table", "result_json"]

_JSON_DOC = """--json prints {"scenario", "controller", "surface", "alpha", "dt", "duration",
"late_from", "exit_status", "metrics": {AXIS: {"rmse", "iae", "itae", "max_error",
"settling_time"}}, "inputs": {INPUT: {"tv", "energy", "hf_share"}}, "final": {AXIS: value}}
with AXIS in x, y, z, phi, theta, psi (m, rad) and INPUT in u_mu, u_phi, u_theta, u_psi;
settling_time (1 cm / 0.01 rad band) is null when the error never settles, any non-finite
number is null."""


def _finite(v):
    if isinstance(v, dict):
        return {k: _finite(x) for k, x in v.items()}
    if isinstance(v, float) and not math.isfinite(v):
        return None
    return v


def result_json(result, late_from) -> dict:
    cfg = result.config
    m = result.metrics(late_from)
    return _finite({
        "scenario": result.scenario, "controller": cfg.controller, "surface": cfg.surface,
        "alpha": cfg.alpha, "dt": cfg.dt, "duration": float(result.log.shape[0] * cfg.dt),
        "late_from": late_from, "exit_status": result.status.name,
        "metrics": m["metrics"], "inputs": m["inputs"], "final": m["final"],
    })


def _fmt(v):
    return "-" if v is None else f"{v:.3e}"


def metrics_table(named: list[tuple[str, dict]]) -> str:
    """Text table of one or more metric sets side by side ({"metrics", "inputs", "final"})."""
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
    p = argparse.ArgumentParser(prog="fosmc-sim", description=__doc__.split("\n")[0],
                                epilog=_JSON_DOC,
                                formatter_class=argparse.RawDescriptionHelpFormatter)
    p.add_argument("scenario", choices=SCENARIOS + ("demo",))
    p.add_argument("--controller", choices=CONTROLLERS, default="fosmc")
    p.add_argument("--surface", choices=SURFACES, default="corrected")
    p.add_argument("--alpha", type=float, default=0.6, help="Caputo order, 0 < A <= 1")
    p.add_argument("--duration", type=float, default=None,
                   help=f"seconds (default {DEFAULT_DURATION})")
    p.add_argument("--dt", type=float, default=1e-3, help="control period = step (s)")
    p.add_argument("--late-from", type=float, default=None,
                   help="metrics over t >= T0 only")
    p.add_argument("--plot", metavar="FILE.png", default=None, help="write the figures")
    p.add_argument("--json", action="store_true", help="print one JSON object instead")
    p.add_argument("--compare", action="store_true",
                   help="also fly the twisting controller at the same dt, table side by side")
    return p


def main(argv=None) -> int:
    args = _parser().parse_args(argv)
    out = sys.stdout
    try:
        if args.scenario == "demo":
            return _demo(args, out)
        result = run_scenario(args.scenario, alpha=args.alpha, controller=args.controller,
                              surface=args.surface, duration=args.duration, dt=args.dt)
        results = [result]
        if args.compare:
            other = "twisting" if args.controller == "fosmc" else "fosmc"
            results.append(run_scenario(args.scenario, alpha=args.alpha, controller=other,
                                        surface=args.surface, duration=args.duration,
                                        dt=args.dt))
    except ValueError as err:
        print(f"fosmc-sim: error: {err}", file=sys.stderr)
        return 2
    late = args.late_from
    if args.json:
        obj = result_json(result, late)
        if args.compare:
            obj = [result_json(r, late) for r in results]
        json.dump(obj, out, indent=1)
        out.write("\n")
    else:
        for r in results:
            out.write(f"{r.scenario} {r.config.controller} ({r.config.surface}) alpha="
                      f"{r.config.alpha} dt={r.config.dt}: {r.status.name} - "
                      f"{r.status.message}\n")
        span = "whole run" if late is None else f"t >= {late} s"
        out.write(f"metrics over the {span}\n")
        out.write(metrics_table([(r.config.controller, r.metrics(late)) for r in results]))
        out.write("\n")
    if args.plot:
        from .plots import plot_result
        plot_result(result, args.plot)
    return 0 if result.status.name in ("OK", "NONFINITE_CONTROL") else 1


def _demo(args, out) -> int:
    """Spiral at alpha = 0.6: FO-SMC (corrected surface) against twisting, one figure."""
    late = 20.0 if args.late_from is None else args.late_from
    duration = 60.0 if args.duration is None else args.duration
    fo = run_scenario("spiral", alpha=0.6, duration=duration, dt=args.dt)
    tw = run_scenario("spiral", alpha=0.6, controller="twisting", duration=duration, dt=args.dt)
    out.write("spiral x = sin(0.15 t), y = 2 cos(0.2 t), z = 1.5 + 0.1 t at alpha = 0.6, "
              f"dt = {args.dt} s; FO-SMC {fo.status.name}, twisting {tw.status.name}\n")
    out.write(f"metrics over t >= {late} s\n")
    out.write(metrics_table([("fosmc", fo.metrics(late)), ("twisting", tw.metrics(late))]))
    out.write("\n")
    path = args.plot or "fosmc-demo.png"
    from .plots import plot_result
    plot_result(fo, path)
    out.write(f"figure: {path}\n")
    return 0 if fo.status.name == "OK" else 1


if __name__ == "__main__":  # pragma: no cover
    sys.exit(main())

"""`fosmc-gcs`: ground tools for a running fosmc-sitl (or any PX4-like) vehicle.

    fosmc-gcs fly MISSION [--offboard]     upload and fly a .plan / YAML / JSON mission
    fosmc-gcs record OUT.tlog [--seconds S] record telemetry
    fosmc-gcs plot LOG [--out FIG.png]     figures from a .tlog or an onboard log (.npz or raw)
    fosmc-gcs pack STEM.onboard.json       raw onboard log of a killed vehicle -> STEM.npz
    fosmc-gcs demo                         start a vehicle, fly the paper's spiral, metrics
    fosmc-gcs compare                      the same with FO-SMC and with twisting
    fosmc-gcs formation [--shape v]        a leader and followers over rate-limited radio links

fly, record and plot find their vehicle by --instance N (its API port from vehicle/ports.py: PX4's
14540 + N for N < 10, 40000 + N from 10; default 0) or an explicit --connect address in pymavlink
syntax (udpin:127.0.0.1:14540, udpout:..., tcp:...).
"""
from __future__ import annotations

import argparse
import contextlib
import io
import sys

from fosmc_sitl.cli import OneLineParser

from . import checks

__all__ = ["main"]


def _say(line: str) -> None:
    print(f"fosmc-gcs: {line}", file=sys.stderr, flush=True)


def _signing_key(args) -> bytes | None:
    """The key of --signing-key FILE (None without it); a file that holds none: one line and
    exit 2. Sets args.unsigned_to_signed for main()'s hint."""
    key = None
    if args.signing_key is not None:
        from vehicle.signing import load_key
        try:
            key = load_key(args.signing_key)
        except (OSError, ValueError) as exc:
            print(f"fosmc-gcs {args.command}: --signing-key: {exc}", file=sys.stderr)
            sys.exit(2)
        if key is None:
            print(f"fosmc-gcs {args.command}: --signing-key {args.signing_key}: the file holds "
                  "no key (empty or all zero)", file=sys.stderr)
            sys.exit(2)
    args.unsigned_to_signed = key is None       # read by main() for a hint
    return key


def _connect(args):
    from .link import GroundError, GroundLink, api_address

    key = _signing_key(args)
    try:
        # pymavlink's tcp: prints each refused attempt ("... sleeping"): its own line says it
        with contextlib.redirect_stdout(io.StringIO()):
            gl = GroundLink.connect(args.connect, instance=args.instance, signing_key=key,
                                    progress=_say)
    except OSError as exc:
        raise GroundError(f"--connect {args.connect}: {exc.strerror or exc}: is the vehicle "
                          "running?") from None
    _say(f"waiting for a heartbeat on {args.connect or api_address(args.instance)} "
         f"(up to --wait {args.wait:g} s)...")
    try:
        gl.wait_heartbeat(timeout=args.wait)
    except GroundError as exc:
        gl.close()
        if key is not None and gl.target is None:   # frames with another key are dropped
            raise GroundError(f"{exc} (a vehicle that signs with another key is not heard: "
                              f"is {args.signing_key} its --signing-key?)") from None
        raise
    except BaseException:
        gl.close()
        raise
    args.link = gl
    return gl


def _check_mission(command: str, path: str, home=None) -> bool:
    """Read the mission file (before any vehicle is contacted: home None, only what does not
    need the vehicle's home is checked); say what is wrong with it in one line."""
    from .link import GroundError
    from .mission import load_mission
    try:
        load_mission(path, home)
    except (GroundError, OSError) as exc:
        print(f"fosmc-gcs {command}: {exc}", file=sys.stderr)
        return False
    return True


def _cmd_fly(args) -> int:
    from .fly import fly_mission, home_of, not_px4
    from .mission import load_mission

    if not _check_mission("fly", args.mission):
        return 2
    with _connect(args) as gl:
        why = not_px4(gl)
        if why is not None:
            print(f"fosmc-gcs fly: {why}", file=sys.stderr)
            return 2
        gl.wait_health()
        home = home_of(gl)
        if not _check_mission("fly", args.mission, home):   # its points against this home
            return 2
        summary = fly_mission(gl, load_mission(args.mission, home), offboard=args.offboard,
                              progress=not args.quiet, timeout=args.timeout)
    if not summary.ok:
        print(f"fosmc-gcs fly: {_hinted(args, summary.reason)}", file=sys.stderr)
        return 1
    print(summary.table())
    return 0


def _cmd_record(args) -> int:
    from .record import record

    with _connect(args) as gl:
        n = record(gl, args.out, wall_seconds=args.seconds, sim_seconds=args.sim_seconds)
    print(f"recorded {n} messages to {args.out}")
    return 0 if n > 0 else 1


def _cmd_plot(args) -> int:
    from .plot import plot_log
    from fosmc_sitl.cli import check_plot_path

    if args.out is not None:
        check_plot_path(args.out, "--out")

    for path in plot_log(args.log, args.out):
        print(f"wrote {path}")
    return 0


def _cmd_pack(args) -> int:
    from vehicle.logs import pack_raw, read_raw_header

    for log in args.logs:           # all of them before any is packed (and its files removed)
        read_raw_header(log, data=True)
    for log in args.logs:
        print(f"wrote {pack_raw(log)}")
    return 0


def _cmd_demo(args) -> int:
    from .demo import main_compare, main_demo

    from fosmc_sitl.cli import check_plot_path

    check_plot_path(args.out, "--out")     # before the flight, not after it
    run = main_compare if args.command == "compare" else main_demo
    return run(args.out, alpha=args.alpha, duration=args.duration, speedup=args.speedup,
               work_dir=args.work_dir, instance=args.instance)


def _cmd_formation(args) -> int:
    from vehicle.ports import MAX_INSTANCE

    from .formation import MAX_VEHICLES, LinkCondition, fly_formation, plot, report

    try:
        rates = [float(r) for r in args.rates.split(",")]
    except ValueError:
        print(f"fosmc-gcs formation: --rates {args.rates!r}: expected numbers like "
              "100000,8000,3000", file=sys.stderr)
        return 2
    failing = [what for ok, what in (
        (all(2000 <= r <= 10_000_000 for r in rates),
         f"rates in 2000..10000000 B/s (got {args.rates})"),
        (0 <= args.latency <= 10_000, f"latency 0..10000 ms (got {args.latency:g})"),
        (0 <= args.loss <= 99, f"loss 0..99 % (got {args.loss:g})"),
        (2 <= args.count <= MAX_VEHICLES, f"count 2..{MAX_VEHICLES} (got {args.count})"),
        (args.instance is None or args.instance + args.count - 1 <= MAX_INSTANCE,
         f"--instance {args.instance} --count {args.count}: instances up to {MAX_INSTANCE} "
         f"(the last would be {(args.instance or 0) + args.count - 1})"))
        if not ok]
    if failing:
        print(f"fosmc-gcs formation: {', '.join(failing)}", file=sys.stderr)
        return 2
    if args.plan is not None and not _check_mission("formation", args.plan):
        return 2
    from fosmc_sitl.cli import check_plot_path

    check_plot_path(args.out, "--out")
    key = _signing_key(args)
    args.links = []     # filled by fly_formation, for main()'s hint
    f = fly_formation(count=args.count, shape=args.shape, spacing=args.spacing,
                      conditions=[LinkCondition(r, args.latency, args.loss) for r in rates],
                      segment=args.segment, alpha=args.alpha, speedup=args.speedup,
                      instance=args.instance, connect=args.connect, work_dir=args.work_dir,
                      progress=_say, plan=args.plan, wait=args.wait, signing_key=key,
                      key_file=args.signing_key, links_out=args.links)
    print(report(f))
    plot(f, args.out)
    print(f"figure: {args.out}  ({f.wall_seconds:.0f} s of wall time)")
    if f.unmeasured:
        print(f"fosmc-gcs formation: {len(f.unmeasured)} of {len(rates)} segments not measured: "
              f"{f.ended}; give --plan enough waypoints for {len(rates)} x {args.segment:g} "
              "simulated s", file=sys.stderr)
        return 1
    return 0


def _parser() -> argparse.ArgumentParser:
    ap = OneLineParser(prog="fosmc-gcs", description=__doc__,
                 formatter_class=argparse.RawDescriptionHelpFormatter)
    sub = ap.add_subparsers(dest="command", required=True)

    def with_vehicle(p):
        p.add_argument("--instance", type=checks.instance, default=0,
                       help="vehicle instance N: listen on its API port (14540+N for N < 10, "
                            "40000+N from 10; default 0)")
        p.add_argument("--connect", type=checks.address, default=None, metavar="ADDRESS",
                       help="explicit pymavlink address instead of --instance: "
                            "udpin:HOST:PORT, udpout:HOST:PORT or tcp:HOST:PORT")
        p.add_argument("--wait", type=checks.positive, default=10.0,
                       help="seconds to wait for the vehicle's heartbeat (default 10)")
        signing_key_option(p)
        return p

    def signing_key_option(p):
        p.add_argument("--signing-key", default=None, metavar="FILE",
                       help="sign with the MAVLink 2 key in FILE (the vehicle's --signing-key)")

    p = with_vehicle(sub.add_parser("fly", help="upload and fly a mission"))
    p.add_argument("mission", help=".plan (QGroundControl), .yaml/.yml or .json mission file")
    p.add_argument("--offboard", action="store_true",
                   help="stream the waypoints as offboard setpoints instead of AUTO.MISSION")
    p.add_argument("--timeout", type=checks.positive, default=600.0,
                   help="wall seconds before the flight is declared failed (default 600)")
    p.add_argument("--quiet", action="store_true", help="no progress bar")
    p.set_defaults(run=_cmd_fly)

    p = with_vehicle(sub.add_parser("record", help="record telemetry to a .tlog"))
    p.add_argument("out", help="output .tlog path")
    p.add_argument("--seconds", type=checks.positive, default=None,
                   help="wall seconds to record (without it or --sim-seconds: until stopped "
                        "with Ctrl-C)")
    p.add_argument("--sim-seconds", type=checks.positive, default=None,
                   help="simulated seconds to record (from the vehicle's clock; without it or "
                        "--seconds: until stopped with Ctrl-C)")
    p.set_defaults(run=_cmd_record)

    for name, what, png in (("demo", "start a vehicle and fly the paper's spiral through "
                             "MAVLink (FO-SMC): metrics table and figure", "fosmc-spiral.png"),
                            ("compare", "fly the spiral with FO-SMC, then with the twisting "
                             "controller (parameter FOS_CTRL): both metric tables",
                             "fosmc-compare.png")):
        p = sub.add_parser(name, help=what)
        p.add_argument("--alpha", type=checks.alpha, default=0.6,
                       help="fractional order, 0 < alpha <= 1 (default 0.6)")
        p.add_argument("--duration", type=checks.at_least(1.0, "simulated s of spiral"),
                       default=60.0, help="simulated seconds of spiral (default 60); metrics "
                       "over t >= 20 s, or its last two thirds when shorter")
        p.add_argument("--speedup", type=checks.speedup, default=10.0,
                       help="vehicle speedup; setpoints stream at 50 Hz of wall time (default 10)")
        p.add_argument("--instance", type=checks.instance, default=None,
                       help="vehicle instance (default: the first with free ports)")
        p.add_argument("--work-dir", default=None, help="where logs go (default: a temp folder)")
        p.add_argument("--out", default=png, help=f"figure path (default {png})")
        p.set_defaults(run=_cmd_demo)

    p = sub.add_parser("formation", help="start a swarm (or --connect to one); the leader "
                       "flies the paper's spiral, the followers hold a formation from its "
                       "telemetry through the links, one segment per link rate")
    p.add_argument("--count", type=int, default=3,
                   help="vehicles: a leader and followers (default 3)")
    p.add_argument("--plan", default=None, metavar="MISSION",
                   help="the leader flies this .plan / YAML / JSON mission instead of the spiral")
    p.add_argument("--shape", choices=("line", "v", "circle"), default="line",
                   help="the followers' places: line eastwards of the leader, v behind it on "
                        "both sides, circle around it (default line)")
    p.add_argument("--spacing", type=checks.positive, default=3.0,
                   help="m between formation places, and between the homes of the swarm "
                        "started here (--connect reads the homes; default 3)")
    p.add_argument("--rates", default="100000,8000,3000", metavar="B/S,...",
                   help="link rates (MAV_1_RATE, bytes per simulated s), one segment each "
                        "(default 100000,8000,3000)")
    p.add_argument("--latency", type=checks.non_negative, default=0.0, metavar="MS",
                   help="radio latency each way in every segment (RAD_1_LAT_MS; default 0)")
    p.add_argument("--loss", type=checks.non_negative, default=0.0, metavar="PCT",
                   help="radio loss each way in every segment (RAD_1_LOSS_PCT; default 0)")
    p.add_argument("--segment", type=checks.positive, default=20.0,
                   help="simulated s per rate; the first 5 s are not measured (default 20)")
    p.add_argument("--alpha", type=checks.alpha, default=0.6,
                   help="fractional order, 0 < alpha <= 1 (default 0.6)")
    p.add_argument("--speedup", type=checks.speedup, default=10.0,
                   help="the swarm's speedup (default 10)")
    p.add_argument("--instance", type=checks.instance, default=None,
                   help="first instance (default: the first block with free ports)")
    p.add_argument("--connect", action="store_true",
                   help="use a running `fosmc-sitl --count N -i INSTANCE --spacing M` instead "
                        "of starting one (errors then from the received telemetry)")
    p.add_argument("--wait", type=checks.positive, default=10.0,
                   help="with --connect: seconds to wait for each vehicle's heartbeat "
                        "(default 10)")
    p.add_argument("--work-dir", default=None, help="where logs go (default: a temp folder)")
    p.add_argument("--out", default="fosmc-formation.png",
                   help="figure path (default fosmc-formation.png)")
    signing_key_option(p)       # a swarm started here signs with it too
    p.set_defaults(run=_cmd_formation)

    p = sub.add_parser("plot", help="figures from a .tlog or an onboard .npz log")
    p.add_argument("log", help="a .tlog (the vehicle's or `fosmc-gcs record`'s) or the "
                               "vehicle's onboard .npz")
    p.add_argument("--out", default=None, help="PNG path (default: LOG with .png)")
    p.set_defaults(run=_cmd_plot)

    p = sub.add_parser("pack", help="turn the raw onboard log a killed vehicle left "
                                    "(STEM.onboard.json + .f64) into the usual STEM.npz")
    p.add_argument("logs", nargs="+", help="STEM.onboard.json (or STEM.onboard.f64) files")
    p.set_defaults(run=_cmd_pack)
    return ap


def _hinted(args, reason: str) -> str:
    """`reason`, with a hint when a link without a key met a vehicle that signs (it drops
    every unsigned command: they only time out)."""
    links = getattr(args, "links", None) or [gl for gl in [getattr(args, "link", None)] if gl]
    if getattr(args, "unsigned_to_signed", False) and any(gl.signed() for gl in links):
        return f"{reason} (the vehicle signs its frames: give its key with --signing-key FILE)"
    return reason


def main(argv: list[str] | None = None) -> int:
    args = _parser().parse_args(argv)
    from .link import GroundError, VehicleExited

    try:
        return args.run(args)
    except KeyboardInterrupt:       # Ctrl-C: the tools' finally blocks stopped their vehicles
        print(f"fosmc-gcs {args.command}: interrupted", file=sys.stderr)
        return 130
    except VehicleExited as e:      # the child's own line; 2 when it refused an option
        print(f"fosmc-gcs {args.command}: {e}", file=sys.stderr)
        return 2 if e.returncode == 2 else 1
    except GroundError as e:
        print(f"fosmc-gcs {args.command}: {_hinted(args, str(e))}", file=sys.stderr)
        return 1
    except (OSError, ValueError) as e:      # a missing or unreadable log file
        print(f"fosmc-gcs {args.command}: {e}", file=sys.stderr)
        return 2


if __name__ == "__main__":
    sys.exit(main())

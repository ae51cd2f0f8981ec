"""fosmc-sitl: one simulated FO-SMC quadrotor that MAVLink ground stations fly like PX4 SITL.

    fosmc-sitl                        # instance 0: sysid 1, QGC on udp 14550, MAVSDK on 14540
    fosmc-sitl --instance 1 --speedup 10
    fosmc-sitl --count 16 --spacing 3   # 16 vehicles in one process: sysid 1..16
    python -m vehicle --speedup max --alpha 0.8
"""
from __future__ import annotations

import argparse
import logging
import math
import sys
from pathlib import Path

from fosmc_sitl.cli import OneLineParser

from .app import PX4_HOME, Vehicle, VehicleLabel, VehicleOptions, \
    install_boot_signal_handlers, install_signal_handlers, tick_steps
from .clock import parse_speedup
from .link import ipv4_remote
from .personality import PERSONALITIES
from .ports import LAYOUT, MAX_INSTANCE
from .swarm import Swarm
from .limits import is_lat_lon


# Home altitudes, m AMSL: from below the Dead Sea shore (-430 m) to above Everest (8849 m).
# The vehicle flies up to limits.MAX_ALTITUDE above home, and MAVLink's altitudes are int32 mm
# (GLOBAL_POSITION_INT, HOME_POSITION: +-2147 km), so every altitude it reports fits.
HOME_ALT = (-500.0, 9000.0)


def _home(text: str) -> tuple[float, float, float]:
    try:
        lat, lon, alt = (float(v) for v in text.split(","))
    except ValueError:
        raise argparse.ArgumentTypeError(f"--home {text!r}: expected LAT,LON,ALT "
                                         "(degrees, degrees, metres AMSL)") from None
    if not is_lat_lon(lat, lon):
        raise argparse.ArgumentTypeError(f"--home {text!r}: lat in [-90, 90], lon in [-180, 180]")
    if not HOME_ALT[0] <= alt <= HOME_ALT[1]:
        raise argparse.ArgumentTypeError(f"--home {text!r}: altitude {alt:g} m; use "
                                         f"{HOME_ALT[0]:g}..{HOME_ALT[1]:g} m AMSL")
    return lat, lon, alt


def _port(text: str) -> int:
    try:
        p = int(text)
    except ValueError:
        raise argparse.ArgumentTypeError(f"{text!r}: expected a UDP port 1..65535") from None
    if not 0 < p < 65536:
        raise argparse.ArgumentTypeError(f"{text}: a UDP port is 1..65535")
    return p


def _duration(text: str) -> float:
    try:
        d = float(text)
    except ValueError:
        d = math.nan
    if not (math.isfinite(d) and d > 0.0):
        raise argparse.ArgumentTypeError(f"{text!r}: simulated seconds, a finite number > 0 "
                                         "(leave it out to run until stopped)")
    return d


def _remote(text: str) -> tuple[str, int] | None:
    """HOST:PORT with HOST looked up now, once, as an IPv4 address (link.ipv4_remote)."""
    if text.lower() == "off":
        return None
    host, colon, port = text.rpartition(":")
    if not colon:
        raise argparse.ArgumentTypeError(f"{text!r}: expected HOST:PORT, :PORT or off")
    try:
        return ipv4_remote((host or "127.0.0.1", _port(port)))
    except ValueError as exc:
        raise argparse.ArgumentTypeError(str(exc)) from None


def _bind(text: str) -> str:
    if not text.strip():      # the socket would take "" for every interface, unasked
        raise argparse.ArgumentTypeError(f"{text!r}: an address of this machine (0.0.0.0 for "
                                         "every interface)")
    return text


def _log_dir(text: str) -> Path:
    if not text.strip():      # Path("") is the current directory
        raise argparse.ArgumentTypeError(f"{text!r}: a directory (. for this one)")
    return Path(text)


def _speedup(text: str):
    try:
        return parse_speedup(text)
    except ValueError as exc:
        raise argparse.ArgumentTypeError(str(exc)) from None


def _param(text: str) -> tuple[str, float]:
    name, sep, value = text.partition("=")
    try:
        return name.strip(), float(value)
    except ValueError:
        raise argparse.ArgumentTypeError(f"--param {text!r}: expected NAME=NUMBER") from None


def _params_file(path: str) -> dict[str, float]:
    """A parameter file's values (fosmc-sim's reader: its messages) but the system id
    (MAV_SYS_ID, ArduPilot's SYSID_THISMAV): a saved file records the id of the vehicle that
    saved it, and this one's comes from --instance (--param MAV_SYS_ID is refused)."""
    from fosmc_sitl.cli import read_params_file   # light: no compiled code
    try:
        values = read_params_file(path)
    except ValueError as exc:
        raise argparse.ArgumentTypeError(str(exc)) from None
    for name in ("MAV_SYS_ID", "SYSID_THISMAV"):
        values.pop(name, None)
    return values


class _Help(argparse.ArgumentDefaultsHelpFormatter):
    """Shows defaults, except where the help text already explains a computed one, and
    the empty ones (--param's [], --params' {}: nothing set)."""

    def _get_help_string(self, action):
        if action.default in (None, argparse.SUPPRESS) or action.default in ([], {}):
            return action.help
        return super()._get_help_string(action)


def parser() -> argparse.ArgumentParser:
    ap = OneLineParser(
        prog="fosmc-sitl",
        description="A MAVLink 2 SITL quadrotor flying the fractional-order sliding-mode "
                    "controller; MAVSDK, QGroundControl, MAVProxy and pymavlink connect to it "
                    "as to PX4 SITL (sysid 1+N, compid 1, PX4 ports and modes).",
        formatter_class=_Help)
    ap.add_argument("--instance", "-i", type=int, default=0,
                    help="instance N: sysid 1+N, GCS link bound to 18570+N; API link bound to "
                         "14580+N sending to 14540+N as PX4 for N < 10, to 30000+N sending to "
                         "40000+N from 10 on (vehicle/ports.py)")
    ap.add_argument("--count", "-n", type=int, default=1,
                    help="fly this many vehicles in one process on one clock: instances "
                         "N..N+count-1, each with its own links, parameters and logs")
    ap.add_argument("--spacing", type=float, default=None,
                    help="with --count: metres between homes, eastwards on a line (default 5); every "
                         "home within 10 km of the first")
    ap.add_argument("--grid", action="store_true",
                    help="with --count: homes on a square grid instead of a line")
    ap.add_argument("--speedup", type=_speedup, default=1.0, metavar="X|max",
                    help="simulated seconds per wall second; 'max' runs as fast as possible")
    ap.add_argument("--alpha", type=float, default=0.6,
                    help="fractional order of the plant and controller, 0 < alpha <= 1")
    ap.add_argument("--controller", choices=("fosmc", "twisting"), default="fosmc",
                    help="onboard controller")
    ap.add_argument("--surface", choices=("corrected", "printed"), default="corrected",
                    help="FO-SMC sliding surface (the printed eq. 14 cannot take off)")
    ap.add_argument("--dt", type=float, default=1e-3, help="control period, s")
    ap.add_argument("--tick", type=float, default=None,
                    help="simulated seconds per loop iteration, the link and telemetry "
                         "granularity: a whole number of --dt, at most 10 ms (default: about "
                         "1 ms of wall time, 1 control period at --speedup 1 up to 10 ms from "
                         "--speedup 10)")
    ap.add_argument("--home", type=_home, default=",".join(str(v) for v in PX4_HOME), metavar="LAT,LON,ALT",
                    help="home and local origin: degrees, degrees, metres AMSL")
    ap.add_argument("--bind", type=_bind, default="127.0.0.1",
                    help="address every link binds to: the UDP GCS and API links, and with "
                         "--personality ardupilot its TCP SERIAL0..2 (0.0.0.0 for ground "
                         "stations elsewhere)")
    ap.add_argument("--gcs-port", type=_port, default=None,
                    help="GCS link bind port (default 18570+N)")
    ap.add_argument("--api-port", type=_port, default=None,
                    help="API link bind port (default 14580+N)")
    ap.add_argument("--gcs-remote", type=_remote, default=LAYOUT,
                    metavar="HOST:PORT|off",
                    help="where the GCS link sends until a client talks to it; a host name "
                         "is looked up once, at start, as an IPv4 address (with --count: "
                         "every vehicle's; instances from 254 repeat sysids, so theirs are "
                         "off unless given)")
    ap.add_argument("--api-remote", type=_remote, default=argparse.SUPPRESS,
                    metavar="HOST:PORT|off",
                    help="where the API link sends until a client talks to it, a host name "
                         "looked up once as for --gcs-remote (default 127.0.0.1:14540+N)")
    ap.add_argument("--param", type=_param, action="append", default=[], metavar="NAME=VALUE",
                    help="set a parameter at start (repeatable; overrides --params)")
    ap.add_argument("--params", type=_params_file, default={}, metavar="FILE",
                    help="set the parameters of FILE at start: NAME VALUE lines or QGC's "
                         "parameter file (e.g. fosmc-sim tune's best.params)")
    radio = ap.add_argument_group(
        "radio", "what a telemetry radio does to both links (the parameters RAD_<i>_LAT_MS, "
        "RAD_<i>_LOSS_PCT, RAD_SEED and MAV_<i>_RATE; a --param of the same name wins)")
    radio.add_argument("--radio-latency", type=float, default=None, metavar="MS",
                       help="latency each way, simulated ms")
    radio.add_argument("--radio-loss", type=float, default=None, metavar="PCT",
                       help="share of frames lost each way, percent")
    radio.add_argument("--radio-seed", type=int, default=None, metavar="N",
                       help="seed of the losses (the same seed drops the same frames)")
    radio.add_argument("--radio-rate", type=float, default=None, metavar="BPS",
                       help="data rate, bytes per simulated s: the links' budget MAV_<i>_RATE "
                            "(streams are scaled to fit)")
    ap.add_argument("--duration", type=_duration, default=None,
                    help="stop after this many simulated seconds (default: run until stopped)")
    ap.add_argument("--log-dir", type=_log_dir, default=None,
                    help="write <date>_iN.log (events), .tlog (every MAVLink frame, simulated time) "
                         "and .npz (the onboard loop at the control rate) here (default: none)")
    ap.add_argument("--signing-key", type=Path, default=None, metavar="FILE",
                    help="MAVLink 2 signing: the 32-byte key (raw, 64 hex characters or PX4's "
                         "40-byte file); every frame is signed and unsigned ones are dropped "
                         "(but HEARTBEAT, RADIO_STATUS). An empty FILE takes the first "
                         "SETUP_SIGNING's key (default: no signing; a SETUP_SIGNING key is kept "
                         "for this run only)")
    ap.add_argument("--new-signing-key", type=Path, default=None, metavar="FILE",
                    help="write a fresh random signing key to FILE (mode 0600) and exit")
    ap.add_argument("--personality", choices=tuple(PERSONALITIES), default="px4",
                    help="identity on the wire: px4 (PX4 modes, bytewise parameters) or "
                         "ardupilot (ArduCopter modes such as GUIDED, C-cast parameters, "
                         "ArduPilot parameter names and SRn_* stream rates, and ArduPilot "
                         "SITL's TCP ports SERIAL0..2 5760/5762/5763+10N besides the UDP "
                         "links; vehicle/personality.py)")
    ap.add_argument("--verbose", "-v", action="store_true", help="debug logging")
    return ap


def options_from(args: argparse.Namespace) -> VehicleOptions:
    given = hasattr(args, "api_remote")     # absent: PX4's default 127.0.0.1:14540+N
    return VehicleOptions(
        instance=args.instance, speedup=args.speedup, alpha=args.alpha, dt=args.dt,
        tick=args.tick, controller=args.controller, surface=args.surface, home=args.home,
        bind=args.bind, gcs_port=args.gcs_port, api_port=args.api_port,
        gcs_remote=args.gcs_remote, api_remote=args.api_remote if given else None,
        api_remote_off=given and args.api_remote is None, log_dir=args.log_dir, duration=args.duration,
        params={**args.params, **radio_params(args), **dict(args.param)},
        signing_key=args.signing_key, personality=args.personality)


def radio_params(args: argparse.Namespace) -> dict[str, float]:
    """The --radio-* options as the parameters they set, on both links (GCS 0, API 1)."""
    out: dict[str, float] = {}
    for opt, name in (("radio_latency", "RAD_{}_LAT_MS"), ("radio_loss", "RAD_{}_LOSS_PCT"),
                      ("radio_rate", "MAV_{}_RATE")):
        value = getattr(args, opt, None)
        if value is not None:
            out.update({name.format(i): value for i in (0, 1)})
    if getattr(args, "radio_seed", None) is not None:
        out["RAD_SEED"] = args.radio_seed
    return out


def boot(make) -> tuple[object | None, int]:
    """(make(), 0) under the boot signal handlers, or (None, exit code) with one line on
    stderr: 2 for a refused option (OSError, ValueError), 128 + signal for a SIGTERM or SIGINT
    while booting, whatever error that stop surfaced as (see install_boot_signal_handlers)."""
    stop = install_boot_signal_handlers()
    try:
        return make(), 0
    except BaseException as exc:
        if stop.signum is not None:  # set by the handler that raised Stopped
            print(stop.line(), file=sys.stderr)
            return None, 128 + stop.signum
        if isinstance(exc, (OSError, ValueError)):
            print(f"fosmc-sitl: {exc}", file=sys.stderr)
            return None, 2
        raise


def main(argv: list[str] | None = None) -> int:
    ap = parser()
    args = ap.parse_args(argv)
    if not 0 <= args.instance <= MAX_INSTANCE:
        ap.error(f"--instance {args.instance}: use 0..{MAX_INSTANCE}")
    if not 1 <= args.count <= MAX_INSTANCE + 1 - args.instance:
        ap.error(f"--count {args.count}: use 1..{MAX_INSTANCE + 1 - args.instance} "
                 f"from instance {args.instance}")
    if args.count == 1 and (args.grid or args.spacing is not None):
        ap.error(f"{'--grid' if args.grid else '--spacing'} spreads the homes of a swarm: "
                 "give --count N (N > 1) with it")
    try:                       # before any link binds (the vehicle checks it again)
        tick_steps(options_from(args))
    except ValueError as exc:
        ap.error(str(exc))
    if args.new_signing_key is not None:
        from .signing import write_new_key
        try:
            write_new_key(args.new_signing_key)
        except OSError as exc:
            print(f"fosmc-sitl: --new-signing-key: {exc}", file=sys.stderr)
            return 2
        print(f"signing key written to {args.new_signing_key} (mode 0600); start with "
              f"--signing-key {args.new_signing_key}")
        return 0
    logging.basicConfig(level=logging.DEBUG if args.verbose else logging.INFO,
                        format="%(asctime)s %(vehicle)s%(name)s %(levelname)s %(message)s",
                        stream=sys.stderr)
    for h in logging.getLogger().handlers:      # a swarm's lines say which vehicle
        h.addFilter(VehicleLabel())

    def make():
        opts = options_from(args)
        if args.count == 1:
            return Vehicle(opts)
        return Swarm(opts, args.count, spacing=5.0 if args.spacing is None else args.spacing,
                     grid=args.grid)

    vehicle, rc = boot(make)
    if vehicle is None:
        return rc
    install_signal_handlers(vehicle)
    vehicle.run()
    return 0


def console() -> None:
    """The `fosmc-sitl` command: main() as a process. Like fosmc-sim's (fosmc_sitl.cli.console)
    it first freezes the imported modules out of the cyclic garbage collector, whose full
    collections over numba's object graph cost about 0.15 s of CPU before the loop flies."""
    import gc
    gc.freeze()
    # numba's first compiled-cache load would import all of scipy.linalg (0.1 s) to check
    # that a BLAS exists; the vehicle flies nothing that needs it (fosmc_sitl.startup)
    from fosmc_sitl.startup import light_blas_check
    light_blas_check()
    sys.exit(main())


if __name__ == "__main__":
    console()

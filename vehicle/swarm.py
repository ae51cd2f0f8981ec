"""N vehicles in one process on one simulated clock (`fosmc-sitl --count N`).

Each vehicle is a whole `Vehicle`: its own links (vehicle.ports: instance i is sysid
1 + i, GCS link 18570+i to 14550, API link as the layout says), commander, parameters,
missions, failsafes, logs. They share one SimClock: every tick each vehicle receives and
decides, one BatchLoop call flies all of them (each its own loop, bit for bit as alone), the
clock advances once, then each publishes. `--speedup`
paces them together, and at `--speedup max` they advance together.

One bad vehicle never stops the others: a vehicle whose tick raises is reported, closed (its
logs packed) and left out; its failsafes and crashes are its own commander's business; a flood
on one link is served at most `Link.receive`'s datagrams per tick, like any vehicle's.
"""
from __future__ import annotations

import dataclasses
import errno
import logging
import math
import selectors
import socket
import threading
from pathlib import Path

from .app import LOG_VEHICLE, SPIN, Vehicle, VehicleOptions, _Boot, tick_steps
from .clock import SimClock
from .frames import LocalTangentPlane
from .limits import MAX_HORIZONTAL
from .link import mavlink
from .personality import personality
from .ports import MAX_INSTANCE, bind_error, instance_ports, sysid_of

__all__ = ["Swarm", "spread_homes", "largest_spacing"]

log = logging.getLogger("vehicle.swarm")


def spread_homes(home: tuple[float, float, float], count: int, spacing: float,
                 grid: bool = False) -> list[tuple[float, float, float]]:
    """Homes of `count` vehicles: `spacing` m apart eastwards on a line from `home` (as
    ArduPilot's --auto-offset-line), or row by row northwards on a square grid."""
    # Two vehicles on one spot start inside each other: a swarm needs a spacing > 0 (ArduPilot's
    # --auto-offset-line would stack them at distance 0; refusing says so instead).
    if not (math.isfinite(spacing) and spacing > 0.0):
        raise ValueError(f"--spacing {spacing!r} m: use a finite number > 0 (metres between "
                         f"the {count} vehicles' homes)")
    # Every home within the vehicle's range (limits.MAX_HORIZONTAL of the origin, as any
    # target): 1e300 m put the second home at lat 32.2, lon 63.15 and flew.
    far = _farthest(count, grid)
    if far * spacing > MAX_HORIZONTAL:
        raise ValueError(f"--spacing {spacing:g} m: the farthest home would be "
                         f"{far * spacing:g} m from the first; every home must be within "
                         f"{MAX_HORIZONTAL:g} m (vehicle/limits.py): use --spacing "
                         f"{largest_spacing(count, grid):.7g} or less")
    ltp = LocalTangentPlane(*home)
    cols = _columns(count, grid)
    return [ltp.to_global(spacing * (k // cols), spacing * (k % cols), 0.0)
            for k in range(count)]


def _columns(count: int, grid: bool) -> int:
    return max(1, math.ceil(math.sqrt(count))) if grid else count


def _farthest(count: int, grid: bool) -> float:
    """The farthest home's distance from the first, in spacings."""
    cols = _columns(count, grid)
    return max(math.hypot(k // cols, k % cols) for k in range(count))


def largest_spacing(count: int, grid: bool = False) -> float:
    """The largest --spacing (to 7 significant digits, rounded down) that keeps every home of
    `count` vehicles within MAX_HORIZONTAL of the first; inf for one vehicle."""
    far = _farthest(count, grid)
    if far == 0.0:
        return math.inf
    exact = MAX_HORIZONTAL / far
    scale = 10.0 ** (math.floor(math.log10(exact)) - 6)
    return math.floor(exact / scale) * scale


def _taken_port(opts: VehicleOptions, n: int) -> str | None:
    """The first port instance n binds that another socket holds now ("api link cannot bind
    UDP 127.0.0.1:30725 (Address already in use)"), or None. Any other bind error is left to
    the vehicle, whose links say what it is (an address not of this machine...)."""
    ports = instance_ports(n)
    binds = [("gcs", socket.SOCK_DGRAM, opts.gcs_port or ports.gcs_bind),
             ("api", socket.SOCK_DGRAM, opts.api_port or ports.api_bind)]
    if personality(opts.personality).serial_ports:
        binds += [(f"serial{k}", socket.SOCK_STREAM, port) for k, port in enumerate(ports.serial)]
    for name, kind, port in binds:
        exc = bind_error(kind, opts.bind, port)
        if exc is None:
            continue
        if exc.errno != errno.EADDRINUSE:
            return None
        udp = "UDP" if kind == socket.SOCK_DGRAM else "TCP"
        return f"{name} link cannot bind {udp} {opts.bind}:{port} ({exc.strerror})"
    return None


def _elsewhere(opts: VehicleOptions, n: int, count: int, probes: int = 2000) -> str:
    """What to do when instance n of a swarm of `count` is taken: another --instance (the
    port options name one vehicle's ports, and --count refuses them), the first block of
    `count` free instances after n if `probes` instance checks find one."""
    hint = "Start the swarm from another --instance"
    j = n + 1
    while j + count - 1 <= MAX_INSTANCE and probes > 0:
        for m in range(j, j + count):
            probes -= 1
            if _taken_port(opts, m) is not None:
                j = m + 1
                break
        else:
            return f"{hint}, e.g. --instance {j} (instances {j}..{j + count - 1} are free now)"
    return hint


def _close_unflown(v: Vehicle) -> None:
    """Close a vehicle of a swarm that never started, and remove its logs: they hold its t=0
    and nothing else, and would only stand beside the next run's."""
    stem = None if v.onboard_log is None else v.onboard_log.stem
    try:
        v.close()
    except Exception:
        log.exception("closing sysid %d", v.opts.sysid)
    if stem is None:
        return
    for suffix in (".log", ".tlog", ".npz", ".onboard.json", ".onboard.f64"):
        Path(f"{stem}{suffix}").unlink(missing_ok=True)
    log.info("the swarm did not start: its logs %s.* removed", stem)


def swarm_tick_steps(opts: VehicleOptions, count: int) -> int:
    """Control periods per tick: a vehicle's own choice, stretched towards 10 ms as the swarm
    grows, so that the per-tick cost of N vehicles stays a small share of each tick."""
    single = tick_steps(opts)
    if opts.tick is not None:
        return single
    longest = max(1, round(0.01 / opts.dt))
    return max(single, min(longest, count))


class Swarm:
    """`count` vehicles from instance opts.instance on; `run()` flies them until stopped."""

    def __init__(self, opts: VehicleOptions, count: int, spacing: float = 5.0,
                 grid: bool = False):
        if count < 1:
            raise ValueError(f"--count {count}: use 1 or more")
        last = opts.instance + count - 1
        if last > MAX_INSTANCE:
            raise ValueError(f"--count {count} from instance {opts.instance} reaches instance "
                             f"{last}; the port layout ends at {MAX_INSTANCE}")
        if count > 1 and (opts.gcs_port or opts.api_port or opts.api_remote):
            raise ValueError("--gcs-port, --api-port and --api-remote name one vehicle's ports: "
                             "with --count the layout of vehicle/ports.py gives each its own")
        self.opts = opts
        self.clock = SimClock(opts.dt, opts.speedup)
        self.tick = swarm_tick_steps(opts, count)
        homes = spread_homes(opts.home, count, spacing, grid)
        boot = _Boot()
        boot.start()
        self.vehicles: list[Vehicle] = []
        try:
            for k in range(count):
                n = opts.instance + k
                # the GCS remote as for one vehicle: ports.gcs_remote, in Vehicle
                LOG_VEHICLE.set(f"sysid {sysid_of(n)} (i{n}) ")   # = Vehicle.log_label
                try:
                    taken = _taken_port(opts, n)
                    if taken is not None:
                        raise OSError(errno.EADDRINUSE, f"{taken}; is another instance "
                                      f"running? {_elsewhere(opts, n, count)}")
                    self.vehicles.append(Vehicle(dataclasses.replace(
                        opts, instance=n, home=homes[k]), self.clock, boot))
                except OSError as exc:       # which of the swarm's vehicles could not start
                    raise OSError(f"instance {n} (sysid {sysid_of(n)}) of the swarm: "
                                  f"{exc.strerror or exc}") from None   # no "[Errno 98]"
            LOG_VEHICLE.set("")
            # The batched kernel for this swarm, loaded (on a cold cache: compiled, ~5 s)
            # while the boot heartbeats go on: in the first paced tick it made every vehicle
            # fall that far behind ("SIM cannot keep up" at t=0.01).
            self._rebatch()
            self.batch.step(0)
        except BaseException:
            LOG_VEHICLE.set("")
            boot.finish()
            for v in self.vehicles:
                LOG_VEHICLE.set(v.log_label)
                _close_unflown(v)
            LOG_VEHICLE.set("")
            raise
        LOG_VEHICLE.set("")
        boot.finish()
        for v in self.vehicles:
            LOG_VEHICLE.set(v.log_label)
            v.ready()
        LOG_VEHICLE.set("")
        self.failed: list[tuple[int, str]] = []
        self._stop = threading.Event()
        self._sel = selectors.DefaultSelector()
        for v in self.vehicles:
            for sock in v.conn.sockets:
                self._sel.register(sock, selectors.EVENT_READ, v)

    def stop(self) -> None:
        self._stop.set()

    def _rebatch(self) -> None:
        """One BatchLoop over the vehicles' own loops: one compiled call flies them all."""
        from fosmc_sitl.sim import BatchLoop
        self.batch = BatchLoop([v.plant.loop for v in self.vehicles]) if self.vehicles else None
        self._logging = any(v.onboard_log is not None for v in self.vehicles)

    def _fail(self, v: Vehicle, exc: BaseException) -> None:
        """Take a vehicle whose tick raised out of the swarm; the others fly on."""
        LOG_VEHICLE.set(v.log_label)
        log.exception("sysid %d failed; the other vehicles fly on", v.opts.sysid)
        self.failed.append((v.opts.instance, repr(exc)))
        try:
            v.report(mavlink.MAV_SEVERITY_EMERGENCY, f"Vehicle failed: {exc}"[:200])
            v.conn.flush()
        except Exception:
            pass
        for sock in v.conn.sockets:
            try:
                self._sel.unregister(sock)
            except (KeyError, ValueError):
                pass
        try:
            v.close()
        except Exception:
            log.exception("closing failed sysid %d", v.opts.sysid)
        self.vehicles.remove(v)
        self._rebatch()
        LOG_VEHICLE.set("")

    def _serve(self, timeout: float) -> set[Vehicle]:
        """Wait up to `timeout` wall s for datagrams; receive and answer them at once."""
        served = set()
        try:
            events = self._sel.select(timeout)
        except (InterruptedError, OSError):
            return served
        for key, _ in events:
            v = key.data
            if v in served:
                continue
            served.add(v)
            LOG_VEHICLE.set(v.log_label)
            try:
                v.conn.poll()
                v.conn.flush()
            except Exception as exc:        # a handler error is caught inside poll already
                self._fail(v, exc)
        LOG_VEHICLE.set("")
        return served

    def run(self) -> None:
        clock, tick = self.clock, self.tick
        end_steps = None if self.opts.duration is None else round(self.opts.duration / clock.dt)
        log.info("%d vehicles (sysid %d..%d) ready; speedup %s, %d control periods per tick",
                 len(self.vehicles), self.vehicles[0].opts.sysid, self.vehicles[-1].opts.sysid,
                 "max" if clock.speedup is None else f"{clock.speedup:g}", tick)
        spin = SPIN if clock.speedup is not None and clock.speedup >= 2.0 else 0.0
        clock.start()
        for v in self.vehicles:
            LOG_VEHICLE.set(v.log_label)
            v.begin()
            v.stream_hold = v.flush_hold(tick)
        LOG_VEHICLE.set("")
        while not self._stop.is_set() and self.vehicles:
            if end_steps is not None and clock.steps >= end_steps:
                break
            budget = clock.wait_budget(clock.steps + tick)
            while budget > 0.0 and not self._stop.is_set():
                self._serve(max(0.0, budget - spin) if budget > spin else 0.0)
                budget = clock.wait_budget(clock.steps + tick)
            lag = clock.check_lag(clock.steps + tick)
            self._serve(0.0)
            for v in list(self.vehicles):
                LOG_VEHICLE.set(v.log_label)
                try:
                    if lag is not None:
                        v.report_lag(lag)
                    v.decide(tick, poll=v.conn.radio_holding)   # held by a radio
                except Exception as exc:
                    self._fail(v, exc)
            if not self.vehicles:
                break
            if self._logging:
                statuses, recs = self.batch.run(tick)
            else:
                statuses, recs = self.batch.step(tick), [None] * len(self.vehicles)
            for v, status, rec in zip(list(self.vehicles), statuses, recs):
                LOG_VEHICLE.set(v.log_label)
                try:
                    v.flown(status, rec)
                except Exception as exc:
                    self._fail(v, exc)
            clock.advance(tick)
            for v in list(self.vehicles):
                LOG_VEHICLE.set(v.log_label)
                try:
                    v.publish()
                except Exception as exc:
                    self._fail(v, exc)
            LOG_VEHICLE.set("")
        LOG_VEHICLE.set("")
        self.close()

    def close(self) -> None:
        for v in list(self.vehicles):
            LOG_VEHICLE.set(v.log_label)
            try:
                v.close()
            except Exception:
                log.exception("closing sysid %d", v.opts.sysid)
        LOG_VEHICLE.set("")
        self._sel.close()
        log.info("swarm stopped at t=%.2f s sim; %d vehicles failed%s", self.clock.t,
                 len(self.failed), "".join(f"; instance {n}: {e}" for n, e in self.failed))

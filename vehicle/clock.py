"""Simulated time and its pacing against the wall clock.

Simulated time is an integer count of control periods, so it never accumulates rounding.
Every MAVLink timestamp and every timeout of the vehicle is read from here, never from the
wall clock: at --speedup 10 a 1 s setpoint-loss timeout is 1 s of simulated flight.

Pacing: the step that ends at simulated time t is released when the wall clock reaches
epoch + t / speedup. If the machine falls behind by more than max(max_lag simulated seconds,
max_lag_wall wall seconds) the clock re-anchors its epoch, so that it continues at the
requested rate instead of bursting to catch up, and says so at most every `report_every` wall
seconds with the speedup it achieved (the caller turns that into a STATUSTEXT and a log line).
"""
from __future__ import annotations

import time
from dataclasses import dataclass

__all__ = ["SimClock", "parse_speedup", "LAG_BINS"]

LAG_BINS = (1, 2, 5, 10, 100)   # control periods: histogram edges of the pacing error


def parse_speedup(text: str) -> float | None:
    """'max' -> None (as fast as possible); a positive number -> that factor."""
    if text.strip().lower() == "max":
        return None
    try:
        value = float(text)
    except ValueError:
        raise ValueError(f"speedup {text!r} is neither a number nor 'max'") from None
    if not (value > 0.0 and value < 1e6):
        raise ValueError(f"speedup {value} out of range: use a factor in (0, 1e6) or 'max'")
    return value


@dataclass
class LagReport:
    """The loop fell behind the requested speedup."""

    sim_time: float     # s, when it was noticed
    lag: float          # simulated seconds behind speedup x wall time
    achieved: float     # achieved speedup since the last anchor


class SimClock:
    """Simulated time since boot in whole control periods of `dt` seconds."""

    def __init__(self, dt: float, speedup: float | None, max_lag: float = 0.1,
                 max_lag_wall: float = 0.05, report_every: float = 5.0, wall=time.monotonic):
        if not dt > 0.0:
            raise ValueError(f"control period dt={dt} must be positive")
        self.dt = dt
        self._period_us = round(dt * 1e6)   # every stream stamps its time: computed once
        self.speedup = speedup
        # False at --speedup max: no tick waits (wait_budget 0) and none is late (check_lag
        # None), so the loops skip both calls.
        self.paced = speedup is not None
        self.max_lag = max_lag if speedup is None else max(max_lag, max_lag_wall * speedup)
        self.report_every = report_every
        self._last_report = (-float("inf"), 0)   # (wall, steps)
        self._wall = wall
        self.steps = 0
        self._set_times()
        self.unix_at_boot = time.time()
        self._anchor_wall = wall()
        self._anchor_steps = 0
        self.worst_lead = 0.0   # s of sim time ahead of speedup*wall at release points
        self.worst_lag = 0.0    # s of sim time behind there, while keeping up (below max_lag)
        self.releases = 0
        self.reports = 0
        self.fell_behind = 0
        self.off_by_more_than_dt = 0   # releases further than one control period from ideal
        self.lag_histogram = [0] * (len(LAG_BINS) + 1)   # releases by |lag| in control periods

    def now(self) -> float:
        """Simulated seconds since boot: `t`, as a callable for those given only a way to read
        the time (the links ask twice a tick; a bound method is one call, a lambda two)."""
        return self.t

    def _set_times(self) -> None:
        # `t` (simulated s since boot), `time_usec` and `time_boot_ms`: plain attributes, set
        # whenever `steps` changes (advance), since every tick reads them a dozen times.
        self.t = self.steps * self.dt
        self.time_usec = self.steps * self._period_us
        self.time_boot_ms = self.time_usec // 1000

    @property
    def unix_usec(self) -> int:
        """Wall-clock Unix time at boot plus simulated time: SYSTEM_TIME's view of 'now'."""
        return int(self.unix_at_boot * 1e6) + self.time_usec

    def start(self) -> None:
        """Simulated time `steps` is due now: pacing counts from here."""
        self._anchor_wall = self._wall()
        self._anchor_steps = self.steps

    def advance(self, n_steps: int) -> None:
        self.steps += n_steps
        self._set_times()

    def release_wall_time(self, steps: int) -> float:
        """Wall-clock time (monotonic) at which simulated step count `steps` is due."""
        if self.speedup is None:
            return self._wall()
        return self._anchor_wall + (steps - self._anchor_steps) * self.dt / self.speedup

    def wait_budget(self, steps: int) -> float:
        """Wall seconds left before `steps` is due (<= 0: due now); 0 at max speed."""
        if not self.paced:
            return 0.0
        return self.release_wall_time(steps) - self._wall()

    def check_lag(self, steps: int) -> LagReport | None:
        """Call when the tick ending at `steps` is released: records how far simulated time is
        from speedup x wall time there, and reports (then re-anchors) when it fell behind;
        None at max speed."""
        if not self.paced:
            return None
        wall = self._wall()
        ideal_steps = self._anchor_steps + (wall - self._anchor_wall) * self.speedup / self.dt
        lag = (ideal_steps - steps) * self.dt
        self.releases += 1
        if abs(lag) > self.dt:
            self.off_by_more_than_dt += 1
        periods = abs(lag) / self.dt
        for i, edge in enumerate(LAG_BINS):
            if periods <= edge:
                self.lag_histogram[i] += 1
                break
        else:
            self.lag_histogram[-1] += 1
        if lag <= self.max_lag:
            self.worst_lag = max(self.worst_lag, lag)
            self.worst_lead = max(self.worst_lead, -lag)
            return None
        self.fell_behind += 1
        self._anchor_wall = wall
        self._anchor_steps = steps
        last_wall, last_steps = self._last_report
        if wall - last_wall < self.report_every:
            return None
        elapsed = wall - last_wall
        achieved = ((self.steps - last_steps) * self.dt / elapsed
                    if elapsed != float("inf") else 0.0)
        self._last_report = (wall, self.steps)
        self.reports += 1
        return LagReport(self.steps * self.dt, lag, achieved)

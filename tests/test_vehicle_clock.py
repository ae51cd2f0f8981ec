"""SimClock: simulated time in whole control periods, paced against a (fake) wall clock."""
import pytest

from vehicle.clock import SimClock, parse_speedup

pytestmark = pytest.mark.serial   # dev.py test runs it alone (see pyproject.toml)


class FakeWall:
    def __init__(self):
        self.now = 100.0

    def __call__(self):
        return self.now


def test_timestamps_are_simulated_and_exact():
    c = SimClock(1e-3, 10.0, wall=FakeWall())
    c.advance(123_456)
    assert c.time_boot_ms == 123_456 and c.time_usec == 123_456_000
    assert c.t == pytest.approx(123.456)


def test_release_times_follow_speedup_without_drift():
    wall = FakeWall()
    c = SimClock(1e-3, 10.0, wall=wall)
    c.start()
    # 1 s of simulated time is due 0.1 s of wall time later, 100 s after 10 s: no accumulation.
    assert c.release_wall_time(1000) == pytest.approx(100.1)
    assert c.release_wall_time(100_000) == pytest.approx(110.0, abs=1e-9)


def test_falling_behind_reanchors_and_reports_at_most_every_few_seconds():
    wall = FakeWall()
    c = SimClock(1e-3, 10.0, wall=wall)   # lag threshold: max(0.1 s, 0.05 s wall * 10) = 0.5 s
    c.start()
    wall.now += 0.02                       # 0.2 s of sim time late: tolerated
    assert c.check_lag(10) is None
    wall.now += 1.0                        # 10 s late: reported, epoch re-anchored
    report = c.check_lag(20)
    assert report is not None and report.lag > 9.0
    assert c.release_wall_time(20) == pytest.approx(wall.now)   # no burst to catch up
    wall.now += 1.0
    assert c.check_lag(30) is None         # late again, but reported less than 5 s ago
    assert c.fell_behind == 2


def test_max_speed_never_waits():
    c = SimClock(1e-3, None, wall=FakeWall())
    assert c.wait_budget(10**9) == 0.0 and c.check_lag(10**9) is None


@pytest.mark.parametrize("text,value", [("max", None), ("MAX", None), ("10", 10.0), ("0.5", 0.5)])
def test_speedup_parsing(text, value):
    assert parse_speedup(text) == value


@pytest.mark.parametrize("text", ["0", "-2", "fast", "nan", "inf"])
def test_bad_speedups_are_refused(text):
    with pytest.raises(ValueError):
        parse_speedup(text)

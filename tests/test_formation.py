"""`fosmc-gcs formation` end to end: a `--count 3` swarm in one process, the ground controller
relaying the leader's telemetry to the followers through the vehicles' radio links."""
from __future__ import annotations

import math
import subprocess
import sys

import numpy as np
import pytest

from fosmc_sitl.references import Axis, Trajectory
from fosmc_sitl.sim import ClosedLoop, LoopConfig
from conftest import ROOT
from gcs_tools.children import spawn
from gcs_tools.demo import stop_process
from gcs_tools.fly import global_to_ned
from gcs_tools.formation import ALTITUDE, CLOCK_AHEAD, LeaderSchedule, LinkCondition, \
    _leader_enu, connected_homes, fly_formation, formation_offsets, leader_clock
from gcs_tools.link import GroundLink, api_address
from gcs_tools.pytest_plugin import reserve_instances

pytestmark = pytest.mark.serial   # dev.py test runs it alone (see pyproject.toml)

# The leader's spiral as formation.py sends it (started at (0, 0, ALTITUDE), paper frame = ENU),
# as a scripted trajectory: what `fosmc-sim spiral` flies, with exact references and no link.
MOVED_SPIRAL = Trajectory(x=Axis(amplitude=1.0, omega=0.15),
                          y=Axis(offset=-2.0, amplitude=2.0, omega=0.2, phase=math.pi / 2),
                          z=Axis(offset=ALTITUDE, slope=0.1))


def _leader_off_its_spiral(alpha: float, clock_error: float | None) -> float:
    """Max distance (m) of a leader from the moved spiral over 2..30 s of it, after a hover at
    its start. clock_error None: the scripted spiral. Otherwise the ground's stream at speedup
    10: every 0.2 s simulated a setpoint of _leader_enu (position, velocity, acceleration)
    computed for a moment off its arrival by up to clock_error s (uniform, seeded)."""
    loop = ClosedLoop(LoopConfig(alpha=alpha, horizon=60.0))
    loop.reset()
    loop.armed = True
    loop.set_reference((0.0, 0.0, ALTITUDE), 0.0)
    loop.step(8000)
    rng = np.random.default_rng(7)
    worst = 0.0
    if clock_error is None:
        loop.set_trajectory(MOVED_SPIRAL)
    for k in range(150):
        tau = 0.2 * k
        if clock_error is not None:
            pos, vel, acc = _leader_enu(max(tau + rng.uniform(-clock_error, clock_error), 0.0))
            loop.set_reference(pos, 0.0, vel, acc)
        for j in range(20):
            loop.step(10)
            t = tau + 0.01 * (j + 1)
            if t >= 2.0:
                want = MOVED_SPIRAL.position(t)
                worst = max(worst, float(np.linalg.norm(loop.state.position - want)))
    return worst


def test_formation_offsets_are_the_shapes():
    assert formation_offsets("line", 2, 3.0) == [(3.0, 0.0, 0.0), (6.0, 0.0, 0.0)]
    assert formation_offsets("v", 2, 2.0) == [(2.0, -2.0, 0.0), (-2.0, -2.0, 0.0)]
    ring = formation_offsets("circle", 4, 1.5)
    assert [round((x * x + y * y) ** 0.5, 9) for x, y, _ in ring] == [1.5] * 4


def test_the_leaders_clock_stays_near_its_newest_timestamp_and_never_runs_back():
    # (estimate, newest timestamp received, last sent) -> the time the setpoint is for
    assert leader_clock(10.2, 10.0, 9.9) == 10.2                 # a sane estimate is used
    assert leader_clock(26.0, 10.0, 9.9) == 10.0 + CLOCK_AHEAD   # ran ahead: held
    assert leader_clock(4.0, 10.0, 9.9) == 10.0                  # behind the vehicle: newest
    assert leader_clock(10.1, 10.0, 10.4) == 10.4                # never back: the setpoint waits


def test_the_leaders_spiral_waits_while_the_ground_has_not_heard_it():
    s = LeaderSchedule(t0=10.0, speedup=10.0)
    # a setpoint every 0.02 s of wall time (0.2 s simulated at 10x), the newest timestamp
    # 0.1 s old each time: the spiral runs with the clock
    sent = [s.next(10.0 + 0.2 * k, 9.9 + 0.2 * k, 0.02 * k) for k in range(1, 6)]
    assert [round(tau, 9) for tau, _ in sent] == [0.2, 0.4, 0.6, 0.8, 1.0]
    assert not any(held for _, held in sent)
    # no timestamp after 10.9 s while the estimate runs on to 14 s: the spiral stops at
    # newest + CLOCK_AHEAD, held (sent without feed-forward) once the estimate is beyond it
    gap = [s.next(11.0 + 0.2 * k, 10.9, 0.1 + 0.02 * k) for k in range(1, 16)]
    stop = 10.9 + CLOCK_AHEAD - 10.0
    assert max(tau for tau, _ in gap) == pytest.approx(stop)
    assert [held for _, held in gap] == [11.0 + 0.2 * k > 10.9 + CLOCK_AHEAD
                                         for k in range(1, 16)]
    # timestamps again, first a backlog read within 2 ms of wall time: the spiral resumes
    # where it stopped and advances by at most 1.5 x 10 x the wall time, not 2.3 s at once
    after = [s.next(13.0, 12.9, 0.402), s.next(14.2, 14.1, 0.404), s.next(14.4, 14.3, 0.424)]
    assert [round(tau, 9) for tau, _ in after] == [round(stop, 9), round(stop + 0.03, 9),
                                                  round(stop + 0.23, 9)]
    assert s.paused == pytest.approx(14.4 - 10.0 - (stop + 0.23))


@pytest.mark.parametrize("alpha", [1.0, 0.6])
def test_a_leader_stays_on_its_spiral_when_its_setpoints_land_off_their_time(alpha):
    # The ground computes each of the leader's setpoints for its estimate of the vehicle's
    # clock; at speedup 10 over loopback that estimate was off by 30 ms RMS, up to 170 ms
    # (measured from the received setpoints' tlog): each setpoint lands up to 2 cm (0.45 m/s
    # x 50 ms) from where the last one's extrapolation reached. That must cost no more than
    # those 2 cm over what the scripted spiral (exact references, no link) gives. Before the
    # shaping fed the setpoint's own velocity forward, each such gap became a 12 m/s^2 impulse
    # in q_d'' and at alpha 1 the leader left its spiral by 7 cm with this draw (1.8 m
    # with another; 0.6: 2 cm).
    scripted = _leader_off_its_spiral(alpha, None)
    streamed = _leader_off_its_spiral(alpha, 0.05)
    assert streamed < scripted + 0.02, (scripted, streamed)


@pytest.mark.slow
def test_a_line_holds_and_a_degraded_link_makes_it_measurably_worse(tmp_path):
    # 3 vehicles in a line at speedup 10: 10 s simulated on a clean link, then 10 s with
    # 250 ms latency each way and 10 % loss (the first 3 s of each not measured).
    hold = reserve_instances(3)
    try:
        f = fly_formation(count=3, shape="line", spacing=3.0, segment=10.0, settle=3.0,
                          conditions=(LinkCondition(), LinkCondition(100_000, 250, 10)),
                          instance=hold.instance, work_dir=tmp_path, speedup=10.0)
    finally:
        hold.release()
    clean, degraded = f.segments
    # The bound: the spiral moves at up to 0.45 m/s; on a clean link the leader's position is
    # relayed within ~0.05 s simulated (LOCAL_POSITION_NED stream period plus the ground's
    # loop at speedup 10), ~2 cm, plus the followers' own tracking error (~1 cm): 10 cm max.
    for e in clean.errors:
        assert e.max < 0.10 and e.rms < 0.05, clean.errors
    # 0.5 s of round trip at up to 0.45 m/s: errors of the order of 10-20 cm, 3x the clean ones
    for c, d in zip(clean.errors, degraded.errors):
        assert d.rms > 3 * c.rms and d.rms > 0.04, (clean.errors, degraded.errors)


@pytest.mark.slow
def test_at_alpha_1_the_leader_keeps_its_spiral_over_a_clean_link(tmp_path):
    # The finding of docs/formation.md: at alpha 1 the swarm's leader left its spiral by up to
    # 5.4 m. A leader and a follower at speedup 10, alpha 1, 17 s measured on a clean link.
    hold = reserve_instances(2)
    try:
        f = fly_formation(count=2, shape="line", spacing=3.0, segment=20.0, settle=3.0,
                          conditions=(LinkCondition(),), alpha=1.0, instance=hold.instance,
                          work_dir=tmp_path, speedup=10.0)
    finally:
        hold.release()
    seg, = f.segments
    scripted = _leader_off_its_spiral(1.0, None)   # 1.5 mm: fosmc-sim's spiral, no link
    # The margin: the ground's clock estimate is off by 30 ms RMS (up to 170 ms), so at up to
    # 0.45 m/s its setpoints land 1.4 cm RMS from the spiral's point at their arrival; the
    # filter averages them.
    assert seg.leader.max < scripted + 0.03 and seg.leader.rms < scripted + 0.015, seg.leader
    # and the follower holds its place: before the fix it was 2.2-3.4 m off. Looser than the
    # alpha-0.6 test's 10 cm: on this shared machine a starved ground relayed the leader late
    # (0.20 m max once, during a full test run).
    assert seg.errors[0].max < 0.5 and seg.errors[0].rms < 0.2, seg.errors


@pytest.mark.slow
def test_connect_flies_and_measures_the_formation_from_the_vehicles_real_homes(tmp_path):
    # A swarm started 6 m apart, flown with --spacing 3: the follower belongs 3 m east of the
    # leader (a line). Was: homes taken as --spacing apart, so the follower flew 3 m off its
    # place while the errors, computed in the same assumed frame, said 2 cm.
    hold = reserve_instances(2)
    first = hold.instance
    hold.release()
    with open(tmp_path / "swarm.txt", "wb") as out:
        proc = spawn([sys.executable, "-m", "vehicle", "--instance", str(first), "--count", "2",
                      "--spacing", "6", "--speedup", "10", "--gcs-remote", "off"],
                     stdout=out, stderr=subprocess.STDOUT, cwd=ROOT)
        try:
            f = fly_formation(count=2, shape="line", spacing=3.0, segment=8.0, settle=3.0,
                              conditions=(LinkCondition(),), instance=first, connect=True,
                              wait=120.0, timeout=120.0, speedup=10.0)
            landed = []
            for k in range(2):      # where each one landed, by its own GLOBAL_POSITION_INT
                with GroundLink.connect(api_address(first + k)) as gl:
                    gl.wait_heartbeat(30.0)
                    m = gl.wait_message("GLOBAL_POSITION_INT", 10.0)
                    landed.append((m.lat / 1e7, m.lon / 1e7))
        finally:
            stop_process(proc)
    seg, = f.segments
    assert seg.errors[0].rms < 0.10, seg.errors
    n, e, _ = global_to_ned((*landed[0], 0.0), *landed[1], 0.0)
    (oe, on, _), = formation_offsets("line", 1, 3.0)
    assert math.dist((e, n), (oe, on)) < 0.3, ((e, n), (oe, on))


def test_homes_are_read_and_fosmc_sitls_line_is_kept_within_the_positions_resolution():
    class Home:
        def __init__(self, east):
            self.lat, self.lon = 47.397742, 8.545594 + east / 75_300.0    # ~m per degree east

    class Link:
        def __init__(self, east):
            m = Home(east)
            self._m = type("M", (), {"latitude": round(m.lat * 1e7), "longitude":
                                     round(m.lon * 1e7), "altitude": 488_000})()

        def msg(self, name, fresh=True):
            return self._m

    line = connected_homes([Link(0.0), Link(3.0), Link(6.0)], 3.0)
    assert line == [(0.0, 0.0), (3.0, 0.0), (6.0, 0.0)]          # snapped: exactly the line
    wide = connected_homes([Link(0.0), Link(6.0)], 3.0)
    assert wide[1][0] == pytest.approx(6.0, abs=0.05) and abs(wide[1][1]) < 0.02, wide


@pytest.mark.slow
def test_a_segment_after_the_leaders_mission_landed_is_not_measured_and_fails(tmp_path):
    # square.plan lands about 24 s in: the second 15 s segment would be flown on the ground.
    # Was: reported as 0.000 m (the best link of the figure) and exit 0.
    hold = reserve_instances(2)
    try:
        out = subprocess.run(
            [sys.executable, "-m", "gcs_tools.cli", "formation", "--count", "2", "--plan",
             str(ROOT / "tests" / "data" / "square.plan"), "--segment", "15", "--rates",
             "100000,3000", "--speedup", "10", "--instance", str(hold.instance),
             "--out", str(tmp_path / "f.png"), "--work-dir", str(tmp_path / "w")],
            capture_output=True, text=True, timeout=600, cwd=ROOT)
    finally:
        hold.release()
    assert out.returncode == 1, out.stdout + out.stderr
    lines = out.stdout.splitlines()
    clean, = [ln for ln in lines if "100000 B/s" in ln]
    slow, = [ln for ln in lines if "3000 B/s" in ln]
    assert "F1 rms" in clean and "not measured" not in clean, clean
    assert "not measured: the leader's mission ended (it is on the ground)" in slow, slow
    err = [ln for ln in out.stderr.splitlines() if not ln.startswith("fosmc-gcs: ")]
    assert err == [ln for ln in err if ln.startswith("fosmc-gcs formation: 1 of 2 segments "
                                                     "not measured")] and len(err) == 1, err
    assert (tmp_path / "f.png").stat().st_size > 0

"""`fosmc-gcs formation` end to end: a `--count 3` swarm in one process, the ground controller
relaying the leader's telemetry to the followers through the vehicles' radio links."""
from __future__ import annotations

import pytest

from gcs_tools.formation import LinkCondition, fly_formation, formation_offsets
from gcs_tools.pytest_plugin import reserve_instances


def test_formation_offsets_are_the_shapes():
    assert formation_offsets("line", 2, 3.0) == [(3.0, 0.0, 0.0), (6.0, 0.0, 0.0)]
    assert formation_offsets("v", 2, 2.0) == [(2.0, -2.0, 0.0), (-2.0, -2.0, 0.0)]
    ring = formation_offsets("circle", 4, 1.5)
    assert [round((x * x + y * y) ** 0.5, 9) for x, y, _ in ring] == [1.5] * 4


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

"""The geofence's geometry (vehicle/geofence.py): polygons, circles, distances from home."""
import pytest

from test_missions_protocol import a_fence
from vehicle.frames import LocalTangentPlane
from vehicle.geofence import Geofence
from vehicle.missions import Item

HOME = (47.397742, 8.545594, 488.0)
LIMITS = {"GF_MAX_HOR_DIST": 0.0, "GF_MAX_VER_DIST": 0.0}


def _stored(items):
    return [Item(k, 0, it.command, 1, *it.params, round(it.x * 1e7), round(it.y * 1e7), it.z)
            for k, it in enumerate(items)]


@pytest.fixture
def fence():
    g = Geofence(LocalTangentPlane(*HOME))
    g.load(_stored(a_fence()))
    return g


@pytest.mark.parametrize("north, east, why", [
    (0.0, 0.0, None), (9.9, -9.9, None),                        # inside the 20 m square
    (10.2, 0.0, "outside the inclusion fence"), (0.0, -10.2, "outside the inclusion fence"),
    (3.0, 3.0, "inside an exclusion fence"),                   # in the triangle
    (5.0, 5.0, None),                                           # beyond its hypotenuse
    (-5.5, -4.5, "inside an exclusion fence"),                 # in the 1.5 m circle
    (33.0, 3.0, None),                                          # in the 5 m circle up north
    (34.0, 3.5, "outside the inclusion fence"),
])
def test_inside_an_inclusion_zone_and_no_exclusion_zone(fence, north, east, why):
    assert fence.breach((north, east, -2.0), (0.0, 0.0, 0.0), LIMITS) == why


def test_distances_from_home_are_limited_when_set():
    fence = Geofence(LocalTangentPlane(*HOME))          # no fence list: the limits alone
    limits = {"GF_MAX_HOR_DIST": 5.0, "GF_MAX_VER_DIST": 4.0}
    home = (1.0, 1.0, 0.0)
    assert fence.breach((4.0, 4.0, -3.9), home, limits) is None        # 4.24 m away, 3.9 up
    assert fence.breach((5.0, 4.5, -1.0), home, limits) == "5 m from home (max 5)"
    assert fence.breach((1.0, 1.0, -4.2), home, limits) == "4 m above home (max 4)"


def test_no_fence_and_no_limits_is_no_breach():
    g = Geofence(LocalTangentPlane(*HOME))
    assert g.breach((5000.0, 0.0, -900.0), (0.0, 0.0, 0.0), LIMITS) is None


def test_a_limit_set_at_run_time_counts_from_the_next_check():
    """The limits are read again only after a parameter changed (the commander asks every
    tick): GF_MAX_HOR_DIST set on the vehicle's table breaches at the next check, and 0 again
    turns it off at the next."""
    from vehicle.params import Param, ParamTable
    table = ParamTable()
    for name in LIMITS:
        table.add(Param(name, 0.0, 0.0, 10000.0, name))
    g = Geofence(LocalTangentPlane(*HOME))
    away = (30.0, 40.0, -2.0)                       # 50 m from home
    assert g.breach(away, (0.0, 0.0, 0.0), table) is None
    table.set("GF_MAX_HOR_DIST", 20.0)
    assert g.breach(away, (0.0, 0.0, 0.0), table) == "50 m from home (max 20)"
    table.set("GF_MAX_HOR_DIST", 0.0)
    assert g.breach(away, (0.0, 0.0, 0.0), table) is None

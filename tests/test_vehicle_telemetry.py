"""telemetry.py's pose streams at their edges: saturated and half-even rounded velocities in
GLOBAL_POSITION_INT, and a non-finite state logged as a build error, never raised, the other
streams still sent."""
import dataclasses
import math

import pytest

from inproc import InProcVehicle, Listener, Peer


@pytest.fixture
def vehicle():
    """A vehicle that is not flying (ticked by hand), streaming to a listener on its API link."""
    listener = Listener()
    iv = InProcVehicle(speedup=None, run=False, api_remote=listener.addr)
    peer = Peer(iv, port=listener)
    yield iv.v, peer
    iv.stop()
    peer.close()


def _tick(v, state):
    v.clock.advance(v.tick_steps)
    v.state = state
    v.telemetry.update()
    v.conn.flush()


def test_global_position_int_velocity_is_rounded_half_even_and_saturated(vehicle):
    v, _ = vehicle
    cases = {400.0: 32767, -400.0: -32767, 327.67: 32767, -327.675: -32767,
             0.125: 12, 0.375: 38, -0.125: -12, -0.0: 0, 1e300: 32767}
    for speed, cm in cases.items():
        v.state = dataclasses.replace(v.state, velocity=(speed, -speed, speed))
        msg = v.telemetry.global_position_int().message()
        assert (msg.vx, msg.vy, msg.vz) == (cm, -cm, cm), speed


def test_a_non_finite_state_is_a_build_error_logged_not_raised(vehicle, caplog):
    v, peer = vehicle
    good = v.state
    bad = dataclasses.replace(good, velocity=(math.nan, 0.0, 0.0))
    for _ in range(4):          # every stream is due at the first tick, the pose ones after
        _tick(v, bad)
    names = {m.get_type() for m in peer.pump(0.5)}
    assert v.telemetry.build_errors >= 4          # GLOBAL_POSITION_INT twice, GPS_RAW_INT ...
    assert "cannot build GLOBAL_POSITION_INT" in caplog.text
    assert {"ATTITUDE", "HEARTBEAT", "LOCAL_POSITION_NED"} <= names
    assert "GLOBAL_POSITION_INT" not in names
    errors = v.telemetry.build_errors
    for _ in range(4):
        _tick(v, good)
    assert "GLOBAL_POSITION_INT" in {m.get_type() for m in peer.pump(0.5)}
    assert v.telemetry.build_errors == errors

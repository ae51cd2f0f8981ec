"""The radio model of a link (vehicle/link.py Radio; RAD_<i>_LAT_MS, RAD_<i>_LOSS_PCT, RAD_SEED,
with MAV_<i>_RATE as its data rate), measured over real UDP on loopback against an in-process
vehicle whose simulated clock the test can read."""
from __future__ import annotations

import math
import socket
import struct
import time

from inproc import InProcVehicle, Peer, of_type
from vehicle.__main__ import parser, radio_params
from vehicle.link import mavlink


def _until(peer: Peer, cond, wall: float = 5.0):
    """The first received message with cond(msg), read as soon as it arrives (Peer.wait reads
    in 50 ms slices: at speedup 1 that would add 50 ms of simulated time to a round trip)."""
    end = time.monotonic() + wall
    while time.monotonic() < end:
        peer.sock.settimeout(max(end - time.monotonic(), 1e-3))
        try:
            data = peer.sock.recv(65535)
        except (socket.timeout, BlockingIOError):
            break
        for m in peer.parser.parse_buffer(data) or []:
            if cond(m):
                return m
    return None


def _set_param(peer: Peer, name: str, value: float) -> None:
    """PARAM_SET, repeated until the vehicle answers with the new value (a lossy link)."""
    kind = mavlink.MAV_PARAM_TYPE_INT32 if name == "RAD_SEED" else mavlink.MAV_PARAM_TYPE_REAL32
    wire = struct.unpack("<f", struct.pack("<i", value))[0] if name == "RAD_SEED" else value
    for _ in range(40):
        peer.send(peer.mav.param_set_encode(peer.vehicle.sysid, 1, name.encode(), wire, kind))
        m = _until(peer, lambda m: m.get_type() == "PARAM_VALUE" and m.param_id == name, 0.3)
        if m is not None and (m.param_value == wire or m.param_value == value):
            return
    raise AssertionError(f"{name} was not set to {value}")


def _round_trips(peer: Peer, n: int) -> list[float]:
    """n round trips in simulated seconds: TIMESYNC requests chained, each sent the moment
    the answer to the last arrives; the answers carry the vehicle's time of each request."""
    stamps = []
    for k in range(n + 1):
        peer.send(peer.mav.timesync_encode(0, 1000 + k))
        m = _until(peer, lambda m: m.get_type() == "TIMESYNC" and m.ts1 == 1000 + k, 10.0)
        assert m is not None, f"no answer to TIMESYNC {k}"
        stamps.append(m.tc1 * 1e-9)
    return [b - a for a, b in zip(stamps, stamps[1:])]


def test_a_round_trip_takes_twice_the_latency_set_at_run_time():
    # speedup 1: one control period (1 ms) per tick, the granularity of every delay
    v = InProcVehicle(speedup=1.0)
    try:
        peer = Peer(v)
        tick = v.v.tick_steps * v.v.clock.dt
        base = min(_round_trips(peer, 8))       # what the loop and the client add
        assert base < 5 * tick, base
        for lat_ms in (40.0, 125.0):
            _set_param(peer, "RAD_1_LAT_MS", lat_ms)
            rtt = min(_round_trips(peer, 5))
            # each way the delay is the latency rounded up to a tick: 2 ticks at most in all
            assert abs(rtt - base - 2 * lat_ms / 1000) <= 2 * tick, (lat_ms, rtt, base, tick)
        peer.close()
    finally:
        v.stop()


def _pings(peer: Peer, n: int, wall: float = 8.0) -> set[int]:
    """Send n PINGs (one datagram each, as a client sends) and return the seqs echoed."""
    for k in range(n):
        peer.send(peer.mav.ping_encode(k, k, 0, 0))
        if k % 50 == 49:
            time.sleep(0.02)                # within the reply credit and the socket buffers
    got = set()
    end = time.monotonic() + wall
    while time.monotonic() < end and len(got) < n:
        peer.sock.settimeout(0.5)
        try:
            data = peer.sock.recv(65535)
        except (socket.timeout, BlockingIOError):
            break                   # 0.5 s wall (5 s simulated) of silence: all are in
        got |= {m.seq for m in peer.parser.parse_buffer(data) or [] if m.get_type() == "PING"}
    return got


def test_loss_drops_its_share_each_way_and_the_same_seed_drops_the_same_frames():
    n, loss = 1000, 0.2
    v = InProcVehicle(speedup=10.0, params={"RAD_1_LOSS_PCT": 100 * loss, "RAD_SEED": 7})
    try:
        peer = Peer(v)
        radio = v.link.radio
        in0 = radio.lost_in
        first = _pings(peer, n)
        lost_in = radio.lost_in - in0
        # binomial: 4 standard deviations (a false alarm about once in 16,000 runs)
        assert abs(lost_in - n * loss) <= 4 * math.sqrt(n * loss * (1 - loss)), lost_in
        through = n - lost_in                   # replies sent, each lost on the way out
        assert abs(len(first) - through * (1 - loss)) <= 4 * math.sqrt(
            through * loss * (1 - loss)), (len(first), through)
        # another seed drops other frames; back to 7, the radio drops exactly the same ones
        _set_param(peer, "RAD_SEED", 8)
        other = _pings(peer, n)
        _set_param(peer, "RAD_SEED", 7)
        again = _pings(peer, n)
        assert again == first
        assert other != first and len(other ^ first) > n * loss
        # loss 0 at run time: every ping answered
        _set_param(peer, "RAD_1_LOSS_PCT", 0)
        assert len(_pings(peer, 200)) == 200
        peer.close()
    finally:
        v.stop()


def test_streams_fit_the_radio_rate_with_latency_and_loss():
    rate = 4000.0
    v = InProcVehicle(speedup=10.0, params={"MAV_1_RATE": rate, "RAD_1_LAT_MS": 200,
                                            "RAD_1_LOSS_PCT": 10})
    try:
        peer = Peer(v)
        peer.heartbeat()
        peer.wait(lambda m: m.get_type() == "HEARTBEAT")
        b0, t0 = v.link.tx_bytes, v.t
        got0 = peer.bytes
        window = peer.pump(3.0)
        peer.heartbeat()
        spent, dt = v.link.tx_bytes - b0, v.t - t0
        assert dt > 10.0
        assert spent / dt <= rate, spent / dt
        assert (peer.bytes - got0) / dt <= rate
        # the streams were scaled to fit: ATTITUDE far below its 50 Hz default
        times = [m.time_boot_ms for m in of_type(window, "ATTITUDE")]
        assert len(times) > 10 and (len(times) - 1) / ((times[-1] - times[0]) / 1000) < 25
        peer.close()
    finally:
        v.stop()


def test_the_radio_options_set_the_radio_parameters_on_both_links():
    args = parser().parse_args(["--radio-latency", "80", "--radio-loss", "5", "--radio-seed",
                                "3", "--radio-rate", "9000", "--param", "RAD_1_LAT_MS=10"])
    p = radio_params(args)
    assert p == {"RAD_0_LAT_MS": 80, "RAD_1_LAT_MS": 80, "RAD_0_LOSS_PCT": 5,
                 "RAD_1_LOSS_PCT": 5, "MAV_0_RATE": 9000, "MAV_1_RATE": 9000, "RAD_SEED": 3}
    from vehicle.__main__ import options_from
    opts = options_from(args)
    assert opts.params["RAD_1_LAT_MS"] == 10 and opts.params["RAD_0_LAT_MS"] == 80
    v = InProcVehicle(speedup=10.0, params=opts.params, run=False)
    try:
        v.v.conn.poll()
        gcs, api = (lk.radio for lk in v.v.conn.links)
        assert (gcs.latency, api.latency, gcs.loss, api.seed) == (0.08, 0.01, 0.05, 3)
        assert [lk.budget for lk in v.v.conn.links] == [9000.0, 9000.0]
    finally:
        v.stop()

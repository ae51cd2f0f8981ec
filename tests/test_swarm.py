"""`fosmc-sitl --count N`: N vehicles in one process on one clock, each with its own links,
sysid, home, commander and logs; one bad vehicle never stops the others."""
import math
import random
import socket
import subprocess
import sys
import threading
import time

import pytest
from pymavlink import mavutil

from conftest import ROOT, poll
from gcs_tools.demo import stop_process
from gcs_tools.pytest_plugin import Reservation, reserve_instances
from vehicle.frames import LocalTangentPlane
from vehicle.ports import (DISTINCT_SYSIDS, GCS_REMOTE_PORT, MAX_INSTANCE, instance_ports,
                           sysid_of)
from vehicle.swarm import spread_homes

pytestmark = pytest.mark.serial   # dev.py test runs it alone (see pyproject.toml)

mavlink = mavutil.mavlink
HOME = (47.397742, 8.545594, 488.0)


def test_the_port_layout_is_px4s_for_the_first_ten_and_collides_nowhere_up_to_10000():
    assert instance_ports(0).own == (18570, 14580, 14540)
    assert instance_ports(9).own == (18579, 14589, 14549)
    seen = {}
    for n in range(MAX_INSTANCE + 1):
        for port in instance_ports(n).own:
            assert port not in seen, f"instance {n} port {port} is instance {seen[port]}'s"
            assert port != GCS_REMOTE_PORT and 1024 < port < 65536
            seen[port] = n
    assert len(seen) == 3 * (MAX_INSTANCE + 1)
    assert [sysid_of(n) for n in (0, 1, 253, 254)] == [1, 2, 254, 1]
    with pytest.raises(ValueError, match="0..9999"):
        instance_ports(MAX_INSTANCE + 1)


def test_homes_spread_east_on_a_line_or_row_by_row_on_a_grid():
    ltp = LocalTangentPlane(*HOME)
    line = [ltp.to_local(*h) for h in spread_homes(HOME, 4, 3.0)]
    assert [round(e, 6) for _, e, _ in line] == [0.0, 3.0, 6.0, 9.0]
    assert all(abs(n) < 1e-6 for n, _, _ in line)
    grid = [ltp.to_local(*h) for h in spread_homes(HOME, 5, 2.0, grid=True)]
    assert [(round(n, 6), round(e, 6)) for n, e, _ in grid] == \
        [(0.0, 0.0), (0.0, 2.0), (0.0, 4.0), (2.0, 0.0), (2.0, 2.0)]
    with pytest.raises(ValueError, match="spacing"):
        spread_homes(HOME, 2, float("nan"))


def _free_block(count: int, candidates=None) -> Reservation:
    """Instances i0..i0+count-1 (by default i0 >= 10, distinct sysids so each has a GCS link)
    with free ports, locked against other test processes until released."""
    return reserve_instances(count, candidates)


class Swarm:
    """A `--count N` process with a socket listening as its ground station (the GCS remote)."""

    def __init__(self, tmp_path, count: int, *args: str, speedup: str = "10", candidates=None):
        self.gcs = socket.socket(socket.AF_INET, socket.SOCK_DGRAM)
        self.gcs.bind(("127.0.0.1", 0))
        self.gcs.settimeout(0.2)
        self.reservation = _free_block(count, candidates)
        self.i0 = self.reservation.instance
        self.count = count
        self.log = open(tmp_path / "swarm.log", "wb")
        self.proc = subprocess.Popen(
            [sys.executable, "-m", "vehicle", "--instance", str(self.i0), "--count", str(count),
             "--speedup", speedup, "--gcs-remote", f"127.0.0.1:{self.gcs.getsockname()[1]}",
             *args], cwd=ROOT, stdout=self.log, stderr=subprocess.STDOUT)
        self.log_path = tmp_path / "swarm.log"

    def instances(self):
        return range(self.i0, self.i0 + self.count)

    def stop(self):
        stop_process(self.proc)
        self.log.close()
        self.gcs.close()
        self.reservation.release()


@pytest.fixture
def swarm(tmp_path):
    started = []

    def start(count, *args, speedup="10", candidates=None):
        s = Swarm(tmp_path, count, *args, speedup=speedup, candidates=candidates)
        started.append(s)
        return s

    yield start
    for s in started:
        s.stop()


def _gcs_heartbeats(s: Swarm, wall: float = 120.0) -> dict[int, tuple[object, tuple]]:
    """Flying-loop heartbeats on the shared GCS port until every sysid has sent one."""
    parser = mavlink.MAVLink(None)
    want = {sysid_of(n) for n in s.instances()}
    got = {}
    end = time.monotonic() + wall
    while time.monotonic() < end and set(got) != want:
        try:
            data, addr = s.gcs.recvfrom(65535)
        except socket.timeout:
            assert s.proc.poll() is None, s.log_path.read_text()[-3000:]
            continue
        for m in parser.parse_buffer(data) or []:
            if m.get_type() == "HEARTBEAT" and m.system_status != mavlink.MAV_STATE_BOOT:
                got.setdefault(m.get_srcSystem(), (m, addr))
    assert set(got) == want, f"heard {sorted(got)}, wanted {sorted(want)}"
    return got


# Instances past the 254 distinct sysids; the first reservable ones of the layout from 700.
PAST_SYSIDS = range(700, 760)


@pytest.mark.parametrize("count", [1, 3])
def test_past_254_sysids_a_given_gcs_remote_is_used_by_a_swarm_as_by_one_vehicle(swarm, count):
    """ports.gcs_remote, one rule: from instance 254 on the GCS link is off unless a remote is
    given; given, every vehicle sends there, alone (`-i 700`) or in a swarm (`--count 3`)."""
    s = swarm(count, "--api-remote", "off", candidates=PAST_SYSIDS)
    assert s.i0 >= DISTINCT_SYSIDS
    got = _gcs_heartbeats(s, wall=90.0)
    assert sorted(got) == sorted(sysid_of(n) for n in s.instances())
    assert {addr[1] for _, addr in got.values()} == \
        {instance_ports(n).gcs_bind for n in s.instances()}


def test_count_16_gives_every_vehicle_its_sysid_its_gcs_port_and_its_api_ports(swarm):
    s = swarm(16)
    heard = _gcs_heartbeats(s)
    # QGC's one port sees 16 distinct autopilots, each from its own GCS bind port.
    for n in s.instances():
        hb, addr = heard[sysid_of(n)]
        assert addr == ("127.0.0.1", instance_ports(n).gcs_bind)
        assert hb.autopilot == mavlink.MAV_AUTOPILOT_PX4 and hb.type == mavlink.MAV_TYPE_QUADROTOR

    uids = set()
    packer = mavlink.MAVLink(None, srcSystem=245, srcComponent=190)
    for n in s.instances():
        ports = instance_ports(n)
        api = mavutil.mavlink_connection(f"udpin:127.0.0.1:{ports.api_remote}")
        try:
            hb = api.recv_match(type="HEARTBEAT", blocking=True, timeout=10)
            assert hb is not None and hb.get_srcSystem() == sysid_of(n)
            # Commands to the vehicle's own GCS port come back from that vehicle.
            probe = socket.socket(socket.AF_INET, socket.SOCK_DGRAM)
            probe.settimeout(5)
            probe.sendto(packer.command_long_encode(
                sysid_of(n), 1, mavlink.MAV_CMD_REQUEST_MESSAGE, 0,
                mavlink.MAVLINK_MSG_ID_AUTOPILOT_VERSION, 0, 0, 0, 0, 0, 0).pack(packer),
                ("127.0.0.1", ports.gcs_bind))
            reply = mavlink.MAVLink(None)
            version = None
            end = time.monotonic() + 10
            while version is None and time.monotonic() < end:
                data, addr = probe.recvfrom(65535)
                for m in reply.parse_buffer(data) or []:
                    if m.get_type() == "AUTOPILOT_VERSION":
                        version = m
            probe.close()
            assert version is not None and version.get_srcSystem() == sysid_of(n)
            uids.add(version.uid)
        finally:
            api.close()
    assert len(uids) == 16
    assert s.proc.poll() is None


def _mavsdk(port: int):
    from mavsdk import ComponentType, Configuration, Mavsdk

    m = Mavsdk(Configuration.create_with_component_type(ComponentType.GROUND_STATION))
    m.add_any_connection(f"udpin://127.0.0.1:{port}")
    system = m.first_autopilot(60.0)
    assert system is not None
    return m, system


@pytest.mark.slow
def test_four_mavsdk_clients_fly_four_vehicles_of_one_process_at_once(swarm):
    pytest.importorskip("mavsdk")
    from mavsdk.plugins.action import Action
    from mavsdk.plugins.mission import Mission, MissionItem, MissionPlan
    from mavsdk.plugins.offboard import Offboard, PositionNedYaw
    from mavsdk.plugins.telemetry import Telemetry

    s = swarm(4, "--spacing", "4", speedup="5")
    _gcs_heartbeats(s)
    homes = spread_homes(HOME, 4, 4.0)
    results, errors = {}, []

    def offboard_square(k, system):
        tel, action, off = Telemetry(system), Action(system), Offboard(system)
        poll(tel.health_all_ok, 60, "health")
        action.set_takeoff_altitude(3.0)
        action.arm()
        action.takeoff()
        poll(lambda: -tel.position_velocity_ned().position.down_m > 2.9, 60, "takeoff")
        off.set_position_ned(PositionNedYaw(0.0, 0.0, -3.0, 0.0))
        off.start()
        target = (3.0, 2.0 * k, -3.0)
        off.set_position_ned(PositionNedYaw(*target, 0.0))

        def there():
            p = tel.position_velocity_ned().position
            return math.dist((p.north_m, p.east_m, p.down_m), target) < 0.1

        poll(there, 60, "offboard target")
        p = tel.position_velocity_ned().position
        off.stop()
        return p.north_m, p.east_m, p.down_m

    def mission(k, system):
        tel, mis = Telemetry(system), Mission(system)
        poll(tel.health_all_ok, 60, "health")
        ltp = LocalTangentPlane(*homes[k])
        nan = float("nan")

        def item(north, east, action):
            lat, lon, _ = ltp.to_global(north, east, 0.0)
            return MissionItem(latitude_deg=lat, longitude_deg=lon, relative_altitude_m=3.0,
                               speed_m_s=nan, is_fly_through=False, gimbal_pitch_deg=nan,
                               gimbal_yaw_deg=nan, camera_action=MissionItem.CameraAction.NONE,
                               loiter_time_s=nan, camera_photo_interval_s=nan,
                               acceptance_radius_m=0.3, yaw_deg=nan,
                               camera_photo_distance_m=nan, vehicle_action=action)

        mis.upload_mission(MissionPlan([item(0.0, 0.0, MissionItem.VehicleAction.TAKEOFF),
                                        item(3.0, 0.0, MissionItem.VehicleAction.NONE),
                                        item(3.0, 1.0, MissionItem.VehicleAction.LAND)]))
        Action(system).arm()
        mis.start_mission()
        poll(lambda: -tel.position_velocity_ned().position.down_m > 2.5, 60, "mission takeoff")
        poll(lambda: not tel.armed(), 120, "mission flown to its landing, disarmed")
        p = tel.position_velocity_ned().position
        return p.north_m, p.east_m, p.down_m

    def fly(k):
        m, system = _mavsdk(instance_ports(s.i0 + k).api_remote)
        try:
            results[k] = (offboard_square if k % 2 == 0 else mission)(k, system)
        except BaseException as exc:
            errors.append((k, exc))
        finally:
            m.destroy()

    threads = [threading.Thread(target=fly, args=(k,)) for k in range(4)]
    for t in threads:
        t.start()
    for t in threads:
        t.join(300)
    assert not errors, errors
    # Each vehicle's LOCAL_POSITION_NED is from its own home.
    for k in (0, 2):
        assert math.dist(results[k], (3.0, 2.0 * k, -3.0)) < 0.1
    for k in (1, 3):
        assert math.dist(results[k][:2], (3.0, 1.0)) < 0.3 and abs(results[k][2]) < 0.05
    assert s.proc.poll() is None


def test_a_flooded_vehicle_and_a_failsafe_never_disturb_their_neighbour(swarm):
    s = swarm(3)
    _gcs_heartbeats(s)
    a, b, c = s.instances()
    conns = {n: mavutil.mavlink_connection(f"udpin:127.0.0.1:{instance_ports(n).api_remote}",
                                           source_system=245) for n in (a, b, c)}
    try:
        def drain(n):
            while conns[n].recv_match(blocking=False) is not None:
                pass                              # what queued up while we were not reading

        def command(n, cmd, *p, drained=False):
            if not drained:
                drain(n)
            p = list(p) + [0.0] * (7 - len(p))
            conns[n].mav.command_long_send(sysid_of(n), 1, cmd, 0, *p)
            ack = conns[n].recv_match(type="COMMAND_ACK", blocking=True, timeout=10,
                                      condition=f"COMMAND_ACK.command=={cmd}")
            assert ack is not None and ack.result == mavlink.MAV_RESULT_ACCEPTED, ack

        for n in (b, c):
            conns[n].recv_match(type="HEARTBEAT", blocking=True, timeout=10)
            command(n, mavlink.MAV_CMD_COMPONENT_ARM_DISARM, 1)
            command(n, mavlink.MAV_CMD_NAV_TAKEOFF, *[math.nan] * 7)
        time.sleep(1.5)                           # 15 simulated s: both hover at 2.5 m

        # b: OFFBOARD with a setpoint stream that stops, so it fails safe and lands. The
        # telemetry queued since the takeoff is read first: parsing it between the last
        # setpoint and the mode change took longer than COM_OF_LOSS_T (1 simulated s, 0.1
        # wall s at 10x) on a loaded machine, and OFFBOARD was refused for no setpoint.
        drain(b)
        for _ in range(10):
            conns[b].mav.set_position_target_local_ned_send(
                0, sysid_of(b), 1, mavlink.MAV_FRAME_LOCAL_NED, 2552, 0, 0, -2.5, 0, 0, 0,
                0, 0, 0, 0, 0)
            time.sleep(0.02)
        command(b, mavlink.MAV_CMD_DO_SET_MODE, 1, 6, 0, drained=True)

        # a: flooded from another port with garbage and valid frames.
        flood = socket.socket(socket.AF_INET, socket.SOCK_DGRAM)
        junk = mavlink.MAVLink(None, srcSystem=99, srcComponent=1)
        frame = junk.heartbeat_encode(6, 8, 0, 0, 0).pack(junk)
        rng = random.Random(3)
        while conns[c].recv_match(blocking=False) is not None:
            pass
        t_end = time.monotonic() + 3.0
        sent = 0
        c_alt, c_times = [], []
        while time.monotonic() < t_end:
            for _ in range(100):
                data = frame if sent % 2 else bytes(rng.getrandbits(8) for _ in range(40))
                flood.sendto(data, ("127.0.0.1", instance_ports(a).api_bind))
                sent += 1
            while (m := conns[c].recv_match(type="LOCAL_POSITION_NED", blocking=False)):
                c_alt.append(-m.z)
                c_times.append(time.monotonic())
            time.sleep(0.005)
        flood.close()
        assert sent > 10_000
        # c held its altitude throughout, and its telemetry never paused for half the 3 s of
        # wall time after which MAVSDK and QGC drop a vehicle.
        assert len(c_alt) > 50
        assert max(abs(z - 2.5) for z in c_alt) < 0.05
        assert max(b2 - b1 for b1, b2 in zip(c_times, c_times[1:])) < 1.5

        # b failed safe on its own (landing or landed), a still answers, all three alive.
        texts = []
        end = time.monotonic() + 5
        while time.monotonic() < end:
            m = conns[b].recv_match(type="STATUSTEXT", blocking=True, timeout=0.2)
            if m is not None:
                texts.append(m.text)
            if any("offboard" in t.lower() for t in texts):
                break
        assert any("offboard" in t.lower() for t in texts), texts
        command(a, mavlink.MAV_CMD_REQUEST_MESSAGE, mavlink.MAVLINK_MSG_ID_AUTOPILOT_VERSION)
        assert s.proc.poll() is None
    finally:
        for m in conns.values():
            m.close()


def test_a_vehicle_whose_tick_raises_is_taken_out_and_the_others_fly_on(tmp_path):
    from vehicle.app import VehicleOptions
    from vehicle.swarm import Swarm as InProcessSwarm

    block = _free_block(3)
    i0 = block.instance
    sw = InProcessSwarm(VehicleOptions(instance=i0, speedup=None, duration=2.0, gcs_remote=None,
                                       api_remote_off=True), 3)
    bad = sw.vehicles[1]

    def broken():
        raise RuntimeError("injected")

    bad.publish = broken
    try:
        sw.run()
    finally:
        block.release()
    assert sw.failed == [(i0 + 1, "RuntimeError('injected')")]
    assert sw.clock.t == pytest.approx(2.0)
    assert [v.opts.instance for v in sw.vehicles] == [i0, i0 + 2]
    assert all(v.state.position is not None for v in sw.vehicles)


@pytest.mark.parametrize("alpha", [0.6, 1.0])
def test_a_swarm_flies_each_vehicle_bit_for_bit_as_it_flies_alone(alpha):
    """One BatchLoop call per tick flies every vehicle of the swarm; vehicle 0, taking off,
    ends exactly where the same vehicle flying alone ends."""
    from vehicle.app import Vehicle, VehicleOptions
    from vehicle.swarm import Swarm as InProcessSwarm

    block = _free_block(3)
    try:
        opts = VehicleOptions(instance=block.instance, speedup=None, duration=6.0,
                              gcs_remote=None, api_remote_off=True, alpha=alpha)
        sw = InProcessSwarm(opts, 2)
        alone = Vehicle(VehicleOptions(instance=block.instance + 2, speedup=None, duration=6.0,
                                       gcs_remote=None, api_remote_off=True, alpha=alpha))
        for v in (sw.vehicles[0], alone):
            assert v.commander.arm().code == mavlink.MAV_RESULT_ACCEPTED
            assert v.commander.takeoff(2.0, 0.0).code == mavlink.MAV_RESULT_ACCEPTED
        assert sw.tick == alone.tick_steps
        sw.run()
        alone.run()
        flown, grounded = sw.vehicles
        assert flown.state.position[2] < -1.9                     # NED: 1.9 m up
        assert flown.state.position == alone.state.position       # bit for bit
        assert flown.state.quaternion == alone.state.quaternion
        assert grounded.state.position[2] == 0.0
    finally:
        block.release()


def test_a_swarms_log_lines_say_which_vehicle_and_its_logs_hold_its_own(tmp_path):
    """On the console every line a swarm vehicle logs starts with its sysid and instance (one
    vehicle's lines stay unprefixed); each vehicle's --log-dir .log holds its own lines."""
    r = _free_block(2)
    try:
        i0 = r.instance
        out = subprocess.run(
            [sys.executable, "-m", "vehicle", "--instance", str(i0), "--count", "2",
             "--gcs-remote", "off", "--speedup", "max", "--duration", "1",
             "--log-dir", str(tmp_path)], cwd=ROOT, timeout=120, capture_output=True, text=True)
    finally:
        r.release()
    assert out.returncode == 0, out.stderr[-2000:]
    for n in (i0, i0 + 1):
        label = f"sysid {sysid_of(n)} (i{n}) vehicle INFO stopped at t=1.00 s sim"
        assert out.stderr.count(label) == 1, (label, out.stderr[-2000:])
        own = list(tmp_path.glob(f"*_i{n}.log"))
        assert len(own) == 1
        assert own[0].read_text().count(" vehicle INFO stopped at t=1.00 s sim") == 1
    assert " vehicle.swarm INFO swarm stopped" in out.stderr      # the swarm's own: no label


def test_the_swarms_batched_kernel_is_loaded_before_it_is_ready():
    """On a cold numba cache the first paced tick compiled the swarm's batched kernel (~5 s):
    every vehicle said "SIM cannot keep up" at t=0.01 and the swarm began 5 s behind. Built
    before it is ready now, with the boot heartbeats going: the first tick loads nothing."""
    res = reserve_instances(2)
    try:
        code = (
            "from vehicle.app import VehicleOptions\n"
            "from vehicle.swarm import Swarm\n"
            "from fosmc_sitl import stages\n"
            f"s = Swarm(VehicleOptions(instance={res.instance}, speedup=1.0, gcs_remote=None,"
            " api_remote_off=True), 2)\n"
            "before = len(stages.run_batch.overloads)\n"
            "s.batch.step(s.tick)\n"
            "print(before, len(stages.run_batch.overloads))\n"
            "s.close()\n")
        out = subprocess.run([sys.executable, "-c", code], cwd=ROOT, capture_output=True,
                             text=True, timeout=300)
    finally:
        res.release()
    assert out.returncode == 0, out.stderr
    before, after = map(int, out.stdout.split())
    assert before == after == 1, out.stdout


def _signed_with(m, key: bytes) -> bool:
    """Whether message `m` came in a MAVLink 2 frame signed with `key` (pymavlink's
    get_signed() is False for every frame when the parser has no key)."""
    import hashlib
    frame = bytes(m.get_msgbuf())
    return frame[0] == 0xFD and bool(frame[2] & 1) and \
        hashlib.sha256(key + frame[:-6]).digest()[:6] == frame[-6:]


class _Client:
    """A pymavlink ground station on a socket of its own, talking to one vehicle's GCS port."""

    def __init__(self, instance: int, key: bytes | None = None):
        from pymavlink.dialects.v20 import common as v20
        self.addr = ("127.0.0.1", instance_ports(instance).gcs_bind)
        self.sysid = sysid_of(instance)
        self.sock = socket.socket(socket.AF_INET, socket.SOCK_DGRAM)
        self.sock.bind(("127.0.0.1", 0))
        self.sock.settimeout(0.1)
        self.mav = v20.MAVLink(None, srcSystem=255, srcComponent=190)
        self.parser = v20.MAVLink(None)
        self.parser.robust_parsing = True
        if key is not None:
            self.sign(key)

    def sign(self, key: bytes) -> None:
        from vehicle.signing import wall_timestamp
        self.mav.signing.secret_key, self.mav.signing.sign_outgoing = key, True
        self.mav.signing.timestamp = max(self.mav.signing.timestamp, wall_timestamp())

    def send(self, msg) -> None:
        self.sock.sendto(msg.pack(self.mav), self.addr)

    def setup_signing(self, key: bytes) -> None:
        from vehicle.signing import wall_timestamp
        self.send(self.mav.setup_signing_encode(self.sysid, 1, list(key), wall_timestamp()))

    def hello(self, pred=lambda m: True, wall: float = 60.0, what: str = "a frame"):
        """Heartbeats (a ground station's) every 0.5 s until the vehicle sends what `pred`
        takes (to this client's socket: a peer now)."""
        end = time.monotonic() + wall
        while time.monotonic() < end:
            self.send(self.mav.heartbeat_encode(mavlink.MAV_TYPE_GCS, mavlink.MAV_AUTOPILOT_INVALID,
                                                0, 0, 0))
            try:
                return self.wait(pred, wall=0.5)
            except AssertionError:
                pass
        raise AssertionError(f"sysid {self.sysid}: no {what} within {wall} s")

    def wait(self, pred, wall: float = 20.0, what: str = ""):
        end = time.monotonic() + wall
        while time.monotonic() < end:
            try:
                data, _ = self.sock.recvfrom(65535)
            except socket.timeout:
                continue
            for m in self.parser.parse_buffer(data) or []:
                if m.get_srcSystem() == self.sysid and pred(m):
                    return m
        raise AssertionError(f"sysid {self.sysid}: no {what} within {wall} s")

    def close(self) -> None:
        self.sock.close()


REFUSED = "Signing: a key change must be signed with the current key"


def test_vehicles_sharing_a_key_file_agree_on_its_key_and_keep_it_across_a_restart(
        swarm, tmp_path):
    """QA 44 item 2: in a --count swarm on one empty --signing-key file, vehicle 0 took alpha
    from an unsigned SETUP_SIGNING, then vehicle 1 took bravo from another and wrote it over
    alpha: after a restart alpha was heard nowhere. The file is the key: a vehicle without one
    reads the file again first, takes the key another vehicle wrote there, and refuses an
    unsigned (or wrongly signed) change as any keyed vehicle does; one signed with it is
    taken. After a restart every vehicle flies with the file's key."""
    import hashlib
    alpha, bravo, charlie = (hashlib.sha256(w).digest() for w in (b"alpha", b"bravo", b"c"))
    path = tmp_path / "ekey"
    path.write_bytes(b"")
    s = swarm(3, "--signing-key", str(path))
    i0 = s.i0
    first, second, third = (_Client(n) for n in s.instances())
    for c in (first, second, third):     # all flying, none with a key
        c.hello(lambda m: m.get_type() == "HEARTBEAT" and m.system_status !=
                mavlink.MAV_STATE_BOOT, wall=240.0, what="a flying HEARTBEAT")
    first.setup_signing(alpha)
    poll(lambda: path.read_bytes().strip() == alpha.hex().encode(), 30.0, "alpha in the file")
    second.setup_signing(bravo)          # unsigned: vehicle 1 takes alpha from the file first
    text = second.wait(lambda m: m.get_type() == "STATUSTEXT" and "Signing" in m.text,
                       what="STATUSTEXT").text
    assert text == REFUSED[:50]          # STATUSTEXT's 50 characters (the rest: a chunk)
    second.sign(alpha)                   # a client with the file's key is its peer now
    second.hello(lambda m: m.get_type() == "HEARTBEAT" and _signed_with(m, alpha), wall=20.0,
                 what="a HEARTBEAT signed with alpha")
    # Signed with another key, to a vehicle that has none yet: refused the same way.
    third.sign(bravo)
    third.setup_signing(charlie)
    text = third.wait(lambda m: m.get_type() == "STATUSTEXT" and "Signing" in m.text,
                      what="STATUSTEXT").text
    assert text == REFUSED[:50]          # STATUSTEXT's 50 characters (the rest: a chunk)
    assert path.read_bytes().strip() == alpha.hex().encode()
    third.sign(alpha)                    # signed with the file's key: a change, taken
    third.setup_signing(charlie)
    poll(lambda: path.read_bytes().strip() == charlie.hex().encode(), 30.0, "c in the file")
    log = s.log_path.read_text()
    assert f"sysid {sysid_of(i0)} (i{i0}) vehicle.signing INFO signing key set; written to " \
        in log, log[-3000:]
    for n in (i0 + 1, i0 + 2):
        assert log.count(f"sysid {sysid_of(n)} (i{n}) vehicle.signing INFO signing key "
                         f"taken from {path}") == 1, log[-3000:]
    for c in (first, second, third):
        c.close()
    s.stop()

    again = swarm(3, "--signing-key", str(path))
    for n in again.instances():          # every vehicle answers a client with the file's key
        c = _Client(n, key=charlie)
        for _ in range(60):              # until its links are up
            c.send(c.mav.command_long_encode(c.sysid, 1, mavlink.MAV_CMD_REQUEST_MESSAGE, 0,
                                             mavlink.MAVLINK_MSG_ID_AUTOPILOT_VERSION,
                                             0, 0, 0, 0, 0, 0))
            try:
                c.wait(lambda m: m.get_type() == "AUTOPILOT_VERSION", wall=1.0)
                break
            except AssertionError:
                pass
        else:
            raise AssertionError(f"instance {n}: no AUTOPILOT_VERSION for a client signing "
                                 "with the file's key")
        c.wait(lambda m: m.get_type() == "HEARTBEAT" and _signed_with(m, charlie),
               what="a HEARTBEAT signed with the file's key")
        c.close()


def test_a_swarm_whose_port_is_taken_names_the_instance_and_leaves_no_logs(tmp_path):
    """QA 44 item 7: with UDP 30725 held, `-i 720 --count 8 --log-dir l8` said "[Errno 98] api
    link cannot bind UDP 127.0.0.1:30725 ...; Use --instance N or the port options" (which
    --count refuses), without the instance, printed five unlabelled "stopped at t=0.00" lines
    and left empty t=0 logs of i720..i724. Now: the instance and the port, another --instance
    that is free, every line labelled, and no logs of vehicles that never flew."""
    import re
    r = _free_block(5)
    i0, bad = r.instance, r.instance + 3
    port = instance_ports(bad).api_bind
    logs = tmp_path / "l5"
    try:
        r.release()                      # the swarm binds them itself
        with socket.socket(socket.AF_INET, socket.SOCK_DGRAM) as held:
            held.bind(("127.0.0.1", port))
            out = subprocess.run(
                [sys.executable, "-m", "vehicle", "--instance", str(i0), "--count", "5",
                 "--gcs-remote", "off", "--speedup", "max", "--duration", "1",
                 "--log-dir", str(logs)], cwd=ROOT, timeout=180, capture_output=True, text=True)
    finally:
        r.release()
    assert out.returncode == 2, out.stderr[-2000:]
    lines = out.stderr.strip().splitlines()
    last = lines[-1]
    assert last.startswith(f"fosmc-sitl: instance {bad} (sysid {sysid_of(bad)}) of the swarm: "
                           f"api link cannot bind UDP 127.0.0.1:{port} (Address already in "
                           "use); is another instance running? Start the swarm from another "
                           "--instance"), last
    assert "port options" not in out.stderr and "Errno" not in out.stderr
    hint = re.search(r"e\.g\. --instance (\d+) \(instances (\d+)\.\.(\d+) are free now\)", last)
    assert hint is not None, last
    j = int(hint.group(1))
    assert j > bad and (int(hint.group(2)), int(hint.group(3))) == (j, j + 4)
    for line in lines[:-1]:              # every line of a vehicle says which
        assert re.match(r"\S+ \S+ sysid \d+ \(i\d+\) ", line), line
    for n in range(i0, bad):
        assert out.stderr.count(f"sysid {sysid_of(n)} (i{n}) vehicle INFO stopped at t=0.00") \
            == 1, out.stderr[-3000:]
    assert sorted(p.name for p in logs.glob("*")) == []


def test_what_the_boot_thread_serves_is_logged_with_the_vehicles_label():
    """QA 44 item 7: the first vehicle's "signing key set" line had no "sysid S (iN)" prefix:
    a SETUP_SIGNING that came while the swarm booted was served by the boot thread, whose
    lines carried no vehicle. Each connection it serves now logs under its vehicle's label."""
    import logging
    from vehicle.app import VehicleLabel, _Boot
    from vehicle.link import Connection, LinkConfig
    r = _free_block(1)
    n = r.instance
    r.release()
    conn = Connection([LinkConfig("gcs", ("127.0.0.1", instance_ports(n).gcs_bind), None)],
                      sysid=sysid_of(n))
    seen = []
    conn.subscribe("HEARTBEAT", lambda msg, link: logging.getLogger("vehicle.t").warning("hb"))

    class Keep(logging.Handler):
        def emit(self, record):
            seen.append(record.vehicle)

    keep = Keep()
    keep.addFilter(VehicleLabel())
    logging.getLogger("vehicle.t").addHandler(keep)
    boot = _Boot()
    boot.start()
    try:
        boot.add(conn)
        boot.serve(conn, f"sysid {sysid_of(n)} (i{n}) ")
        from pymavlink.dialects.v20 import common as v20
        peer = v20.MAVLink(None, srcSystem=255, srcComponent=190)
        with socket.socket(socket.AF_INET, socket.SOCK_DGRAM) as s:
            s.sendto(peer.heartbeat_encode(6, 8, 0, 0, 0).pack(peer),
                     ("127.0.0.1", instance_ports(n).gcs_bind))
            end = time.monotonic() + 10.0
            while not seen and time.monotonic() < end:
                time.sleep(0.05)
    finally:
        boot.finish()
        conn.close()
        logging.getLogger("vehicle.t").removeHandler(keep)
    assert seen[:1] == [f"sysid {sysid_of(n)} (i{n}) "]

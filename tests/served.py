"""A vehicle-side service alone on a real loopback UDP socket, served by a thread: the mission
protocol, FTP and the like driven by a ground client without a whole vehicle, so that their
timeouts and retries can be set short."""
import threading
import time

from pymavlink import mavutil

from gcs_tools.link import GroundLink
from vehicle.link import Connection, LinkConfig

mavlink = mavutil.mavlink


class Served:
    """A Connection whose service (built by `make(conn)`) a thread serves: polled, its
    `update()` called when it has one, flushed; heartbeating like an autopilot at 5 Hz unless
    `heartbeat` is False."""

    def __init__(self, make, heartbeat: bool = True):
        self.conn = Connection([LinkConfig("test", ("127.0.0.1", 0), None)], sysid=1)
        self.port = self.conn.links[0].sock.getsockname()[1]
        self.service = make(self.conn)
        self._heartbeat = heartbeat
        self._stop = threading.Event()
        self._thread = threading.Thread(target=self._run, daemon=True)
        self._thread.start()

    def _run(self):
        last = 0.0
        update = getattr(self.service, "update", None)
        while not self._stop.is_set():
            now = time.monotonic()
            if self._heartbeat and now - last > 0.2:
                last = now
                self.conn.send(self.conn.packer.heartbeat_encode(
                    mavlink.MAV_TYPE_QUADROTOR, mavlink.MAV_AUTOPILOT_PX4, 1, 0, 3))
            self.conn.poll()
            if update is not None:
                update()
            self.conn.flush()
            self.conn.wait(0.005)

    def close(self):
        self._stop.set()
        self._thread.join(2)
        self.conn.close()


def ground(ep: Served, source_system: int = 245) -> GroundLink:
    """A GroundLink to `ep` that has heartbeated and seen its heartbeat."""
    gl = GroundLink.connect(f"udpout:127.0.0.1:{ep.port}", source_system=source_system)
    gl.conn.mav.heartbeat_send(mavlink.MAV_TYPE_GCS, mavlink.MAV_AUTOPILOT_INVALID, 0, 0, 0)
    gl.wait_heartbeat(5.0)
    return gl

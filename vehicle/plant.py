"""The one seam between the vehicle and the science: fosmc_sitl.sim.ClosedLoop.

The closed loop (fractional plant + FO-SMC + reference shaping + mixer) lives in the paper's
frame. This adapter speaks LOCAL_NED / FRD to the rest of the vehicle, converting through
frames.py, and nothing else in vehicle/ imports the science's simulator.
"""
from __future__ import annotations

import math

import numba

from . import frames
from .state import Actuators, Reference, NedState

__all__ = ["Plant"]

_PI = math.pi
_HALF_PI = 0.5 * math.pi     # frames.euler_enu_to_ned's constants, made once
_TWO_PI = 2.0 * math.pi


@numba.njit(cache=True)
def _ned_state(pose, earlier, h, armed):
    """Plant.state's fields from ClosedLoop.kinematics_arrays, in one compiled call.

    ClosedLoop.kinematics' rates, then frames.enu_to_ned, euler_enu_to_ned,
    euler_rates_to_body, rates_flu_to_frd and quaternion_from_euler inlined, each the same
    operations in the same order, on the same doubles and the same libm (bit for bit:
    tests/test_vehicle_frames.py pins it to frames.py's functions). 1.2 us a tick where
    kinematics() and these lines in Python took 4.9 (measured side by side)."""
    x, y, z, phi, theta, psi = pose[0], pose[1], pose[2], pose[3], pose[4], pose[5]
    vx, vy, vz = (x - earlier[0]) / h, (y - earlier[1]) / h, (z - earlier[2]) / h
    dphi, dtheta = (phi - earlier[3]) / h, (theta - earlier[4]) / h
    dpsi = (psi - earlier[5]) / h
    sin, cos = math.sin, math.cos
    pitch = -theta
    yaw = (_HALF_PI - psi + _PI) % _TWO_PI - _PI                  # frames.wrap_pi
    sphi, cphi, sth, cth = sin(phi), cos(phi), sin(theta), cos(theta)
    cr, sr = cos(0.5 * phi), sin(0.5 * phi)
    cp, sp = cos(0.5 * pitch), sin(0.5 * pitch)
    cy, sy = cos(0.5 * yaw), sin(0.5 * yaw)
    return ((y, x, -z), (vy, vx, -vz),                 # frames.enu_to_ned: position, velocity
            phi, pitch, yaw,
            (dphi - sth * dpsi,                        # body rates, frames.rates_flu_to_frd
             -(cphi * dtheta + sphi * cth * dpsi),
             -(-sphi * dtheta + cphi * cth * dpsi)),
            (cr * cp * cy + sr * sp * sy,              # the quaternion (w, x, y, z)
             sr * cp * cy - cr * sp * sy,
             cr * sp * cy + sr * cp * sy,
             cr * cp * sy - sr * sp * cy),
            armed[0] == 1)


class Plant:
    """A ClosedLoop behind MAVLink conventions."""

    def __init__(self, **config):
        """`config`: LoopConfig fields (alpha, dt, horizon, controller, surface, ...)."""
        from fosmc_sitl.sim import REC_COLUMNS, ClosedLoop, LoopConfig, _entry_point  # heavy
        self._entry_point = _entry_point
        self.config = LoopConfig(**config)
        self.columns: tuple[str, ...] = tuple(REC_COLUMNS)   # of run()'s record, in order
        self.loop = ClosedLoop(self.config)   # a swarm steps it in a BatchLoop with others
        self.dt = float(self.config.dt)
        self._ref: Reference | None = None
        self._kinematics = self.loop.kinematics_arrays()   # views: made once, read each tick
        self._read = None       # _ned_state's compiled version for them (from warm_up)
        self._max_total_thrust = 4.0 * float(self.config.vehicle.max_motor_thrust)

    def warm_up(self) -> None:
        """Load the compiled flying loop (from numba's cache; on a first run, compile it:
        seconds), so that the first paced tick does not pay for it; and state()'s."""
        self.loop.step(0)
        _ned_state(*self._kinematics)
        self._read = self._entry_point(_ned_state, self._kinematics)

    # -- commands in ---------------------------------------------------------------------------
    def reset(self, position_ned=(0.0, 0.0, 0.0), yaw_ned: float = 0.0) -> None:
        """At rest at this pose, fractional memory cleared (on arming and after a crash)."""
        self.loop.reset(position=tuple(frames.ned_to_enu(position_ned)),
                        yaw=frames.yaw_ned_to_enu(yaw_ned))
        self._ref = None

    @property
    def armed(self) -> bool:
        return bool(self.loop.armed)

    @armed.setter
    def armed(self, on: bool) -> None:
        self.loop.armed = bool(on)

    def set_reference(self, ref: Reference) -> None:
        """Send a new reference to the loop (the science shapes it); repeats are skipped."""
        if ref.same_as(self._ref):
            return
        self._ref = ref
        velocity = None if ref.velocity is None else tuple(frames.ned_to_enu(ref.velocity))
        acceleration = None
        if ref.velocity is not None and ref.acceleration is not None:
            acceleration = tuple(frames.ned_to_enu(ref.acceleration))
        yaw_rate = None if ref.yaw_rate is None else frames.yaw_rate_ned_to_enu(ref.yaw_rate)
        self.loop.set_reference(tuple(frames.ned_to_enu(ref.position)),
                                frames.yaw_ned_to_enu(ref.yaw), velocity=velocity,
                                acceleration=acceleration, yaw_rate=yaw_rate)

    def update(self, **changes) -> None:
        """Change loop parameters in flight; ValueError (loop unchanged) if refused."""
        self.loop.update(**changes)

    def step(self, n_steps: int):
        """Advance n control periods; the science's ExitStatus (OK, NONFINITE_CONTROL: still
        flying on the last finite command; DIVERGED, HORIZON: the loop stopped)."""
        return self.loop.step(n_steps)

    def run(self, n_steps: int):
        """Like step, also returning the science's per-period record (`columns`)."""
        return self.loop.run(n_steps)

    # -- state out -------------------------------------------------------------------------------
    def state(self) -> NedState:
        """The loop's state in MAVLink conventions (plain floats: this runs every tick), from
        one compiled call on the loop's arrays (_ned_state) once warm_up() loaded it; before,
        its Python body on the same numbers (the vehicle reads a state while it builds, and
        the first compiled-cache load, ~0.2 s, belongs in warm_up, where the link is served)."""
        read = self._read
        if read is None:
            pose, earlier, h, armed = self._kinematics
            return NedState(*_ned_state.py_func(pose.tolist(), earlier.tolist(), h,
                                                armed.tolist()))
        return NedState(*read(*self._kinematics))

    def specific_force(self) -> tuple[float, float, float]:
        """What an accelerometer measures now, in NED (m/s^2): ClosedLoop.specific_force
        (thrust and disturbance force per mass, or the ground's reaction at rest), ENU to NED;
        about (0, 0, -g) at hover. Telemetry rotates it into the body (HIGHRES_IMU)."""
        e, n, u = self.loop.specific_force()
        return n, e, -u                                     # frames.enu_to_ned

    def actuators(self) -> Actuators:
        thrust, pwm = self.loop.thrust_pwm()
        return Actuators(tuple(pwm),
                         thrust / self._max_total_thrust if math.isfinite(thrust) else 0.0)

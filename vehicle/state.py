"""Plain data passed between the vehicle's modules (MAVLink frames: LOCAL_NED, body FRD).

The plant adapter produces a `NedState` once per tick; the commander produces a `Reference`.
Modules read these instead of each other's internals.
"""
from __future__ import annotations

import math
from dataclasses import dataclass



@dataclass(slots=True)      # built every tick
class NedState:
    """The flying vehicle as the link reports it, in MAVLink conventions (NED; the science's
    own ENU state is fosmc_sitl.sim.VehicleState).

    position, velocity: LOCAL_NED (north, east, down), m and m/s; roll, pitch, yaw: rad (FRD,
    yaw from north clockwise); rates: body FRD (p, q, r) rad/s; quaternion: (w, x, y, z);
    armed: rotors spinning. Tuples of floats: built every tick, read often.
    """

    position: tuple[float, float, float]
    velocity: tuple[float, float, float]
    roll: float
    pitch: float
    yaw: float
    rates: tuple[float, float, float]
    quaternion: tuple[float, float, float, float]
    armed: bool

    @property
    def altitude(self) -> float:
        """Height above the local origin's ground (m, up positive)."""
        return -float(self.position[2])

    @property
    def ground_speed(self) -> float:
        return math.hypot(self.velocity[0], self.velocity[1])

    @property
    def speed(self) -> float:
        return math.hypot(*self.velocity)


@dataclass(frozen=True)
class Actuators:
    """The mixer's outputs: pwm of the four motors (microseconds, ArduPilot order) and the total
    thrust over its maximum (0..1). Read only by the 10 Hz streams, so fetched on demand."""

    pwm: tuple[float, float, float, float]
    thrust_fraction: float


@dataclass(frozen=True)
class Reference:
    """What the commander asks of the controller: a LOCAL_NED pose, with optional velocity ff.

    position: m, shape (3,); yaw: rad from north; velocity: m/s feed-forward, shape (3,) or None;
    acceleration: m/s^2 feed-forward (only with a velocity), shape (3,) or None; yaw_rate:
    rad/s feed-forward of the heading (clockwise from above, as yaw) or None; stamp: which
    setpoint it comes from (offboard: the valid setpoints' count). The loop moves its point on
    at a velocity feed-forward until the next reference, so with a velocity a new stamp is a
    new reference even with the same values: a held position + velocity setpoint, resent, is
    where the point starts again each time, as PX4 holds it.
    """

    position: tuple[float, float, float]
    yaw: float
    velocity: tuple[float, float, float] | None = None
    acceleration: tuple[float, float, float] | None = None
    yaw_rate: float | None = None
    stamp: int = 0

    def same_as(self, other: "Reference | None") -> bool:
        return (other is not None and self.position == other.position and self.yaw == other.yaw
                and self.velocity == other.velocity and self.acceleration == other.acceleration
                and self.yaw_rate == other.yaw_rate
                and (self.velocity is None or self.stamp == other.stamp))

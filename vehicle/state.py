"""Plain data passed between the vehicle's modules (MAVLink frames: LOCAL_NED, body FRD).

The plant adapter produces a `VehicleState` once per tick; the commander produces a `Reference`.
Modules read these instead of each other's internals.
"""
from __future__ import annotations

import math
from dataclasses import dataclass

import numpy as np


@dataclass
class VehicleState:
    """The flying vehicle as the link reports it, in MAVLink conventions.

    position, velocity: LOCAL_NED, m and m/s, shape (3,); roll, pitch, yaw: rad (FRD, yaw from
    north clockwise); rates: body FRD rad/s, shape (3,); quaternion: (w, x, y, z);
    pwm: motor outputs in microseconds, shape (4,); thrust_fraction: total thrust over the
    maximum, 0..1; armed: rotors spinning.
    """

    position: np.ndarray
    velocity: np.ndarray
    roll: float
    pitch: float
    yaw: float
    rates: np.ndarray
    quaternion: tuple[float, float, float, float]
    pwm: np.ndarray
    thrust_fraction: float
    armed: bool

    @property
    def altitude(self) -> float:
        """Height above the local origin's ground (m, up positive)."""
        return -float(self.position[2])

    @property
    def ground_speed(self) -> float:
        return math.hypot(float(self.velocity[0]), float(self.velocity[1]))


@dataclass(frozen=True)
class Reference:
    """What the commander asks of the controller: a LOCAL_NED pose, with optional velocity ff.

    position: m, shape (3,); yaw: rad from north; velocity: m/s feed-forward, shape (3,) or None.
    """

    position: tuple[float, float, float]
    yaw: float
    velocity: tuple[float, float, float] | None = None

    def same_as(self, other: "Reference | None") -> bool:
        return (other is not None and self.position == other.position and self.yaw == other.yaw
                and self.velocity == other.velocity)

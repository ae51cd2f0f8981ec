"""The simulated battery: PX4 SITL's battery simulator, stepped with the vehicle's clock.

As PX4's battery_simulator module (time-based, as in PX4 1.15, the release this vehicle
follows): while armed the state of charge falls linearly by 1/SIM_BAT_DRAIN per second (a
whole pack in SIM_BAT_DRAIN seconds) and is held at SIM_BAT_MIN_PCT, so with PX4's defaults
(60 s, 50 %) it reaches the floor 30 s after arming; disarming puts a full pack back. The pack
voltage is linear in the state of charge, from the empty to the charged cell voltage (PX4's
BAT1_V_EMPTY 3.6 V, BAT1_V_CHARGED 4.05 V), times 4 cells (PX4 SITL's BAT1_N_CELLS), with no
sag under load. Both parameters are read at every update, as PX4 reads them: a new
SIM_BAT_DRAIN changes the slope from then on without a jump (the charge is integrated, not
recomputed from the arming time), and raising SIM_BAT_MIN_PCT above the charge lifts it at
once, which is PX4's way of setting the level by hand in a low-battery test.

PX4's time-based simulator reports no current. The current here is a proxy: the avionics draw
plus four motors, each drawing its full-thrust current scaled by its thrust fraction to the
power 1.5 (momentum theory: induced power goes as thrust^1.5), with PX4's later current-based
defaults (SIM_BAT_I_IDLE 0.5 A, SIM_BAT_I_MOT 4 A per motor). The thrust is the total the rotors
actually produce, shared equally by the motors. Consumed charge and energy integrate this
current in simulated time; they do not drive the state of charge, which stays time-based so
that a CI run sees the same level at the same simulated time whatever it flies.
"""
from __future__ import annotations

import enum
from dataclasses import dataclass
from typing import Mapping

__all__ = ["Battery", "BatteryConfig", "ChargeState"]


class ChargeState(enum.IntEnum):
    """MAVLink's MAV_BATTERY_CHARGE_STATE, as PX4 maps its battery warning onto it."""

    OK = 1
    LOW = 2
    CRITICAL = 3
    EMERGENCY = 4


@dataclass(frozen=True)
class BatteryConfig:
    """The pack and the current proxy; every default is PX4's (parameter named)."""

    cells: int = 4                # BAT1_N_CELLS as PX4 SITL sets it
    v_empty: float = 3.6          # V per cell, BAT1_V_EMPTY
    v_charged: float = 4.05       # V per cell, BAT1_V_CHARGED
    motors: int = 4
    i_idle: float = 0.5           # A, everything but the motors (SIM_BAT_I_IDLE)
    i_motor: float = 4.0          # A per motor at full thrust (SIM_BAT_I_MOT)
    low: float = 0.15             # state of charge below which LOW (BAT_LOW_THR)
    critical: float = 0.07        # CRITICAL below (BAT_CRIT_THR)
    emergency: float = 0.05       # EMERGENCY below (BAT_EMERGEN_THR)

    def __post_init__(self):
        if self.cells < 1 or self.motors < 1:
            raise ValueError(f"battery needs at least one cell and one motor, got cells="
                             f"{self.cells}, motors={self.motors}")
        if not 0.0 < self.v_empty < self.v_charged:
            raise ValueError(f"cell voltages must satisfy 0 < empty < charged, got empty "
                             f"{self.v_empty} V, charged {self.v_charged} V")
        if not 0.0 <= self.emergency <= self.critical <= self.low <= 1.0:
            raise ValueError(f"thresholds must satisfy 0 <= emergency <= critical <= low <= 1, "
                             f"got {self.emergency}, {self.critical}, {self.low}")


class Battery:
    """The vehicle's one battery, advanced by `update(t, armed, thrust_fraction)`.

    `params` is the vehicle's ParamTable (any name -> value mapping does): SIM_BAT_DRAIN (s, the
    time a full pack takes to drain) and SIM_BAT_MIN_PCT (%, the floor) are read at each update.
    State, valid after each update: `t` (s, simulated), `remaining` (state of charge, 0..1),
    `current` (A), `consumed_mah`, `energy_j`, `armed`.
    """

    def __init__(self, params: Mapping[str, float], config: BatteryConfig = BatteryConfig()):
        self.params = params
        self.config = config
        self.t = 0.0
        self.armed = False
        self.remaining = 1.0
        self.current = config.i_idle
        self.consumed_mah = 0.0
        self.energy_j = 0.0
        # Failure injection (failures.py): a MAV_BATTERY_CHARGE_STATE the charge is pinned to,
        # just below that level's threshold (PX4: 0.01 under it), or None.
        self.forced_level: int | None = None
        self._charge_state_of: tuple = (None, None, None)    # (table version, remaining, state)
        self._thresholds_of: tuple = (None, None)             # (table version, thresholds)

    def update(self, t: float, armed: bool, thrust_fraction: float) -> None:
        """Advance to simulated time `t` (s), having been `armed` since the last update, with the
        rotors producing `thrust_fraction` of their maximum total thrust (0..1) now."""
        dt = t - self.t
        if dt < 0.0:
            raise ValueError(f"battery time must not go back: update at t={t} s after "
                             f"t={self.t} s (pass the vehicle's simulated time)")
        c = self.config
        self.t = t
        self.armed = armed
        # Clamped: the mixer saturates at 1, and a negative fraction would make the power law
        # complex.
        per_motor = min(max(thrust_fraction, 0.0), 1.0) if armed else 0.0
        self.current = c.i_idle + c.motors * c.i_motor * per_motor ** 1.5
        if armed:
            self.remaining = max(self.remaining - dt / self.params["SIM_BAT_DRAIN"],
                                 self.params["SIM_BAT_MIN_PCT"] / 100.0)
            self.consumed_mah += self.current * dt / 3.6     # A s -> mAh
            self.energy_j += self.voltage * self.current * dt
        else:
            # PX4 SITL: a full pack again whenever disarmed, and its counters with it.
            self.remaining = 1.0
            self.consumed_mah = 0.0
            self.energy_j = 0.0
        if self.forced_level is not None:
            names = {2: ("BAT_LOW_THR", c.low), 3: ("BAT_CRIT_THR", c.critical),
                     4: ("BAT_EMERGEN_THR", c.emergency)}[self.forced_level]
            self.remaining = max(0.0, self._threshold(*names) - 0.01)

    @property
    def cell_voltage(self) -> float:
        """V of each cell, linear in the state of charge (PX4's simulator)."""
        c = self.config
        return c.v_empty + self.remaining * (c.v_charged - c.v_empty)

    @property
    def voltage(self) -> float:
        """V of the pack."""
        return self.config.cells * self.cell_voltage

    def _threshold(self, name: str, default: float) -> float:
        return float(self.params[name]) if name in self.params else default

    @property
    def charge_state(self) -> ChargeState:
        """PX4's battery warning: the state of charge strictly below each threshold
        (BAT_LOW_THR, BAT_CRIT_THR, BAT_EMERGEN_THR when the table has them, else the config's).
        The commander asks every tick and the charge changes at 10 Hz: worked out again only
        when the charge or a parameter changed (the table's `version`; a plain mapping has
        none and is read every time)."""
        r = self.remaining
        version = getattr(self.params, "version", None)
        cached = self._charge_state_of
        if version is not None and cached[0] == version and cached[1] == r:
            return cached[2]
        emergency, critical, low = self._thresholds(version)
        if r < emergency:
            state = ChargeState.EMERGENCY
        elif r < critical:
            state = ChargeState.CRITICAL
        elif r < low:
            state = ChargeState.LOW
        else:
            state = ChargeState.OK
        self._charge_state_of = (version, r, state)
        return state

    def _thresholds(self, version: int | None) -> tuple[float, float, float]:
        """(emergency, critical, low), read again only after a parameter changed."""
        cached = self._thresholds_of
        if version is None or cached[0] != version:
            c = self.config
            cached = self._thresholds_of = (version, (
                self._threshold("BAT_EMERGEN_THR", c.emergency),
                self._threshold("BAT_CRIT_THR", c.critical), self._threshold("BAT_LOW_THR", c.low)))
        return cached[1]

    @property
    def time_remaining(self) -> float | None:
        """s until empty at the simulated drain rate while armed (the floor, a test hook, is
        not counted); None when disarmed, where nothing drains."""
        if not self.armed:
            return None
        return self.remaining * self.params["SIM_BAT_DRAIN"]

"""Failure injection: MAV_CMD_INJECT_FAILURE (420) as PX4 takes it, gated by SYS_FAILURE_EN.

param1 the unit (FAILURE_UNIT_*), param2 the type (FAILURE_TYPE_*), param3 the instance (0: all,
else 1-based). What is simulated:

    motor   (101)  OK, OFF (no thrust), SLOW (MOTOR_SLOW of the commanded thrust): through the
                   mixer stage (ClosedLoop.update(motor_efficiency=...)), the PWM unchanged
    battery (100)  OK, WRONG: the charge reads just below the threshold of the level param4
                   names (MAV_BATTERY_CHARGE_STATE 2 low, 3 critical, 4 emergency; 0 or NaN:
                   critical, PX4's SYS_FAIL_BAT_LVL default), so that stage of the failsafe acts
    GPS     (4)    OK, OFF: no fix (GPS_RAW_INT fix_type 0), the position streams stop, the GPS
                   health bit clears, and the failsafe lands (failsafe.py)

Anything else is answered UNSUPPORTED with what is accepted; with SYS_FAILURE_EN 0 (PX4's
default) every injection is DENIED.
"""
from __future__ import annotations

import logging
import math
from typing import Callable, Mapping

from .battery import Battery
from .commands import Command, CommandService, Result, accepted, denied, unsupported
from .link import mavlink

__all__ = ["Failures", "MOTOR_SLOW"]

log = logging.getLogger("vehicle.failures")

MOTOR_SLOW = 0.5          # thrust per commanded thrust of a SLOW motor
GPS, BATTERY, MOTOR = (mavlink.FAILURE_UNIT_SENSOR_GPS, mavlink.FAILURE_UNIT_SYSTEM_BATTERY,
                       mavlink.FAILURE_UNIT_SYSTEM_MOTOR)
OK, OFF, WRONG, SLOW = (mavlink.FAILURE_TYPE_OK, mavlink.FAILURE_TYPE_OFF,
                        mavlink.FAILURE_TYPE_WRONG, mavlink.FAILURE_TYPE_SLOW)
_TYPES = {MOTOR: {OK, OFF, SLOW}, BATTERY: {OK, WRONG}, GPS: {OK, OFF}}
_NAMES = {GPS: "GPS", BATTERY: "battery", MOTOR: "motor"}
_TYPE_NAMES = {OK: "OK", OFF: "OFF", WRONG: "WRONG", SLOW: "SLOW"}


class Failures:
    """The injected failures in force: `motors` (efficiency per rotor), `gps_ok`."""

    def __init__(self, commands: CommandService, params: Mapping[str, float],
                 set_motor_efficiency: Callable[[tuple[float, ...]], None], battery: Battery,
                 report: Callable[[int, str], None]):
        self.params = params
        self._set_motors = set_motor_efficiency
        self.battery = battery
        self._report = report
        self.motors = [1.0, 1.0, 1.0, 1.0]
        self.gps_ok = True
        commands.register(mavlink.MAV_CMD_INJECT_FAILURE, self._cmd_inject)

    def _cmd_inject(self, cmd: Command) -> Result:
        if not self.params["SYS_FAILURE_EN"]:
            return denied("Failure injection disabled (set SYS_FAILURE_EN 1)")
        unit, kind, instance = cmd.p1, cmd.p2, cmd.p3
        if not all(math.isfinite(v) and v == int(v) for v in (unit, kind, instance)):
            return denied("Inject failure: unit, type and instance must be integers")
        unit, kind, instance = int(unit), int(kind), int(instance)
        if unit not in _TYPES:
            return unsupported(f"Unit {unit} not simulated (4 GPS, 100 bat, 101 motor)")
        if kind not in _TYPES[unit]:
            names = ", ".join(f"{k} {_TYPE_NAMES[k]}" for k in sorted(_TYPES[unit]))
            return unsupported(f"{_NAMES[unit]} failure type {kind}: use {names}")
        if unit == MOTOR:
            if not 0 <= instance <= 4:
                return denied(f"Motor {instance}: use 1..4 (0: all)")
            value = {OK: 1.0, OFF: 0.0, SLOW: MOTOR_SLOW}[kind]
            for i in range(4):
                if instance in (0, i + 1):
                    self.motors[i] = value
            self._set_motors(tuple(self.motors))
        elif unit == BATTERY:
            level = cmd.p4 if math.isfinite(cmd.p4) and cmd.p4 != 0 else 3
            if kind == WRONG and level not in (2, 3, 4):
                return denied(f"Battery level {cmd.p4:g}: use 2 low, 3 critical, 4 emergency")
            self.battery.forced_level = None if kind == OK else int(level)
        else:
            self.gps_ok = kind == OK
        what = f"{_NAMES[unit]}{'' if unit != MOTOR or instance == 0 else ' ' + str(instance)}"
        log.warning("failure injected: %s %s", what, _TYPE_NAMES[kind])
        self._report(mavlink.MAV_SEVERITY_WARNING,
                     f"Failure injected: {what} {_TYPE_NAMES[kind]}" if kind != OK
                     else f"Failure cleared: {what}")
        return accepted()

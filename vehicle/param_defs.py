"""The vehicle's parameter table: every FO-SMC gain, the plant, disturbances, PX4's own.

Names follow PX4 where PX4 has the parameter (MIS_TAKEOFF_ALT, COM_OF_LOSS_T, MPC_*, RTL_*);
the science's get FOS_ (controller), UNC_ (model uncertainty) and DIST_ (disturbances)
prefixes, defined once in fosmc_sitl.parameters (what fosmc-sim --param, sweeps and tuning
use too). Channel suffixes: X, Y, Z, PHI, THE, PSI. A set the science refuses comes back as
ValueError and is reported, value unchanged.
"""
from __future__ import annotations

from fosmc_sitl.parameters import DEFINITIONS, SUFFIX, config_changes, group_of

from .battery import BatteryConfig
from .missions import YAW_FIXED, YAW_TOWARDS_WAYPOINT
from .params import INT32, REAL32, Param, ParamTable

__all__ = ["build_table", "SUFFIX"]

_PX4_YAW_MODES = {1: "towards home", 2: "away from home", 3: "along trajectory",
                  4: "towards waypoint, yaw first"}


def _science(table: ParamTable, loop, name: str):
    def apply(v):
        values = {n: table[n] for n in group_of(name)}
        values[name] = v
        loop.update(**config_changes(loop.config, values))
    return apply


# COM_OBL_ACT (PX4 <= 1.13, offboard loss without RC: 0 land, 1 hold, 2 return, 3 terminate,
# 4 lockdown) -> COM_OBL_RC_ACT (PX4 >= 1.14, which took over both); and back, where the RC
# modes 0-2 read as the hold they fall back to without RC
_OBL_OLD_TO_NEW = {0: 4, 1: 5, 2: 3, 3: 6, 4: 7}
_OBL_NEW_TO_OLD = {0: 1, 1: 1, 2: 1, 3: 2, 4: 0, 5: 1, 6: 3, 7: 4}


def build_table(plant, sysid: int = 1) -> ParamTable:
    """All parameters, each applying itself to `plant` (vehicle.plant.Plant) when set; `sysid`
    is the vehicle's MAVLink system id (MAV_SYS_ID, read-only)."""
    t = ParamTable()
    loop = plant.loop
    cfg = loop.config

    # -- PX4's own (read by the commander) ---------------------------------------------------
    t.add(Param("SYS_AUTOSTART", 4001, 4001, 4001,
                "PX4 airframe id, read-only: 4001 generic quadcopter (QGC's airframe page "
                "requires the parameter)", type=INT32))
    t.add(Param("MIS_TAKEOFF_ALT", 2.5, 0.5, 1000.0, "takeoff altitude above ground", "m"))
    t.add(Param("COM_OF_LOSS_T", 1.0, 0.1, 60.0,
                "offboard setpoint loss timeout (simulated time) before holding", "s"))
    t.add(Param("COM_OBL_HOLD_T", 3.0, 0.0, 600.0,
                "hold after offboard loss before landing (simulated time)", "s"))
    t.add(Param("COM_DL_LOSS_T", 10.0, 1.0, 300.0,
                "ground station heartbeat loss timeout (simulated time)", "s"))
    for i, link in enumerate(("GCS", "API")):
        # PX4's MAV_x_RATE (bytes/s; SITL starts its links at 4 MB/s). Here per simulated
        # second, and small enough that the link cannot be made an amplifier (vehicle/link.py).
        t.add(Param(f"MAV_{i}_RATE", 100_000, 2_000, 10_000_000,
                    f"{link} link budget (simulated time): streams are slowed to fit 70% of it, "
                    "replies to requests get the rest", "B/s", type=INT32))
    for i, link in enumerate(("GCS", "API")):
        # The radio model (vehicle/link.py Radio): its data rate is MAV_<i>_RATE above.
        t.add(Param(f"RAD_{i}_LAT_MS", 0.0, 0.0, 10_000.0,
                    f"{link} link radio latency (simulated time), each way: every frame sent "
                    "and every datagram received is held this long", "ms"))
        t.add(Param(f"RAD_{i}_LOSS_PCT", 0.0, 0.0, 99.0,
                    f"{link} link radio loss, each way: this share of the frames sent and "
                    "of the datagrams received is dropped", "%"))
    t.add(Param("RAD_SEED", 0, 0, 2**31 - 1,
                "seed of the radio losses: the same seed drops the same frames", type=INT32))
    def dll_act(value: float) -> None:
        if int(value) == 4:
            raise ValueError("NAV_DLL_ACT 4 (data link auto recovery) was removed from PX4: use "
                             "0 none, 1 hold, 2 return, 3 land, 5 terminate or 6 disarm")

    t.add(Param("NAV_DLL_ACT", 0, 0, 6,
                "action on data link loss when flying: 0 none, 1 hold, 2 return, 3 land, "
                "5 terminate, 6 disarm (PX4's numbers)", type=INT32, apply=dll_act))
    t.add(Param("COM_DISARM_LAND", 2.0, -1.0, 60.0,
                "auto-disarm this long after landing (-1: never)", "s"))
    t.add(Param("COM_DISARM_PRFLT", 10.0, -1.0, 600.0,
                "auto-disarm when armed this long without taking off (-1: never)", "s"))
    t.add(Param("NAV_ACC_RAD", 0.5, 0.05, 200.0,
                "mission waypoint acceptance radius when the item gives none (PX4's default "
                "10 m is sized for fixed wings; 0.5 m suits metre-scale missions)", "m"))
    t.add(Param("MPC_LAND_SPEED", 0.7, 0.1, 5.0, "landing descent speed", "m/s"))
    t.add(Param("RTL_RETURN_ALT", 30.0, 1.0, 500.0,
                "return altitude above ground (PX4's default is 60)", "m"))

    def yaw_mode(v):
        # The range is PX4's, so a value PX4 knows but we do not fly (1-4) is refused by name.
        if v not in (YAW_TOWARDS_WAYPOINT, YAW_FIXED):
            raise ValueError(f"MPC_YAW_MODE {v} ({_PX4_YAW_MODES.get(v, '?')}) is not "
                             f"simulated: use {YAW_TOWARDS_WAYPOINT} (towards waypoint) or "
                             f"{YAW_FIXED} (yaw fixed)")

    t.add(Param("MPC_YAW_MODE", YAW_TOWARDS_WAYPOINT, 0, 5,
                "mission heading when an item gives none: 0 towards the waypoint (held inside "
                "the acceptance radius), 5 yaw fixed (the heading the vehicle has)",
                type=INT32, apply=yaw_mode))

    # -- the science's parameters (fosmc_sitl.parameters: names, ranges, how a value maps
    # onto the loop's config); the whole group of a name is passed, as the table holds it
    for d in DEFINITIONS.values():
        if d.name == "FOS_ALPHA":   # the plant's order is fixed when the loop is built
            t.add(Param("FOS_ALPHA", cfg.alpha, cfg.alpha, cfg.alpha,
                        f"{d.doc} (read-only: set with --alpha)", set_with="--alpha"))
            continue
        t.add(Param(d.name, d.read(cfg), d.min, d.max, d.doc, d.unit,
                    type=INT32 if d.integer else REAL32, apply=_science(t, loop, d.name)))

    # -- the simulated battery (vehicle/battery.py reads these at every update) ----------------
    t.add(Param("SIM_BAT_DRAIN", 60.0, 1.0, 86400.0,
                "time a full battery takes to drain while armed (simulated time)", "s"))
    t.add(Param("SIM_BAT_MIN_PCT", 50.0, 0.0, 100.0,
                "lowest state of charge the simulated battery drains to (below BAT_*_THR "
                "to reach the warning levels)", "%"))
    t.add(Param("GF_ACTION", 2, 0, 5,
                "geofence breach: 0 none, 1 warning, 2 hold, 3 return, 4 terminate, 5 land",
                type=INT32))
    t.add(Param("GF_MAX_HOR_DIST", 0.0, 0.0, 10000.0,
                "geofence: largest horizontal distance from home (0: none)", "m"))
    t.add(Param("GF_MAX_VER_DIST", 0.0, 0.0, 1000.0,
                "geofence: largest height above home (0: none)", "m"))
    t.add(Param("SYS_FAILURE_EN", 0, 0, 1,
                "failure injection (MAV_CMD_INJECT_FAILURE): 0 refused, 1 taken", type=INT32))
    # PX4's battery warning levels (state of charge) and the action on them (failsafe.py).
    t.add(Param("BAT_LOW_THR", 0.15, 0.12, 0.5, "low battery level: warn", "norm"))
    t.add(Param("BAT_CRIT_THR", 0.07, 0.05, 0.25,
                "critical battery level: COM_LOW_BAT_ACT acts", "norm"))
    t.add(Param("BAT_EMERGEN_THR", 0.05, 0.03, 0.1,
                "emergency battery level: land (COM_LOW_BAT_ACT 3)", "norm"))
    t.add(Param("COM_LOW_BAT_ACT", 0, 0, 3,
                "battery failsafe: 0 warning, 1 return, 2 land at critical, 3 return at "
                "critical and land at emergency", type=INT32))

    # -- PX4's, as CI scripts set them (appended: the older parameters keep their indices) ------
    t.add(Param("COM_OBL_RC_ACT", 4, 0, 7,
                "offboard loss action after COM_OF_LOSS_T (PX4 >= 1.14): 0 Position, 1 Altitude, "
                "2 Manual (no RC here: these hold), 3 return, 4 land (both after holding "
                "COM_OBL_HOLD_T), 5 hold, 6 terminate, 7 disarm. Default 4, the hold-then-land this "
                "vehicle always flew (PX4's default is 0)", type=INT32))
    t.add_alias("COM_OBL_ACT", "COM_OBL_RC_ACT", lambda v: _OBL_OLD_TO_NEW[int(v)],
                lambda v: _OBL_NEW_TO_OLD[int(v)],
                "offboard loss action, PX4 <= 1.13's name and numbers: 0 land, 1 hold, "
                "2 return, 3 terminate, 4 lockdown (disarm)", integer=True,
                values=tuple(_OBL_OLD_TO_NEW))
    t.add(Param("MPC_XY_CRUISE", 5.0, 0.1, 20.0,
                "horizontal speed of missions and repositions when no DO_CHANGE_SPEED gave one, "
                "capped at MPC_XY_VEL_MAX (PX4's minimum is 3 m/s; this vehicle flies at "
                "metre scale)", "m/s"))
    t.add(Param("MAV_SYS_ID", sysid, sysid, sysid,
                "MAVLink system id, read-only: set with --instance (sysid 1 + instance)",
                type=INT32, set_with="--instance N (sysid 1 + N)"))
    t.add(Param("BAT1_N_CELLS", BatteryConfig.cells, BatteryConfig.cells, BatteryConfig.cells,
                "cells of the simulated pack, read-only", type=INT32))
    t.add(Param("COM_RC_IN_MODE", 3, 0, 4,
                "manual control input: 0 RC, 1 MAVLink, 2 RC or MAVLink with fallback, 3 RC "
                "or MAVLink, first kept, 4 disabled. There is no RC here: 1-3 take "
                "MANUAL_CONTROL sticks in POSCTL, 0 and 4 none", type=INT32))
    t.add(Param("COM_RC_LOSS_T", 0.5, 0.0, 35.0,
                "manual control (MANUAL_CONTROL) loss timeout (simulated time): older sticks "
                "read as centred, POSCTL holds", "s"))
    # Accepted and stored so that scripts written for PX4 run; no effect here (README).
    t.add(Param("NAV_RCL_ACT", 2, 0, 6,
                "manual control loss action, flying POSCTL on MANUAL_CONTROL sticks (there "
                "is no RC here): 0 disabled, 1 hold, 2 return, 3 land, 5 terminate, 6 disarm",
                type=INT32))
    t.add(Param("CBRK_SUPPLY_CHK", 0, 0, 894281,
                "circuit breaker of the power supply check, 894281 disables it (no effect: "
                "there is no such check here)", type=INT32))
    t.add(Param("MIS_DIST_1WP", 10000.0, -1.0, 100000.0,
                "largest distance from home to the first waypoint (no effect here: current "
                "PX4 only warns)", "m"))
    t.add(Param("RTL_DESCEND_ALT", 30.0, 2.0, 100.0,
                "return mode loiter altitude above home: with RTL_LAND_DELAY other than 0 the "
                "return stops there (or at the return altitude, when lower) before landing",
                "m"))
    # PX4's failsafe and arming settings (failsafe.py, commander.py), PX4's defaults and types
    t.add(Param("COM_FAIL_ACT_T", 5.0, 0.0, 25.0,
                "failsafe hold first (simulated time): a return or landing of the data-link, "
                "manual control, battery or geofence failsafe holds this long first (mode "
                "changes take over meanwhile); below 0.1 acts at once. PX4 personality only", "s"))
    t.add(Param("RTL_LAND_DELAY", 0.0, -1.0, 300.0,
                "return mode delay before landing, held at RTL_DESCEND_ALT over home "
                "(simulated time): -1 holds there for ever, 0 lands at once without stopping. "
                "PX4 1.14/1.15's semantics and default 0 (rtl_direct; older PX4 defaulted to "
                "-1)", "s"))
    t.add(Param("COM_RCL_EXCEPT", 0, 0, 7,
                "manual control loss exceptions: bit 0 mission, 1 hold, 2 offboard (no effect: "
                "only POSCTL flies on the sticks here, so no other mode acts on their loss, "
                "as if every bit were set)", type=INT32))
    t.add(Param("COM_ARM_WO_GPS", 1, 0, 1,
                "arming without GPS: 0 require a GPS fix, 1 allow (PX4's default; every mode "
                "here needs a position, so arming without a fix is refused for the mode)",
                type=INT32))
    return t

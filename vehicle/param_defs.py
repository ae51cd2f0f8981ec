"""The vehicle's parameter table: every FO-SMC gain, the plant, disturbances, PX4's own.

Names follow PX4 where PX4 has the parameter (MIS_TAKEOFF_ALT, COM_OF_LOSS_T, MPC_*, RTL_*);
the science's get FOS_ (controller), UNC_ (model uncertainty) and DIST_ (disturbances)
prefixes. Channel suffixes: X, Y, Z, PHI, THE, PSI. Ranges are the science's own checks where
it has them (a set it refuses comes back as ValueError and is reported, value unchanged).
"""
from __future__ import annotations

import dataclasses
import math

from fosmc_sitl.model import CHANNELS, Disturbance, Disturbances

from .missions import YAW_FIXED, YAW_TOWARDS_WAYPOINT
from .params import INT32, Param, ParamTable

__all__ = ["build_table", "SUFFIX"]

SUFFIX = ("X", "Y", "Z", "PHI", "THE", "PSI")
assert len(CHANNELS) == 6

_GAINS = {   # Gains field -> (doc, min, max)
    "k1": ("surface gain k1 (eq. 14)", 1e-6, 1e4),
    "k2": ("surface gain k2 (eq. 14)", 1e-6, 1e4),
    "k3": ("reaching gain k3 (eq. 21)", 0.0, 1e4),
    "k4": ("reaching gain k4 (eq. 21)", 0.0, 1e4),
    "beta": ("surface power beta", 1e-6, 1.0),
    "gamma": ("reaching power gamma", 1e-6, 1.0),
    "delta1": ("switching gain delta1", 0.0, 1e3),
    "delta2": ("switching gain delta2", 0.0, 1e3),
    "r1": ("twisting gain r1 (> r2)", 1e-6, 1e4),
    "r2": ("twisting gain r2", 1e-6, 1e4),
}
_DIST_KINDS = ("none", "constant", "sinusoid", "random")
_PX4_YAW_MODES = {1: "towards home", 2: "away from home", 3: "along trajectory",
                  4: "towards waypoint, yaw first"}


def build_table(plant) -> ParamTable:
    """All parameters, each applying itself to `plant` (vehicle.plant.Plant) when set."""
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
    t.add(Param("NAV_DLL_ACT", 0, 0, 3,
                "action on data link loss when flying: 0 none, 1 hold, 2 return, 3 land",
                type=INT32))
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

    # -- speed and tilt limits of the reference shaping (LoopConfig.limits) ---------------------
    def limit(field, scale=1.0):
        def apply(v):
            loop.update(limits=dataclasses.replace(loop.config.limits, **{field: v * scale}))
        return apply

    lim = cfg.limits
    t.add(Param("MPC_XY_VEL_MAX", lim.max_speed_xy, 0.1, 20.0, "horizontal speed limit", "m/s",
                apply=limit("max_speed_xy")))
    t.add(Param("MPC_Z_VEL_MAX", lim.max_speed_z, 0.1, 10.0, "vertical speed limit", "m/s",
                apply=limit("max_speed_z")))
    t.add(Param("MPC_TILTMAX_AIR", round(math.degrees(lim.max_tilt), 6), 1.0, 80.0,
                "tilt limit of the attitude references", "deg",
                apply=limit("max_tilt", math.pi / 180.0)))
    t.add(Param("MPC_YAWRAUTO_MAX", round(math.degrees(lim.max_yaw_rate), 6), 1.0, 1000.0,
                "yaw rate limit of the reference", "deg/s",
                apply=limit("max_yaw_rate", math.pi / 180.0)))

    # -- the controller (LoopConfig.controller / surface / gains / shaping) ---------------------
    t.add(Param("FOS_ALPHA", cfg.alpha, cfg.alpha, cfg.alpha,
                "fractional order of plant and controller (read-only: set with --alpha)"))
    t.add(Param("FOS_CTRL", 0 if cfg.controller == "fosmc" else 1, 0, 1,
                "controller: 0 FO-SMC, 1 twisting", type=INT32,
                apply=lambda v: loop.update(controller=("fosmc", "twisting")[int(v)])))
    t.add(Param("FOS_SURFACE", 0 if cfg.surface == "corrected" else 1, 0, 1,
                "FO-SMC surface: 0 corrected, 1 printed eq. (14)", type=INT32,
                apply=lambda v: loop.update(surface=("corrected", "printed")[int(v)])))

    def gain(field, ch):
        def apply(v):
            values = list(getattr(loop.config.gains, field))
            values[ch] = v
            loop.set_gains(**{field: tuple(values)})
        return apply

    gains = cfg.gains
    for field, (doc, lo, hi) in _GAINS.items():
        name = field.upper()
        for ch, sfx in enumerate(SUFFIX):
            t.add(Param(f"FOS_{name}_{sfx}", getattr(gains, field)[ch], lo, hi,
                        f"{doc}, channel {CHANNELS[ch]}", apply=gain(field, ch)))
    eps = gains.packed(cfg.alpha)[7]   # the boundary layer in force (default picked by alpha)

    def boundary(ch):
        def apply(v):
            current = loop.config.gains
            values = list(current.boundary if current.boundary is not None
                          else current.packed(loop.config.alpha)[7])
            values[ch] = v
            loop.set_gains(boundary=tuple(values))
        return apply

    for ch, sfx in enumerate(SUFFIX):
        t.add(Param(f"FOS_EPS_{sfx}", float(eps[ch]), 0.0, 1e3,
                    f"boundary layer of sat(s/eps), channel {CHANNELS[ch]} (0 = sign)",
                    apply=boundary(ch)))

    def shaping(field):
        def apply(v):
            loop.update(shaping=dataclasses.replace(loop.config.shaping, **{field: v}))
        return apply

    sh = cfg.shaping.packed(cfg.alpha)
    t.add(Param("FOS_POS_OMEGA", float(sh[0]), 1e-3, 80.0, "position command filter omega",
                apply=shaping("position_omega")))
    t.add(Param("FOS_POS_ZETA", float(sh[1]), 1e-3, 5.0, "position command filter zeta",
                apply=shaping("position_zeta")))
    t.add(Param("FOS_ATT_OMEGA", float(sh[2]), 1e-3, 80.0, "attitude command filter omega",
                apply=shaping("attitude_omega")))
    t.add(Param("FOS_ATT_ZETA", float(sh[3]), 1e-3, 5.0, "attitude command filter zeta",
                apply=shaping("attitude_zeta")))

    # -- model uncertainty: the real airframe differs from the controller's model --------------
    model = cfg.vehicle

    def uncertainty():
        scale_m = t["UNC_MASS"] if "UNC_MASS" in t else 1.0
        scale_j = t["UNC_INERTIA"] if "UNC_INERTIA" in t else 1.0
        tau = t["UNC_MOTOR_TAU"] if "UNC_MOTOR_TAU" in t else model.motor_time_constant
        return scale_m, scale_j, tau

    def plant_update(which):
        def apply(v):
            m, j, tau = uncertainty()
            m, j, tau = {"m": (v, j, tau), "j": (m, v, tau), "tau": (m, j, v)}[which]
            if m == 1.0 and j == 1.0 and tau == model.motor_time_constant:
                loop.update(plant=None)
            else:
                loop.update(plant=dataclasses.replace(
                    model, mass=model.mass * m, Jx=model.Jx * j, Jy=model.Jy * j,
                    Jz=model.Jz * j, motor_time_constant=tau))
        return apply

    t.add(Param("UNC_MASS", 1.0, 0.5, 2.0, "real mass / model mass", apply=plant_update("m")))
    t.add(Param("UNC_INERTIA", 1.0, 0.5, 2.0, "real inertia / model inertia",
                apply=plant_update("j")))
    t.add(Param("UNC_MOTOR_TAU", model.motor_time_constant, 0.0, 0.2,
                "real motor time constant (0: instantaneous)", "s", apply=plant_update("tau")))

    # -- disturbances d(t): one term per channel ------------------------------------------------
    def disturbance(ch, what):
        def apply(v):
            values = {w: t[f"DIST_{SUFFIX[ch]}_{w}"] for w in ("KIND", "AMP", "OMEGA")}
            values[what] = v
            terms = {}
            for i, name in enumerate(CHANNELS):
                kind = int(values["KIND"] if i == ch else t[f"DIST_{SUFFIX[i]}_KIND"])
                if kind == 0:
                    terms[name] = ()
                    continue
                amp = values["AMP"] if i == ch else t[f"DIST_{SUFFIX[i]}_AMP"]
                omega = values["OMEGA"] if i == ch else t[f"DIST_{SUFFIX[i]}_OMEGA"]
                terms[name] = (Disturbance(kind=_DIST_KINDS[kind], amplitude=amp, omega=omega,
                                           seed=i),)
            loop.update(disturbances=Disturbances(**terms))
        return apply

    for ch, sfx in enumerate(SUFFIX):
        unit = "m/s^2" if ch < 3 else "rad/s^2"
        t.add(Param(f"DIST_{sfx}_KIND", 0, 0, 3,
                    f"disturbance in {CHANNELS[ch]}: 0 none, 1 constant, 2 sinusoid, 3 random",
                    type=INT32, apply=disturbance(ch, "KIND")))
        t.add(Param(f"DIST_{sfx}_AMP", 0.2, -100.0, 100.0,
                    f"disturbance amplitude in {CHANNELS[ch]}", unit,
                    apply=disturbance(ch, "AMP")))
        t.add(Param(f"DIST_{sfx}_OMEGA", 1.0, 0.0, 1000.0,
                    f"sinusoid frequency in {CHANNELS[ch]}", "rad/s",
                    apply=disturbance(ch, "OMEGA")))

    # -- the simulated battery (vehicle/battery.py reads these at every update) ----------------
    t.add(Param("SIM_BAT_DRAIN", 60.0, 1.0, 86400.0,
                "time a full battery takes to drain while armed (simulated time)", "s"))
    t.add(Param("SIM_BAT_MIN_PCT", 50.0, 0.0, 100.0,
                "lowest state of charge the simulated battery drains to", "%"))
    return t

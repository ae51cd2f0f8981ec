"""The science's named parameters: one rule from NAME = value to a LoopConfig.

The vehicle's PARAM_SET, `fosmc-sim --param`, sweeps and tuning all use these names, ranges
and messages:

    cfg = apply_params(LoopConfig(alpha=0.6), {"FOS_K3_Z": 7.0, "UNC_MASS": 1.2})
    param_values(cfg)["FOS_K3_Z"]        # 7.0: the value in force in a config

Families (channel suffixes X, Y, Z, PHI, THE, PSI):

- FOS_ALPHA (Caputo order), FOS_CTRL (0 FO-SMC, 1 twisting), FOS_SURFACE (0 corrected,
  1 printed); FOS_<GAIN>_<ch> for GAIN in K1 K2 K3 K4 BETA GAMMA DELTA1 DELTA2 R1 R2;
  FOS_EPS_<ch> (boundary layer); FOS_POS_OMEGA/ZETA, FOS_ATT_OMEGA/ZETA (command filters);
- MPC_XY_VEL_MAX, MPC_Z_VEL_MAX, MPC_TILTMAX_AIR, MPC_YAWRAUTO_MAX (reference limits, PX4's
  names and units);
- UNC_MASS, UNC_INERTIA (real / model), UNC_MOTOR_TAU (s): the real airframe differs from
  the controller's model;
- DIST_<ch>_KIND (0 none, 1 constant, 2 sinusoid, 3 random), _AMP, _OMEGA (rad/s), _T0 (s):
  the channel's one disturbance term, amp sin(omega (t - T0)) from T0 for a sinusoid (zero at
  its onset), seeded by the channel index for random.

Parameters of a group (one gain across its six channels, the three UNC_*, one channel's
DIST_*) are applied together, because together they make one field of the config; a group
member not given keeps the value in force in the config (`param_values`).

This module imports nothing compiled at import time: the vehicle's parameter service checks
values with `check_value` before the science is loaded.
"""
from __future__ import annotations

import dataclasses
import difflib
import math
import struct
from dataclasses import dataclass
from typing import TYPE_CHECKING, Callable

if TYPE_CHECKING:   # pragma: no cover
    from .sim import LoopConfig

__all__ = ["ParamDef", "DEFINITIONS", "SUFFIX", "check_value", "as_sent", "as_given",
           "apply_params", "config_changes", "param_values", "group_of", "definition", "parse_params_text",
           "format_params"]

SUFFIX = ("X", "Y", "Z", "PHI", "THE", "PSI")   # channels x, y, z, phi, theta, psi
_CHANNELS = ("x", "y", "z", "phi", "theta", "psi")
DIST_KINDS = ("none", "constant", "sinusoid", "random")


@dataclass(frozen=True)
class ParamDef:
    """One science parameter: its range, meaning, and where it lives in a LoopConfig.

    `read(config)` is the value in force; `group` names the parameters applied together."""

    name: str
    min: float
    max: float
    doc: str
    unit: str
    integer: bool
    group: str
    read: Callable[["LoopConfig"], float]


def check_value(name: str, value: float, lo: float, hi: float, integer: bool = False) -> float:
    """The one range rule of every parameter (vehicle and tools): the value, or ValueError
    naming the parameter, the value and what is accepted."""
    if not (isinstance(value, (int, float)) and math.isfinite(value)):
        raise ValueError(f"{name}: {value} is not a finite number")
    if integer and value != int(value):
        raise ValueError(f"{name}: {value} is not an integer")
    if not (lo <= value <= hi):
        raise ValueError(f"{name}: {value:g} outside [{lo:g}, {hi:g}]")
    return int(value) if integer else float(value)


def _f32(x: float) -> float:
    return struct.unpack("<f", struct.pack("<f", x))[0]


def as_sent(value: float, known: tuple[float, ...]) -> float:
    """`value`, or the first of `known` (the value in force, the bounds) that it equals as
    float32. MAVLink carries parameters as float32, so a vehicle reports 0.6 as
    0.60000002384185791, and that is what QGC, MAVProxy's `param save` and pymavlink write to
    a parameter file: read back, it must mean the vehicle's own 0.6 (not refused as outside
    [0.6, 0.6], nor flown as a different gain)."""
    try:
        v32 = _f32(value)
    except (OverflowError, TypeError, struct.error):    # beyond float32 or not a number:
        return value                                    # check_value says why
    for k in known:
        if _f32(k) == v32:
            return k
    return value


# Gains field -> (doc, min, max): ranges inside what Gains itself accepts.
_GAINS = {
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
_SHAPING = (("FOS_POS_OMEGA", "position_omega", "position command filter omega", 80.0),
            ("FOS_POS_ZETA", "position_zeta", "position command filter zeta", 5.0),
            ("FOS_ATT_OMEGA", "attitude_omega", "attitude command filter omega", 80.0),
            ("FOS_ATT_ZETA", "attitude_zeta", "attitude command filter zeta", 5.0))
# PX4 name -> (Limits field, scale from the parameter's unit to the field's, min, max, doc, unit)
_LIMITS = {
    "MPC_XY_VEL_MAX": ("max_speed_xy", 1.0, 0.1, 20.0, "horizontal speed limit", "m/s"),
    "MPC_Z_VEL_MAX": ("max_speed_z", 1.0, 0.1, 10.0, "vertical speed limit", "m/s"),
    "MPC_TILTMAX_AIR": ("max_tilt", math.pi / 180.0, 1.0, 80.0,
                        "tilt limit of the attitude references", "deg"),
    "MPC_YAWRAUTO_MAX": ("max_yaw_rate", math.pi / 180.0, 1.0, 1000.0,
                         "yaw rate limit of the reference", "deg/s"),
}
# The value of an empty disturbance channel's parameters (KIND 0 keeps no term to read).
_DIST_EMPTY = {"KIND": 0, "AMP": 0.2, "OMEGA": 1.0, "T0": 0.0}


def _definitions() -> dict[str, ParamDef]:
    defs: list[ParamDef] = []

    def add(name, lo, hi, doc, group, read, unit="", integer=False):
        defs.append(ParamDef(name, lo, hi, doc, unit, integer, group, read))

    for name, (field, scale, lo, hi, doc, unit) in _LIMITS.items():
        # degrees shown rounded: 35 deg reads 35, not 35.00000000000001
        add(name, lo, hi, doc, f"limits.{name}",
            lambda c, f=field, s=scale: (float(getattr(c.limits, f)) if s == 1.0
                                         else round(getattr(c.limits, f) / s, 6)), unit=unit)
    add("FOS_ALPHA", 0.05, 1.0, "fractional order of plant and controller", "alpha",
        lambda c: float(c.alpha))
    add("FOS_CTRL", 0, 1, "controller: 0 FO-SMC, 1 twisting", "controller",
        lambda c: 0 if c.controller == "fosmc" else 1, integer=True)
    add("FOS_SURFACE", 0, 1, "FO-SMC surface: 0 corrected, 1 printed eq. (14)", "surface",
        lambda c: 0 if c.surface == "corrected" else 1, integer=True)
    for field, (doc, lo, hi) in _GAINS.items():
        for ch, sfx in enumerate(SUFFIX):
            add(f"FOS_{field.upper()}_{sfx}", lo, hi, f"{doc}, channel {_CHANNELS[ch]}",
                f"gains.{field}", lambda c, f=field, i=ch: float(getattr(c.gains, f)[i]))
    for ch, sfx in enumerate(SUFFIX):
        add(f"FOS_EPS_{sfx}", 0.0, 1e3,
            f"boundary layer of sat(s/eps), channel {_CHANNELS[ch]} (0 = sign)", "eps",
            lambda c, i=ch: float(_eps_in_force(c)[i]))
    for name, field, doc, hi in _SHAPING:
        read = ((lambda c: c.shaping.attitude_omega_in_force(c.alpha, c.controller))
                if field == "attitude_omega" else (lambda c, f=field: float(getattr(c.shaping, f))))
        add(name, 1e-3, hi, doc, "shaping", read)
    add("UNC_MASS", 0.5, 2.0, "real mass / model mass", "plant",
        lambda c: c.plant_params.mass / c.vehicle.mass)
    add("UNC_INERTIA", 0.5, 2.0, "real inertia / model inertia", "plant",
        lambda c: c.plant_params.Jx / c.vehicle.Jx)
    add("UNC_MOTOR_TAU", 0.0, 0.2, "real motor time constant (0: instantaneous)", "plant",
        lambda c: float(c.plant_params.motor_time_constant), unit="s")
    for ch, sfx in enumerate(SUFFIX):
        unit = "m/s^2" if ch < 3 else "rad/s^2"
        name = _CHANNELS[ch]
        group = f"dist.{name}"
        add(f"DIST_{sfx}_KIND", 0, 3,
            f"disturbance in {name}: 0 none, 1 constant, 2 sinusoid, 3 random", group,
            lambda c, n=name: _dist_read(c, n, "KIND"), integer=True)
        add(f"DIST_{sfx}_AMP", -100.0, 100.0, f"disturbance amplitude in {name}", group,
            lambda c, n=name: _dist_read(c, n, "AMP"), unit=unit)
        add(f"DIST_{sfx}_OMEGA", 0.0, 1000.0, f"sinusoid frequency in {name}", group,
            lambda c, n=name: _dist_read(c, n, "OMEGA"), unit="rad/s")
        add(f"DIST_{sfx}_T0", 0.0, 1e6, f"disturbance start in {name} (since the loop's reset)",
            group, lambda c, n=name: _dist_read(c, n, "T0"), unit="s")
    return {d.name: d for d in defs}


def _eps_in_force(c):
    return c.gains.boundary_in_force(c.alpha)


def _dist_read(c, channel, what):
    terms = getattr(c.disturbances, channel)
    if not terms:
        return _DIST_EMPTY[what]
    d = terms[0]
    return {"KIND": DIST_KINDS.index(d.kind), "AMP": float(d.amplitude),
            "OMEGA": float(d.omega), "T0": float(d.start)}[what]


DEFINITIONS: dict[str, ParamDef] = _definitions()
_GROUPS: dict[str, tuple[str, ...]] = {}
for _d in DEFINITIONS.values():
    _GROUPS[_d.group] = _GROUPS.get(_d.group, ()) + (_d.name,)
# Construction first (alpha and the controller change what the others' defaults mean).
_ORDER = ("alpha", "controller", "surface")


def group_of(name: str) -> tuple[str, ...]:
    """The names applied together with `name` (itself included)."""
    return _GROUPS[definition(name).group]


def definition(name: str) -> ParamDef:
    """The definition of `name`; ValueError (with the nearest names) if there is none."""
    try:
        return DEFINITIONS[name]
    except KeyError:
        near = difflib.get_close_matches(name, DEFINITIONS, n=3)
        hint = f"; did you mean {', '.join(near)}?" if near else ""
        raise ValueError(f"{name}: no such parameter (accepted: FOS_*, MPC_*_MAX, "
                         f"MPC_TILTMAX_AIR, UNC_MASS, UNC_INERTIA, UNC_MOTOR_TAU, "
                         f"DIST_<X|Y|Z|PHI|THE|PSI>_<KIND|AMP|OMEGA|T0>{hint})") from None


def param_values(config: "LoopConfig") -> dict[str, float]:
    """Every science parameter's value in force in `config`, in definition order."""
    return {name: d.read(config) for name, d in DEFINITIONS.items()}


def as_given(values: dict, in_force: dict) -> dict:
    """`values` {NAME: value} with each real value that equals, as float32, the value in force
    (`in_force[NAME]`) or a bound read as that one (`as_sent`: a parameter file that a vehicle
    or QGC wrote holds 0.6 as 0.60000002384185791). Unknown names are left for the check."""
    out = dict(values)
    for name, value in values.items():
        d = DEFINITIONS.get(name)
        if d is not None and not d.integer and name in in_force:
            out[name] = as_sent(value, (in_force[name], d.min, d.max))
    return out


def _checked(values: dict, config: "LoopConfig") -> dict:
    out = {}
    in_force = {n: DEFINITIONS[n].read(config) for n in values if n in DEFINITIONS}
    for name, value in as_given(values, in_force).items():
        d = definition(name)
        out[name] = check_value(name, value, d.min, d.max, d.integer)
    return out


def _group_changes(config, group: str, v: dict) -> dict:
    """The LoopConfig fields that the complete values `v` of one group make."""
    if group == "alpha":
        return {"alpha": v["FOS_ALPHA"]}
    if group == "controller":
        return {"controller": ("fosmc", "twisting")[v["FOS_CTRL"]]}
    if group == "surface":
        return {"surface": ("corrected", "printed")[v["FOS_SURFACE"]]}
    if group.startswith("gains."):   # Gains fields: replaced together by config_changes
        field = group.split(".", 1)[1]
        return {field: tuple(v[f"FOS_{field.upper()}_{s}"] for s in SUFFIX)}
    if group == "eps":
        return {"boundary": tuple(v[f"FOS_EPS_{s}"] for s in SUFFIX)}
    if group == "shaping":
        return {"shaping": dataclasses.replace(
            config.shaping, **{field: v[name] for name, field, _, _ in _SHAPING})}
    if group.startswith("limits."):
        name = group.split(".", 1)[1]
        field, scale = _LIMITS[name][:2]
        return {"limits": dataclasses.replace(config.limits, **{field: v[name] * scale})}
    if group == "plant":
        model = config.vehicle
        m, j, tau = v["UNC_MASS"], v["UNC_INERTIA"], v["UNC_MOTOR_TAU"]
        if m == 1.0 and j == 1.0 and tau == model.motor_time_constant:
            return {"plant": None}
        return {"plant": dataclasses.replace(model, mass=model.mass * m, Jx=model.Jx * j,
                                             Jy=model.Jy * j, Jz=model.Jz * j,
                                             motor_time_constant=tau)}
    if group.startswith("dist."):
        from .model import Disturbance
        channel = group.split(".", 1)[1]
        sfx = SUFFIX[_CHANNELS.index(channel)]
        kind = v[f"DIST_{sfx}_KIND"]
        terms = ()
        if kind != 0:
            omega, t0 = v[f"DIST_{sfx}_OMEGA"], v[f"DIST_{sfx}_T0"]
            # phase -omega T0: a sinusoid starts at zero at its onset, as the paper's hover's.
            terms = (Disturbance(kind=DIST_KINDS[kind], amplitude=v[f"DIST_{sfx}_AMP"],
                                 omega=omega, phase=-omega * t0, start=t0,
                                 seed=_CHANNELS.index(channel)),)
        return {"disturbances": dataclasses.replace(config.disturbances, **{channel: terms})}
    raise AssertionError(group)   # pragma: no cover - every group is handled above


def config_changes(config: "LoopConfig", values: dict) -> dict:
    """The LoopConfig fields (for dataclasses.replace or ClosedLoop.update) that setting
    `values` {NAME: value} on `config` makes. ValueError names the first unknown parameter or
    value out of range; the science's own checks (e.g. r1 > r2) raise from the new field."""
    values = _checked(values, config)
    groups = sorted({DEFINITIONS[n].group for n in values},
                    key=lambda g: (_ORDER.index(g) if g in _ORDER else len(_ORDER), g))
    changes: dict = {}
    gains: dict = {}
    current = config
    for group in groups:
        members = _GROUPS[group]
        full = {n: values[n] if n in values else DEFINITIONS[n].read(current) for n in members}
        step = _group_changes(current, group, full)
        if group.startswith("gains.") or group == "eps":
            gains.update(step)    # one new Gains: r1 and r2 set together are checked together
            continue
        current = dataclasses.replace(current, **step)
        changes.update(step)
    if gains:
        changes["gains"] = dataclasses.replace(config.gains, **gains)
    return changes


def apply_params(config: "LoopConfig", values: dict) -> "LoopConfig":
    """`config` with the science parameters `values` {NAME: value} set (see config_changes)."""
    return dataclasses.replace(config, **config_changes(config, values))


def parse_params_text(text: str, source: str = "parameter file") -> dict[str, float]:
    """{NAME: value} of a parameter file: `NAME VALUE` a line, or QGC's
    `SYSID COMPID NAME VALUE TYPE`; `#` starts a comment. ValueError names the bad line."""
    out: dict[str, float] = {}
    for n, line in enumerate(text.splitlines(), 1):
        fields = line.split("#", 1)[0].split()
        if not fields:
            continue
        if len(fields) == 2:
            name, value = fields
        elif len(fields) == 5:
            name, value = fields[2], fields[3]
        else:
            raise ValueError(f"{source} line {n}: {line.strip()!r}: expected NAME VALUE or "
                             "QGC's SYSID COMPID NAME VALUE TYPE")
        try:
            out[name] = float(value)
        except ValueError:
            raise ValueError(f"{source} line {n}: {value!r} is not a number") from None
    return out


def format_params(values: dict[str, float], comment: str = "") -> str:
    """A parameter file of `values`, one `NAME VALUE` a line (repr: read back exactly)."""
    head = "".join(f"# {line}\n" for line in comment.splitlines())
    return head + "".join(f"{name} {float(v)!r}\n" for name, v in values.items())

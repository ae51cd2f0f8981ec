"""The onboard closed loop: plant (3) + reference shaping + FO-SMC/twisting + mixer, compiled.

    loop = ClosedLoop(LoopConfig(alpha=0.6, dt=1e-3))
    loop.reset(position=(0, 0, 0), yaw=0.0)   # at rest on the ground
    loop.armed = True
    loop.set_reference(position=(0, 0, 1.25), yaw=0.0)
    status = loop.step(1000)                   # 1 s in one compiled call -> ExitStatus
    loop.state.position, loop.outputs.pwm

One `step(n)` runs n control periods inside one compiled call (stages.py); each period is

  1. reference: a setpoint approached at the speed limits and smoothed by a critically damped
     second-order filter (a setpoint's velocity, acceleration and yaw rate fed forward to
     it), or a scripted trajectory (references.py). Either gives q_d, q_d',
     q_d'' exactly, and D^a q_d, D^a D^a q_d follow from them by product integration (never
     by differentiating a sampled signal). A fractional filter is not used here: its
     Mittag-Leffler tail left a 1.25 m step 7 cm short after 10 s at alpha = 0.6;
  2. position FO-SMC -> eqs. (4)-(5) with tilt/thrust limits -> attitude command filter ->
     attitude FO-SMC with the coupling cancelled (controllers.py);
  3. Quad-X mixer with motor limits, per-motor efficiency and optional lag; the plant gets
     the wrench the rotors really produce (mixer.py); non-finite commands are never applied
     (the last finite command is held and the status says so);
  4. the plant (3) by the fractional Adams-Bashforth-Moulton PECE (fractional.solver's
     pece_stepper) on SOE banks, with the control held over the step (zero-order hold, see
     stages.run_loop).

BatchLoop runs many such loops, each with its own configuration, in one compiled call.

Ground (z = 0): while disarmed, or armed with a reference at ground level and not rising, a
vehicle on the ground is held at rest and every fractional history (plant, controller,
filters) restarts each period: the lower terminal of the Caputo derivatives is the end of
that idle phase. Armed and commanded up, the vehicle stays at rest (zero slopes enter the
histories, so the plant's history is exactly that of a terminal at liftoff) until the rotors'
thrust exceeds its weight. Touching z <= 0 while descending puts it back at rest on the ground
(attitude levelled) and restarts every history. One terminal for all histories lets banks of
the same kernel share one bank (four banks per period in all).

Horizon: every fractional history is built for LoopConfig.horizon seconds since its lower
terminal; reaching it stops the run with ExitStatus.HORIZON instead of stepping on with a
degraded kernel.
"""
from __future__ import annotations

import dataclasses
import math
from dataclasses import dataclass, field
from enum import Enum

import numba
import numpy as np

from . import stages
from .controllers import CONTROLLERS, SURFACES, Gains, Limits, Shaping
from .fractional.bank import Bank, caputo_bank, integral_bank, reset_raw
from .model import D_KIND, V_G, V_M, Disturbances, VehicleParams, disturbance_at, \
    thrust_accel
from .references import Trajectory
from .stages import CODE_OK, F_ALPHA, F_G22, F_H, F_TCTRL0, F_TTRAJ, I_AONE, I_ARMED, I_CFRESH, \
    I_CTRL, I_GROUND, I_HASDIST, I_HASVEL, I_HASYAWRATE, I_MODE, I_N, I_NONFINITE, I_PFRESH, \
    I_SURF, I_USEGROUND, N_A, N_C, N_I, SP_ACC, SP_CARROT, SP_TARGET, SP_VEL, SP_YAW, \
    SP_YAWRATE, SP_YAWT, LoopBanks, LoopParams, LoopState

__all__ = ["LoopConfig", "ClosedLoop", "BatchLoop", "ExitStatus", "VehicleState", "Outputs",
           "REC_COLUMNS"]


class ExitStatus(Enum):
    """How a call to ClosedLoop.step ended; `.value` is the message a user reads."""

    OK = "the run completed"
    DIVERGED = "the state diverged (non-finite or beyond limits.divergence); reset() to fly again"
    HORIZON = ("a fractional history reached LoopConfig.horizon; use a longer horizon or "
               "reset()")
    NONFINITE_CONTROL = ("a non-finite control output was computed and never applied: the last "
                         "finite command was held")

    @property
    def message(self) -> str:
        return self.value


_CODES = {0: ExitStatus.OK, 1: ExitStatus.DIVERGED, 2: ExitStatus.HORIZON}

REC_COLUMNS = (
    ["t"] + ["x", "y", "z", "phi", "theta", "psi"]
    + ["x_d", "y_d", "z_d", "phi_d", "theta_d", "psi_d"]
    + ["u_mu", "u_phi", "u_theta", "u_psi"]
    + ["U_mu", "U_phi", "U_theta", "U_psi"]
    + ["s_x", "s_y", "s_z", "s_phi", "s_theta", "s_psi"]
    + ["on_ground"]
    + ["f_1", "f_2", "f_3", "f_4"]          # rotor forces produced (N), ArduPilot motor order
    + ["pwm_1", "pwm_2", "pwm_3", "pwm_4"]  # commanded PWM (us)
)
N_REC = len(REC_COLUMNS)
assert N_REC == stages.N_REC


MAX_HORIZON = 1e8      # s: the longest flight a loop's fractional histories are built for


@dataclass(frozen=True)
class LoopConfig:
    """Everything that defines one onboard loop (frozen; change a running loop with update()).

    alpha: Caputo order of the plant and controller, 0 < alpha <= 1 (1 = ordinary quadrotor).
    dt: control period = integration step (s). horizon: longest time (s) any fractional
    history must stay accurate since its lower terminal (liftoff, arming). controller:
    "fosmc" or "twisting"; surface: "corrected" (default) or "printed" (eq. 14 literally).
    vehicle: the controller's model and the mixer; plant: the real airframe (None = vehicle;
    a different one is parametric model uncertainty). tol: SOE tolerance of the plant's
    history; operator_tol: of the controller's operators and filters. exact: full-history
    banks (O(n) per step, the reference; needs a short horizon). ground: z = 0 is solid.
    motor_efficiency: thrust factor per rotor (ArduPilot order), 1.0 healthy, 0.0 off: a
    rotor produces that share of its command (motor-failure injection).
    """

    alpha: float = 0.6
    dt: float = 1e-3
    horizon: float = 1e6
    controller: str = "fosmc"
    surface: str = "corrected"
    vehicle: VehicleParams = field(default_factory=VehicleParams)
    plant: VehicleParams | None = None
    gains: Gains = field(default_factory=Gains)
    limits: Limits = field(default_factory=Limits)
    shaping: Shaping = field(default_factory=Shaping)
    disturbances: Disturbances = field(default_factory=Disturbances)
    tol: float = 1e-9
    operator_tol: float = 1e-6
    exact: bool = False
    ground: bool = True
    motor_efficiency: tuple = (1.0, 1.0, 1.0, 1.0)

    def __post_init__(self):
        a = self.alpha
        if not (isinstance(a, (int, float)) and 0.0 < a <= 1.0):
            raise ValueError(f"alpha={a!r} is outside the accepted range 0 < alpha <= 1")
        if not (isinstance(self.dt, (int, float)) and 0.0 < self.dt <= 0.02):
            raise ValueError(f"dt={self.dt!r} s is outside the accepted range (0, 0.02]")
        if not (isinstance(self.horizon, (int, float)) and self.dt <= self.horizon <= MAX_HORIZON):
            raise ValueError(f"horizon={self.horizon!r} s must lie in [dt, {MAX_HORIZON:g}]")
        if self.exact and self.horizon / self.dt > 2e6:
            raise ValueError(f"exact=True keeps horizon/dt = {self.horizon / self.dt:.3g} "
                             "samples per signal; at most 2e6 are accepted")
        if self.controller not in CONTROLLERS:
            raise ValueError(f"controller={self.controller!r} is not one of {CONTROLLERS}")
        if self.surface not in SURFACES:
            raise ValueError(f"surface={self.surface!r} is not one of {SURFACES}")
        for name, typ in (("vehicle", VehicleParams), ("gains", Gains), ("limits", Limits),
                          ("shaping", Shaping), ("disturbances", Disturbances)):
            if not isinstance(getattr(self, name), typ):
                raise ValueError(f"{name} must be a {typ.__name__}, got "
                                 f"{type(getattr(self, name)).__name__}")
        if self.plant is not None and not isinstance(self.plant, VehicleParams):
            raise ValueError(f"plant must be a VehicleParams or None, got {self.plant!r}")
        object.__setattr__(self, "motor_efficiency", _efficiency(self.motor_efficiency))

    @property
    def plant_params(self) -> VehicleParams:
        return self.vehicle if self.plant is None else self.plant


@dataclass(frozen=True)
class VehicleState:
    """Plant state in the paper frame. position (3,) m, velocity (3,) m/s (backward
    difference of position: x2 = D^a x is not a velocity when alpha < 1), attitude (3,) rad
    (phi, theta, psi), rates (3,) rad/s (backward difference of the Euler angles),
    body_rates (3,) rad/s (p, q, r about the forward-left-up body axes, from the Euler rates),
    fractional (6,) = q2 = D^a (x, y, z, phi, theta, psi), on_ground."""

    position: np.ndarray
    velocity: np.ndarray
    attitude: np.ndarray
    rates: np.ndarray
    body_rates: np.ndarray
    fractional: np.ndarray
    on_ground: bool


@dataclass(frozen=True)
class Outputs:
    """Actuation of the last period. thrust N and torques (3,) N m actually applied,
    rotor_forces (4,) N commanded (ArduPilot order), pwm (4,) us, s (6,) sliding variables,
    u (4,) controller command (u_mu N, u_phi, u_theta, u_psi N m) before the mixer,
    references (3, 6): q_d, D^a q_d, D^a D^a q_d for x, y, z, phi, theta, psi."""

    thrust: float
    torques: np.ndarray
    rotor_forces: np.ndarray
    pwm: np.ndarray
    s: np.ndarray
    u: np.ndarray
    references: np.ndarray


_RUNTIME_FIELDS = ("controller", "surface", "vehicle", "plant", "gains", "limits", "shaping",
                   "disturbances", "motor_efficiency")


def _efficiency(value) -> tuple:
    try:
        e = tuple(float(v) for v in value)
    except (TypeError, ValueError):
        raise ValueError(f"motor_efficiency={value!r} must be 4 numbers in [0, 1] (ArduPilot "
                         "motor order)") from None
    if len(e) != 4 or not all(math.isfinite(v) and 0.0 <= v <= 1.0 for v in e):
        raise ValueError(f"motor_efficiency={value!r} must be 4 numbers in [0, 1] (1.0 "
                         "healthy, 0.0 off; ArduPilot motor order)")
    return e


_TEMPLATES: dict = {}


def _bank(kind, mu, h, horizon, n_signals, tol, exact) -> Bank:
    """A fresh bank; its read-only tables (coef, loc, par) are shared between the loops
    that need the same one, so a batch of many vehicles builds each table once."""
    key = (kind, mu, h, horizon, n_signals, tol, exact)
    t = _TEMPLATES.get(key)
    if t is None:
        if len(_TEMPLATES) >= 64:  # a long sweep over many horizons: keep memory bounded
            _TEMPLATES.clear()
        make = caputo_bank if kind == "caputo" else integral_bank
        t = _TEMPLATES[key] = make(mu, h, horizon, n_signals, tol, exact=exact)
    return Bank(t.coef, t.loc, np.zeros_like(t.acc), np.zeros_like(t.buf),
                np.zeros_like(t.hist), t.ctr.copy(), t.par)


class ClosedLoop:
    """The onboard loop a vehicle process runs: reset, set_reference, step, read state."""

    def __init__(self, config: LoopConfig | None = None):
        self.config = LoopConfig() if config is None else config
        c = self.config
        a, h, T = float(c.alpha), float(c.dt), float(c.horizon)
        self._aone = a == 1.0
        ex = bool(c.exact)
        # One lower terminal for all histories (see stages.restart), so banks of the same
        # kernel share one bank: fewer calls per period.
        bA = _bank("integral", a, h, T, N_A, c.tol, ex)
        if self._aone:  # I^0, D^0 are identities: tiny placeholders, never stepped
            bC, bI, bR3 = (_bank("integral", 0.5, h, h, n, 1e-3, False) for n in (N_C, N_I, 4))
        else:
            ot = c.operator_tol
            bC = _bank("caputo", 1.0 - a, h, T, N_C, ot, ex)
            bI = _bank("integral", 1.0 - a, h, T, N_I, ot, ex)
            bR3 = _bank("integral", 2.0 - 2.0 * a, h, T, 4, ot, ex)
        self._banks = LoopBanks(bA, bC, bI, bR3)
        self._work = stages.new_work()
        self._bA, self._bC, self._bI, self._bR3 = bA, bC, bI, bR3
        st = self._st = LoopState(
            I=np.zeros(stages.N_I_FLAGS, dtype=np.int64), F=np.zeros(stages.N_F),
            y=np.zeros(12), y0=np.zeros(12), qprev=np.zeros(6), mem=np.zeros((8, N_A)),
            fa=np.zeros((6, 4)), fp=np.zeros((2, 4)), act=np.zeros((5, 4)),
            sp=np.zeros(stages.N_SP), sv=np.zeros(6), refs=np.zeros((3, 6)), aux=np.zeros(6))
        self._I, self._F, self._y, self._y0 = st.I, st.F, st.y, st.y0
        self._qprev, self._mem, self._fa, self._fp = st.qprev, st.mem, st.fa, st.fp
        self._act, self._sp, self._sv, self._refs = st.act, st.sp, st.sv, st.refs
        # kinematics() reads these every tick: a view made once (every write to y, in the
        # kernel or in reset, is in place) and the period as a float (never changes)
        self._pose, self._h = _read_only(st.y[0:6]), h
        self._pwm = st.act[stages.ACT_PWM]        # for thrust_pwm(), the same way
        self._qprev_ro = _read_only(st.qprev)     # for kinematics_arrays(), with _pose
        self._armed_ro = _read_only(st.I[I_ARMED:I_ARMED + 1])
        self._F[F_H], self._F[F_ALPHA] = h, a
        self._F[F_G22] = 0.0 if self._aone else 1.0 / math.gamma(2.0 - 2.0 * a)
        self._I[I_AONE] = 1 if self._aone else 0
        self._I[I_USEGROUND] = 1 if c.ground else 0
        # packed parameters, refreshed in place by _pack (a BatchLoop holds these arrays)
        self._par = LoopParams(VC=np.zeros(14), VP=np.zeros(14), G=np.zeros((10, 6)),
                               L=np.zeros(7), S=np.zeros(4), D=np.zeros((6, 4, 8)),
                               TR=Trajectory().packed(), E=np.ones(4))
        self._no_rec = np.zeros((N_REC, 0))
        # The kernel's arguments: the same arrays, as plain tuples. numba types a NamedTuple
        # argument in Python on every call (8.7 us for these ~45 arrays), a plain tuple in C
        # (3.2 us): a vehicle at --speedup max makes ~100 calls per simulated second. The
        # arrays are only ever written in place, so the tuples stay the loop's state.
        self._args = (tuple(st), tuple(self._par), tuple(tuple(b) for b in self._banks),
                      tuple(self._work))
        self._diverged = False
        self._kernel = None     # run_loop's compiled entry point for these arguments (_step)
        self._pack()
        self.reset()

    # ---- configuration ----------------------------------------------------------------
    def _pack(self):
        c, par = self.config, self._par
        par.VC[:] = c.vehicle.packed()
        par.VP[:] = c.plant_params.packed()
        par.G[:] = c.gains.packed(c.alpha)
        par.L[:] = c.limits.packed(4.0 * c.vehicle.max_motor_thrust)
        par.S[:] = c.shaping.packed(c.alpha, c.controller)
        par.D[:] = c.disturbances.packed()
        self._I[I_HASDIST] = 1 if np.any(par.D[:, :, D_KIND] != 0.0) else 0  # kind 0: none
        par.E[:] = c.motor_efficiency
        self._I[I_CTRL] = CONTROLLERS.index(c.controller)
        self._I[I_SURF] = SURFACES.index(c.surface)

    def update(self, **changes) -> None:
        """Change controller, surface, vehicle, plant, gains, limits, shaping, disturbances or
        motor_efficiency (e1, e2, e3, e4) in the running loop, effective from the next period.
        Raises ValueError on anything else or on an invalid value (the message names it and
        the accepted range); the loop is then unchanged."""
        bad = sorted(set(changes) - set(_RUNTIME_FIELDS))
        if bad:
            raise ValueError(f"cannot change {', '.join(bad)} in a running loop (accepted: "
                             f"{', '.join(_RUNTIME_FIELDS)}); alpha, dt, horizon, tolerances "
                             "and ground need a new ClosedLoop")
        config = dataclasses.replace(self.config, **changes)  # validates first
        self.config = config
        self._pack()

    def set_gains(self, **gains) -> None:
        """Change some gains (fields of Gains, e.g. k3=(...)) in the running loop."""
        self.update(gains=dataclasses.replace(self.config.gains, **gains))

    # ---- commands -----------------------------------------------------------------------
    def reset(self, position=(0.0, 0.0, 0.0), yaw: float = 0.0) -> None:
        """Put the vehicle at rest at `position` (m, paper frame) and `yaw` (rad), disarmed,
        and forget every fractional history. On the ground when position z <= 0."""
        p = _vector("position", position, 3)
        yaw = _scalar("yaw", yaw)
        if self.config.ground and p[2] < 0.0:
            raise ValueError(f"position z={p[2]!r} m is below the ground (z >= 0 is accepted)")
        self._y[:] = 0.0
        self._y[0:3] = p
        self._y[5] = yaw
        self._y0[:] = self._y
        self._qprev[:] = self._y[0:6]
        self._I[I_N] = 0
        self._I[I_ARMED] = 0
        self._I[I_GROUND] = 1 if (self.config.ground and p[2] <= 0.0) else 0
        self._I[I_NONFINITE] = 0
        self._I[I_HASVEL] = 0
        self._I[I_HASYAWRATE] = 0
        self._I[I_PFRESH] = 1
        self._I[I_MODE] = 0
        self._sp[:] = 0.0
        self._sp[SP_CARROT:SP_CARROT + 3] = p
        self._sp[SP_TARGET:SP_TARGET + 3] = p
        self._sp[SP_YAW] = self._sp[SP_YAWT] = yaw
        # reset_raw's Python body (numpy slice assignments, the same zeros): a compiled call
        # from here would be a second compiled-cache load at start-up (~10 ms)
        for b in (self._bA, self._bC, self._bI, self._bR3):
            reset_raw.py_func(b.acc, b.buf, b.hist, b.ctr)
        self._fa[:] = 0.0
        self._fp[:] = 0.0
        self._fp[0, 0:3] = p
        self._fp[0, 3] = yaw
        self._refs[:] = 0.0
        self._refs[0, 0:3] = p
        self._refs[0, 5] = yaw
        self._act[:] = 0.0
        self._sv[:] = 0.0
        self._mem[:] = 0.0
        self._I[I_CFRESH] = 1
        self._F[F_TCTRL0] = self._F[F_TTRAJ] = 0.0
        self._diverged = False

    def set_reference(self, position=None, yaw=None, velocity=None, acceleration=None,
                      yaw_rate=None) -> None:
        """New setpoint in the paper frame: position (3,) m approached at the speed limits and
        smoothed by the fractional command filter; yaw rad (unwrapped to the nearest turn);
        velocity (3,) m/s moves the setpoint at that speed (clipped to the limits) until the
        next call, and acceleration (3,) m/s^2 (only with a velocity) changes that velocity;
        both are fed forward to the filter, so a setpoint stream that carries them is tracked
        without the filter's lag. yaw_rate rad/s (clipped to limits.max_yaw_rate) does the
        same for yaw: it turns the yaw setpoint at that rate until the next call and is fed
        forward to the filter. Leaves a scripted trajectory."""
        rate = None if yaw_rate is None else _scalar("yaw_rate", yaw_rate)
        if self._I[I_MODE] == 1:
            self._I[I_MODE] = 0
            self._I[I_PFRESH] = 1
            self._sp[SP_CARROT:SP_CARROT + 3] = self._refs[0, 0:3]
            self._sp[SP_TARGET:SP_TARGET + 3] = self._refs[0, 0:3]
            self._sp[SP_YAW] = self._sp[SP_YAWT] = self._refs[0, 5]
        if position is not None:
            self._sp[SP_TARGET:SP_TARGET + 3] = _vector("position", position, 3)
        if yaw is not None:
            yaw = _scalar("yaw", yaw)
            cur = self._sp[SP_YAW]
            self._sp[SP_YAWT] = cur + math.remainder(yaw - cur, 2.0 * math.pi)
        if velocity is not None:
            vel = _vector("velocity", velocity, 3)
            lim = self.config.limits
            vxy = math.hypot(vel[0], vel[1])
            if vxy > lim.max_speed_xy:
                vel[0:2] *= lim.max_speed_xy / vxy
            vel[2] = min(lim.max_speed_z, max(-lim.max_speed_z, vel[2]))
            acc = np.zeros(3) if acceleration is None else _vector("acceleration", acceleration, 3)
            self._sp[SP_VEL:SP_VEL + 3] = vel
            self._sp[SP_ACC:SP_ACC + 3] = acc
            self._I[I_HASVEL] = 1 if np.any(vel != 0.0) or np.any(acc != 0.0) else 0
            if position is None:
                self._sp[SP_TARGET:SP_TARGET + 3] = self._sp[SP_CARROT:SP_CARROT + 3]
        else:
            if acceleration is not None:
                raise ValueError("an acceleration needs a velocity to feed forward with; "
                                 f"got acceleration={acceleration!r} and no velocity")
            self._I[I_HASVEL] = 0
        if rate is not None:
            top = self.config.limits.max_yaw_rate
            self._sp[SP_YAWRATE] = min(top, max(-top, rate))
            self._I[I_HASYAWRATE] = 1 if rate != 0.0 else 0
            if yaw is None:
                self._sp[SP_YAWT] = self._sp[SP_YAW]
        else:
            self._I[I_HASYAWRATE] = 0

    def set_trajectory(self, trajectory: Trajectory) -> None:
        """Fly a scripted trajectory (references.py). Its time origin is now, and moves with
        every new lower terminal (each idle period on the ground, touchdown), so a trajectory
        set before arming starts when the vehicle starts."""
        if not isinstance(trajectory, Trajectory):
            raise ValueError(f"trajectory must be a references.Trajectory, got {trajectory!r}")
        self._par.TR[:] = trajectory.packed()
        self._I[I_MODE] = 1
        self._F[F_TTRAJ] = self.t

    @property
    def armed(self) -> bool:
        """Armed: rotors follow the controller. Disarmed: rotors off (PWM_min)."""
        return bool(self._I[I_ARMED])

    @armed.setter
    def armed(self, value: bool) -> None:
        self._I[I_ARMED] = 1 if value else 0

    # ---- stepping -----------------------------------------------------------------------
    def step(self, n_steps: int = 1) -> ExitStatus:
        """Run n_steps control periods in compiled code; the ExitStatus says how it ended."""
        return self._step(n_steps, self._no_rec)[0]

    def run(self, n_steps: int) -> tuple[ExitStatus, np.ndarray]:
        """Like step, and return the log: shape (steps taken, len(REC_COLUMNS)), one row per
        period with the state and references at its start and the inputs it computed."""
        _check_steps(n_steps)
        # recorded signal by signal (rows of rec), returned as rows of periods: each column
        # of the log is contiguous, which is how analyses read a 600k-period log
        rec = np.empty((N_REC, int(n_steps)))
        status, taken = self._step(n_steps, rec)
        return status, rec[:, :taken].T

    def _step(self, n_steps, rec):
        _check_steps(n_steps)
        if not self._begin():
            return ExitStatus.DIVERGED, 0
        kernel = self._kernel
        if kernel is None:
            code, taken = stages.run_loop(int(n_steps), *self._args, rec)
            self._kernel = _entry_point(stages.run_loop, (int(n_steps), *self._args, rec))
        else:
            code, taken = kernel(int(n_steps), *self._args, rec)
        return self._finish(code), taken

    def _begin(self) -> bool:
        """Before a compiled call: False when the loop must not step (it diverged)."""
        if self._diverged:
            return False
        self._I[I_NONFINITE] = 0
        return True

    def _finish(self, code) -> ExitStatus:
        """After a compiled call that returned `code` (an int: run_loop's CODE_*)."""
        if code == CODE_OK:     # nearly every call: one reading of the counter, as an int
            return ExitStatus.NONFINITE_CONTROL if self._I.item(I_NONFINITE) > 0 \
                else ExitStatus.OK
        status = _CODES[int(code)]
        if status is ExitStatus.DIVERGED:
            self._diverged = True
        return status

    # ---- reading ------------------------------------------------------------------------
    @property
    def t(self) -> float:
        """Simulated seconds since reset."""
        return int(self._I[I_N]) * self._F[F_H]

    @property
    def on_ground(self) -> bool:
        return bool(self._I[I_GROUND]) and self.config.ground

    @property
    def state(self) -> VehicleState:
        y, h = self._y, self._F[F_H]
        rate = (y[0:6] - self._qprev) / h
        phi, theta = y[3], y[4]
        dphi, dtheta, dpsi = rate[3:6]
        body = np.array([
            dphi - dpsi * math.sin(theta),
            dtheta * math.cos(phi) + dpsi * math.cos(theta) * math.sin(phi),
            -dtheta * math.sin(phi) + dpsi * math.cos(theta) * math.cos(phi)])
        return VehicleState(position=y[0:3].copy(), velocity=rate[0:3].copy(),
                            attitude=y[3:6].copy(), rates=rate[3:6].copy(), body_rates=body,
                            fractional=y[6:12].copy(), on_ground=self.on_ground)

    def kinematics(self) -> tuple[list[float], list[float]]:
        """The pose (x, y, z, phi, theta, psi) and its rate over the last period as plain
        floats, the same numbers as `state` holds: for a reader every tick (a vehicle's
        telemetry), without building arrays."""
        pose = self._pose.tolist()
        x, y, z, phi, theta, psi = pose
        x0, y0, z0, phi0, theta0, psi0 = self._qprev.tolist()
        h = self._h
        return pose, [(x - x0) / h, (y - y0) / h, (z - z0) / h,
                      (phi - phi0) / h, (theta - theta0) / h, (psi - psi0) / h]

    @property
    def outputs(self) -> Outputs:
        act = self._act
        return Outputs(thrust=float(act[1, 0]), torques=act[1, 1:4].copy(),
                       rotor_forces=act[2].copy(), pwm=act[4].copy(), s=self._sv.copy(),
                       u=act[0].copy(), references=self._refs.copy())

    def kinematics_arrays(self) -> tuple[np.ndarray, np.ndarray, float, np.ndarray]:
        """What kinematics() reads, for a reader every tick in compiled code: the pose (6,),
        the pose one period earlier (6,), the period h (s) and the armed flag (1,) int (1:
        armed). Read-only views of the loop's own arrays, which every step and reset() write
        in place: get them once and read them after each step (the rates are (pose -
        earlier) / h, as kinematics() computes them)."""
        return self._pose, self._qprev_ro, self._h, self._armed_ro

    def thrust_pwm(self) -> tuple[float, list[float]]:
        """The total thrust applied over the last period (N) and the four PWM (us, ArduPilot
        order) as plain floats, the same numbers as `outputs` holds: for a vehicle's streams,
        without copying the mixer's arrays."""
        return self._act.item(stages.ACT_UAPP, 0), self._pwm.tolist()

    def specific_force(self) -> tuple[float, float, float]:
        """What an accelerometer on the vehicle measures now (m/s^2, the paper's frame, ENU):
        the force per mass of the thrust applied over the last period, along the body's up
        axis, and of the disturbances' x, y, z terms d(t), which is eq. (3)'s translational
        right-hand side without its -g; held at rest by the ground, the ground's reaction to
        gravity, (0, 0, g). From the plant's own state, input and parameters (those of the
        plant: UNC_MASS counts); it steps and writes nothing, so the flight's numbers stay
        the same."""
        VP = self._par.VP
        if self.on_ground:
            return 0.0, 0.0, float(VP[V_G])
        phi, theta, psi = self._y[3:6].tolist()
        T = self._act.item(stages.ACT_UAPP, 0) / float(VP[V_M])
        d = np.zeros(6)
        if self._I[I_HASDIST]:
            disturbance_at(self._par.D, self.t, d)   # d(t) now, as the plant's last step took it
        ax, ay, az = thrust_accel(T, phi, theta, psi)   # the plant's own thrust terms
        return ax + float(d[0]), ay + float(d[1]), az + float(d[2])

    @property
    def history_horizon(self) -> float:
        """Seconds the plant's history can still run before ExitStatus.HORIZON."""
        b = self._bA
        return (float(b.par[1]) - float(b.ctr[0])) * self._F[F_H]


class BatchLoop:
    """Many onboard loops stepped together: one compiled call advances every vehicle.

        batch = BatchLoop([LoopConfig(alpha=0.6), LoopConfig(alpha=1.0, controller="twisting")])
        for loop in batch:                     # each a ClosedLoop: reset, set_reference, ...
            loop.set_trajectory(spiral_trajectory())
            loop.armed = True
        statuses = batch.step(1000)            # one ExitStatus per vehicle
        batch[1].state.position

    Each vehicle keeps its own state, gains, alpha, uncertainty, disturbances and motor
    efficiency, and flies exactly (bit for bit) as the same ClosedLoop stepped alone would:
    both run stages.run_loop. Vehicles of any alpha mix in one batch (each has its own SOE
    tables; vehicles with equal tables share them read-only). A vehicle that diverged or
    reached its horizon stops there; the others go on.
    """

    def __init__(self, configs):
        try:
            configs = list(configs)
        except TypeError:
            configs = None
        if not configs or not all(isinstance(c, (LoopConfig, ClosedLoop)) for c in configs):
            raise ValueError("BatchLoop needs a non-empty list of LoopConfig (or of existing "
                             f"ClosedLoop, which it then steps), got {configs!r}")
        self.loops = [c if isinstance(c, ClosedLoop) else ClosedLoop(c) for c in configs]
        from numba.typed import List   # only batches need it: keeps a vehicle's start short
        self._vehicles = List()
        for loop in self.loops:
            self._vehicles.append(loop._args)
        b = len(self.loops)
        self._active = np.zeros(b, dtype=np.bool_)
        self._codes = np.zeros(b, dtype=np.int64)
        self._taken = np.zeros(b, dtype=np.int64)
        self._no_rec = np.zeros((b, N_REC, 0))

    def __len__(self) -> int:
        return len(self.loops)

    def __getitem__(self, i) -> ClosedLoop:
        return self.loops[i]

    def __iter__(self):
        return iter(self.loops)

    @property
    def states(self) -> list[VehicleState]:
        return [loop.state for loop in self.loops]

    def step(self, n_steps: int = 1) -> list[ExitStatus]:
        """Advance every vehicle n_steps control periods in one compiled call."""
        return self._step(n_steps, self._no_rec)[0]

    def run(self, n_steps: int) -> tuple[list[ExitStatus], list[np.ndarray]]:
        """Like step, and return each vehicle's log (ClosedLoop.run's rows)."""
        _check_steps(n_steps)
        recs = np.empty((len(self.loops), N_REC, int(n_steps)))
        statuses, taken = self._step(n_steps, recs)
        return statuses, [recs[i, :, :k].T for i, k in enumerate(taken)]

    def _step(self, n_steps, recs):
        _check_steps(n_steps)
        loops = self.loops
        active = [loop._begin() for loop in loops]
        self._active[:] = active        # one conversion, not one numpy store per vehicle
        stages.run_batch(int(n_steps), self._vehicles, self._active, recs, self._codes,
                         self._taken)
        diverged = ExitStatus.DIVERGED     # the codes as plain ints: no numpy scalar each
        statuses = [loop._finish(code) if on else diverged
                    for loop, on, code in zip(loops, active, self._codes.tolist())]
        return statuses, self._taken.tolist()


def _entry_point(dispatcher, args):
    """The compiled function `dispatcher` called for `args` (it has been called with them).

    numba's dispatcher types every argument of every call to choose a compiled version:
    about 2 us for run_loop's ~45 arrays, paid each tick (a vehicle at --speedup max makes 100
    ticks per simulated second). A loop's arguments are the same arrays for its whole life
    (only written in place), and every record it is given is a new (N_REC, n) float array,
    so their types never change: the version chosen for the first call is the one for every
    call. The dispatcher itself if numba has no version for exactly these types."""
    try:
        return dispatcher.get_overload(tuple(numba.typeof(a) for a in args))
    except KeyError:
        return dispatcher


def _read_only(view: np.ndarray) -> np.ndarray:
    """A read-only view of `view`'s memory (whose own array stays writable)."""
    view = view.view()
    view.flags.writeable = False
    return view


def _check_steps(n_steps):
    if not (isinstance(n_steps, (int, np.integer)) and n_steps >= 0):
        raise ValueError(f"n_steps={n_steps!r} must be a non-negative integer")


def _vector(name, value, n):
    try:
        v = np.array(value, dtype=float).reshape(-1)
    except (TypeError, ValueError):
        raise ValueError(f"{name}={value!r} must be {n} numbers") from None
    if v.size != n or not np.all(np.isfinite(v)):
        raise ValueError(f"{name}={value!r} must be {n} finite numbers")
    return v


def _scalar(name, value):
    try:
        v = float(value)
    except (TypeError, ValueError):
        raise ValueError(f"{name}={value!r} must be a finite number") from None
    if not math.isfinite(v):
        raise ValueError(f"{name}={value!r} must be a finite number")
    return v

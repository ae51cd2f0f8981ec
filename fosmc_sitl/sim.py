"""The onboard closed loop: plant (3) + reference shaping + FO-SMC/twisting + mixer, compiled.

    loop = ClosedLoop(LoopConfig(alpha=0.6, dt=1e-3))
    loop.reset(position=(0, 0, 0), yaw=0.0)   # at rest on the ground
    loop.armed = True
    loop.set_reference(position=(0, 0, 1.25), yaw=0.0)
    status = loop.step(1000)                   # 1 s in one compiled call -> ExitStatus
    loop.state.position, loop.outputs.pwm

One `step(n)` runs n control periods inside one numba function; each period is

  1. reference: a setpoint approached at the speed limits and smoothed by a critically damped
     second-order filter, or a scripted trajectory (references.py). Either gives q_d, q_d',
     q_d'' exactly, and D^a q_d, D^a D^a q_d follow from them by product integration (never
     by differentiating a sampled signal). A fractional filter is not used here: its
     Mittag-Leffler tail left a 1.25 m step 7 cm short after 10 s at alpha = 0.6;
  2. position FO-SMC -> eqs. (4)-(5) with tilt/thrust limits -> attitude command filter ->
     attitude FO-SMC with the coupling cancelled (controllers.py);
  3. Quad-X mixer with motor limits and optional lag; the plant gets the wrench the rotors
     really produce (mixer.py); non-finite commands are never applied (the last finite
     command is held and the status says so);
  4. the plant (3) by the fractional Adams-Bashforth-Moulton PECE on SOE banks, with the
     control held over the step (zero-order hold, see _plant_slopes).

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

from .controllers import CONTROLLERS, G_DELTA, G_EPS, G_BETA, G_GAMMA, G_K1, G_K2, G_K3, G_K4, \
    G_R1, G_R2, L_DIVERGE, L_VXY, L_VZ, L_YAWRATE, S_ATT_W, S_ATT_Z, S_POS_W, S_POS_Z, \
    SURFACES, Gains, Limits, Shaping, extract_attitude, reaching_law, sgn, surface_term
from .fractional.bank import advance_raw, base_raw, bank_reset, caputo_bank, commit_raw, \
    integral_bank
from .mixer import mix_jit, pwm_jit, unmix_jit
from .model import V_G, V_JX, V_JY, V_JZ, V_M, V_TAU, Disturbances, VehicleParams, \
    disturbance_at, plant_rhs
from .references import Trajectory, scripted_at

__all__ = ["LoopConfig", "ClosedLoop", "ExitStatus", "VehicleState", "Outputs", "REC_COLUMNS"]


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

# Integer flags, I (int64)
I_N, I_GROUND, I_ARMED, I_MODE, I_CTRL, I_SURF, I_CFRESH, I_PFRESH, I_AONE, I_USEGROUND, \
    I_NONFINITE, I_HASVEL = range(12)
# Floats, F
F_H, F_ALPHA, F_TCTRL0, F_G22, F_TTRAJ = range(5)
# Setpoint vector, SP
SP_CARROT, SP_YAW, SP_TARGET, SP_VEL, SP_YAWT, SP_CVEL, SP_ACC, SP_AFF = \
    0, 3, 4, 7, 10, 11, 14, 17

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


# Signals of the order-alpha bank bA: plant slopes f (12), jump sums z (6), attitude filter (4).
A_F, A_Z, A_AF, N_A = 0, 12, 18, 22
# Signals of the L1 (Caputo D^(1-alpha)) bank bC: running integral Z of z (6), e2 (6).
C_Z, C_E2, N_C = 0, 6, 12
# Signals of the I^(1-alpha) bank bI: e2 (6), g (6), q_d' (4); of the I^(2-2alpha) bank: q_d''.
B_E2, B_G, B_DQ, N_I = 0, 6, 12, 16


# The hot loop indexes rows of 2-D arrays instead of taking row views: every view (and
# every bank.field read) costs an atomic reference-count pair, which dominated a period.


@numba.njit(cache=True)
def _filter_rhs(fa, src, r, w, z, dst):
    """Two fractional second-order command filters: fa[src] = (xi1 (2), xi2 (2)), input r (2),
    slopes into fa[dst]."""
    for i in range(2):
        fa[dst, i] = fa[src, 2 + i]
        fa[dst, 2 + i] = w * w * (r[i] - fa[src, i]) - 2.0 * z * w * fa[src, 2 + i]


@numba.njit(cache=True)
def _filter_start(fa, phi, theta, r, w, z):
    """Restart the attitude filter at rest at (phi, theta): fa rows y0, y, f, 2 scratch."""
    fa[0, 0] = fa[1, 0] = phi
    fa[0, 1] = fa[1, 1] = theta
    for i in range(2, 4):
        fa[0, i] = fa[1, i] = 0.0
    _filter_rhs(fa, 1, r, w, z, 2)


@numba.njit(cache=True)
def _filter_step(fa, base, off, c0, r, w, z):
    """One PECE step of the attitude filter; base[off:off + 4]: its history at the new index."""
    for i in range(4):
        fa[3, i] = fa[0, i] + base[off + i] + c0 * fa[2, i]
    _filter_rhs(fa, 3, r, w, z, 4)
    for i in range(4):
        fa[3, i] = fa[0, i] + base[off + i] + c0 * fa[4, i]
    _filter_rhs(fa, 3, r, w, z, 4)
    for i in range(4):
        fa[1, i] = fa[3, i]
        fa[2, i] = fa[4, i]


@numba.njit(cache=True)
def _setpoint_filter(fp, c, off, voff, aoff, w, z, h):
    """One Heun step of xi'' = w^2 (c - xi) + 2 z w (c' - xi') + c'' per axis (fp rows xi,
    xi'; input c[off:off + 4] held, its rate c' = c[voff:voff + 3] and acceleration
    c'' = c[aoff:aoff + 3] for x, y, z, both 0 for yaw)."""
    for i in range(fp.shape[1]):
        x, v = fp[0, i], fp[1, i]
        vff = c[voff + i] if i < 3 else 0.0
        aff = c[aoff + i] if i < 3 else 0.0
        a0 = w * w * (c[off + i] - x) + 2.0 * z * w * (vff - v) + aff
        xp, vp = x + h * v, v + h * a0
        a1 = w * w * (c[off + i] - xp) + 2.0 * z * w * (vff - vp) + aff
        fp[0, i] = x + 0.5 * h * (v + vp)
        fp[1, i] = v + 0.5 * h * (a0 + a1)


@numba.njit(cache=True)
def _slew(cur, target, rate, h):
    d = target - cur
    step = rate * h
    if abs(d) <= step:
        return target
    return cur + step * (1.0 if d > 0 else -1.0)


@numba.njit(cache=True)
def _restart(I, F, t, y, y0, mem, bA, bC, bI, bR3):
    """New lower terminal for every fractional history (plant and controller) at time t,
    with the vehicle at rest at y: on the ground, at reset, at touchdown. Banks that hold no
    more than the sample at index 0 only need that sample overwritten."""
    if bA.ctr[0] > 0 or bI.ctr[0] > 0:
        bank_reset(bA)
        bank_reset(bC)
        bank_reset(bI)
        bank_reset(bR3)
    for i in range(12):
        y0[i] = y[i]
    mem[:, :] = 0.0
    I[I_CFRESH] = 1
    F[F_TCTRL0] = t
    if I[I_MODE] == 1:
        F[F_TTRAJ] = t


# Rows of `mem` (float (8, 22)): per-period memory of the compiled loop.
M_SA, M_SC, M_BASEA, M_BASEC, M_JG, M_IG, M_DQ0, M_SAT = range(8)


@numba.njit(cache=True)
def _run(n_steps, I, F, y, y0, qprev, mem, sA, sC, baseA, baseC, fa, fp, u_cmd, u_app, f_cmd,
         f_mot, pwm, sp, sv, refs, aux, VC, VP, G, L, S, D, TR, rec, bA, bC, bI, bR3, eff):
    """Advance n_steps control periods. Returns (code, steps taken): 0 OK, 1 DIVERGED,
    2 HORIZON. Arrays are the ClosedLoop's state, updated in place.

    All fractional histories share one lower terminal (the last _restart). mem rows: sA, sC
    (the newest sample rows of bA, bC being assembled), baseA, baseC (their histories at the
    current index, computed by the previous period's plant step), Jg = I^(2-a) g, I^(1-a) g
    of the previous period, q_d' at the terminal, and per-channel limit flags; sA, sC, baseA,
    baseC are its first rows (views made once by the caller). u_cmd, u_app: wrench commanded
    and applied; f_cmd, f_mot: rotor forces commanded and produced; pwm (us)."""
    h = F[F_H]
    alpha = F[F_ALPHA]
    aone = I[I_AONE] == 1
    mode = I[I_MODE]
    # bank fields read once per call (see the note above _filter_rhs): the *_raw forms
    cfA, lcA, acA, bfA, hsA, ctrA, paA = bA
    cfC, lcC, acC, bfC, hsC, ctrC, paC = bC
    cfI, lcI, acI, bfI, hsI, ctrI, paI = bI
    cfR, lcR, acR, bfR, hsR, ctrR, paR = bR3
    limA, limI = paA[1], paI[1]
    RA0, RC0, RI0, RR0 = lcA[0, 0], lcC[0, 0], lcI[0, 0], lcR[0, 0]
    dist = np.empty(6)
    a = np.empty(12)
    fpred = np.empty(12)
    yb = np.empty(12)
    ynew = np.empty(12)
    baseI = np.empty(N_I)
    baseR3 = np.empty(4)
    sampleI = np.empty(N_I)
    q = np.empty(4)
    dq = np.empty(4)
    ddq = np.empty(4)
    ext = np.empty(6)
    att_in = np.empty(2)
    v = np.empty(6)
    Ucmd = np.empty(4)
    m_c, g_c = VC[V_M], VC[V_G]
    for k in range(n_steps):
        n = I[I_N]
        t = n * h
        armed = I[I_ARMED] == 1
        grounded = I[I_USEGROUND] == 1 and I[I_GROUND] == 1

        # ---- 1. references (positions and yaw) ------------------------------------------
        if mode == 0:
            if not armed:
                for i in range(3):
                    sp[SP_CARROT + i] = y[i]
                sp[SP_YAW] = y[5]
                I[I_PFRESH] = 1
            else:
                if I[I_HASVEL] == 1:
                    for i in range(3):
                        sp[SP_TARGET + i] += (sp[SP_VEL + i] + 0.5 * sp[SP_ACC + i] * h) * h
                        sp[SP_VEL + i] += sp[SP_ACC + i] * h
                        sp[SP_CVEL + i] = sp[SP_CARROT + i]  # rate of the carrot, below
                dx = sp[SP_TARGET] - sp[SP_CARROT]
                dy = sp[SP_TARGET + 1] - sp[SP_CARROT + 1]
                dist_xy = math.sqrt(dx * dx + dy * dy)
                step_xy = L[L_VXY] * h
                if dist_xy <= step_xy:
                    sp[SP_CARROT] = sp[SP_TARGET]
                    sp[SP_CARROT + 1] = sp[SP_TARGET + 1]
                else:
                    sp[SP_CARROT] += dx / dist_xy * step_xy
                    sp[SP_CARROT + 1] += dy / dist_xy * step_xy
                sp[SP_CARROT + 2] = _slew(sp[SP_CARROT + 2], sp[SP_TARGET + 2], L[L_VZ], h)
                sp[SP_YAW] = _slew(sp[SP_YAW], sp[SP_YAWT], L[L_YAWRATE], h)
                # A setpoint with a velocity is a moving target: the filter is fed its rate
                # too, so it follows a ramp without lag (otherwise 2 zeta / w seconds behind).
                # Its acceleration is fed forward while the carrot is on the target (not
                # while the speed limits hold the carrot back).
                for i in range(3):
                    if I[I_HASVEL] == 1:
                        sp[SP_CVEL + i] = (sp[SP_CARROT + i] - sp[SP_CVEL + i]) / h
                        on_target = sp[SP_CARROT + i] == sp[SP_TARGET + i]
                        sp[SP_AFF + i] = sp[SP_ACC + i] if on_target else 0.0
                    else:
                        sp[SP_CVEL + i] = 0.0
                        sp[SP_AFF + i] = 0.0
            # sp[SP_CARROT:SP_CARROT + 4] is (x, y, z, yaw)
            if I[I_PFRESH] == 1:
                for i in range(4):
                    fp[0, i] = sp[SP_CARROT + i]
                    fp[1, i] = 0.0
                I[I_PFRESH] = 0
            else:
                _setpoint_filter(fp, sp, SP_CARROT, SP_CVEL, SP_AFF, S[S_POS_W], S[S_POS_Z], h)
            w, zeta = S[S_POS_W], S[S_POS_Z]
            for i in range(4):
                vff = sp[SP_CVEL + i] if i < 3 else 0.0
                aff = sp[SP_AFF + i] if i < 3 else 0.0
                q[i] = fp[0, i]
                dq[i] = fp[1, i]
                ddq[i] = w * w * (sp[SP_CARROT + i] - fp[0, i]) \
                    + 2.0 * zeta * w * (vff - fp[1, i]) + aff
        else:
            scripted_at(TR, t - F[F_TTRAJ], q, dq, ddq)

        # ---- 2. idle on the ground: at rest, every history restarted --------------------
        idle = grounded and ((not armed) or (q[2] <= 0.01 and dq[2] <= 0.0))
        if idle:
            _restart(I, F, t, y, y0, mem, bA, bC, bI, bR3)
            if mode == 1:
                scripted_at(TR, 0.0, q, dq, ddq)
        fresh = I[I_CFRESH] == 1
        if not fresh:
            if ctrI[0] + 1 > limI:
                return 2, k
            if not aone:
                advance_raw(cfI, acI, bfI, hsI, ctrI, paI)
                advance_raw(cfR, acR, bfR, hsR, ctrR, paR)
        if fresh:
            for i in range(4):
                mem[M_DQ0, i] = dq[i]  # q_d' at the terminal, for the t^(1-2a) term below
        for i in range(4):  # references of x, y, z and psi (channel 5)
            ch = i if i < 3 else 5
            refs[0, ch] = q[i]
        c0A = RA0 if ctrA[0] > 0 else 0.0  # bank_c0 (bC shares bA's index, bR3 bI's)
        c0C = RC0 if ctrA[0] > 0 else 0.0
        c0I = RI0 if ctrI[0] > 0 else 0.0
        if aone:
            for i in range(4):
                ch = i if i < 3 else 5
                refs[1, ch] = dq[i]
                refs[2, ch] = ddq[i]
        else:
            base_raw(lcI, bfI, hsI, ctrI, baseI)
            base_raw(lcR, bfR, hsR, ctrR, baseR3)
            c0R = RR0 if ctrI[0] > 0 else 0.0
            # D^a q_d = I^(1-a) q_d';  D^a D^a q_d = I^(2-2a) q_d'' + q_d'(0) t^(1-2a)/G(2-2a).
            # At t = 0 the power is read at t = h (it is singular there for a > 1/2).
            tp = max(t - F[F_TCTRL0], h) ** (1.0 - 2.0 * alpha) * F[F_G22]
            for i in range(4):
                ch = i if i < 3 else 5
                refs[1, ch] = baseI[B_DQ + i] + c0I * dq[i]
                refs[2, ch] = baseR3[i] + c0R * ddq[i] + mem[M_DQ0, i] * tp
            commit_raw(bfR, ctrR, ddq)

        # ---- 3. position channels -> thrust and attitude references (4)-(5) --------------
        printed = I[I_SURF] == 1
        twisting = I[I_CTRL] == 1
        for i in range(6):
            if i == 3:
                extract_attitude(v[0], v[1], v[2], refs[0, 5], m_c, g_c, L, ext)
                for j in range(6):
                    aux[j] = ext[j]
                for j in range(3):
                    limited = abs(ext[3 + j] - v[j]) > 1e-9 * (1.0 + abs(v[j]))
                    mem[M_SAT, j] = 1.0 if limited else 0.0
                att_in[0] = ext[1]
                att_in[1] = ext[2]
                if fresh:
                    _filter_start(fa, y[3], y[4], att_in, S[S_ATT_W], S[S_ATT_Z])
                else:
                    _filter_step(fa, baseA, A_AF, c0A, att_in, S[S_ATT_W], S[S_ATT_Z])
                for j in range(4):
                    sA[A_AF + j] = fa[2, j]
                for j in range(2):
                    refs[0, 3 + j] = fa[1, j]
                    refs[1, 3 + j] = fa[1, 2 + j]
                    refs[2, 3 + j] = fa[2, 2 + j]
            e1 = y[i] - refs[0, i]
            e2 = y[6 + i] - refs[1, i]
            dv = e2 if aone else baseC[C_E2 + i] + c0C * e2  # D^(1-a) e2
            g = surface_term(printed, aone, e1, e2, dv, G[G_K1, i], G[G_K2, i], G[G_BETA, i])
            if aone:
                Ig, Ie2 = g, e2
            else:
                Ig = baseI[B_G + i] + c0I * g
                Ie2 = baseI[B_E2 + i] + c0I * e2
            sampleI[B_E2 + i] = e2
            sampleI[B_G + i] = g
            sC[C_E2 + i] = e2
            # I^(2-a) g = integral of I^(1-a) g (semigroup), trapezoid in time; held while
            # the channel's output is limited or the rotors are off (anti-windup)
            if not fresh and mem[M_SAT, i] == 0.0 and armed:
                mem[M_JG, i] += 0.5 * h * (mem[M_IG, i] + Ig)
            mem[M_IG, i] = Ig
            s = Ie2 + mem[M_JG, i]
            sv[i] = s
            if twisting:
                v[i] = refs[2, i] - G[G_R1, i] * sgn(e1) - G[G_R2, i] * sgn(e2)
            else:
                v[i] = reaching_law(s, G[G_K3, i], G[G_K4, i], G[G_GAMMA, i], G[G_DELTA, i],
                                    G[G_EPS, i]) + refs[2, i] - Ig
        p2, t2, s2 = y[9], y[10], y[11]
        Jx, Jy, Jz = VC[V_JX], VC[V_JY], VC[V_JZ]
        Ucmd[0] = ext[0]
        Ucmd[1] = Jx * (v[3] - t2 * s2 * (Jy - Jz) / Jx)
        Ucmd[2] = Jy * (v[4] - p2 * s2 * (Jz - Jx) / Jy)
        Ucmd[3] = Jz * (v[5] - p2 * t2 * (Jx - Jy) / Jz)
        if not aone:
            for i in range(4):
                sampleI[B_DQ + i] = dq[i]
            commit_raw(bfI, ctrI, sampleI)
            commit_raw(bfC, ctrC, sC)
        commit_raw(bfA, ctrA, sA)
        I[I_CFRESH] = 0

        # ---- 4. actuators: never let a non-finite command through ------------------------
        finite = True
        for i in range(4):
            if not math.isfinite(Ucmd[i]):
                finite = False
        if finite:
            for i in range(4):
                u_cmd[i] = Ucmd[i]
        else:
            I[I_NONFINITE] += 1
        if armed:
            mix_jit(u_cmd, VC, f_cmd)
        else:
            for i in range(4):
                f_cmd[i] = 0.0
        tau = VP[V_TAU]
        blend = 1.0 if tau <= 0.0 else -math.expm1(-h / tau)
        for i in range(4):     # eff: each rotor's thrust per commanded thrust (failures)
            f_mot[i] += blend * (f_cmd[i] * eff[i] - f_mot[i])
        unmix_jit(f_mot, VP, u_app)
        pwm_jit(f_cmd, VC, armed, pwm)

        if rec.shape[0] > 0:
            rec[k, 0] = t
            for i in range(6):
                rec[k, 1 + i] = y[i]
                rec[k, 7 + i] = refs[0, i]
                rec[k, 21 + i] = sv[i]
            for i in range(4):
                rec[k, 13 + i] = u_cmd[i]
                rec[k, 17 + i] = u_app[i]
            rec[k, 27] = 1.0 if grounded else 0.0
            for i in range(4):
                rec[k, 28 + i] = f_mot[i]
                rec[k, 32 + i] = pwm[i]

        # ---- 5. plant -------------------------------------------------------------------
        if idle:  # the next period is sample 0 again
            for i in range(6):
                qprev[i] = y[i]
            I[I_N] = n + 1
            continue
        if ctrA[0] + 1 > limA:
            return 2, k
        # Held at rest by the ground: slopes are zero, so the history stays that of a plant
        # whose lower terminal is the liftoff (Z stays 0: no jumps happen at rest). Otherwise
        # one PECE step of (3) with u_app held over [t, t + h] (see _plant_slopes). Both move
        # the plant's banks on by one sample the same way.
        at_rest = grounded and not (armed and u_app[0] > VP[V_M] * VP[V_G])
        if at_rest:
            for i in range(A_AF):
                sA[i] = 0.0
        else:
            I[I_GROUND] = 0
            disturbance_at(D, t, dist)
            _plant_slopes(h, y, u_app, dist, VP, a, sA, sC)
        commit_raw(bfA, ctrA, sA)  # sample n now holds the held input's value
        advance_raw(cfA, acA, bfA, hsA, ctrA, paA)
        base_raw(lcA, bfA, hsA, ctrA, baseA)
        if not aone:
            advance_raw(cfC, acC, bfC, hsC, ctrC, paC)
            base_raw(lcC, bfC, hsC, ctrC, baseC)
            commit_raw(bfC, ctrC, sC)
        if not at_rest:
            _plant_correct(aone, t + h, y0, sA, sC, baseA, baseC, RA0, RC0, u_app, dist, D,
                           VP, a, fpred, yb, ynew)
        commit_raw(bfA, ctrA, sA)  # provisional sample n+1 (b_n); the attitude filter's too
        if at_rest:
            for i in range(6):
                qprev[i] = y[i]
            I[I_N] = n + 1
            continue
        for i in range(6):
            qprev[i] = y[i]
        bad = False
        for i in range(12):
            if not (math.isfinite(ynew[i]) and abs(ynew[i]) <= L[L_DIVERGE]):
                bad = True
        for i in range(12):
            y[i] = ynew[i]
        I[I_N] = n + 1
        if bad:
            return 1, k + 1
        if I[I_USEGROUND] == 1 and y[2] <= 0.0 and y[2] < qprev[2]:
            # touchdown: at rest on the ground, level; every history restarts
            I[I_GROUND] = 1
            y[2] = 0.0
            y[3] = 0.0
            y[4] = 0.0
            for i in range(6, 12):
                y[i] = 0.0
            _restart(I, F, t + h, y, y0, mem, bA, bC, bI, bR3)
    return 0, n_steps


@numba.njit(cache=True)
def _plant_slopes(h, y, U, dist, VP, a, sA, sC):
    """First half of one PECE step of (3) with U held over [t, t + h] (zero-order hold): the
    slopes a = f(y_n, U_n) into the newest sample sA of the order-alpha bank, and the jump
    sums. The caller then commits sA, advances both banks and calls _plant_correct.

    The bank interpolates f linearly between samples, but with a held control f jumps at
    every sample: on [t_j, t_j+1] it runs from a_j = f(y_j, U_j) to b_j = f(y_j+1, U_j). The
    bank stores a_j; the jumps delta_j = b_j-1 - a_j are summed in z and the missing
    R-weighted part sum_j R_j (z_j+1 - z_j) = I^a[z interpolated] - I^a[z held] is added:
    the order-alpha bank carries z as 6 extra signals, the held part comes from the L1 bank
    fed with the running integral Z of z (a plain sum at alpha = 1, kept in sC). With it the
    step is exactly Heun's method with a held input at alpha = 1.
    """
    plant_rhs(y, U, dist, VP, a)
    for i in range(6):
        sA[A_Z + i] += sA[A_F + 6 + i] - a[6 + i]  # z_n = z_n-1 + (b_n-1 - a_n)
    for i in range(12):
        sA[A_F + i] = a[i]
    for i in range(6):  # held part of the jump integral: Z_n+1 = Z_n + h z_n
        sC[C_Z + i] += h * sA[A_Z + i]


@numba.njit(cache=True)
def _plant_correct(aone, t1, y0, sA, sC, baseA, baseC, c0, c0C, U, dist, D, VP, a, fpred, yb,
                   ynew):
    """Second half of the PECE step: with baseA, baseC the banks' histories at the new index
    t1 = t + h, predict and correct y_n+1 into ynew; the corrected slopes b_n go to sA."""
    for i in range(6):
        held = sC[C_Z + i] if aone else baseC[C_Z + i] + c0C * sC[C_Z + i]
        yb[6 + i] = y0[6 + i] + baseA[A_F + 6 + i] + baseA[A_Z + i] + c0 * sA[A_Z + i] - held
        yb[i] = y0[i] + baseA[A_F + i]
    for i in range(12):
        ynew[i] = yb[i] + c0 * a[i]
    disturbance_at(D, t1, dist)
    plant_rhs(ynew, U, dist, VP, fpred)
    for i in range(12):
        ynew[i] = yb[i] + c0 * fpred[i]
    plant_rhs(ynew, U, dist, VP, fpred)
    for i in range(12):
        sA[A_F + i] = fpred[i]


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

    def __post_init__(self):
        a = self.alpha
        if not (isinstance(a, (int, float)) and 0.0 < a <= 1.0):
            raise ValueError(f"alpha={a!r} is outside the accepted range 0 < alpha <= 1")
        if not (isinstance(self.dt, (int, float)) and 0.0 < self.dt <= 0.02):
            raise ValueError(f"dt={self.dt!r} s is outside the accepted range (0, 0.02]")
        if not (isinstance(self.horizon, (int, float)) and self.dt <= self.horizon <= 1e8):
            raise ValueError(f"horizon={self.horizon!r} s must lie in [dt, 1e8]")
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
                   "disturbances")


class ClosedLoop:
    """The onboard loop a vehicle process runs: reset, set_reference, step, read state."""

    def __init__(self, config: LoopConfig | None = None):
        self.config = LoopConfig() if config is None else config
        c = self.config
        a, h, T = float(c.alpha), float(c.dt), float(c.horizon)
        self._aone = a == 1.0
        ex = c.exact
        # One lower terminal for all histories (see _restart), so banks of the same kernel
        # share one bank: fewer calls per period.
        self._bA = integral_bank(a, h, T, N_A, c.tol, exact=ex)
        if self._aone:  # I^0, D^0 are identities: tiny placeholders, never stepped
            dummy = lambda s: integral_bank(0.5, h, h, s, 1e-3)  # noqa: E731
            self._bC, self._bI, self._bR3 = dummy(N_C), dummy(N_I), dummy(4)
        else:
            ot = c.operator_tol
            self._bC = caputo_bank(1.0 - a, h, T, N_C, ot, exact=ex)
            self._bI = integral_bank(1.0 - a, h, T, N_I, ot, exact=ex)
            self._bR3 = integral_bank(2.0 - 2.0 * a, h, T, 4, ot, exact=ex)
        self._I = np.zeros(12, dtype=np.int64)
        self._F = np.zeros(5)
        self._F[F_H], self._F[F_ALPHA] = h, a
        self._F[F_G22] = 0.0 if self._aone else 1.0 / math.gamma(2.0 - 2.0 * a)
        self._I[I_AONE] = 1 if self._aone else 0
        self._I[I_USEGROUND] = 1 if c.ground else 0
        self._y, self._y0 = np.zeros(12), np.zeros(12)
        self._mem = np.zeros((8, N_A))
        self._qprev = np.zeros(6)
        self._fa, self._fp = np.zeros((6, 4)), np.zeros((2, 4))
        self._act = np.zeros((5, 4))
        self._sp = np.zeros(20)
        self._sv = np.zeros(6)
        self._refs = np.zeros((3, 6))
        self._aux = np.zeros(6)
        self._TR = Trajectory().packed()
        self._no_rec = np.zeros((0, N_REC))
        self._eff = np.ones(4)
        self._diverged = False
        self._pack()
        self.reset()

    # ---- configuration ----------------------------------------------------------------
    def _pack(self):
        c = self.config
        self._VC = c.vehicle.packed()
        self._VP = c.plant_params.packed()
        self._G = c.gains.packed(c.alpha)
        self._L = c.limits.packed(4.0 * c.vehicle.max_motor_thrust)
        self._S = c.shaping.packed(c.alpha, c.controller)
        self._D = c.disturbances.packed()
        self._I[I_CTRL] = CONTROLLERS.index(c.controller)
        self._I[I_SURF] = SURFACES.index(c.surface)

    def update(self, **changes) -> None:
        """Change controller, surface, vehicle, plant, gains, limits, shaping or disturbances
        in the running loop, effective from the next period. Raises ValueError on anything else
        or on an invalid value (the message names it and the accepted range).

        motor_efficiency=(e1, e2, e3, e4): each rotor's thrust per commanded thrust (1.0
        healthy, 0.0 off; ArduPilot motor order), for failure injection; kept across reset()."""
        if "motor_efficiency" in changes:
            eff = changes.pop("motor_efficiency")
            values = np.asarray(eff, dtype=float) if np.ndim(eff) == 1 else None
            if values is None or values.shape != (4,) or not np.all(
                    np.isfinite(values) & (values >= 0.0) & (values <= 1.0)):
                raise ValueError(f"motor_efficiency={eff!r} must be four numbers in [0, 1] "
                                 "(1 healthy, 0 off; ArduPilot motor order)")
            if not changes:
                self._eff[:] = values
                return
            self.update(**changes)
            self._eff[:] = values
            return
        bad = sorted(set(changes) - set(_RUNTIME_FIELDS))
        if bad:
            raise ValueError(f"cannot change {', '.join(bad)} in a running loop (accepted: "
                             f"{', '.join(_RUNTIME_FIELDS)}); alpha, dt, horizon, tolerances "
                             "and ground need a new ClosedLoop")
        self.config = dataclasses.replace(self.config, **changes)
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
        self._I[I_PFRESH] = 1
        self._I[I_MODE] = 0
        self._sp[:] = 0.0
        self._sp[SP_CARROT:SP_CARROT + 3] = p
        self._sp[SP_TARGET:SP_TARGET + 3] = p
        self._sp[SP_YAW] = self._sp[SP_YAWT] = yaw
        for b in (self._bA, self._bC, self._bI, self._bR3):
            bank_reset(b)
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

    def set_reference(self, position=None, yaw=None, velocity=None, acceleration=None) -> None:
        """New setpoint in the paper frame: position (3,) m approached at the speed limits and
        smoothed by the fractional command filter; yaw rad (unwrapped to the nearest turn);
        velocity (3,) m/s moves the setpoint at that speed (clipped to the limits) until the
        next call, and acceleration (3,) m/s^2 (only with a velocity) changes that velocity;
        both are fed forward to the filter, so a setpoint stream that carries them is tracked
        without the filter's lag. Leaves a scripted trajectory."""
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

    def set_trajectory(self, trajectory: Trajectory) -> None:
        """Fly a scripted trajectory (references.py). Its time origin is now, and moves with
        every new lower terminal (each idle period on the ground, touchdown), so a trajectory
        set before arming starts when the vehicle starts."""
        if not isinstance(trajectory, Trajectory):
            raise ValueError(f"trajectory must be a references.Trajectory, got {trajectory!r}")
        self._TR = trajectory.packed()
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
        rec = np.empty((int(n_steps), N_REC))
        status, taken = self._step(n_steps, rec)
        return status, rec[:taken]

    def _step(self, n_steps, rec):
        if not (isinstance(n_steps, (int, np.integer)) and n_steps >= 0):
            raise ValueError(f"n_steps={n_steps!r} must be a non-negative integer")
        if self._diverged:
            return ExitStatus.DIVERGED, 0
        self._I[I_NONFINITE] = 0
        mem, act = self._mem, self._act
        code, taken = _run(int(n_steps), self._I, self._F, self._y, self._y0, self._qprev,
                           mem, mem[M_SA], mem[M_SC, :N_C], mem[M_BASEA], mem[M_BASEC, :N_C],
                           self._fa, self._fp, act[0], act[1], act[2], act[3], act[4],
                           self._sp, self._sv, self._refs, self._aux,
                           self._VC, self._VP, self._G, self._L, self._S, self._D, self._TR,
                           rec, self._bA, self._bC, self._bI, self._bR3, self._eff)
        status = _CODES[code]
        if status is ExitStatus.DIVERGED:
            self._diverged = True
        elif status is ExitStatus.OK and self._I[I_NONFINITE] > 0:
            status = ExitStatus.NONFINITE_CONTROL
        return status, taken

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

    @property
    def outputs(self) -> Outputs:
        act = self._act
        return Outputs(thrust=float(act[1, 0]), torques=act[1, 1:4].copy(),
                       rotor_forces=act[2].copy(), pwm=act[4].copy(), s=self._sv.copy(),
                       u=act[0].copy(), references=self._refs.copy())

    @property
    def history_horizon(self) -> float:
        """Seconds the plant's history can still run before ExitStatus.HORIZON."""
        b = self._bA
        return (float(b.par[1]) - float(b.ctr[0])) * self._F[F_H]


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

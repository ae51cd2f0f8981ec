"""The compiled stages of the onboard closed loop, and the kernels that run them (sim.py's engine).

One control period reads, as RotorPy's loop does, reference -> controller -> actuators -> plant:

    _reference       setpoint shaping or the scripted trajectory: q_d, q_d', q_d'' (4,)
    _frac_references D^a q_d and D^a D^a q_d from them by product integration
    _controller      position FO-SMC / twisting -> eqs. (4)-(5) -> attitude command filter ->
                     attitude FO-SMC / twisting: the commanded wrench
    _actuators       finite check, Quad-X mixer, per-motor efficiency, motor lag, PWM
    _plant           the plant's banks, one PECE step of eq. (3) (fractional.solver's
                     pece_stepper), ground contact

A vehicle's arrays come grouped in NamedTuples: LoopState (what the vehicle remembers),
LoopParams (what configures it), LoopBanks (its fractional histories), Work (its scratch). The
kernels take them as plain tuples of the same arrays in the same order (sim.py makes them
once per loop: numba types a plain tuple argument in C, a NamedTuple in Python), unpack them
once per call by position and hand each stage the arrays it uses. `run_loop` advances one vehicle n periods;
`run_batch` advances every vehicle of a batch n periods in one call, each with its own
state, parameters and banks (tables of any size: vehicles of different alpha need no
grouping or padding), one vehicle after the other so that its state stays in cache.

The arithmetic is exactly that of the single 300-line kernel it replaces (the same
operations in the same order), so flights are bit-for-bit those it flew. See sim.py for the
ground, lower-terminal and horizon rules.
"""
from __future__ import annotations

import math
from typing import NamedTuple

import numba
import numpy as np

from .controllers import G_BETA, G_DELTA, G_EPS, G_GAMMA, G_K1, G_K2, G_K3, G_K4, G_R1, G_R2, \
    L_DIVERGE, L_VXY, L_VZ, L_YAWRATE, S_ATT_W, S_ATT_Z, S_POS_W, S_POS_Z, extract_attitude, \
    reaching_law, sgn, surface_term
from .fractional.bank import advance_raw, base_raw, commit_raw, reset_raw
from .fractional.solver import pece_stepper
from .mixer import mix_jit, pwm_jit, unmix_jit
from .model import V_G, V_JX, V_JY, V_JZ, V_M, V_TAU, disturbance_at, plant_rhs
from .references import scripted_at

# Integer flags, LoopState.I (int64)
I_N, I_GROUND, I_ARMED, I_MODE, I_CTRL, I_SURF, I_CFRESH, I_PFRESH, I_AONE, I_USEGROUND, \
    I_NONFINITE, I_HASVEL, I_HASDIST, I_HASYAWRATE = range(14)
N_I_FLAGS = 14
# Floats, LoopState.F
F_H, F_ALPHA, F_TCTRL0, F_G22, F_TTRAJ = range(5)
N_F = 5
# Setpoint vector, LoopState.sp (22,); SP_YAWRATE, SP_YAWFF are the yaw's SP_VEL, SP_CVEL
SP_CARROT, SP_YAW, SP_TARGET, SP_VEL, SP_YAWT, SP_CVEL, SP_ACC, SP_AFF, SP_YAWRATE, \
    SP_YAWFF = 0, 3, 4, 7, 10, 11, 14, 17, 20, 21
N_SP = 22

# Signals of the order-alpha bank bA: plant slopes f (12), jump sums z (6), attitude filter (4).
A_F, A_Z, A_AF, N_A = 0, 12, 18, 22
# Signals of the L1 (Caputo D^(1-alpha)) bank bC: running integral Z of z (6), e2 (6).
C_Z, C_E2, N_C = 0, 6, 12
# Signals of the I^(1-alpha) bank bI: e2 (6), g (6), q_d' (4); of the I^(2-2alpha) bank: q_d''.
B_E2, B_G, B_DQ, N_I = 0, 6, 12, 16
# Rows of LoopState.mem (float (8, N_A)): per-period memory. sA, sC: the newest sample rows of
# bA, bC being assembled; baseA, baseC: their histories at the current index (computed by the
# previous period's plant step); Jg = I^(2-a) g; I^(1-a) g of the previous period; q_d' at the
# terminal; per-channel limit flags.
M_SA, M_SC, M_BASEA, M_BASEC, M_JG, M_IG, M_DQ0, M_SAT = range(8)
# Rows of LoopState.act (float (5, 4)).
ACT_UCMD, ACT_UAPP, ACT_FCMD, ACT_FMOT, ACT_PWM = range(5)

# Columns of a run's record (sim.REC_COLUMNS names them).
R_T, R_Q, R_QD, R_UCMD, R_UAPP, R_S, R_GROUND, R_FMOT, R_PWM, N_REC = \
    0, 1, 7, 13, 17, 21, 27, 28, 32, 36

# Kernel return codes, and the plant stage's own
CODE_OK, CODE_DIVERGED, CODE_HORIZON = 0, 1, 2
_GO, _TOUCHDOWN = -1, 3



class LoopState(NamedTuple):
    """What one vehicle's loop remembers between periods (every array updated in place).

    I int64 (14,) flags (I_*); F (5,) (F_*); y (12,) plant state (q1, q2 = D^a q1); y0 (12,)
    the state at the lower terminal; qprev (6,) q1 one period earlier; mem (8, 22) (M_*);
    fa (6, 4) attitude filter rows: y0, y, slope (rows 3-5 spare); fp (2, 4)
    setpoint filter (xi, xi') of x, y, z, yaw; act (5, 4) (ACT_*); sp (22,) setpoint (SP_*);
    sv (6,) sliding variables; refs (3, 6) q_d, D^a q_d, D^a D^a q_d; aux (6,) the attitude
    extraction's output (u_mu, phi_d, theta_d, limited ux, uy, uz).
    """

    I: np.ndarray
    F: np.ndarray
    y: np.ndarray
    y0: np.ndarray
    qprev: np.ndarray
    mem: np.ndarray
    fa: np.ndarray
    fp: np.ndarray
    act: np.ndarray
    sp: np.ndarray
    sv: np.ndarray
    refs: np.ndarray
    aux: np.ndarray


class LoopParams(NamedTuple):
    """What configures one vehicle's loop (packed by the parameter dataclasses): VC, VP the
    controller's and the plant's VehicleParams (14,); G gains (10, 6); L limits (7,); S
    shaping (4,); D disturbances (6, 4, 8); TR trajectory (4, 5); E motor efficiency (4,)."""

    VC: np.ndarray
    VP: np.ndarray
    G: np.ndarray
    L: np.ndarray
    S: np.ndarray
    D: np.ndarray
    TR: np.ndarray
    E: np.ndarray


class Work(NamedTuple):
    """Scratch of one vehicle's loop (every entry written before it is read in a period),
    allocated once with the loop so that the kernel allocates nothing and runs without
    reference counting."""

    dist: np.ndarray
    slopes: np.ndarray
    fpred: np.ndarray
    yb: np.ndarray
    ynew: np.ndarray
    baseI: np.ndarray
    baseR3: np.ndarray
    sampleI: np.ndarray
    q: np.ndarray
    dq: np.ndarray
    ddq: np.ndarray
    att_in: np.ndarray
    v: np.ndarray
    Ucmd: np.ndarray
    known4: np.ndarray


def new_work() -> Work:
    e = np.empty
    return Work(e(6), e(12), e(12), e(12), e(12), e(N_I), e(4), e(N_I), e(4), e(4), e(4), e(2),
                e(6), e(4), e(4))


class LoopBanks(NamedTuple):
    """One vehicle's fractional histories (fractional.bank.Bank), one lower terminal for all:
    bA order alpha (plant, jump sums, attitude filter), bC L1 D^(1-alpha), bI I^(1-alpha),
    bR3 I^(2-2alpha)."""

    bA: tuple
    bC: tuple
    bI: tuple
    bR3: tuple


# ---- small pieces ---------------------------------------------------------------------------
@numba.njit(cache=True, _nrt=False, no_cpython_wrapper=True, no_cfunc_wrapper=True)
def _filter_f(t, y, args, out):
    """Right-hand side of the two fractional second-order attitude command filters
    D^a xi1 = xi2, D^a xi2 = w^2 (r - xi1) - 2 z w xi2: y = (xi1 (2), xi2 (2)), args =
    (r (2), w, z), in pece_stepper's form."""
    r, w, z = args
    for i in range(2):
        out[i] = y[2 + i]
        out[2 + i] = w * w * (r[i] - y[i]) - 2.0 * z * w * y[2 + i]


@numba.njit(cache=True, _nrt=False, no_cpython_wrapper=True, no_cfunc_wrapper=True)
def _plant_f(t, y, args, out):
    """Eq. (3) with the input U and the disturbances dist held: args = (U, dist, VP), in
    pece_stepper's form (its evaluations all fall at one time, where dist was taken)."""
    U, dist, VP = args
    plant_rhs(y, U, dist, VP, out)


@numba.njit(cache=True, _nrt=False, no_cpython_wrapper=True, no_cfunc_wrapper=True)
def _disturbance(any_term, D, t, dist):
    """d(t) into dist (6,); exactly 0 without evaluating the table when it has no term."""
    if any_term:
        disturbance_at(D, t, dist)
    else:
        for i in range(6):
            dist[i] = 0.0


_filter_pece = pece_stepper(_filter_f)
_plant_pece = pece_stepper(_plant_f)


@numba.njit(cache=True, _nrt=False, no_cpython_wrapper=True, no_cfunc_wrapper=True)
def _setpoint_filter(fp, c, off, voff, aoff, yoff, w, z, h):
    """One Heun step of xi'' = w^2 (c - xi) + 2 z w (c' - xi') + c'' per axis (fp rows xi,
    xi'; input c[off:off + 4] held, its rate c' = c[voff:voff + 3] and acceleration
    c'' = c[aoff:aoff + 3] for x, y, z; for yaw the rate c[yoff] and no acceleration)."""
    for i in range(fp.shape[1]):
        x, v = fp[0, i], fp[1, i]
        vff = c[voff + i] if i < 3 else c[yoff]
        aff = c[aoff + i] if i < 3 else 0.0
        a0 = w * w * (c[off + i] - x) + 2.0 * z * w * (vff - v) + aff
        xp, vp = x + h * v, v + h * a0
        a1 = w * w * (c[off + i] - xp) + 2.0 * z * w * (vff - vp) + aff
        fp[0, i] = x + 0.5 * h * (v + vp)
        fp[1, i] = v + 0.5 * h * (a0 + a1)


@numba.njit(cache=True, _nrt=False, no_cpython_wrapper=True, no_cfunc_wrapper=True)
def _slew(cur, target, rate, h):
    d = target - cur
    step = rate * h
    if abs(d) <= step:
        return target
    return cur + step * (1.0 if d > 0 else -1.0)



# The stages below take the arrays they use as arguments (the kernel unpacks the NamedTuples
# once per call) and compile without NRT (_nrt=False: they only index arrays) and without
# CPython wrappers (only compiled code calls them). Measured: reference counts on their array
# arguments made a period 1.5-2 times slower, and wrappers for 20-30 array arguments made the
# cold compile about 40 % longer.


@numba.njit(cache=True, inline="always")
def _reset_bank(bank):
    """fractional.bank.bank_reset by position: the kernels get banks as plain tuples."""
    _, _, acc, buf, hist, ctr, _ = bank
    reset_raw(acc, buf, hist, ctr)


@numba.njit(cache=True, inline="always")
def _restart(t, I, F, y, y0, mem, bA, bC, bI, bR3):
    """New lower terminal for every fractional history (plant and controller) at time t,
    with the vehicle at rest at y: on the ground, at reset, at touchdown. Banks that hold no
    more than the sample at index 0 only need that sample overwritten."""
    if bA[5][0] > 0 or bI[5][0] > 0:  # ctr[0], the evaluation index
        _reset_bank(bA)
        _reset_bank(bC)
        _reset_bank(bI)
        _reset_bank(bR3)
    for i in range(12):
        y0[i] = y[i]
    mem[:, :] = 0.0
    I[I_CFRESH] = 1
    F[F_TCTRL0] = t
    if I[I_MODE] == 1:
        F[F_TTRAJ] = t


# ---- 1. reference shaping ------------------------------------------------------------------
@numba.njit(cache=True, _nrt=False, no_cpython_wrapper=True, no_cfunc_wrapper=True,
             forceinline=True)
def _reference(t, h, armed, I, F, y, sp, fp, S, L, TR, q, dq, ddq):
    """q_d, q_d', q_d'' (4,: x, y, z, yaw) from the speed-limited setpoint sp and its
    second-order filter fp (mode 0), or from the scripted trajectory TR (mode 1)."""
    if I[I_MODE] != 0:
        scripted_at(TR, t - F[F_TTRAJ], q, dq, ddq)
        return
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
        if I[I_HASYAWRATE] == 1:
            sp[SP_YAWT] += sp[SP_YAWRATE] * h
        sp[SP_YAW] = _slew(sp[SP_YAW], sp[SP_YAWT], L[L_YAWRATE], h)
        # A setpoint with a velocity is a moving target: the filter is fed that velocity too,
        # so it follows a ramp without lag (otherwise 2 zeta / w seconds behind). The
        # setpoint's own velocity, not the carrot's rate: each new setpoint lands a few mm
        # from where the last one's extrapolation got to (sender clock, link jitter), and the
        # carrot walks that gap at the speed limit in a few periods. As a rate that gap was
        # an impulse of 2 zeta w v_max in q_d'' (12 m/s^2), which alpha = 1 feeds straight
        # to the attitude references: the formation's leader left its path by metres
        # (docs/formation.md). Through the filter's position term it is w^2 * gap (0.03 m/s^2
        # for 3 mm).
        # Its acceleration is fed forward while the carrot is on the target (not while the
        # speed limits hold the carrot back).
        for i in range(3):
            if I[I_HASVEL] == 1:
                sp[SP_CVEL + i] = sp[SP_VEL + i]
                on_target = sp[SP_CARROT + i] == sp[SP_TARGET + i]
                sp[SP_AFF + i] = sp[SP_ACC + i] if on_target else 0.0
            else:
                sp[SP_CVEL + i] = 0.0
                sp[SP_AFF + i] = 0.0
        # A yaw rate moves the yaw setpoint and is fed forward the same way (a heading that
        # turns with an orbit or an offboard yaw rate was 2 zeta / w seconds behind).
        sp[SP_YAWFF] = sp[SP_YAWRATE] if I[I_HASYAWRATE] == 1 else 0.0
    # sp[SP_CARROT:SP_CARROT + 4] is (x, y, z, yaw)
    if I[I_PFRESH] == 1:
        for i in range(4):
            fp[0, i] = sp[SP_CARROT + i]
            fp[1, i] = 0.0
        I[I_PFRESH] = 0
    else:
        _setpoint_filter(fp, sp, SP_CARROT, SP_CVEL, SP_AFF, SP_YAWFF, S[S_POS_W], S[S_POS_Z],
                         h)
    wn, zeta = S[S_POS_W], S[S_POS_Z]
    for i in range(4):
        vff = sp[SP_CVEL + i] if i < 3 else sp[SP_YAWFF]
        aff = sp[SP_AFF + i] if i < 3 else 0.0
        q[i] = fp[0, i]
        dq[i] = fp[1, i]
        ddq[i] = wn * wn * (sp[SP_CARROT + i] - fp[0, i]) \
            + 2.0 * zeta * wn * (vff - fp[1, i]) + aff


@numba.njit(cache=True, _nrt=False, no_cpython_wrapper=True, no_cfunc_wrapper=True,
             forceinline=True)
def _frac_references(t, h, alpha, g22, tctrl0, aone, fresh, mem, refs, q, dq, ddq, baseI,
                     baseR3, c0I, c0R):
    """refs rows 0-2 of x, y, z, psi: q_d, D^a q_d = I^(1-a) q_d', and
    D^a D^a q_d = I^(2-2a) q_d'' + q_d'(0) t^(1-2a)/G(2-2a) (references.py), from the
    histories baseI, baseR3 of the I^(1-a), I^(2-2a) banks at this index."""
    if fresh:
        for i in range(4):
            mem[M_DQ0, i] = dq[i]  # q_d' at the terminal, for the t^(1-2a) term below
    for i in range(4):  # references of x, y, z and psi (channel 5)
        ch = i if i < 3 else 5
        refs[0, ch] = q[i]
    if aone:
        for i in range(4):
            ch = i if i < 3 else 5
            refs[1, ch] = dq[i]
            refs[2, ch] = ddq[i]
        return
    # At t = 0 the power is read at t = h (it is singular there for a > 1/2).
    tp = max(t - tctrl0, h) ** (1.0 - 2.0 * alpha) * g22
    for i in range(4):
        ch = i if i < 3 else 5
        refs[1, ch] = baseI[B_DQ + i] + c0I * dq[i]
        refs[2, ch] = baseR3[i] + c0R * ddq[i] + mem[M_DQ0, i] * tp


# ---- 2. controller -------------------------------------------------------------------------
# The stages with many array arguments are inlined by LLVM (forceinline: the alwaysinline
# attribute on the compiled function), not by numba (inline="always": 0.5 s more of every cold
# compile for the controller alone). Called, each array went by value as its 7-9 words, about
# 900 stack pushes a period: 0.16 us of 1.64 at alpha 0.6, 0.13 of 0.79 at alpha 1 (measured;
# the arithmetic, hence every flight, is the same to the bit).
@numba.njit(cache=True, _nrt=False, no_cpython_wrapper=True, no_cfunc_wrapper=True,
             forceinline=True)
def _controller(F, I, fresh, armed, y, mem, refs, sv, aux, fa0, fa1, fa2, G, S, L, VC, baseA,
                baseC, baseI, c0, v, att_in, known4, sA, sC, sampleI, Ucmd):
    """Position channels -> thrust and attitude references (4)-(5) -> attitude command filter
    -> attitude channels: the commanded wrench into Ucmd (4,); the new samples of the banks'
    signals into sA (filter), sC (e2), sampleI (e2, g). c0 = (c0A, c0C, c0I), the newest
    sample's weight in bA, bC, bI; aux gets the attitude extraction's output."""
    h = F[F_H]
    aone = I[I_AONE] == 1
    printed = I[I_SURF] == 1
    twisting = I[I_CTRL] == 1
    c0A, c0C, c0I = c0
    ext = aux
    m_c, g_c = VC[V_M], VC[V_G]
    for i in range(6):
        if i == 3:
            extract_attitude(v[0], v[1], v[2], refs[0, 5], m_c, g_c, L, ext)
            for j in range(3):
                limited = abs(ext[3 + j] - v[j]) > 1e-9 * (1.0 + abs(v[j]))
                mem[M_SAT, j] = 1.0 if limited else 0.0
            att_in[0] = ext[1]
            att_in[1] = ext[2]
            # the attitude command filter (state at the terminal fa0, now fa1, its slope fa2):
            # restarted at rest at (phi, theta) on a fresh terminal, else one PECE step with
            # its history baseA[A_AF:A_AF + 4]
            fargs = (att_in, S[S_ATT_W], S[S_ATT_Z])
            if fresh:
                fa0[0] = fa1[0] = y[3]
                fa0[1] = fa1[1] = y[4]
                for j in range(2, 4):
                    fa0[j] = fa1[j] = 0.0
                _filter_f(0.0, fa1, fargs, fa2)
            else:
                for j in range(4):
                    known4[j] = fa0[j] + baseA[A_AF + j]
                _filter_pece(fargs, 0.0, known4, c0A, fa2, 1, fa1, fa2)
            for j in range(4):
                sA[A_AF + j] = fa2[j]
            for j in range(2):
                refs[0, 3 + j] = fa1[j]
                refs[1, 3 + j] = fa1[2 + j]
                refs[2, 3 + j] = fa2[2 + j]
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
        # I^(2-a) g = integral of I^(1-a) g (semigroup), trapezoid in time; held while the
        # channel's output is limited or the rotors are off (anti-windup)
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


# ---- 3. actuators --------------------------------------------------------------------------
@numba.njit(cache=True, _nrt=False, no_cpython_wrapper=True, no_cfunc_wrapper=True,
             forceinline=True)
def _actuators(h, armed, I, Ucmd, u_cmd, u_app, f_cmd, f_mot, pwm, VC, VP, E):
    """Never let a non-finite command through (I_NONFINITE counts them); mix, scale each rotor
    by its efficiency E, lag, and the wrench the rotors really produce (u_app); PWM of the
    commanded forces."""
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
    for i in range(4):  # a rotor of efficiency e produces e times its command (1.0 exactly)
        f_mot[i] += blend * (E[i] * f_cmd[i] - f_mot[i])
    unmix_jit(f_mot, VP, u_app)
    pwm_jit(f_cmd, VC, armed, pwm)


@numba.njit(cache=True, _nrt=False, no_cpython_wrapper=True, no_cfunc_wrapper=True,
             forceinline=True)
def _record(rec, k, t, grounded, y, refs, sv, u_cmd, u_app, f_mot, pwm):
    """Period k into column k of rec (N_REC, n): each signal contiguous, as analyses read it."""
    rec[R_T, k] = t
    for i in range(6):
        rec[R_Q + i, k] = y[i]
        rec[R_QD + i, k] = refs[0, i]
        rec[R_S + i, k] = sv[i]
    for i in range(4):
        rec[R_UCMD + i, k] = u_cmd[i]
        rec[R_UAPP + i, k] = u_app[i]
    rec[R_GROUND, k] = 1.0 if grounded else 0.0
    for i in range(4):
        rec[R_FMOT + i, k] = f_mot[i]
        rec[R_PWM + i, k] = pwm[i]


# ---- 4. plant ------------------------------------------------------------------------------
@numba.njit(cache=True, _nrt=False, no_cpython_wrapper=True, no_cfunc_wrapper=True,
             forceinline=True)
def _plant(t, grounded, armed, I, F, y, y0, qprev, L, VP, D, held, sA, sC, baseA, baseC, slopes,
           yb, ynew, fpred, bA, bC):
    """One period of eq. (3) with held = (u_app, dist, VP) over [t, t + h]: the order-alpha
    bank bA and the L1 bank bC move on by one sample, y by one PECE step (or not at all while
    the ground holds the vehicle). Returns _GO, CODE_HORIZON (before stepping), CODE_DIVERGED
    or _TOUCHDOWN (after: the caller restarts every history).

    Held at rest by the ground, the plant's slopes are zero, so its history
    stays that of a plant whose lower terminal is the liftoff (Z stays 0: no jumps happen at
    rest); otherwise one PECE step of (3) with u_app held over [t, t + h]. Both move the
    plant's banks on by one sample the same way. The bank interpolates f linearly between
    samples, but with a held control f jumps at every sample: on [t_j, t_j+1] it runs from
    a_j = f(y_j, U_j) to b_j = f(y_j+1, U_j). The bank stores a_j; the jumps
    delta_j = b_j-1 - a_j are summed in z and the missing R-weighted part
    sum_j R_j (z_j+1 - z_j) = I^a[z interpolated] - I^a[z held] is added: the order-alpha
    bank carries z as 6 extra signals, the held part comes from the L1 bank fed with the
    running integral Z of z (a plain sum at alpha = 1, kept in sC). With it the step is
    exactly Heun's method with a held input at alpha = 1.
    """
    h = F[F_H]
    aone = I[I_AONE] == 1
    n = I[I_N]
    any_dist = I[I_HASDIST] == 1
    u_app, dist = held[0], held[1]
    cfA, lcA, acA, bfA, hsA, ctrA, paA = bA
    cfC, lcC, acC, bfC, hsC, ctrC, paC = bC
    if ctrA[0] + 1 > paA[1]:
        return CODE_HORIZON
    at_rest = grounded and not (armed and u_app[0] > VP[V_M] * VP[V_G])
    if at_rest:
        for i in range(A_AF):
            sA[i] = 0.0
    else:
        I[I_GROUND] = 0
        # first half of the PECE step: slopes a_n = f(y_n, U_n) into the newest sample, and
        # the jump sums z_n = z_n-1 + (b_n-1 - a_n)
        _disturbance(any_dist, D, t, dist)
        _plant_f(t, y, held, slopes)
        for i in range(6):
            sA[A_Z + i] += sA[A_F + 6 + i] - slopes[6 + i]
        for i in range(12):
            sA[A_F + i] = slopes[i]
        for i in range(6):  # held part of the jump integral: Z_n+1 = Z_n + h z_n
            sC[C_Z + i] += h * sA[A_Z + i]
    commit_raw(bfA, ctrA, sA)  # sample n now holds the held input's value
    advance_raw(cfA, acA, bfA, hsA, ctrA, paA)
    base_raw(lcA, bfA, hsA, ctrA, baseA)
    if not aone:
        advance_raw(cfC, acC, bfC, hsC, ctrC, paC)
        base_raw(lcC, bfC, hsC, ctrC, baseC)
        commit_raw(bfC, ctrC, sC)
    if not at_rest:
        # second half: with the banks' histories at the new index t + h,
        # y_n+1 = known + c0 f(t + h, y_n+1) (pece_stepper); the corrected slopes b_n to sA
        _disturbance(any_dist, D, t + h, dist)
        c0, c0C = lcA[0, 0], lcC[0, 0]
        for i in range(6):
            Zh = sC[C_Z + i] if aone else baseC[C_Z + i] + c0C * sC[C_Z + i]
            yb[6 + i] = y0[6 + i] + baseA[A_F + 6 + i] + baseA[A_Z + i] + c0 * sA[A_Z + i] \
                - Zh
            yb[i] = y0[i] + baseA[A_F + i]
        _plant_pece(held, t + h, yb, c0, slopes, 1, ynew, fpred)
        for i in range(12):
            sA[A_F + i] = fpred[i]
    commit_raw(bfA, ctrA, sA)  # provisional sample n+1 (b_n); the attitude filter's too
    for i in range(6):
        qprev[i] = y[i]
    I[I_N] = n + 1
    if at_rest:
        return _GO
    bad = False
    for i in range(12):
        if not (math.isfinite(ynew[i]) and abs(ynew[i]) <= L[L_DIVERGE]):
            bad = True
    for i in range(12):
        y[i] = ynew[i]
    if bad:
        return CODE_DIVERGED
    if I[I_USEGROUND] == 1 and y[2] <= 0.0 and y[2] < qprev[2]:  # touchdown
        I[I_GROUND] = 1
        y[2] = 0.0
        y[3] = 0.0
        y[4] = 0.0
        for i in range(6, 12):
            y[i] = 0.0
        return _TOUCHDOWN
    return _GO


# ---- the kernels ---------------------------------------------------------------------------
@numba.njit(cache=True, _nrt=False)
def run_loop(n_steps, st, par, banks, work, rec):
    """Advance one vehicle n_steps control periods. Returns (code, periods taken): CODE_OK,
    CODE_DIVERGED (the state is the diverged one), CODE_HORIZON (stopped before the period
    that would pass the horizon). rec: (N_REC, n_steps) to log each period, or (N_REC, 0).
    """
    I, F, y, y0, qprev, mem, fa, fp, act, sp, sv, refs, aux = st
    VC, VP, G, L, S, D, TR, E = par
    bA, bC, bI, bR3 = banks
    cfA, lcA, acA, bfA, hsA, ctrA, paA = bA
    cfC, lcC, acC, bfC, hsC, ctrC, paC = bC
    cfI, lcI, acI, bfI, hsI, ctrI, paI = bI
    cfR, lcR, acR, bfR, hsR, ctrR, paR = bR3
    limI = paI[1]
    RA0, RC0, RI0, RR0 = lcA[0, 0], lcC[0, 0], lcI[0, 0], lcR[0, 0]
    h, alpha, g22 = F[F_H], F[F_ALPHA], F[F_G22]
    aone = I[I_AONE] == 1
    mode = I[I_MODE]
    sA, sC, baseA, baseC = mem[M_SA], mem[M_SC, :N_C], mem[M_BASEA], mem[M_BASEC, :N_C]
    fa0, fa1, fa2 = fa[0], fa[1], fa[2]
    u_cmd, u_app, f_cmd, f_mot, pwm = act[ACT_UCMD], act[ACT_UAPP], act[ACT_FCMD], \
        act[ACT_FMOT], act[ACT_PWM]
    dist, slopes, fpred, yb, ynew, baseI, baseR3, sampleI, q, dq, ddq, att_in, v, Ucmd, \
        known4 = work
    held = (u_app, dist, VP)  # the plant's right-hand side: input held over the step
    for k in range(n_steps):
        n = I[I_N]
        t = n * h
        armed = I[I_ARMED] == 1
        grounded = I[I_USEGROUND] == 1 and I[I_GROUND] == 1

        # ---- 1. reference shaping ----------------------------------------------------------
        _reference(t, h, armed, I, F, y, sp, fp, S, L, TR, q, dq, ddq)
        # idle on the ground: at rest, every history restarted
        idle = grounded and ((not armed) or (q[2] <= 0.01 and dq[2] <= 0.0))
        if idle:
            _restart(t, I, F, y, y0, mem, bA, bC, bI, bR3)
            if mode == 1:
                scripted_at(TR, 0.0, q, dq, ddq)
        fresh = I[I_CFRESH] == 1
        if not fresh:
            if ctrI[0] + 1 > limI:
                return CODE_HORIZON, k
            if not aone:
                advance_raw(cfI, acI, bfI, hsI, ctrI, paI)
                advance_raw(cfR, acR, bfR, hsR, ctrR, paR)
        c0A = RA0 if ctrA[0] > 0 else 0.0  # bank_c0 (bC shares bA's index, bR3 bI's)
        c0C = RC0 if ctrA[0] > 0 else 0.0
        c0I = RI0 if ctrI[0] > 0 else 0.0
        c0R = RR0 if ctrI[0] > 0 else 0.0
        if not aone:
            base_raw(lcI, bfI, hsI, ctrI, baseI)
            base_raw(lcR, bfR, hsR, ctrR, baseR3)
        _frac_references(t, h, alpha, g22, F[F_TCTRL0], aone, fresh, mem, refs, q, dq, ddq,
                         baseI, baseR3, c0I, c0R)
        if not aone:
            commit_raw(bfR, ctrR, ddq)

        # ---- 2. controller -----------------------------------------------------------------
        _controller(F, I, fresh, armed, y, mem, refs, sv, aux, fa0, fa1, fa2, G, S, L, VC, baseA,
                    baseC, baseI, (c0A, c0C, c0I), v, att_in, known4, sA, sC, sampleI, Ucmd)
        if not aone:
            for i in range(4):
                sampleI[B_DQ + i] = dq[i]
            commit_raw(bfI, ctrI, sampleI)
            commit_raw(bfC, ctrC, sC)
        commit_raw(bfA, ctrA, sA)
        I[I_CFRESH] = 0

        # ---- 3. actuators ------------------------------------------------------------------
        _actuators(h, armed, I, Ucmd, u_cmd, u_app, f_cmd, f_mot, pwm, VC, VP, E)
        if rec.shape[1] > 0:
            _record(rec, k, t, grounded, y, refs, sv, u_cmd, u_app, f_mot, pwm)

        # ---- 4. plant ----------------------------------------------------------------------
        if idle:  # the next period is sample 0 again
            for i in range(6):
                qprev[i] = y[i]
            I[I_N] = n + 1
            continue
        code = _plant(t, grounded, armed, I, F, y, y0, qprev, L, VP, D, held, sA, sC, baseA,
                      baseC, slopes, yb, ynew, fpred, bA, bC)
        if code == CODE_HORIZON:
            return CODE_HORIZON, k
        if code == CODE_DIVERGED:
            return CODE_DIVERGED, k + 1
        if code == _TOUCHDOWN:  # at rest on the ground, level: every history restarts
            _restart(t + h, I, F, y, y0, mem, bA, bC, bI, bR3)
    return CODE_OK, n_steps


@numba.njit(cache=True)
def run_batch(n_steps, vehicles, active, recs, codes, taken):
    """Advance every active vehicle of a batch n_steps periods in one call. vehicles: typed
    List of (LoopState, LoopParams, LoopBanks, Work) as plain tuples; active (B,) bool; recs (B, N_REC, n_steps) or
    (B, N_REC, 0); codes, taken (B,) int64 get run_loop's results (0 for inactive ones)."""
    for b in range(len(vehicles)):
        codes[b] = CODE_OK
        taken[b] = 0
        if active[b]:
            st, par, banks, work = vehicles[b]
            codes[b], taken[b] = run_loop(n_steps, st, par, banks, work, recs[b])

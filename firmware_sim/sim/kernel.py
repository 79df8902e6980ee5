"""The compiled closed-loop tick, for one chunk of ticks and N vehicles (docs/architecture.md).

Both the batch stepper and the real-time vehicle call :func:`run_chunk` (serial build) or
:func:`run_chunk_parallel` (same source, vehicles spread over cores); vehicles never interact, so
the two builds give bit-identical results per vehicle, and N vehicles in one batch equal N single
runs. The observer and the controller are plug-ins (:mod:`firmware_sim.fcs.plugin`) passed in
as the addresses of their compiled steps (:mod:`firmware_sim.sim.plugin_calls`); a plain-Python
plug-in is flown through the one-tick stages below.

Per tick k (t = k dt), for each vehicle:
 1. sensor faults f_s from the true velocities; y = x + F_s f_s + v (eq. 16);
 2. the observer plug-in (``obs_fn``) giving the estimate vector ``est``;
 3. the reference sample of this tick (precomputed per chunk);
 4. the controller plug-in (``ctrl_fn``) giving the commanded inputs U_cmd;
 5. rotor mixing and per-rotor saturation (eq. 2-4), Omega bar (eq. 3);
 6. actuator faults (eq. 9): input-unit faults change U, acceleration-unit ones the rows of eq. 15;
 7. wind: every ``wind_every`` ticks the turbulence state advances and d0 (eq. 6) is re-evaluated;
 8. RK4 over dt with the truth parameters (uncertainty, eq. 7, comes from those);
 9. logging (every ``log_every`` ticks) and metric accumulation; divergence check.
"""

from __future__ import annotations

import math
import types

import numpy as np
from numba import njit, prange

from firmware_sim.fcs.plugin import N_CTRL_OUT, N_EST
from firmware_sim.jit_options import JIT_OPTIONS
from firmware_sim.model.airframe import P_B1, P_M, mix_saturate
from firmware_sim.model.dynamics import rk4_step
from firmware_sim.model.faults import eval_faults
from firmware_sim.model.sensors import measure
from firmware_sim.model.wind import wind_advance, wind_disturbance
from firmware_sim.sim.plugin_calls import call_controller, call_observer

# ---- log layout (one row per logged tick) ------------------------------------------------------
LOG_FIELDS = (
    ("t", 1),
    ("x", 12),
    ("y", 12),
    ("fa", 4),
    ("fs", 6),
    ("u_cmd", 4),
    ("u", 4),
    ("omega", 4),
    ("gust", 6),
    ("d0", 6),
    ("est", N_EST),
    ("ref", 18),
    ("ctrl", N_CTRL_OUT),
    ("sat", 1),
)
LOG_SLICES: dict[str, slice] = {}
_o = 0
for _name, _w in LOG_FIELDS:
    LOG_SLICES[_name] = slice(_o, _o + _w)
    _o += _w
LOG_WIDTH = _o
L_T, L_X, L_Y, L_FA, L_FS = (LOG_SLICES[n].start for n in ("t", "x", "y", "fa", "fs"))
L_UC, L_U, L_OM, L_G, L_D0 = (LOG_SLICES[n].start for n in ("u_cmd", "u", "omega", "gust", "d0"))
L_EST, L_REF, L_CTRL, L_SAT = (LOG_SLICES[n].start for n in ("est", "ref", "ctrl", "sat"))

# ---- metrics accumulated every tick (sums; divided by the tick count afterwards) -----------------
# squared tracking errors phi, theta, psi (against the controller's desired angles) and x, y, z;
# squared fault-estimation errors fa1..fa4, fs1..fs6 against the injected fault; the same against
# fault + disturbance in the channel (the lumped input the observer really sees); tick count.
M_TRACK = 0
#: the tracking quantities, in the order of M_TRACK (Table 3's columns)
TRACK_NAMES = ("phi", "theta", "psi", "x", "y", "z")
M_FE = 6
M_FE_LUMPED = 16
M_COUNT = 26
N_METRICS = 27

DIVERGE_ANGLE = 1.5  # rad
DIVERGE_POS = 10.0  # m

# ---- why a vehicle stopped (``fail``, set with ``div_k``) ---------------------------------------
#: the state diverged: an angle past DIVERGE_ANGLE, a position error past DIVERGE_POS (armed) or a
#: state that is not finite
FAIL_DIVERGED = 1
#: the controller wrote a command that is not finite (or raised inside its compiled step)
FAIL_COMMAND = 2
#: the observer wrote an estimate that is not finite (or raised inside its compiled step)
FAIL_ESTIMATE = 3
#: each code in words (the vehicle's failsafe text, ``quadftc run``'s report)
FAIL_REASONS = {
    FAIL_DIVERGED: "diverging state",
    FAIL_COMMAND: "non-finite control input",
    FAIL_ESTIMATE: "non-finite estimate",
}


@njit(**JIT_OPTIONS)
def _sense(k, kk, i, dt, xi, ft_i, fn_i, fh_i, fhs_i, U_sat, fa_acc, fa_inp, fs, mnoise, v, y):
    """1. sensor faults from the true velocities, then the measurement (eq. 16)."""
    eval_faults(k, dt, ft_i, fn_i, fh_i, fhs_i, U_sat, xi, fa_acc, fa_inp, fs, 1)
    if mnoise.shape[1] > 0:
        for j in range(12):
            v[j] = mnoise[i, kk, j]
    measure(xi, fs, v, y)


@njit(**JIT_OPTIONS)
def _finite(a):
    for j in range(a.shape[0]):
        if not math.isfinite(a[j]):
            return False
    return True


@njit(**JIT_OPTIONS)
def _actuate(
    k,
    kk,
    i,
    dt,
    xi,
    pt_i,
    ft_i,
    fn_i,
    fh_i,
    fhs_i,
    U_cmd,
    U_sat,
    omega,
    mixw,
    fa_acc,
    fa_inp,
    fs,
    y,
    fa_eq,
    acc,
    rk,
    wtmp,
    gust,
    d0,
    ws_i,
    e_i,
    co,
    rref,
    up_i,
    fa_prev_i,
    om_prev,
    armed,
    ground_z,
    wAd,
    wLd,
    wC,
    wblocks,
    wmean,
    wdir,
    wind_every,
    wnoise,
    wj0,
    log,
    log_every,
    log_k0,
    m,
):
    """5-9. mixing, actuator faults, wind, metrics, log, RK4, ground, divergence; returns True
    when the state diverged."""
    # 5. mixing and saturation
    om_bar, sat = mix_saturate(U_cmd, pt_i, omega, U_sat, mixw)
    # 6. actuator faults
    eval_faults(k, dt, ft_i, fn_i, fh_i, fhs_i, U_sat, xi, fa_acc, fa_inp, fs, 0)
    for j in range(4):
        idx = 1 if j == 0 else (2 if j == 1 else (3 if j == 2 else 0))
        U_sat[idx] += fa_inp[j]
    # 7. wind (advanced every wind_every ticks; gust and d0 held in between)
    if wAd.shape[0] > 0:
        if k % wind_every == 0:
            if k > 0:
                wind_advance(
                    ws_i, wnoise[i, k // wind_every - wj0], wAd, wLd, wblocks, wC, gust, wtmp
                )
            wind_disturbance(gust, wmean, wdir, xi, pt_i, d0)
    elif k == 0 or kk == 0:
        wind_disturbance(gust, wmean, wdir, xi, pt_i, d0)
    acc[0] = fa_acc[0] + d0[0]
    acc[1] = fa_acc[1] + d0[1]
    acc[2] = fa_acc[2] + d0[2]
    acc[3] = d0[3]
    acc[4] = d0[4]
    acc[5] = fa_acc[3] + d0[5]
    # metrics (before the state moves on: everything here refers to tick k)
    m[M_TRACK + 0] += (xi[0] - co[0]) ** 2
    m[M_TRACK + 1] += (xi[2] - co[1]) ** 2
    m[M_TRACK + 2] += (xi[4] - rref[15]) ** 2
    m[M_TRACK + 3] += (xi[6] - rref[0]) ** 2
    m[M_TRACK + 4] += (xi[8] - rref[1]) ** 2
    m[M_TRACK + 5] += (xi[10] - rref[2]) ** 2
    # actuator faults as the acceleration they cause: an input-unit fault f on U2..U4
    # gives b f, on U1 cos(phi) cos(theta) f / m (the rows of eq. 15)
    tilt = math.cos(xi[0]) * math.cos(xi[2]) / pt_i[P_M]
    for j in range(4):
        gain = pt_i[P_B1 + j] if j < 3 else tilt
        fa_eq[j] = fa_acc[j] + gain * fa_inp[j]
    for j in range(4):
        fj = fa_eq[j]
        m[M_FE + j] += (e_i[12 + j] - fj) ** 2
        dj = d0[j] if j < 3 else d0[5]
        m[M_FE_LUMPED + j] += (e_i[12 + j] - fj - dj) ** 2
    for j in range(6):
        m[M_FE + 4 + j] += (e_i[16 + j] - fs[j]) ** 2
        m[M_FE_LUMPED + 4 + j] += (e_i[16 + j] - fs[j]) ** 2
    m[M_COUNT] += 1.0
    # log
    if (k - log_k0) % log_every == 0 and log.shape[1] > 0:
        row = log[i, (k - log_k0) // log_every]
        row[L_T] = k * dt
        for j in range(12):
            row[L_X + j] = xi[j]
            row[L_Y + j] = y[j]
        for j in range(4):
            row[L_FA + j] = fa_acc[j] + fa_inp[j]
            row[L_UC + j] = U_cmd[j]
            row[L_U + j] = U_sat[j]
            row[L_OM + j] = omega[j]
        for j in range(6):
            row[L_FS + j] = fs[j]
            row[L_G + j] = gust[j]
            row[L_D0 + j] = d0[j]
        for j in range(e_i.shape[0]):
            row[L_EST + j] = e_i[j]
        for j in range(18):
            row[L_REF + j] = rref[j]
        for j in range(co.shape[0]):
            row[L_CTRL + j] = co[j]
        row[L_SAT] = 1.0 if sat else 0.0
    # 8. plant
    rk4_step(xi, U_sat, om_bar, acc, pt_i, dt, rk)
    # ground contact (vehicle mode; NaN = no ground): the vehicle cannot sink below it,
    # and while its thrust cannot lift it, it rests level and still on the ground
    gz = ground_z[i]
    if xi[10] <= gz:
        xi[10] = gz
        if xi[11] < 0.0:
            xi[11] = 0.0
        lift = U_sat[0] * math.cos(xi[0]) * math.cos(xi[2]) / pt_i[0]
        if lift <= pt_i[1]:
            for j in (0, 1, 2, 3, 5, 7, 9, 11):
                xi[j] = 0.0
    for j in range(4):
        up_i[j] = U_sat[j]
        fa_prev_i[j] = fa_eq[j]
    om_prev[i] = om_bar
    # divergence
    bad = False
    for j in range(12):
        if not math.isfinite(xi[j]):
            bad = True
    if abs(xi[0]) > DIVERGE_ANGLE or abs(xi[2]) > DIVERGE_ANGLE:
        bad = True
    ex = xi[6] - rref[0]
    ey = xi[8] - rref[1]
    ez = xi[10] - rref[2]
    if ex * ex + ey * ey + ez * ez > DIVERGE_POS * DIVERGE_POS and armed[i]:
        bad = True
    return bad


def _run_chunk_impl(
    k0,
    K,
    dt,
    x,
    Pt,
    Pn,
    wind_s,
    wind_gust,
    wind_d0,
    wAd,
    wLd,
    wC,
    wblocks,
    wmean,
    wdir,
    wind_every,
    wnoise,
    wj0,
    ftab,
    fnoise,
    fhold,
    fhold_set,
    mnoise,
    obs_fn,
    obs_params,
    obs_state,
    est,
    ctrl_fn,
    ctrl_p,
    ctrl_s,
    ctrl_out,
    ref,
    u_prev,
    fa_prev,
    om_prev,
    armed,
    ground_z,
    div_k,
    fail,
    log,
    log_every,
    log_k0,
    met,
):
    N = x.shape[0]
    n_ref = ref.shape[0]
    for i in prange(N):
        if div_k[i] >= 0:
            continue
        xi = x[i]
        y = np.zeros(12)
        v = np.zeros(12)
        fs = np.zeros(6)
        fa_acc = np.zeros(4)
        fa_inp = np.zeros(4)
        U_cmd = np.zeros(4)
        U_sat = np.zeros(4)
        omega = np.zeros(4)
        acc = np.zeros(6)
        fa_eq = np.zeros(4)
        mixw = np.zeros(4)
        rk = np.zeros((5, 12))
        wtmp = np.zeros(max(wAd.shape[0], 1))
        gust = wind_gust[i]
        d0 = wind_d0[i]
        e_i = est[i]
        co = ctrl_out[i]
        # int(): the prange index is unsigned in a parfor, and uint64 unified with an int64
        # literal would type as float64
        r_i = np.int64(0)
        if n_ref > 1:
            r_i = np.int64(i)
        # per-vehicle views, made once per chunk rather than once per tick
        ft_i = ftab[i]
        fn_i = fnoise[i]
        fh_i = fhold[i]
        fhs_i = fhold_set[i]
        up_i = u_prev[i]
        fp_i = fa_prev[i]
        pn_i = Pn[i]
        pt_i = Pt[i]
        os_i = obs_state[i]
        cp_i = ctrl_p[i]
        cs_i = ctrl_s[i]
        ws_i = wind_s[i]
        m = met[i]
        for kk in range(K):
            k = k0 + kk
            # 1. sensors
            _sense(
                k, kk, i, dt, xi, ft_i, fn_i, fh_i, fhs_i, U_sat, fa_acc, fa_inp, fs, mnoise, v, y
            )
            # 2. observer (uses the inputs applied on the previous tick)
            call_observer(
                obs_fn, k, dt, y, up_i, om_prev[i], pn_i, obs_params, os_i, e_i, xi, fp_i, fs
            )
            if not _finite(e_i):
                div_k[i] = k
                fail[i] = FAIL_ESTIMATE
                break
            # 3-4. reference and controller
            rref = ref[r_i, kk]
            if armed[i]:
                for j in range(4):
                    U_cmd[j] = math.nan  # a step that raises leaves it so: caught below
                call_controller(
                    ctrl_fn, k, dt, y, e_i, rref, pn_i, om_prev[i], cp_i, cs_i, U_cmd, co
                )
                if not _finite(U_cmd):
                    div_k[i] = k
                    fail[i] = FAIL_COMMAND
                    break
            else:  # motors off; the controller is not run, so it winds up nothing
                for j in range(4):
                    U_cmd[j] = 0.0
            # 5-9.
            if _actuate(
                k,
                kk,
                i,
                dt,
                xi,
                pt_i,
                ft_i,
                fn_i,
                fh_i,
                fhs_i,
                U_cmd,
                U_sat,
                omega,
                mixw,
                fa_acc,
                fa_inp,
                fs,
                y,
                fa_eq,
                acc,
                rk,
                wtmp,
                gust,
                d0,
                ws_i,
                e_i,
                co,
                rref,
                up_i,
                fp_i,
                om_prev,
                armed,
                ground_z,
                wAd,
                wLd,
                wC,
                wblocks,
                wmean,
                wdir,
                wind_every,
                wnoise,
                wj0,
                log,
                log_every,
                log_k0,
                m,
            ):
                div_k[i] = k + 1
                fail[i] = FAIL_DIVERGED
                break


# ---- one tick in stages, for plain-Python plug-ins ----------------------------------------------
# Simulation flies a plain-Python observer or controller one tick at a time: ``stage_sense`` for
# every vehicle, the observer (compiled: ``stage_observe``; Python: a loop in Python), the
# controller likewise (``stage_control``), then ``stage_actuate``; tick k is tick kk of the chunk
# whose noise and reference rows are passed. The per-vehicle values that pass between the stages
# live in scratch arrays the Simulation owns; the arithmetic is the chunk kernel's own (the
# helpers above), so a plug-in gives the same numbers compiled or not.
@njit(**JIT_OPTIONS)
def stage_sense(
    k, kk, dt, x, ftab, fnoise, fhold, fhold_set, mnoise, U_sat, fa_acc, fa_inp, fs, v, y, div_k
):
    for i in range(x.shape[0]):
        if div_k[i] >= 0:
            continue
        _sense(
            k,
            kk,
            i,
            dt,
            x[i],
            ftab[i],
            fnoise[i],
            fhold[i],
            fhold_set[i],
            U_sat[i],
            fa_acc[i],
            fa_inp[i],
            fs[i],
            mnoise,
            v[i],
            y[i],
        )


@njit(**JIT_OPTIONS)
def stage_observe(
    k, dt, obs_fn, y, u_prev, om_prev, Pn, obs_params, obs_state, est, x, fa_prev, fs, div_k, fail
):
    for i in range(x.shape[0]):
        if div_k[i] >= 0:
            continue
        call_observer(
            obs_fn,
            k,
            dt,
            y[i],
            u_prev[i],
            om_prev[i],
            Pn[i],
            obs_params,
            obs_state[i],
            est[i],
            x[i],
            fa_prev[i],
            fs[i],
        )
        check_estimate(k, i, est, div_k, fail)


@njit(**JIT_OPTIONS)
def check_estimate(k, i, est, div_k, fail):
    """Stop vehicle i at tick k if its estimate vector is not finite."""
    if not _finite(est[i]):
        div_k[i] = k
        fail[i] = FAIL_ESTIMATE


@njit(**JIT_OPTIONS)
def stage_control(
    k,
    kk,
    dt,
    ctrl_fn,
    armed,
    y,
    est,
    ref,
    Pn,
    om_prev,
    ctrl_p,
    ctrl_s,
    U_cmd,
    ctrl_out,
    div_k,
    fail,
):
    n_ref = ref.shape[0]
    for i in range(y.shape[0]):
        if div_k[i] >= 0:
            continue
        if armed[i]:
            r_i = i if n_ref > 1 else 0
            for j in range(4):
                U_cmd[i, j] = math.nan
            call_controller(
                ctrl_fn,
                k,
                dt,
                y[i],
                est[i],
                ref[r_i, kk],
                Pn[i],
                om_prev[i],
                ctrl_p[i],
                ctrl_s[i],
                U_cmd[i],
                ctrl_out[i],
            )
            check_command(k, i, U_cmd, div_k, fail)
        else:
            for j in range(4):
                U_cmd[i, j] = 0.0


@njit(**JIT_OPTIONS)
def check_command(k, i, U_cmd, div_k, fail):
    """Stop vehicle i at tick k if its command is not finite."""
    if not _finite(U_cmd[i]):
        div_k[i] = k
        fail[i] = FAIL_COMMAND


@njit(**JIT_OPTIONS)
def stage_actuate(
    k,
    kk,
    dt,
    x,
    Pt,
    wind_s,
    wind_gust,
    wind_d0,
    wAd,
    wLd,
    wC,
    wblocks,
    wmean,
    wdir,
    wind_every,
    wnoise,
    wj0,
    ftab,
    fnoise,
    fhold,
    fhold_set,
    est,
    ctrl_out,
    ref,
    u_prev,
    fa_prev,
    om_prev,
    armed,
    ground_z,
    div_k,
    fail,
    log,
    log_every,
    log_k0,
    met,
    U_cmd,
    U_sat,
    fa_acc,
    fa_inp,
    fs,
    y,
    omega,
):
    n_ref = ref.shape[0]
    mixw = np.zeros(4)
    fa_eq = np.zeros(4)
    acc = np.zeros(6)
    rk = np.zeros((5, 12))
    wtmp = np.zeros(max(wAd.shape[0], 1))
    for i in range(x.shape[0]):
        if div_k[i] >= 0:
            continue
        r_i = i if n_ref > 1 else 0
        if _actuate(
            k,
            kk,
            i,
            dt,
            x[i],
            Pt[i],
            ftab[i],
            fnoise[i],
            fhold[i],
            fhold_set[i],
            U_cmd[i],
            U_sat[i],
            omega[i],
            mixw,
            fa_acc[i],
            fa_inp[i],
            fs[i],
            y[i],
            fa_eq,
            acc,
            rk,
            wtmp,
            wind_gust[i],
            wind_d0[i],
            wind_s[i],
            est[i],
            ctrl_out[i],
            ref[r_i, kk],
            u_prev[i],
            fa_prev[i],
            om_prev,
            armed,
            ground_z,
            wAd,
            wLd,
            wC,
            wblocks,
            wmean,
            wdir,
            wind_every,
            wnoise,
            wj0,
            log,
            log_every,
            log_k0,
            met[i],
        ):
            div_k[i] = k + 1
            fail[i] = FAIL_DIVERGED


def _renamed(f, name: str):
    """A copy of function ``f`` under another name. numba names its cache files after the
    function's qualified name and line, so the serial and parallel builds of one source need
    distinct names, or one build would load the other's cached machine code."""
    code = f.__code__.replace(co_name=name, co_qualname=name)
    g = types.FunctionType(code, f.__globals__, name, f.__defaults__, f.__closure__)
    g.__doc__ = f.__doc__
    return g


run_chunk = njit(**JIT_OPTIONS)(_renamed(_run_chunk_impl, "run_chunk_serial"))
run_chunk_parallel = njit(**JIT_OPTIONS, parallel=True)(_renamed(_run_chunk_impl, "run_chunk_par"))

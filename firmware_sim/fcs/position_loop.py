"""The outer loop PX4's multicopter cascade flies, shared by every controller built on it (the PID
and INDI): position P, velocity PID, acceleration to thrust vector and attitude setpoint, and the
quaternion attitude P that turns it into a rate setpoint (docs/pid.md section 1, docs/indi.md).

Its gains sit at the start of the controller's parameter vector (``K_*`` below, indices 0-27) and
its state at the start of the controller's state vector (``S_*``, indices 0-9); the controller's
own parts follow.
"""

from __future__ import annotations

import math

import numpy as np
from numba import njit

from firmware_sim.fcs.quaternion import (
    qcanonical,
    qdcm_z,
    qfrom_dcm,
    qfrom_euler,
    qfrom_two_vectors,
    qinv,
    qmul,
)
from firmware_sim.jit_options import JIT_OPTIONS
from firmware_sim.model.airframe import P_G, P_KP, P_M, P_WMAX

# ---- parameter vector layout: the outer loop's part -------------------------------------------
K_POS_P = 0  # x, y, z [1/s]
K_VEL_P = 3  # x, y, z [1/s]
K_VEL_I = 6  # x, y, z [1/s^2]
K_VEL_D = 9  # x, y, z [-]
K_VEL_MAX = 12  # xy, up, down [m/s]
K_VELD_LP = 15  # velocity-derivative low-pass cutoff [Hz]
K_TILT = 16  # tilt limit [rad]
K_THR_MIN = 17  # normalised collective thrust limits
K_THR_MAX = 18
K_THR_HOVER = 19  # normalised hover thrust; 0: m g / T_max from the airframe
K_THR_XY_MARG = 20
K_ATT_P = 21  # roll, pitch, yaw [1/s]
K_YAW_W = 24  # yaw weight [0, 1]
K_RATE_MAX = 25  # roll, pitch, yaw [rad/s]
#: the length of the outer loop's part of the parameter vector
N_OUTER_PARAMS = 28

# ---- state vector layout: the outer loop's part -----------------------------------------------
S_INIT = 0  # 0 until the first tick has initialised filters
S_VEL_INT = 1  # velocity integrals x, y, z [m/s^2]
S_VEL_PREV = 4  # previous measured velocity [m/s]
S_VEL_DOT = 7  # low-passed velocity derivative [m/s^2]
#: the length of the outer loop's part of the state vector
N_OUTER_STATE = 10


@njit(**JIT_OPTIONS)
def constrain_xy(
    v0x: float, v0y: float, v1x: float, v1y: float, vmax: float
) -> tuple[float, float]:
    """PX4 ``ControlMath::constrainXY``: v0 + v1 limited to norm vmax, v0 having priority."""
    sx = v0x + v1x
    sy = v0y + v1y
    n0 = math.hypot(v0x, v0y)
    if math.hypot(sx, sy) <= vmax:
        return sx, sy
    if n0 >= vmax:
        return v0x / n0 * vmax, v0y / n0 * vmax
    if math.hypot(v1x - v0x, v1y - v0y) < 0.001:
        return v0x / n0 * vmax, v0y / n0 * vmax
    n1 = math.hypot(v1x, v1y)
    if n0 < 0.001:
        return v1x / n1 * vmax, v1y / n1 * vmax
    ux = v1x / n1
    uy = v1y / n1
    m = ux * v0x + uy * v0y
    c = v0x * v0x + v0y * v0y - vmax * vmax
    s = -m + math.sqrt(m * m - c)
    return v0x + ux * s, v0y + uy * s


@njit(**JIT_OPTIONS)
def position_loop_reset(y: np.ndarray, state: np.ndarray) -> None:
    """First tick: the velocity integrals and derivative filter start at rest on measurement y."""
    for j in range(3):
        state[S_VEL_INT + j] = 0.0
        state[S_VEL_PREV + j] = y[7 + 2 * j]
        state[S_VEL_DOT + j] = 0.0


@njit(**JIT_OPTIONS)
def thrust_setpoint(
    dt: float,
    y: np.ndarray,
    ref: np.ndarray,
    P_nom: np.ndarray,
    params: np.ndarray,
    state: np.ndarray,
    first: bool,
) -> tuple[float, np.ndarray, np.ndarray]:
    """Position P, velocity PID, acceleration to thrust and attitude setpoint (docs/pid.md).

    Args:
        dt: tick [s]. y: the measurement (eq. 16; positions and velocities are used).
        ref: packed reference row (position, velocity, acceleration [m, m/s, m/s^2]; yaw [rad]).
        P_nom: packed nominal airframe (m, g, K_p, Omega_max). params, state: the controller's,
            the outer loop's part at ``K_*`` / ``S_*``. first: the first tick (no derivative yet).

    Returns:
        (the normalised collective thrust (1 = 4 K_p Omega_max^2), the desired attitude as a
        rotation matrix body -> inertial (3x3), the same as a quaternion (4)).
    """
    m = P_nom[P_M]
    g = P_nom[P_G]
    kp = P_nom[P_KP]
    w2max = P_nom[P_WMAX] * P_nom[P_WMAX]
    t_max = 4.0 * kp * w2max  # [N] at normalised thrust 1
    hover = params[K_THR_HOVER]
    if hover <= 0.0:
        hover = m * g / t_max
    thr_min = params[K_THR_MIN]
    thr_max = params[K_THR_MAX]

    # ---------------------------------------------------------------- position P
    pos_sp_vel = np.empty(3)
    for j in range(3):
        pos_sp_vel[j] = params[K_POS_P + j] * (ref[j] - y[6 + 2 * j])
    vsx, vsy = constrain_xy(pos_sp_vel[0], pos_sp_vel[1], ref[3], ref[4], params[K_VEL_MAX])
    vsz = min(max(pos_sp_vel[2] + ref[5], -params[K_VEL_MAX + 2]), params[K_VEL_MAX + 1])
    vel_sp = np.array([vsx, vsy, vsz])

    # ---------------------------------------------------------------- velocity PID
    # derivative of the measured velocity, first-order low-pass (PX4 BlockDerivative)
    bl = 2.0 * math.pi * params[K_VELD_LP] * dt
    alpha = bl / (1.0 + bl)
    vel_dot = np.empty(3)
    for j in range(3):
        v = y[7 + 2 * j]
        if first:
            raw = 0.0
        else:
            raw = (v - state[S_VEL_PREV + j]) / dt
        state[S_VEL_DOT + j] = alpha * raw + (1.0 - alpha) * state[S_VEL_DOT + j]
        state[S_VEL_PREV + j] = v
        vel_dot[j] = 0.0 if first else state[S_VEL_DOT + j]
    state[S_VEL_INT + 2] = min(max(state[S_VEL_INT + 2], -g), g)
    vel_err = np.empty(3)
    acc_sp = np.empty(3)
    for j in range(3):
        vel_err[j] = vel_sp[j] - y[7 + 2 * j]
        acc_sp[j] = (
            ref[6 + j]
            + params[K_VEL_P + j] * vel_err[j]
            + state[S_VEL_INT + j]
            - params[K_VEL_D + j] * vel_dot[j]
        )

    # ---------------------------------------------------------------- acceleration -> thrust
    bz = np.array([acc_sp[0], acc_sp[1], g + acc_sp[2]])
    nb = math.sqrt(bz[0] * bz[0] + bz[1] * bz[1] + bz[2] * bz[2])
    if nb < 1e-9:
        bz[0], bz[1], bz[2] = 0.0, 0.0, 1.0
    else:
        for j in range(3):
            bz[j] /= nb
    # tilt limit (ControlMath::limitTilt) about the inertial +Z
    cos_t = min(max(bz[2], -1.0), 1.0)
    ang = min(math.acos(cos_t), params[K_TILT])
    rx = bz[0]
    ry = bz[1]
    rn = math.hypot(rx, ry)
    if rn * rn < 1e-12:
        rx, ry, rn = 1.0, 0.0, 1.0
    bz[0] = math.sin(ang) * rx / rn
    bz[1] = math.sin(ang) * ry / rn
    bz[2] = math.cos(ang)
    thr_z_world = (acc_sp[2] + g) * (hover / g)
    collective = max(thr_z_world / bz[2], thr_min)
    thr = np.empty(3)
    for j in range(3):
        thr[j] = bz[j] * collective
    # vertical anti-windup at the thrust limits
    if (thr[2] <= thr_min and vel_err[2] <= 0.0) or (thr[2] >= thr_max and vel_err[2] >= 0.0):
        vel_err[2] = 0.0
    # vertical priority, keeping a horizontal margin
    thr_xy = math.hypot(thr[0], thr[1])
    alloc_h = min(thr_xy, params[K_THR_XY_MARG])
    thr_z_max2 = thr_max * thr_max - alloc_h * alloc_h
    thr[2] = min(thr[2], math.sqrt(max(thr_z_max2, 0.0)))
    thr_xy_max2 = thr_max * thr_max - thr[2] * thr[2]
    thr_xy_max = math.sqrt(thr_xy_max2) if thr_xy_max2 > 0.0 else 0.0
    if thr_xy > thr_xy_max:
        thr[0] *= thr_xy_max / thr_xy
        thr[1] *= thr_xy_max / thr_xy
    # horizontal tracking anti-windup (Rundqwist): the integral unwinds what was not produced
    ax_prod = thr[0] * (g / hover)
    ay_prod = thr[1] * (g / hover)
    arw = 2.0 / params[K_VEL_P] if params[K_VEL_P] > 0.0 else 0.0
    if acc_sp[0] ** 2 + acc_sp[1] ** 2 > ax_prod**2 + ay_prod**2:
        ax_lim, ay_lim = ax_prod, ay_prod
    else:
        ax_lim, ay_lim = acc_sp[0], acc_sp[1]
    vel_err[0] -= arw * (acc_sp[0] - ax_lim)
    vel_err[1] -= arw * (acc_sp[1] - ay_lim)
    for j in range(3):
        state[S_VEL_INT + j] += params[K_VEL_I + j] * vel_err[j] * dt

    # ---------------------------------------------------------------- attitude setpoint
    tn = math.sqrt(thr[0] * thr[0] + thr[1] * thr[1] + thr[2] * thr[2])
    if tn > 1e-9:
        for j in range(3):
            bz[j] = thr[j] / tn
    else:
        bz[0], bz[1], bz[2] = 0.0, 0.0, 1.0
    psi_sp = ref[15]
    ycx = -math.sin(psi_sp)
    ycy = math.cos(psi_sp)
    # body x = y_C x body z, body y = body z x body x (ControlMath::bodyzToAttitude)
    bxx = ycy * bz[2]
    bxy = -ycx * bz[2]
    bxz = ycx * bz[1] - ycy * bz[0]
    if bz[2] < 0.0:
        bxx, bxy, bxz = -bxx, -bxy, -bxz
    if abs(bz[2]) < 1e-6:  # thrust in the horizontal plane: any body x orthogonal to it
        bxx, bxy, bxz = 0.0, 0.0, 1.0
    nbx = math.sqrt(bxx * bxx + bxy * bxy + bxz * bxz)
    bxx /= nbx
    bxy /= nbx
    bxz /= nbx
    R = np.empty((3, 3))
    R[0, 0], R[1, 0], R[2, 0] = bxx, bxy, bxz
    R[0, 1] = bz[1] * bxz - bz[2] * bxy
    R[1, 1] = bz[2] * bxx - bz[0] * bxz
    R[2, 1] = bz[0] * bxy - bz[1] * bxx
    R[0, 2], R[1, 2], R[2, 2] = bz[0], bz[1], bz[2]
    qd = np.empty(4)
    qfrom_dcm(R, qd)

    return tn, R, qd


@njit(**JIT_OPTIONS)
def rate_setpoint(y: np.ndarray, qd: np.ndarray, ref: np.ndarray, params: np.ndarray) -> np.ndarray:
    """PX4's quaternion attitude P (``AttitudeControl::update``): the Euler-angle rate setpoint
    [rad/s] (3) that steers the measured attitude y[0], y[2], y[4] to ``qd`` (overwritten), with
    the reference yaw rate ref[16] fed forward and the body rates limited to ``K_RATE_MAX``.
    The body-rate setpoint is converted with the kinematic W(phi, theta)^-1 of eq. 15's rows."""
    # ---------------------------------------------------------------- attitude P (AttitudeControl)
    phi = y[0]
    theta = y[2]
    q = np.empty(4)
    qfrom_euler(phi, theta, y[4], q)
    e_z = np.empty(3)
    e_zd = np.empty(3)
    qdcm_z(q, e_z)
    qdcm_z(qd, e_zd)
    qrot = np.empty(4)
    qfrom_two_vectors(e_z, e_zd, qrot)
    qd_red = np.empty(4)
    if abs(qrot[1]) > 1.0 - 1e-5 or abs(qrot[2]) > 1.0 - 1e-5:
        qd_red[:] = qd
    else:
        qmul(qrot, q, qd_red)
    tmp = np.empty(4)
    qmix = np.empty(4)
    qinv(qd_red, tmp)
    qmul(tmp, qd, qmix)
    qcanonical(qmix)
    yw = params[K_YAW_W]
    qm0 = min(max(qmix[0], -1.0), 1.0)
    qm3 = min(max(qmix[3], -1.0), 1.0)
    qyaw = np.array([math.cos(yw * math.acos(qm0)), 0.0, 0.0, math.sin(yw * math.asin(qm3))])
    qmul(qd_red, qyaw, qd)
    qinv(q, tmp)
    qe = np.empty(4)
    qmul(tmp, qd, qe)
    qcanonical(qe)
    rate_sp = np.empty(3)
    for j in range(3):
        kgain = params[K_ATT_P + j]
        if j == 2 and yw > 1e-4:
            kgain /= yw
        rate_sp[j] = 2.0 * qe[1 + j] * kgain
    # yaw-rate feed-forward: inertial z in body axes times the reference yaw rate
    zb = np.empty(3)
    qdcm_z(tmp, zb)
    for j in range(3):
        rate_sp[j] += zb[j] * ref[16]
        lim = params[K_RATE_MAX + j]
        rate_sp[j] = min(max(rate_sp[j], -lim), lim)
    # body rates -> the Euler-angle rates eq. 15 integrates (W^-1, ZYX)
    sph = math.sin(phi)
    cph = math.cos(phi)
    cth = math.cos(theta)
    if abs(cth) < 0.1:
        cth = 0.1 if cth >= 0.0 else -0.1
    tth = math.sin(theta) / cth
    p_sp, q_sp, r_sp = rate_sp[0], rate_sp[1], rate_sp[2]
    eta_sp = np.array(
        [
            p_sp + sph * tth * q_sp + cph * tth * r_sp,
            cph * q_sp - sph * r_sp,
            (sph * q_sp + cph * r_sp) / cth,
        ]
    )
    return eta_sp


@njit(**JIT_OPTIONS)
def desired_angles(R: np.ndarray, psi_sp: float, out: np.ndarray) -> None:
    """The desired roll and pitch [rad] of the attitude setpoint R (ZYX Euler angles) and the
    reference yaw into out[0:3] (every controller reports them first)."""
    out[0] = math.atan2(R[2, 1], R[2, 2])
    out[1] = math.asin(min(max(-R[2, 0], -1.0), 1.0))
    out[2] = psi_sp

"""The PX4-style multicopter cascade with PX4's default gains: the baseline a user would
otherwise fly (docs/pid.md).

It reads the *raw* measurement ``y`` (eq. 16, sensor faults included) and ignores the observer.
Position P, velocity PID, acceleration to thrust and attitude, attitude P, rate PID and control
allocation follow PX4 v1.14 stage by stage, written in the paper's frame (Z up, body FLU, SI,
radians); docs/pid.md gives each stage, the normalised-to-physical scaling and the gains.
"""

from __future__ import annotations

import math
from collections.abc import Mapping
from dataclasses import dataclass

import numpy as np
from numba import njit

from firmware_sim.fcs.allocation import allocate, rotor_inputs
from firmware_sim.fcs.lowpass import lp2p_apply, lp2p_coeffs, lp2p_reset
from firmware_sim.fcs.plugin import ControllerPlugin, Gain
from firmware_sim.fcs.position_loop import (
    K_ATT_P,
    K_POS_P,
    K_RATE_MAX,
    K_THR_HOVER,
    K_THR_MAX,
    K_THR_MIN,
    K_THR_XY_MARG,
    K_TILT,
    K_VEL_D,
    K_VEL_I,
    K_VEL_MAX,
    K_VEL_P,
    K_VELD_LP,
    K_YAW_W,
    N_OUTER_PARAMS,
    N_OUTER_STATE,
    S_INIT,
    desired_angles,
    position_loop_reset,
    rate_setpoint,
    thrust_setpoint,
)
from firmware_sim.fcs.position_loop import S_VEL_INT as S_VEL_INT  # the tests read it here
from firmware_sim.jit_options import JIT_OPTIONS
from firmware_sim.model.airframe import P_D, P_KD, P_KP, P_WMAX

# ---- parameter vector layout (pack): the outer loop's (fcs/position_loop.py), then the rates ---
K_RATE_P = N_OUTER_PARAMS  # roll, pitch, yaw (already multiplied by MC_*RATE_K) [1/(rad/s)]
K_RATE_I = 31  # [1/rad]
K_RATE_D = 34  # [1/(rad/s^2)]
K_RATE_FF = 37  # [1/(rad/s)]
K_RATE_INT_LIM = 40  # [-]
K_GYRO_LP = 43  # rate low-pass cutoff [Hz]; 0 = off
K_DGYRO_LP = 44  # rate-derivative low-pass cutoff [Hz]; 0 = off
K_AIRMODE = 45  # 0 disabled, 1 roll/pitch, 2 roll/pitch/yaw
N_PARAMS = 46

# ---- state vector layout: the outer loop's (fcs/position_loop.py), then the rates --------------
S_RATE_INT = N_OUTER_STATE  # rate integrals roll, pitch, yaw (normalised torque)
S_GYRO_LP = 13  # 3 x 2 delay elements of the rate low-pass
S_DGYRO_LP = 19  # 3 x 2 delay elements of the rate-derivative low-pass
S_RATE_PREV = 25  # previous raw rates [rad/s]
N_STATE = 28

# PX4's RateControl i_factor denominator, radians(400 deg/s)
_I_FACTOR_RATE = math.radians(400.0)


def _deg(v: float) -> float:
    return math.radians(v)


#: PX4 parameter name -> (dataclass field, index within a per-axis tuple or -1, scale from PX4's
#: unit to SI, lower bound, upper bound, whether the bounds are open, PX4 unit). ``(lo, hi)`` are in
#: PX4's unit.
PX4_GAIN_SPEC: dict[str, tuple[str, int, float, float, float, bool, str]] = {
    "MPC_XY_P": ("pos_p_xy", -1, 1.0, 0.0, math.inf, False, "1/s"),
    "MPC_Z_P": ("pos_p_z", -1, 1.0, 0.0, math.inf, False, "1/s"),
    "MPC_XY_VEL_P_ACC": ("vel_p_xy", -1, 1.0, 0.0, math.inf, False, "1/s"),
    "MPC_XY_VEL_I_ACC": ("vel_i_xy", -1, 1.0, 0.0, math.inf, False, "1/s^2"),
    "MPC_XY_VEL_D_ACC": ("vel_d_xy", -1, 1.0, 0.0, math.inf, False, "-"),
    "MPC_Z_VEL_P_ACC": ("vel_p_z", -1, 1.0, 0.0, math.inf, False, "1/s"),
    "MPC_Z_VEL_I_ACC": ("vel_i_z", -1, 1.0, 0.0, math.inf, False, "1/s^2"),
    "MPC_Z_VEL_D_ACC": ("vel_d_z", -1, 1.0, 0.0, math.inf, False, "-"),
    "MPC_XY_VEL_MAX": ("vel_max_xy_m_s", -1, 1.0, 0.0, math.inf, True, "m/s"),
    "MPC_Z_VEL_MAX_UP": ("vel_max_up_m_s", -1, 1.0, 0.0, math.inf, True, "m/s"),
    "MPC_Z_VEL_MAX_DN": ("vel_max_down_m_s", -1, 1.0, 0.0, math.inf, True, "m/s"),
    "MPC_VELD_LP": ("vel_deriv_cutoff_hz", -1, 1.0, 0.0, math.inf, True, "Hz"),
    "MPC_TILTMAX_AIR": ("tilt_max_rad", -1, _deg(1.0), 0.0, 90.0, True, "deg"),
    "MPC_THR_MIN": ("thr_min", -1, 1.0, 0.0, 1.0, False, "-"),
    "MPC_THR_MAX": ("thr_max", -1, 1.0, 0.0, 1.0, False, "-"),
    "MPC_THR_HOVER": ("thr_hover", -1, 1.0, 0.0, 1.0, True, "-"),
    "MPC_THR_XY_MARG": ("thr_xy_margin", -1, 1.0, 0.0, 1.0, False, "-"),
    "MC_ROLL_P": ("att_p", 0, 1.0, 0.0, math.inf, False, "1/s"),
    "MC_PITCH_P": ("att_p", 1, 1.0, 0.0, math.inf, False, "1/s"),
    "MC_YAW_P": ("att_p", 2, 1.0, 0.0, math.inf, False, "1/s"),
    "MC_YAW_WEIGHT": ("yaw_weight", -1, 1.0, 0.0, 1.0, False, "-"),
    "MC_ROLLRATE_MAX": ("rate_max_rad_s", 0, _deg(1.0), 0.0, math.inf, True, "deg/s"),
    "MC_PITCHRATE_MAX": ("rate_max_rad_s", 1, _deg(1.0), 0.0, math.inf, True, "deg/s"),
    "MC_YAWRATE_MAX": ("rate_max_rad_s", 2, _deg(1.0), 0.0, math.inf, True, "deg/s"),
    "MC_ROLLRATE_P": ("rate_p", 0, 1.0, 0.0, math.inf, False, "1/(rad/s)"),
    "MC_ROLLRATE_I": ("rate_i", 0, 1.0, 0.0, math.inf, False, "1/rad"),
    "MC_ROLLRATE_D": ("rate_d", 0, 1.0, 0.0, math.inf, False, "1/(rad/s^2)"),
    "MC_ROLLRATE_FF": ("rate_ff", 0, 1.0, 0.0, math.inf, False, "1/(rad/s)"),
    "MC_ROLLRATE_K": ("rate_k", 0, 1.0, 0.0, math.inf, False, "-"),
    "MC_PITCHRATE_P": ("rate_p", 1, 1.0, 0.0, math.inf, False, "1/(rad/s)"),
    "MC_PITCHRATE_I": ("rate_i", 1, 1.0, 0.0, math.inf, False, "1/rad"),
    "MC_PITCHRATE_D": ("rate_d", 1, 1.0, 0.0, math.inf, False, "1/(rad/s^2)"),
    "MC_PITCHRATE_FF": ("rate_ff", 1, 1.0, 0.0, math.inf, False, "1/(rad/s)"),
    "MC_PITCHRATE_K": ("rate_k", 1, 1.0, 0.0, math.inf, False, "-"),
    "MC_YAWRATE_P": ("rate_p", 2, 1.0, 0.0, math.inf, False, "1/(rad/s)"),
    "MC_YAWRATE_I": ("rate_i", 2, 1.0, 0.0, math.inf, False, "1/rad"),
    "MC_YAWRATE_D": ("rate_d", 2, 1.0, 0.0, math.inf, False, "1/(rad/s^2)"),
    "MC_YAWRATE_FF": ("rate_ff", 2, 1.0, 0.0, math.inf, False, "1/(rad/s)"),
    "MC_YAWRATE_K": ("rate_k", 2, 1.0, 0.0, math.inf, False, "-"),
    "MC_RR_INT_LIM": ("rate_int_lim", 0, 1.0, 0.0, math.inf, False, "-"),
    "MC_PR_INT_LIM": ("rate_int_lim", 1, 1.0, 0.0, math.inf, False, "-"),
    "MC_YR_INT_LIM": ("rate_int_lim", 2, 1.0, 0.0, math.inf, False, "-"),
    "IMU_GYRO_CUTOFF": ("gyro_cutoff_hz", -1, 1.0, 0.0, math.inf, False, "Hz (0 = off)"),
    "IMU_DGYRO_CUTOFF": ("dgyro_cutoff_hz", -1, 1.0, 0.0, math.inf, False, "Hz (0 = off)"),
}
#: every accepted key of ``[controller.gains]``
PX4_PARAMS: tuple[str, ...] = (*PX4_GAIN_SPEC, "MC_AIRMODE")


@dataclass
class PidConfig:
    """The cascade's settings in SI units (radians); defaults are PX4 v1.14's.

    Each field corresponds to PX4 parameters (in brackets); per-axis tuples are (roll, pitch,
    yaw) or as named. :meth:`from_dict` takes PX4 names and PX4 units (degrees, deg/s).

    Attributes:
        pos_p_xy, pos_p_z: position P gains [1/s] (MPC_XY_P, MPC_Z_P).
        vel_p_xy, vel_i_xy, vel_d_xy: horizontal velocity PID [1/s, 1/s^2, -]
            (MPC_XY_VEL_P_ACC, MPC_XY_VEL_I_ACC, MPC_XY_VEL_D_ACC).
        vel_p_z, vel_i_z, vel_d_z: vertical velocity PID (MPC_Z_VEL_*_ACC).
        vel_max_xy_m_s, vel_max_up_m_s, vel_max_down_m_s: velocity-setpoint limits [m/s]
            (MPC_XY_VEL_MAX, MPC_Z_VEL_MAX_UP, MPC_Z_VEL_MAX_DN).
        vel_deriv_cutoff_hz: low-pass on the velocity derivative of the D term [Hz] (MPC_VELD_LP).
        tilt_max_rad: tilt limit [rad] (MPC_TILTMAX_AIR, in degrees in PX4).
        thr_min, thr_max: collective thrust limits, normalised to 4 K_p Omega_max^2
            (MPC_THR_MIN, MPC_THR_MAX).
        thr_hover: normalised hover thrust (MPC_THR_HOVER); None: m g / (4 K_p Omega_max^2) of the
            nominal airframe, which PX4's hover-thrust estimator would converge to.
        thr_xy_margin: horizontal thrust kept in reserve under vertical priority (MPC_THR_XY_MARG).
        att_p: attitude P gains roll, pitch, yaw [1/s] (MC_ROLL_P, MC_PITCH_P, MC_YAW_P).
        yaw_weight: weight of yaw against roll/pitch (MC_YAW_WEIGHT).
        rate_max_rad_s: rate-setpoint limits [rad/s] (MC_*RATE_MAX, deg/s in PX4).
        rate_p, rate_i, rate_d, rate_ff, rate_k: rate PID in normalised torque per rad/s, per rad,
            per rad/s^2; feed-forward; the overall gain K multiplying P, I and D (MC_*RATE_*).
        rate_int_lim: rate-integral clamp, normalised torque (MC_RR_INT_LIM, MC_PR_INT_LIM,
            MC_YR_INT_LIM).
        gyro_cutoff_hz, dgyro_cutoff_hz: 2nd-order low-pass on the rates and on their derivative
            [Hz], 0 = off (IMU_GYRO_CUTOFF, IMU_DGYRO_CUTOFF).
        airmode: 0 disabled, 1 roll/pitch, 2 roll/pitch/yaw (MC_AIRMODE).
    """

    pos_p_xy: float = 0.95
    pos_p_z: float = 1.0
    vel_p_xy: float = 1.8
    vel_i_xy: float = 0.4
    vel_d_xy: float = 0.2
    vel_p_z: float = 4.0
    vel_i_z: float = 2.0
    vel_d_z: float = 0.0
    vel_max_xy_m_s: float = 12.0
    vel_max_up_m_s: float = 3.0
    vel_max_down_m_s: float = 1.5
    vel_deriv_cutoff_hz: float = 5.0
    tilt_max_rad: float = math.radians(45.0)
    thr_min: float = 0.05
    thr_max: float = 1.0
    thr_hover: float | None = None
    thr_xy_margin: float = 0.3
    att_p: tuple[float, float, float] = (6.5, 6.5, 2.8)
    yaw_weight: float = 0.4
    rate_max_rad_s: tuple[float, float, float] = (
        math.radians(220.0),
        math.radians(220.0),
        math.radians(200.0),
    )
    rate_p: tuple[float, float, float] = (0.15, 0.15, 0.2)
    rate_i: tuple[float, float, float] = (0.2, 0.2, 0.1)
    rate_d: tuple[float, float, float] = (0.003, 0.003, 0.0)
    rate_ff: tuple[float, float, float] = (0.0, 0.0, 0.0)
    rate_k: tuple[float, float, float] = (1.0, 1.0, 1.0)
    rate_int_lim: tuple[float, float, float] = (0.3, 0.3, 0.3)
    gyro_cutoff_hz: float = 40.0
    dgyro_cutoff_hz: float = 30.0
    airmode: int = 0

    def pack(self) -> np.ndarray:
        """The flat ``float64`` parameter vector :func:`pid_step` reads (layout ``K_*``)."""
        p = np.zeros(N_PARAMS)
        p[K_POS_P : K_POS_P + 3] = (self.pos_p_xy, self.pos_p_xy, self.pos_p_z)
        p[K_VEL_P : K_VEL_P + 3] = (self.vel_p_xy, self.vel_p_xy, self.vel_p_z)
        p[K_VEL_I : K_VEL_I + 3] = (self.vel_i_xy, self.vel_i_xy, self.vel_i_z)
        p[K_VEL_D : K_VEL_D + 3] = (self.vel_d_xy, self.vel_d_xy, self.vel_d_z)
        p[K_VEL_MAX : K_VEL_MAX + 3] = (
            self.vel_max_xy_m_s,
            self.vel_max_up_m_s,
            self.vel_max_down_m_s,
        )
        p[K_VELD_LP] = self.vel_deriv_cutoff_hz
        p[K_TILT] = self.tilt_max_rad
        p[K_THR_MIN] = self.thr_min
        p[K_THR_MAX] = self.thr_max
        p[K_THR_HOVER] = 0.0 if self.thr_hover is None else self.thr_hover
        p[K_THR_XY_MARG] = self.thr_xy_margin
        p[K_ATT_P : K_ATT_P + 3] = self.att_p
        p[K_YAW_W] = self.yaw_weight
        p[K_RATE_MAX : K_RATE_MAX + 3] = self.rate_max_rad_s
        k = np.asarray(self.rate_k, dtype=float)
        p[K_RATE_P : K_RATE_P + 3] = k * np.asarray(self.rate_p)
        p[K_RATE_I : K_RATE_I + 3] = k * np.asarray(self.rate_i)
        p[K_RATE_D : K_RATE_D + 3] = k * np.asarray(self.rate_d)
        p[K_RATE_FF : K_RATE_FF + 3] = self.rate_ff
        p[K_RATE_INT_LIM : K_RATE_INT_LIM + 3] = self.rate_int_lim
        p[K_GYRO_LP] = self.gyro_cutoff_hz
        p[K_DGYRO_LP] = self.dgyro_cutoff_hz
        p[K_AIRMODE] = self.airmode
        return p

    def to_px4(self) -> dict[str, float]:
        """The settings as PX4 parameters in PX4's units (degrees), e.g. for reports."""
        out: dict[str, float] = {}
        for key, (name, idx, scale, *_rest) in PX4_GAIN_SPEC.items():
            v = getattr(self, name)
            if v is None:
                continue
            out[key] = (v if idx < 0 else v[idx]) / scale
        out["MC_AIRMODE"] = self.airmode
        return out


def torque_scales(P: np.ndarray) -> tuple[float, float, float, float]:
    """Physical inputs per normalised unit for the packed airframe P (see the module docstring).

    Returns:
        (U1 [N] per unit thrust, U2 = U3 [N] per unit roll/pitch torque, the roll/pitch torque
        d U2 [N m] per unit, U4 [N m] per unit yaw torque).
    """
    w2 = P[P_WMAX] ** 2
    u2 = math.sqrt(2.0) * P[P_KP] * w2
    return 4.0 * P[P_KP] * w2, u2, P[P_D] * u2, 4.0 * P[P_KD] * w2


# =================================================================================================
# the step
# =================================================================================================
@njit(**JIT_OPTIONS)
def pid_step(
    dt: float,
    y: np.ndarray,
    est: np.ndarray,
    ref: np.ndarray,
    P_nom: np.ndarray,
    om_prev: float,
    params: np.ndarray,
    state: np.ndarray,
    U: np.ndarray,
    out: np.ndarray,
) -> None:
    """One tick of the PX4-style cascade: commanded U = (U1 [N], U2 [N], U3 [N], U4 [N m]).

    Args:
        dt: tick [s].
        y: raw measurement (eq. 16), 12; the only state input.
        est: the observer's estimate vector; ignored (the baseline flies on raw measurements).
        ref: packed reference row (``reference.REF_*``): position, velocity and acceleration
            [m, m/s, m/s^2] are used, plus yaw and yaw rate [rad, rad/s].
        P_nom: packed nominal airframe (m, g, K_p, K_d, Omega_max are used).
        om_prev: Omega bar of the previous tick; ignored.
        params: :meth:`PidConfig.pack`.
        state: N_STATE floats, zeros at start; integrators and filters.
        U: receives the commanded inputs (already within the rotor limits).
        out: receives phi_d, theta_d, psi_d [rad] in out[0:3]; the rest is zeroed.
    """
    # ---------------------------------------------------------------- first tick: initialise
    gb0, gb1, gb2, ga1, ga2 = lp2p_coeffs(params[K_GYRO_LP], dt)
    db0, db1, db2, da1, da2 = lp2p_coeffs(params[K_DGYRO_LP], dt)
    first = state[S_INIT] < 0.5
    if first:
        position_loop_reset(y, state)
        for j in range(3):
            state[S_RATE_INT + j] = 0.0
            state[S_RATE_PREV + j] = y[1 + 2 * j]
            lp2p_reset(state, S_GYRO_LP + 2 * j, y[1 + 2 * j], ga1, ga2)
            lp2p_reset(state, S_DGYRO_LP + 2 * j, 0.0, da1, da2)
        state[S_INIT] = 1.0

    tn, R, qd = thrust_setpoint(dt, y, ref, P_nom, params, state, first)
    psi_sp = ref[15]
    eta_sp = rate_setpoint(y, qd, ref, params)

    # ---------------------------------------------------------------- rate PID (RateControl)
    torque = np.empty(3)
    rate_err = np.empty(3)
    for j in range(3):
        w_raw = y[1 + 2 * j]
        w = lp2p_apply(state, S_GYRO_LP + 2 * j, w_raw, gb0, gb1, gb2, ga1, ga2)
        wd_raw = 0.0 if first else (w_raw - state[S_RATE_PREV + j]) / dt
        state[S_RATE_PREV + j] = w_raw
        wd = lp2p_apply(state, S_DGYRO_LP + 2 * j, wd_raw, db0, db1, db2, da1, da2)
        e = eta_sp[j] - w
        rate_err[j] = e
        torque[j] = (
            params[K_RATE_P + j] * e
            + state[S_RATE_INT + j]
            - params[K_RATE_D + j] * wd
            + params[K_RATE_FF + j] * eta_sp[j]
        )

    # ---------------------------------------------------------------- allocation
    u = np.empty(4)
    allocated = np.empty(4)
    allocate(tn, torque, int(params[K_AIRMODE]), u, allocated)

    # integral: frozen in the saturated direction, i_factor, clamp (RateControl::updateIntegral)
    for j in range(3):
        e = rate_err[j]
        unalloc = torque[j] - allocated[j]
        if unalloc > 1e-9:
            e = min(e, 0.0)
        elif unalloc < -1e-9:
            e = max(e, 0.0)
        fi = e / _I_FACTOR_RATE
        fi = max(0.0, 1.0 - fi * fi)
        ri = state[S_RATE_INT + j] + fi * params[K_RATE_I + j] * e * dt
        if math.isfinite(ri):
            lim = params[K_RATE_INT_LIM + j]
            state[S_RATE_INT + j] = min(max(ri, -lim), lim)

    # ---------------------------------------------------------------- physical inputs (eq. 2)
    rotor_inputs(u, P_nom, U)
    for j in range(out.shape[0]):
        out[j] = 0.0
    desired_angles(R, psi_sp, out)


# ---- the cascade as a plug-in -------------------------------------------------------------------
def _defaults_px4() -> dict[str, float]:
    d = PidConfig().to_px4()
    d["MPC_THR_HOVER"] = 0.0  # 0: from the airframe (what PX4's hover-thrust estimator finds)
    return d


_DEFAULT_PX4 = _defaults_px4()
#: the cascade's gains: PX4's parameter names (also on the vehicle), in PX4's units (degrees,
#: deg/s), PX4 v1.14's defaults; MPC_THR_HOVER 0 means m g / (4 K_p Omega_max^2) of the nominal
#: airframe
PID_GAINS: tuple[Gain, ...] = (
    *(
        Gain(
            name,
            _DEFAULT_PX4[name],
            lo,
            hi,
            unit,
            f"PX4 {name}",
            min_exclusive=open_ and name != "MPC_THR_HOVER",
            max_exclusive=open_,
            param=name,
        )
        for name, (_field, _idx, _scale, lo, hi, open_, unit) in PX4_GAIN_SPEC.items()
    ),
    Gain("MC_AIRMODE", 0, 0, 2, "", "PX4 MC_AIRMODE: 0 off, 1 roll/pitch, 2 roll/pitch/yaw",
         integer=True, param="MC_AIRMODE"),
)  # fmt: skip


def config_from_px4(values: Mapping[str, float]) -> PidConfig:
    """The :class:`PidConfig` for gain values in PX4's names and units (:data:`PID_GAINS`)."""
    cfg = PidConfig()
    for key, (name, idx, scale, *_rest) in PX4_GAIN_SPEC.items():
        v = float(values[key]) * scale
        if key == "MPC_THR_HOVER" and v == 0.0:
            continue  # from the airframe
        if idx < 0:
            setattr(cfg, name, v)
        else:
            t = list(getattr(cfg, name))
            t[idx] = v
            setattr(cfg, name, tuple(t))
    cfg.airmode = int(values["MC_AIRMODE"])
    return cfg


def _check(values: Mapping[str, float]) -> tuple[str, str, str] | None:
    """The rules between the thrust gains (as PX4's own checks)."""
    lo, hi, hover = values["MPC_THR_MIN"], values["MPC_THR_MAX"], values["MPC_THR_HOVER"]
    if lo >= hi:
        return (
            "MPC_THR_MIN",
            f"MPC_THR_MIN {lo:g} >= MPC_THR_MAX {hi:g}",
            "MPC_THR_MIN < MPC_THR_MAX",
        )
    if hover != 0.0 and not lo < hover < hi:
        between = "a value between MPC_THR_MIN and MPC_THR_MAX (or 0: from the airframe)"
        return "MPC_THR_HOVER", f"got {hover:g}", between
    return None


@njit(**JIT_OPTIONS)
def pid_controller_step(
    k: int,
    dt: float,
    y: np.ndarray,
    est: np.ndarray,
    ref: np.ndarray,
    P_nom: np.ndarray,
    om_prev: float,
    params: np.ndarray,
    state: np.ndarray,
    U: np.ndarray,
    out: np.ndarray,
) -> None:
    """:func:`pid_step` with the controller plug-in signature (tick k is not used)."""
    pid_step(dt, y, est, ref, P_nom, om_prev, params, state, U, out)


PID = ControllerPlugin(
    name="pid",
    summary="PX4-style cascaded PID with PX4's default gains on the raw measurements",
    gains=PID_GAINS,
    state_size=N_STATE,
    internals=("phi_d", "theta_d", "psi_d"),
    step=pid_controller_step,
    pack=lambda values: config_from_px4(values).pack(),
    check=_check,
    compared=True,
)

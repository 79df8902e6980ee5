"""``indi``: incremental nonlinear dynamic inversion for attitude (Smeur, Chu and de Visser 2016;
Sun et al. 2020) under the PX4 cascade's outer loop (docs/indi.md).

The outer loop (fcs/position_loop.py, shared with the PID) gives the collective thrust and the
Euler-angle rate setpoint; INDI's own rate gain turns the rate error into the desired angular
acceleration nu (eq. I2), and the incremental law (eq. I5) adds G^-1 (nu - eta_ddot_f) to the
filtered inputs applied over the previous tick, eta_ddot_f being the filtered measured rate
differentiated (eq. I3) and both filtered by the same low-pass (eq. I4). It reads the raw
measurement and ignores the observer: no fault estimate is needed.
"""

from __future__ import annotations

import math
from collections.abc import Mapping

import numpy as np
from numba import njit

from firmware_sim.fcs.allocation import allocate, rotor_inputs
from firmware_sim.fcs.lowpass import lp2p_apply, lp2p_coeffs, lp2p_reset
from firmware_sim.fcs.pid import PID, PID_GAINS, config_from_px4
from firmware_sim.fcs.plugin import ControllerPlugin, Gain
from firmware_sim.fcs.position_loop import (
    K_ATT_P,
    K_RATE_MAX,
    K_YAW_W,
    N_OUTER_PARAMS,
    N_OUTER_STATE,
    S_INIT,
    desired_angles,
    position_loop_reset,
    rate_setpoint,
    thrust_setpoint,
)
from firmware_sim.jit_options import JIT_OPTIONS
from firmware_sim.model.airframe import P_B1, P_KD, P_KP, P_WMAX

# ---- parameter vector layout: the outer loop's (fcs/position_loop.py), then INDI's ---------------
K_RATE_K = N_OUTER_PARAMS  # roll, pitch, yaw: rate error -> angular acceleration [1/s]
K_FILTER_HZ = 31  # cutoff of the low-pass on the rates and on the inputs [Hz]
K_AIRMODE = 32  # MC_AIRMODE of the allocation: 0 disabled, 1 roll/pitch, 2 roll/pitch/yaw
N_PARAMS = 33

# ---- state vector layout: the outer loop's, then INDI's -----------------------------------------
S_RATE_LP = N_OUTER_STATE  # 3 x 2 delay elements of the low-pass on the measured rates
S_INPUT_LP = 16  # 3 x 2 delay elements of the same low-pass on the applied U2, U3, U4
S_RATE_F = 22  # the previous tick's filtered rates [rad/s]
S_APPLIED = 25  # U2 [N], U3 [N], U4 [N m] the rotors produced over the previous tick
N_STATE = 28

_SQRT2 = math.sqrt(2.0)
#: what INDI reports after the desired angles: eq. I2's nu, eq. I3's filtered angular
#: acceleration and the Euler-angle rate setpoint of the attitude P
INTERNALS = (
    "phi_d", "theta_d", "psi_d",
    "nu_phi", "nu_theta", "nu_psi",
    "phi_ddot_f", "theta_ddot_f", "psi_ddot_f",
    "phi_dot_sp", "theta_dot_sp", "psi_dot_sp",
)  # fmt: skip


@njit(**JIT_OPTIONS)
def angular_acceleration(
    state: np.ndarray, j: int, rate: float, dt: float, coeffs: tuple, first: bool
) -> tuple[float, float]:
    """Eq. I3 on axis j: the measured rate [rad/s] low-passed (eq. I4) and the filtered rate
    differentiated by a backward difference over the tick dt [s] (0 on the first tick).

    Returns (the filtered rate [rad/s], its derivative [rad/s^2])."""
    b0, b1, b2, a1, a2 = coeffs
    w_f = lp2p_apply(state, S_RATE_LP + 2 * j, rate, b0, b1, b2, a1, a2)
    wd_f = 0.0 if first else (w_f - state[S_RATE_F + j]) / dt
    state[S_RATE_F + j] = w_f
    return w_f, wd_f


@njit(**JIT_OPTIONS)
def indi_step(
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
    """One tick of INDI under the PX4 outer loop: commanded U = (U1 [N], U2 [N], U3 [N],
    U4 [N m]), within the rotor limits (eq. I1-I6 of docs/indi.md).

    Args:
        k: tick (not used). dt: tick [s].
        y: raw measurement (eq. 16); the only state input.
        est: the observer's estimate vector; ignored (INDI needs no fault estimate).
        ref: packed reference row (position, velocity, acceleration, yaw and yaw rate).
        P_nom: packed nominal airframe: G = diag(b1, b2, b3) of eq. 15 and K_p, K_d, Omega_max.
        om_prev: Omega bar of the previous tick; not used (its gyroscopic term a3 Omega bar
            theta_dot is part of what the measured angular acceleration already contains).
        params: :data:`INDI`'s packed gains (layout ``K_*``). state: :data:`N_STATE` floats,
            zeros at start.
        U: receives the commanded inputs. out: receives :data:`INTERNALS`.
    """
    kp = P_nom[P_KP]
    kd = P_nom[P_KD]
    w2max = P_nom[P_WMAX] * P_nom[P_WMAX]
    coeffs = lp2p_coeffs(params[K_FILTER_HZ], dt)
    a1 = coeffs[3]
    a2 = coeffs[4]
    first = state[S_INIT] < 0.5
    if first:  # at rest on the measurement, no torque applied before the first tick
        position_loop_reset(y, state)
        for j in range(3):
            lp2p_reset(state, S_RATE_LP + 2 * j, y[1 + 2 * j], a1, a2)
            lp2p_reset(state, S_INPUT_LP + 2 * j, 0.0, a1, a2)
            state[S_RATE_F + j] = y[1 + 2 * j]
            state[S_APPLIED + j] = 0.0
        state[S_INIT] = 1.0

    tn, R, qd = thrust_setpoint(dt, y, ref, P_nom, params, state, first)
    eta_sp = rate_setpoint(y, qd, ref, params)

    # eq. I2-I5 per axis: U_j = U_f,j + (nu_j - eta_ddot_f,j) / b_j
    b0, b1, b2 = coeffs[0], coeffs[1], coeffs[2]
    u_cmd = np.empty(3)
    for j in range(3):
        w_f, wd_f = angular_acceleration(state, j, y[1 + 2 * j], dt, coeffs, first)
        u_f = lp2p_apply(state, S_INPUT_LP + 2 * j, state[S_APPLIED + j], b0, b1, b2, a1, a2)
        nu = params[K_RATE_K + j] * (eta_sp[j] - w_f)
        u_cmd[j] = u_f + (nu - wd_f) / P_nom[P_B1 + j]
        out[3 + j] = nu
        out[6 + j] = wd_f
        out[9 + j] = eta_sp[j]

    # eq. I6: PX4's allocation on the normalised torques, then the inputs the rotors produce
    torque = np.empty(3)
    torque[0] = u_cmd[0] / (_SQRT2 * kp * w2max)
    torque[1] = u_cmd[1] / (_SQRT2 * kp * w2max)
    torque[2] = u_cmd[2] / (4.0 * kd * w2max)
    u = np.empty(4)
    allocated = np.empty(4)
    allocate(tn, torque, int(params[K_AIRMODE]), u, allocated)
    rotor_inputs(u, P_nom, U)
    for j in range(3):
        state[S_APPLIED + j] = U[1 + j]
    for j in range(12, out.shape[0]):
        out[j] = 0.0
    desired_angles(R, ref[15], out)


# ---- the declaration ----------------------------------------------------------------------------
#: the outer loop's gains: the PID's own PX4 MPC_* parameters (same loop, same names and units)
OUTER_GAINS: tuple[Gain, ...] = tuple(
    g for g in PID_GAINS if g.name.startswith("MPC_") or g.name == "MC_AIRMODE"
)
_AXES = ("ROLL", "PITCH", "YAW")


def _own(name: str, default: float, lo: float, hi: float, unit: str, description: str) -> Gain:
    """One of INDI's own gains; the scenario key is the vehicle's parameter name (as the PID's
    PX4 names are); a lower bound of 0 is open for the limits and the filter."""
    return Gain(name, default, lo, hi, unit, description, param=name,
                min_exclusive=name.endswith(("_MAX", "_HZ")))  # fmt: skip


_RATE_MAX_DEFAULT = (math.radians(220.0), math.radians(220.0), math.radians(200.0))
#: INDI's own gains, SI units (radians)
INDI_OWN_GAINS: tuple[Gain, ...] = (
    *(
        _own(f"INDI_{a}_P", p, 0.0, 100.0, "1/s",
             f"{a.lower()} attitude P: attitude error -> rate setpoint")
        for a, p in zip(_AXES, (8.0, 8.0, 2.8), strict=True)
    ),
    _own("INDI_YAW_WEIGHT", 0.4, 0.0, 1.0, "-",
         "weight of yaw against roll and pitch in the attitude P (as MC_YAW_WEIGHT)"),
    *(
        _own(f"INDI_{a}R_MAX", v, 0.0, 50.0, "rad/s", f"{a.lower()} rate setpoint limit")
        for a, v in zip(_AXES, _RATE_MAX_DEFAULT, strict=True)
    ),
    *(
        _own(f"INDI_{a}R_K", v, 0.0, 1000.0, "1/s",
             f"{a.lower()} rate error -> desired angular acceleration nu (eq. I2)")
        for a, v in zip(_AXES, (40.0, 40.0, 10.0), strict=True)
    ),
    _own("INDI_FILT_HZ", 25.0, 0.0, 200.0, "Hz",
         "cutoff of the 2nd-order Butterworth low-pass on the rates and the inputs (eq. I4)"),
)  # fmt: skip
INDI_GAINS: tuple[Gain, ...] = (*OUTER_GAINS, *INDI_OWN_GAINS)


def pack_indi(values: Mapping[str, float]) -> np.ndarray:
    """The parameter vector :func:`indi_step` reads: the outer loop packed as the PID packs it
    (PX4 units to SI), then INDI's own gains."""
    pid_values = {**PID.default_values(), **{g.name: values[g.name] for g in OUTER_GAINS}}
    p = np.zeros(N_PARAMS)
    p[:N_OUTER_PARAMS] = config_from_px4(pid_values).pack()[:N_OUTER_PARAMS]
    for j, a in enumerate(_AXES):
        p[K_ATT_P + j] = values[f"INDI_{a}_P"]
        p[K_RATE_MAX + j] = values[f"INDI_{a}R_MAX"]
        p[K_RATE_K + j] = values[f"INDI_{a}R_K"]
    p[K_YAW_W] = values["INDI_YAW_WEIGHT"]
    p[K_FILTER_HZ] = values["INDI_FILT_HZ"]
    p[K_AIRMODE] = values["MC_AIRMODE"]
    return p


INDI = ControllerPlugin(
    name="indi",
    summary="incremental nonlinear dynamic inversion (attitude) under the PX4 outer loop",
    gains=INDI_GAINS,
    state_size=N_STATE,
    internals=INTERNALS,
    step=indi_step,
    pack=pack_indi,
    check=PID.check,
    param_prefix="INDI",
    compared=True,
)

"""PX4's control allocation for the '+' quad of eq. 2: the normalised pseudo-inverse and
sequential desaturation (``ControlAllocationSequentialDesaturation``, MC_AIRMODE); docs/pid.md.
"""

from __future__ import annotations

import math

import numpy as np
from numba import njit

from firmware_sim.jit_options import JIT_OPTIONS
from firmware_sim.model.airframe import P_KD, P_KP, P_WMAX

_SQRT1_2 = math.sqrt(0.5)


@njit(**JIT_OPTIONS)
def desat_gain(vec: np.ndarray, u: np.ndarray, umin: float, umax: float) -> float:
    """PX4 ``computeDesaturationGain``: the shift along vec that best removes saturation."""
    k_min = 0.0
    k_max = 0.0
    for i in range(4):
        if abs(vec[i]) < 0.2:
            continue
        if u[i] < umin:
            k = (umin - u[i]) / vec[i]
            k_min = min(k_min, k)
            k_max = max(k_max, k)
        if u[i] > umax:
            k = (umax - u[i]) / vec[i]
            k_min = min(k_min, k)
            k_max = max(k_max, k)
    return k_min + k_max


@njit(**JIT_OPTIONS)
def desaturate(u: np.ndarray, vec: np.ndarray, umin: float, umax: float, reduce_only: bool) -> None:
    """PX4 ``desaturateActuators`` (two passes, the second at half gain). ``reduce_only``: for the
    thrust column (positive here, Z up), never raise thrust to desaturate."""
    g = desat_gain(vec, u, umin, umax)
    if reduce_only and g > 0.0:
        return
    for i in range(4):
        u[i] += g * vec[i]
    g = 0.5 * desat_gain(vec, u, umin, umax)
    for i in range(4):
        u[i] += g * vec[i]


# normalised allocation columns for the '+' rotor layout of eq. 2 (rotor order 1..4): PX4's
# pseudo-inverse of the effectiveness matrix after updateControlAllocationMatrixScale
_MIX_ROLL = np.array([-_SQRT1_2, 0.0, _SQRT1_2, 0.0])
_MIX_PITCH = np.array([0.0, -_SQRT1_2, 0.0, _SQRT1_2])
_MIX_YAW = np.array([1.0, -1.0, 1.0, -1.0])
_MIX_THRUST = np.array([1.0, 1.0, 1.0, 1.0])


@njit(**JIT_OPTIONS)
def allocate(
    thrust: float, torque: np.ndarray, airmode: int, u: np.ndarray, allocated: np.ndarray
) -> None:
    """PX4 sequential-desaturation allocation for the '+' quad of eq. 2.

    Args:
        thrust: normalised collective thrust (1 = 4 K_p Omega_max^2).
        torque: normalised roll, pitch, yaw torques (3).
        airmode: MC_AIRMODE (0, 1, 2).
        u: receives the rotor commands u_i = Omega_i^2 / Omega_max^2, clipped to [0, 1] (4).
        allocated: receives the (roll, pitch, yaw, thrust) that u produces, normalised (4).
    """
    mr = _MIX_ROLL
    mp = _MIX_PITCH
    my = _MIX_YAW
    mt = _MIX_THRUST
    for i in range(4):
        u[i] = mr[i] * torque[0] + mp[i] * torque[1] + mt[i] * thrust
    if airmode == 2:
        for i in range(4):
            u[i] += my[i] * torque[2]
        desaturate(u, mt, 0.0, 1.0, False)
        desaturate(u, my, 0.0, 1.0, False)
    else:
        if airmode == 1:
            desaturate(u, mt, 0.0, 1.0, False)
        else:
            desaturate(u, mt, 0.0, 1.0, True)
            desaturate(u, mr, 0.0, 1.0, False)
            desaturate(u, mp, 0.0, 1.0, False)
        # yaw mixed independently, with 15 % headroom above full thrust, then thrust reduced
        for i in range(4):
            u[i] += my[i] * torque[2]
        desaturate(u, my, 0.0, 1.15, False)
        desaturate(u, mt, 0.0, 1.0, True)
    for i in range(4):
        u[i] = min(max(u[i], 0.0), 1.0)
    allocated[0] = (u[2] - u[0]) * _SQRT1_2
    allocated[1] = (u[3] - u[1]) * _SQRT1_2
    allocated[2] = 0.25 * (u[0] - u[1] + u[2] - u[3])
    allocated[3] = 0.25 * (u[0] + u[1] + u[2] + u[3])


@njit(**JIT_OPTIONS)
def rotor_inputs(u: np.ndarray, P: np.ndarray, U: np.ndarray) -> None:
    """Eq. 2 for normalised rotor commands u_i = Omega_i^2 / Omega_max^2 (4) of the packed
    airframe P: U receives (U1 [N], U2 [N], U3 [N], U4 [N m])."""
    kp = P[P_KP]
    kd = P[P_KD]
    w2max = P[P_WMAX] * P[P_WMAX]
    U[0] = kp * w2max * (u[0] + u[1] + u[2] + u[3])
    U[1] = kp * w2max * (u[2] - u[0])
    U[2] = kp * w2max * (u[3] - u[1])
    U[3] = kd * w2max * (u[0] - u[1] + u[2] - u[3])

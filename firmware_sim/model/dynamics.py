"""The quadrotor's nonlinear dynamics, eq. 1 written in the state-space form of eq. 15, and a
fixed-step RK4 integrator (inputs held over the step).

State (eq. 13): x = [phi, phi_dot, theta, theta_dot, psi, psi_dot, x, x_dot, y, y_dot, z, z_dot]
in the paper's frame (inertial X, Y, Z with Z up; radians, metres, seconds).

:func:`xdot` is the one place eq. 15 is written. The observer's split of the same equation into
``A x + B u + Phi(x, u)`` (eq. 16) is *derived* from it by :func:`linear_split` and :func:`phi`,
so the physics lives here once.

Friction: eq. 1 writes ``-K_fa phi_dot^2``, which brakes in one direction only. We use the
physical ``-K_fa phi_dot |phi_dot|`` (docs/paper-notes.md, M7).
"""

from __future__ import annotations

import math

import numpy as np
from numba import njit

from firmware_sim.jit_options import JIT_OPTIONS
from firmware_sim.model.airframe import P_A1, P_B1, P_G, P_M

N_STATE = 12
#: indices of the velocity rows (x2, x4, x6, x8, x10, x12) that receive additive accelerations
VEL_ROWS = np.array([1, 3, 5, 7, 9, 11])
#: the actuator-fault rows of eq. 15 (f_a1 -> x2, f_a2 -> x4, f_a3 -> x6, f_a4 -> x12)
FA_ROWS = np.array([1, 3, 5, 11])
STATE_NAMES = ("phi", "phi_dot", "theta", "theta_dot", "psi", "psi_dot",
               "x", "x_dot", "y", "y_dot", "z", "z_dot")  # fmt: skip


@njit(**JIT_OPTIONS)
def xdot(
    x: np.ndarray, U: np.ndarray, omega_bar: float, acc: np.ndarray, P: np.ndarray, out: np.ndarray
) -> None:
    """Eq. 15: time derivative of the 12-state vector.

    Args:
        x: state (eq. 13).
        U: inputs (U1 [N], U2 [N], U3 [N], U4 [N m]), as the rotors produce them.
        omega_bar: rotor unbalance speed of eq. 3 [rad/s].
        acc: additive accelerations on the velocity rows (x2, x4, x6, x8, x10, x12), i.e.
            F_a f_a + d0 in eq. 15 [rad/s^2 or m/s^2]. Parametric uncertainty (eq. 7) is not
            passed here: it arises from evaluating with the truth parameters.
        P: packed airframe parameters (``Airframe.pack``).
        out: receives dx/dt.
    """
    a1 = P[P_A1]
    a2 = P[P_A1 + 1]
    a3 = P[P_A1 + 2]
    a4 = P[P_A1 + 3]
    a5 = P[P_A1 + 4]
    a6 = P[P_A1 + 5]
    a7 = P[P_A1 + 6]
    a8 = P[P_A1 + 7]
    a9 = P[P_A1 + 8]
    a10 = P[P_A1 + 9]
    a11 = P[P_A1 + 10]
    b1 = P[P_B1]
    b2 = P[P_B1 + 1]
    b3 = P[P_B1 + 2]
    m = P[P_M]
    g = P[P_G]
    x2 = x[1]
    x4 = x[3]
    x6 = x[5]
    cphi = math.cos(x[0])
    sphi = math.sin(x[0])
    cth = math.cos(x[2])
    sth = math.sin(x[2])
    cpsi = math.cos(x[4])
    spsi = math.sin(x[4])
    u1m = U[0] / m
    out[0] = x2
    out[1] = a1 * x4 * x6 + a2 * x2 * abs(x2) + a3 * omega_bar * x4 + b1 * U[1] + acc[0]
    out[2] = x4
    out[3] = a4 * x2 * x6 + a5 * x4 * abs(x4) + a6 * omega_bar * x2 + b2 * U[2] + acc[1]
    out[4] = x6
    out[5] = a7 * x2 * x4 + a8 * x6 * abs(x6) + b3 * U[3] + acc[2]
    out[6] = x[7]
    out[7] = a9 * x[7] + (cphi * sth * cpsi + sphi * spsi) * u1m + acc[3]
    out[8] = x[9]
    out[9] = a10 * x[9] + (cphi * sth * spsi - sphi * cpsi) * u1m + acc[4]
    out[10] = x[11]
    out[11] = a11 * x[11] - g + cphi * cth * u1m + acc[5]


@njit(**JIT_OPTIONS)
def rk4_step(
    x: np.ndarray,
    U: np.ndarray,
    omega_bar: float,
    acc: np.ndarray,
    P: np.ndarray,
    dt: float,
    work: np.ndarray,
) -> None:
    """Advance ``x`` in place by one classical RK4 step of length dt [s], inputs held.

    ``work`` is scratch of shape (5, 12).
    """
    k1 = work[0]
    k2 = work[1]
    k3 = work[2]
    k4 = work[3]
    xt = work[4]
    xdot(x, U, omega_bar, acc, P, k1)
    for i in range(N_STATE):
        xt[i] = x[i] + 0.5 * dt * k1[i]
    xdot(xt, U, omega_bar, acc, P, k2)
    for i in range(N_STATE):
        xt[i] = x[i] + 0.5 * dt * k2[i]
    xdot(xt, U, omega_bar, acc, P, k3)
    for i in range(N_STATE):
        xt[i] = x[i] + dt * k3[i]
    xdot(xt, U, omega_bar, acc, P, k4)
    for i in range(N_STATE):
        x[i] += dt / 6.0 * (k1[i] + 2.0 * k2[i] + 2.0 * k3[i] + k4[i])


def linear_split(P: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
    """The (A, B) of eq. 16 under the split the observer uses (docs/paper-notes.md, O1).

    A holds the six ``p_dot = v`` chains and the linear translational drag a9, a10, a11;
    B maps U = (U1..U4) and holds only b1 U2, b2 U3, b3 U4 (U1 enters through Phi, which carries
    the whole thrust vector and -g). Everything else of eq. 15 is ``Phi`` (:func:`phi`).
    """
    A = np.zeros((12, 12))
    for i in range(6):
        A[2 * i, 2 * i + 1] = 1.0
    A[7, 7] = P[P_A1 + 8]
    A[9, 9] = P[P_A1 + 9]
    A[11, 11] = P[P_A1 + 10]
    B = np.zeros((12, 4))
    B[1, 1] = P[P_B1]
    B[3, 2] = P[P_B1 + 1]
    B[5, 3] = P[P_B1 + 2]
    return A, B


@njit(**JIT_OPTIONS)
def phi(
    x: np.ndarray,
    U: np.ndarray,
    omega_bar: float,
    P: np.ndarray,
    A: np.ndarray,
    B: np.ndarray,
    out: np.ndarray,
    zero6: np.ndarray,
) -> None:
    """Phi(x, u) of eq. 16: eq. 15 without faults and disturbance, minus ``A x + B u``.

    A and B come from :func:`linear_split` of the same P. ``out`` (12) receives Phi;
    ``zero6`` is a caller-owned vector of six zeros (the absent faults and disturbance), so the
    observer's 1 kHz step allocates nothing.
    """
    xdot(x, U, omega_bar, zero6, P, out)
    for i in range(12):
        s = 0.0
        for j in range(12):
            s += A[i, j] * x[j]
        for j in range(4):
            s += B[i, j] * U[j]
        out[i] -= s

"""The augmented-state Kalman filter fault estimator ``kf``: the classical baseline for the NUIO.

The faults are random-walk states beside the plant (22 states ``[x (12), f_a (4), f_s (6)]``, the
NUIO's estimate layout): an extended Kalman filter whose mean follows the nominal eq. 15 (one RK4
step, the plant's own integrator) and whose covariance and gain use the Jacobian at hover,
discretised exactly once per run (matrix exponential; Van Loan's method for the process noise).
The equations, the tuning and the observability of every fault channel are in docs/kf.md.

Units: SI (rad, m, s); f_a in acceleration units (rad/s^2, m/s^2), f_s in rad/s, m/s.
"""

from __future__ import annotations

import math
from collections.abc import Mapping

import numpy as np
import scipy.linalg as sla
from numba import njit

from firmware_sim.fcs.plugin import Gain, ObserverContext, ObserverPlugin
from firmware_sim.jit_options import JIT_OPTIONS
from firmware_sim.model.airframe import P_G, P_M
from firmware_sim.model.dynamics import FA_ROWS, VEL_ROWS, rk4_step, xdot

N_Z = 22  #: augmented state [x (12), f_a (4), f_s (6)]
N_Y = 12  #: measurement y = x + F_s f_s + v (eq. 16)
N_F = 10  #: fault states
_NN = N_Z * N_Z

# ---- the parameter vector ``prepare`` computes (shared by a batch) ---------------------------
K_QD = 0  #: Q_d (Van Loan, eq. KF-4), 22 x 22
K_R = _NN  #: the diagonal of R (12) [rad^2, (rad/s)^2, m^2, (m/s)^2]
K_P0 = K_R + N_Y  #: the diagonal of P_0 (22)
K_CFG = K_P0 + N_Z  #: [a, a / dt] of the fault-rate filter, the prediction (0 nonlinear, 1 linear)
K_GAM = K_CFG + 3  #: Gamma_d = int_0^dt expm(A s) ds B_z (22 x 4), the linear prediction's input
K_UH = K_GAM + N_Z * 4  #: U at hover (4) [N, N, N, N m]
#: Phi = expm(A dt) (eq. KF-3) by rows, sparse: 23 row starts, then the nonzeros' columns, then
#: their values (Phi of the hover model has 48 nonzeros of 484)
K_PHI = K_UH + 4

# ---- the per-vehicle state (zeroed before the first tick) --------------------------------------
S_FLAG = 0  #: 0 before the first tick, then 1
S_Z = 1  #: z_hat (22)
S_P = S_Z + N_Z  #: P (22 x 22), the posterior covariance
S_Q = S_P + _NN  #: the rate filter's state q (10)
S_T = S_Q + N_F  #: scratch: a 22 x 22 product
S_TH = S_T + _NN  #: scratch: T H^T (22 x 12)
S_HP = S_TH + N_Z * N_Y  #: scratch: H P^- (12 x 22)
S_KT = S_HP + N_Y * N_Z  #: scratch: K^T = S^-1 H P^- (12 x 22)
S_S = S_KT + N_Y * N_Z  #: scratch: S = H P^- H^T + R, then its Cholesky factor (12 x 12)
S_E = S_S + N_Y * N_Y  #: scratch: the innovation (12)
S_RK = S_E + N_Y  #: scratch: RK4 work (5 x 12)
S_ACC = S_RK + 60  #: scratch: F_a f_a on the velocity rows (6)
S_ZN = S_ACC + 6  #: scratch: the linear prediction's z^- (22)
STATE_SIZE = S_ZN + N_Z

#: the measurement row of each sensor-fault channel (fs1..fs6 -> x2, x4, x6, x8, x10, x12)
_FS_ROW = VEL_ROWS
#: the state row of each actuator-fault channel (fa1..fa4 -> x2, x4, x6, x12)
_FA_ROW = FA_ROWS
#: the slot of each actuator channel in the six-vector ``acc`` of :func:`~dynamics.xdot`
_FA_ACC = np.array([0, 1, 2, 5])

#: the default time constant of the fault-rate filter [s] (as the NUIO's, docs/observer.md)
DEFAULT_DERIV_TAU = 0.02


#: the mean's model (gain ``prediction``): eq. 15 (extended KF) or the hover linearisation
PREDICTIONS = ("nonlinear", "linear")


def hover_input(P_nom: np.ndarray) -> np.ndarray:
    """U at hover: (m g, 0, 0, 0) [N, N, N, N m]."""
    return np.array([P_nom[P_M] * P_nom[P_G], 0.0, 0.0, 0.0])


def _hover_slopes(P_nom: np.ndarray, wrt_input: bool, h: float, floor: float) -> np.ndarray:
    """Central differences of :func:`~firmware_sim.model.dynamics.xdot` (nominal airframe, no
    faults) at hover, with respect to x (12 x 12) or U (12 x 4); entries below ``floor`` are 0."""
    x0 = np.zeros(12)
    U0 = hover_input(P_nom)
    zero6 = np.zeros(6)
    n = 4 if wrt_input else 12
    J = np.zeros((12, n))
    fp = np.zeros(12)
    fm = np.zeros(12)
    for j in range(n):
        e = np.zeros(n)
        e[j] = h
        if wrt_input:
            xdot(x0, U0 + e, 0.0, zero6, P_nom, fp)
            xdot(x0, U0 - e, 0.0, zero6, P_nom, fm)
        else:
            xdot(x0 + e, U0, 0.0, zero6, P_nom, fp)
            xdot(x0 - e, U0, 0.0, zero6, P_nom, fm)
        J[:, j] = (fp - fm) / (2 * h)
    J[np.abs(J) < floor] = 0.0
    return J


def hover_input_jacobian(P_nom: np.ndarray) -> np.ndarray:
    """d f0 / d U of eq. 15 at hover (12 x 4), by central differences of ``xdot`` (linear in U
    there, so exact to rounding): b1, b2, b3 on x2, x4, x6 and 1/m on x12."""
    return _hover_slopes(P_nom, True, 1e-4, 1e-9)


def input_matrix(A: np.ndarray, B: np.ndarray, dt: float) -> np.ndarray:
    """Gamma_d = int_0^dt expm(A s) ds B: the exact zero-order-hold input matrix at dt [s]
    (eq. KF-5b), from ``expm([[A, B], [0, 0]] dt)``."""
    n, m = B.shape
    M = np.zeros((n + m, n + m))
    M[:n, :n] = A
    M[:n, n:] = B
    return sla.expm(M * dt)[:n, n:]


def hover_jacobian(P_nom: np.ndarray) -> np.ndarray:
    """d f0 / d x of eq. 15 (nominal airframe, no faults) at hover: x = 0, U = (m g, 0, 0, 0),
    Omega bar = 0, by central differences of :func:`~firmware_sim.model.dynamics.xdot` (the
    physics is written once) with a step of 1e-7. Entries below 1e-7 (the slope a h of the
    ``a v |v|`` friction terms at v = 0, whose exact derivative is 0) are set to 0."""
    return _hover_slopes(P_nom, False, 1e-7, 1e-7)


def augmented_pair(P_nom: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
    """The augmented linearised pair (eq. KF-1, KF-2): ``A_z = [[A_h, F_a, 0], [0, 0, 0], [0, 0,
    0]]`` (22 x 22; the faults are random walks) and ``H = [I12, 0, F_s]`` (12 x 22)."""
    A = np.zeros((N_Z, N_Z))
    A[:12, :12] = hover_jacobian(P_nom)
    for c, row in enumerate(_FA_ROW):
        A[row, 12 + c] = 1.0
    H = np.zeros((N_Y, N_Z))
    H[:, :12] = np.eye(12)
    for c, row in enumerate(_FS_ROW):
        H[row, 16 + c] = 1.0
    return A, H


def _observability_matrix(A: np.ndarray, H: np.ndarray) -> np.ndarray:
    """``[H; H A; ...; H A^(n-1)]`` with each block row scaled to unit norm, so that rows of
    different units count alike."""
    blocks = []
    M = H.copy()
    for _ in range(A.shape[0]):
        blocks.append(M / max(np.linalg.norm(M), 1e-300))
        M = M @ A
    return np.vstack(blocks)


def observability_rank(A: np.ndarray, H: np.ndarray, tol: float = 1e-9) -> int:
    """The rank of the observability matrix of a pair (continuous or discrete)."""
    return int(np.linalg.matrix_rank(_observability_matrix(A, H), tol=tol))


def unobservable_directions(A: np.ndarray, H: np.ndarray, tol: float = 1e-9) -> np.ndarray:
    """An orthonormal basis (columns) of the unobservable subspace of a pair (empty if none)."""
    return sla.null_space(_observability_matrix(A, H), rcond=tol)


def discretise(A: np.ndarray, Qc: np.ndarray, dt: float) -> tuple[np.ndarray, np.ndarray]:
    """The exact discretisation at dt [s] of ``z_dot = A z + w``, ``E[w w^T] = Qc delta``:
    ``Phi = expm(A dt)`` and ``Q_d = int_0^dt expm(A s) Qc expm(A s)^T ds`` by Van Loan's method
    (eq. KF-3, KF-4): ``expm([[-A, Qc], [0, A^T]] dt) = [[., Phi^-1 Q_d], [0, Phi^T]]``."""
    n = A.shape[0]
    M = np.zeros((2 * n, 2 * n))
    M[:n, :n] = -A
    M[:n, n:] = Qc
    M[n:, n:] = A.T
    E = sla.expm(M * dt)
    Phi = E[n:, n:].T
    Qd = Phi @ E[:n, n:]
    return Phi, 0.5 * (Qd + Qd.T)


def _diag_r(v: Mapping[str, float]) -> np.ndarray:
    """The diagonal of R (12) from the four measurement-noise gains."""
    r = np.zeros(N_Y)
    r[[0, 2, 4]] = v["r_angle"]
    r[[1, 3, 5]] = v["r_rate"]
    r[[6, 8, 10]] = v["r_pos"]
    r[[7, 9, 11]] = v["r_vel"]
    return r


def noise_densities(v: Mapping[str, float]) -> np.ndarray:
    """The diagonal of Qc (22): the plant's process noise on the velocity rows, the random-walk
    intensities of the faults (eq. KF-1)."""
    q = np.zeros(N_Z)
    q[[1, 3, 5]] = v["q_att"]
    q[[7, 9, 11]] = v["q_lin"]
    q[12:15] = v["q_fa_att"]
    q[15] = v["q_fa_z"]
    q[16:19] = v["q_fs_att"]
    q[19:22] = v["q_fs_lin"]
    return q


def sparse_rows(A: np.ndarray, Phi: np.ndarray) -> np.ndarray:
    """Phi by rows as ``[row starts (n + 1), columns, values]`` (floats), keeping the entries that
    the graph of A can reach (``expm(A t)_ij`` is structurally 0 unless j reaches i)."""
    n = A.shape[0]
    reach = (A != 0) | np.eye(n, dtype=bool)
    for _ in range(int(np.ceil(np.log2(n))) + 1):
        reach = reach | ((reach.astype(np.int64) @ reach.astype(np.int64)) > 0)
    rows, cols = np.nonzero(reach & (Phi != 0))
    starts = np.searchsorted(rows, np.arange(n + 1))
    return np.concatenate([starts, cols, Phi[rows, cols]]).astype(np.float64)


def kf_prepare(context: ObserverContext) -> np.ndarray:
    """The parameter vector: Q_d, diag R, diag P_0, the rate filter's coefficients and Phi by
    rows (:func:`sparse_rows`), from the gains, the nominal airframe and the tick."""
    v = context.values
    dt = float(context.dt)
    P_nom = np.asarray(context.P_nom, dtype=np.float64)
    A, _H = augmented_pair(P_nom)
    Phi, Qd = discretise(A, np.diag(noise_densities(v)), dt)
    Bz = np.zeros((N_Z, 4))
    Bz[:12] = hover_input_jacobian(P_nom)
    Gam = input_matrix(A, Bz, dt)
    r = _diag_r(v)
    p0 = np.zeros(N_Z)
    p0[:12] = r  # x_hat_0 = y_0: the state starts as uncertain as the measurement
    p0[12:16] = v["p0_fa"]
    p0[16:22] = v["p0_fs"]
    a = -math.expm1(-dt / v["deriv_tau"])
    context.extra["kf_matrices"] = {
        "A": A, "Phi": Phi, "Qd": Qd, "R": r, "P0": p0, "B": Bz, "Gamma": Gam
    }  # fmt: skip
    cfg = [a, a / dt, float(v["prediction"])]
    return np.concatenate(
        [Qd.ravel(), r, p0, cfg, Gam.ravel(), hover_input(P_nom), sparse_rows(A, Phi)]
    )


# ---- the compiled step --------------------------------------------------------------------------
@njit(**JIT_OPTIONS)
def _start(y: np.ndarray, params: np.ndarray, state: np.ndarray, est: np.ndarray) -> None:
    """z_hat_0 = [y_0, 0, 0] and P_0 = diag(params[K_P0:]); rates zero."""
    for i in range(N_Z):
        state[S_Z + i] = y[i] if i < N_Y else 0.0
        est[i] = state[S_Z + i]
        for j in range(N_Z):
            state[S_P + i * N_Z + j] = params[K_P0 + i] if i == j else 0.0
    for j in range(N_F):
        state[S_Q + j] = 0.0
        est[N_Z + j] = 0.0
    state[S_FLAG] = 1.0


@njit(**JIT_OPTIONS)
def _predict_covariance(params: np.ndarray, state: np.ndarray) -> None:
    """P^- = Phi P Phi^T + Q_d (eq. KF-6), in place, over Phi's nonzeros."""
    nnz = int(params[K_PHI + N_Z])
    cols = K_PHI + N_Z + 1
    vals = cols + nnz
    for i in range(N_Z):  # T = Phi P
        for j in range(N_Z):
            state[S_T + i * N_Z + j] = 0.0
        for p in range(int(params[K_PHI + i]), int(params[K_PHI + i + 1])):
            m = int(params[cols + p])
            v = params[vals + p]
            for j in range(N_Z):
                state[S_T + i * N_Z + j] += v * state[S_P + m * N_Z + j]
    for i in range(N_Z):  # P^- = T Phi^T + Q_d, the upper triangle mirrored
        for j in range(i, N_Z):
            s = params[K_QD + i * N_Z + j]
            for p in range(int(params[K_PHI + j]), int(params[K_PHI + j + 1])):
                s += state[S_T + i * N_Z + int(params[cols + p])] * params[vals + p]
            state[S_P + i * N_Z + j] = s
            state[S_P + j * N_Z + i] = s


@njit(**JIT_OPTIONS)
def _predict_linear(u_prev: np.ndarray, params: np.ndarray, state: np.ndarray) -> None:
    """z^- = Phi z_hat + Gamma_d (U - U_hover) (eq. KF-5b): the hover linearisation, exact for
    U held over the step."""
    nnz = int(params[K_PHI + N_Z])
    cols = K_PHI + N_Z + 1
    vals = cols + nnz
    for i in range(N_Z):
        s = 0.0
        for p in range(int(params[K_PHI + i]), int(params[K_PHI + i + 1])):
            s += params[vals + p] * state[S_Z + int(params[cols + p])]
        for j in range(4):
            s += params[K_GAM + i * 4 + j] * (u_prev[j] - params[K_UH + j])
        state[S_ZN + i] = s
    for i in range(N_Z):
        state[S_Z + i] = state[S_ZN + i]


@njit(**JIT_OPTIONS)
def _gain(params: np.ndarray, state: np.ndarray) -> bool:
    """K^T = S^-1 H P^- with S = H P^- H^T + R (eq. KF-7) into S_KT, via the Cholesky factor of
    S; False if S is not positive definite."""
    # H P^-: row i of P^- plus, on a velocity row, the row of its sensor fault
    for i in range(N_Y):
        for j in range(N_Z):
            state[S_HP + i * N_Z + j] = state[S_P + i * N_Z + j]
    for c in range(6):
        r = _FS_ROW[c]
        for j in range(N_Z):
            state[S_HP + r * N_Z + j] += state[S_P + (16 + c) * N_Z + j]
    # S = (H P^-) H^T + R
    for i in range(N_Y):
        for j in range(N_Y):
            state[S_S + i * N_Y + j] = state[S_HP + i * N_Z + j]
    for c in range(6):
        r = _FS_ROW[c]
        for i in range(N_Y):
            state[S_S + i * N_Y + r] += state[S_HP + i * N_Z + 16 + c]
    for i in range(N_Y):
        state[S_S + i * N_Y + i] += params[K_R + i]
    # Cholesky S = L L^T in place (lower triangle)
    for j in range(N_Y):
        d = state[S_S + j * N_Y + j]
        for m in range(j):
            d -= state[S_S + j * N_Y + m] ** 2
        if not d > 0.0:
            return False
        d = math.sqrt(d)
        state[S_S + j * N_Y + j] = d
        for i in range(j + 1, N_Y):
            s = state[S_S + i * N_Y + j]
            for m in range(j):
                s -= state[S_S + i * N_Y + m] * state[S_S + j * N_Y + m]
            state[S_S + i * N_Y + j] = s / d
    # K^T = L^-T L^-1 (H P^-), column by column
    for j in range(N_Z):
        for i in range(N_Y):
            s = state[S_HP + i * N_Z + j]
            for m in range(i):
                s -= state[S_S + i * N_Y + m] * state[S_KT + m * N_Z + j]
            state[S_KT + i * N_Z + j] = s / state[S_S + i * N_Y + i]
        for i in range(N_Y - 1, -1, -1):
            s = state[S_KT + i * N_Z + j]
            for m in range(i + 1, N_Y):
                s -= state[S_S + m * N_Y + i] * state[S_KT + m * N_Z + j]
            state[S_KT + i * N_Z + j] = s / state[S_S + i * N_Y + i]
    return True


@njit(**JIT_OPTIONS)
def _update(y: np.ndarray, params: np.ndarray, state: np.ndarray) -> None:
    """z_hat += K (y - H z_hat^-) and the Joseph form P = (I - K H) P^- (I - K H)^T + K R K^T
    (eq. KF-8, KF-9), symmetric by construction, as ``T = P^- - K (H P^-)``,
    ``P = T - (T H^T) K^T + K R K^T``."""
    for i in range(N_Y):
        state[S_E + i] = y[i] - state[S_Z + i]
    for c in range(6):
        state[S_E + _FS_ROW[c]] -= state[S_Z + 16 + c]
    for a in range(N_Z):
        s = 0.0
        for i in range(N_Y):
            s += state[S_KT + i * N_Z + a] * state[S_E + i]
        state[S_Z + a] += s
    for a in range(N_Z):  # T = (I - K H) P^- = P^- - K (H P^-)
        for b in range(N_Z):
            s = state[S_P + a * N_Z + b]
            for i in range(N_Y):
                s -= state[S_KT + i * N_Z + a] * state[S_HP + i * N_Z + b]
            state[S_T + a * N_Z + b] = s
    for a in range(N_Z):  # T H^T (22 x 12): T's columns of x, plus f_s's on the velocity rows
        for i in range(N_Y):
            state[S_TH + a * N_Y + i] = state[S_T + a * N_Z + i]
        for c in range(6):
            state[S_TH + a * N_Y + _FS_ROW[c]] += state[S_T + a * N_Z + 16 + c]
    for a in range(N_Z):  # P = T - (T H^T) K^T + K R K^T, the upper triangle mirrored
        for b in range(a, N_Z):
            s = state[S_T + a * N_Z + b]
            for i in range(N_Y):
                ka = state[S_KT + i * N_Z + a]
                s += state[S_KT + i * N_Z + b] * (params[K_R + i] * ka - state[S_TH + a * N_Y + i])
            state[S_P + a * N_Z + b] = s
            state[S_P + b * N_Z + a] = s


@njit(**JIT_OPTIONS)
def kf_step(
    k: int,
    dt: float,
    y: np.ndarray,
    u_prev: np.ndarray,
    om_prev: float,
    P_nom: np.ndarray,
    params: np.ndarray,
    state: np.ndarray,
    est: np.ndarray,
    x_true: np.ndarray,
    fa_prev: np.ndarray,
    fs_true: np.ndarray,
) -> None:
    """One filter tick (observer plug-in signature; allocation-free): the first call starts from
    y_0; later ones predict over the step that just ended with the inputs applied over it
    (``u_prev`` [N, N, N, N m], ``om_prev`` [rad/s]) and correct with y_k. Writes the estimate
    vector ``[z_hat (22), d/dt f_hat (10)]``; a non-positive-definite S leaves NaN there (the
    kernel stops the vehicle with FAIL_ESTIMATE)."""
    if state[S_FLAG] == 0.0:
        _start(y, params, state, est)
        return
    if params[K_CFG + 2] == 0.0:
        # mean (eq. KF-5): x through the nominal eq. 15 with F_a f_a over one RK4 step
        acc = state[S_ACC : S_ACC + 6]
        for j in range(6):
            acc[j] = 0.0
        for c in range(4):
            acc[_FA_ACC[c]] = state[S_Z + 12 + c]
        work = state[S_RK : S_RK + 60].reshape((5, 12))
        rk4_step(state[S_Z : S_Z + 12], u_prev, om_prev, acc, P_nom, dt, work)
    else:
        _predict_linear(u_prev, params, state)
    _predict_covariance(params, state)
    if not _gain(params, state):
        for j in range(est.shape[0]):
            est[j] = math.nan
        return
    _update(y, params, state)
    for i in range(N_Z):
        est[i] = state[S_Z + i]
    a = params[K_CFG]
    g = params[K_CFG + 1]
    for j in range(N_F):
        e = state[S_Z + 12 + j] - state[S_Q + j]
        est[N_Z + j] = g * e
        state[S_Q + j] += a * e


def covariance(state: np.ndarray) -> np.ndarray:
    """The posterior covariance P (22 x 22, a copy) held in one vehicle's state."""
    return np.array(state[S_P : S_P + _NN]).reshape((N_Z, N_Z))


# ---- the declaration ----------------------------------------------------------------------------
_POS = {"min": 0.0, "max": 1.0e9, "min_exclusive": True}
KF_GAINS: tuple[Gain, ...] = (
    Gain("q_att", 1.0, 0.0, 1.0e9, "rad^2/s^3",
         "process noise density on the angular accelerations (rows x2, x4, x6)"),
    Gain("q_lin", 1.0, 0.0, 1.0e9, "m^2/s^3",
         "process noise density on the linear accelerations (rows x8, x10, x12)"),
    Gain("q_fa_att", 1.0e5, **_POS, unit="rad^2/s^5",
         description="random-walk intensity of f_a1..f_a3 (rad/s^2 per sqrt(s))"),
    Gain("q_fa_z", 1.0e5, **_POS, unit="m^2/s^5",
         description="random-walk intensity of f_a4 (m/s^2 per sqrt(s))"),
    Gain("q_fs_att", 1.0e2, **_POS, unit="rad^2/s^3",
         description="random-walk intensity of f_s1..f_s3 (rad/s per sqrt(s))"),
    Gain("q_fs_lin", 1.0e2, **_POS, unit="m^2/s^3",
         description="random-walk intensity of f_s4..f_s6 (m/s per sqrt(s))"),
    Gain("r_angle", 1.0e-8, **_POS, unit="rad^2",
         description="measurement noise variance of phi, theta, psi"),
    Gain("r_rate", 1.0e-4, **_POS, unit="rad^2/s^2",
         description="measurement noise variance of the body rates"),
    Gain("r_pos", 1.0e-8, **_POS, unit="m^2",
         description="measurement noise variance of x, y, z"),
    Gain("r_vel", 1.0e-4, **_POS, unit="m^2/s^2",
         description="measurement noise variance of the velocities"),
    Gain("p0_fa", 100.0, **_POS, unit="rad^2/s^4",
         description="initial variance of f_a (m^2/s^4 for f_a4)"),
    Gain("p0_fs", 1.0, **_POS, unit="rad^2/s^2",
         description="initial variance of f_s (m^2/s^2 for f_s4..f_s6)"),
    Gain("deriv_tau", DEFAULT_DERIV_TAU, 1.0e-4, 10.0, "s",
         "time constant of the fault-rate filter (d/dt f_hat for the controller)"),
    Gain("prediction", 0, 0, 1, "-",
         "the mean's model: nonlinear eq. 15 (extended KF) or the hover linearisation",
         choices=PREDICTIONS),
)  # fmt: skip

KF = ObserverPlugin(
    name="kf",
    summary="augmented-state extended Kalman filter, faults as random walks (docs/kf.md)",
    gains=KF_GAINS,
    state_size=STATE_SIZE,
    step=kf_step,
    prepare=kf_prepare,
    param_prefix="KF",
)

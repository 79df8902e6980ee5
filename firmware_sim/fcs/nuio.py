"""The nonlinear unknown input observer (NUIO) of eq. 19-21, discretised exactly by zero-order hold.

Continuous observer (eq. 19, matrices by eq. 21 from the Theorem 1 gains H, L1)::

    z_dot = M z + G u + N Phibar(xhat, u) + L y,     xbar_hat = z + H y

Discrete observer at the loop period dt, exact (matrix exponential) for u and Phi held over the
step (zero-order hold) and y linear between samples (first-order hold, see :func:`discretise`)::

    z_{k+1} = Md z_k + Gd u_k + Nd Phi(xhat_k, u_k) + Ld0 y_k + Ld1 y_{k+1}
    xbar_hat_k = z_k + H y_k
    Md = expm(M dt),  Gamma0 = int_0^dt expm(M s) ds,  Gd = Gamma0 G,  Nd = Gamma0 N[:, :12]

Since Phibar = [Phi; 0], only the first 12 columns of N are used. Phi is eq. 15's nonlinear
remainder (the thrust vector, -g, gyroscopic and friction terms) from
:func:`firmware_sim.model.dynamics.xdot` of the *nominal* airframe, evaluated at the estimated
state and the applied inputs U and Omega bar (eq. 3).

Timing convention of :func:`nuio_step`: at tick k it receives the new measurement y_k and the
inputs (U_{k-1}, Omega_bar_{k-1}) that were applied over [t_{k-1}, t_k]. It first propagates
z_{k-1} -> z_k with those inputs, the stored y_{k-1}, the new y_k (first-order hold) and the
stored estimate x_hat_{k-1}, then outputs ``xbar_hat_k = z_k + H y_k``. This is the recursion
above shifted by one index, so the controller can run on ``xbar_hat_k`` before U_k is known.

Fault-rate estimates (for the controller's d/dt f_hat terms): a first-order-filtered difference
``q_{k+1} = q_k + a (f_hat_k - q_k)``, ``fdot_k = (q_{k+1} - q_k) / dt`` with
``a = 1 - exp(-dt / tau)``: the exact derivative of f_hat low-passed by 1 / (tau s + 1), so a
ramp of slope r gives exactly r in steady state, and noise is cut above 1/tau [rad/s].

Units: SI (rad, m, s); f_hat_a in acceleration units (rad/s^2, m/s^2), f_hat_s in rad/s, m/s,
fdot in those units per second.
"""

from __future__ import annotations

import functools
import math
from dataclasses import dataclass

import numpy as np
import scipy.linalg as sla
from numba import njit

from firmware_sim.fcs.lmi import N_FA, N_FS, N_XBAR, N_Y, DesignError, DesignResult
from firmware_sim.jit_options import JIT_OPTIONS
from firmware_sim.model.dynamics import linear_split, phi

N_F = N_FA + N_FS  # 10 fault estimates

# ---- packed gain matrix K (22 x 86, C-contiguous): [Md | Gd | Nd | Ld0 | Ld1 | H | Nd1] -------
K_MD = 0  #: Md = expm(M dt), 22 columns
K_GD = 22  #: Gd, 4 columns (U1..U4)
K_ND = 26  #: Nd, 12 columns (Phi)
K_LD0 = 38  #: Ld0, 12 columns (y_{k-1})
K_LD1 = 50  #: Ld1, 12 columns (y_k; zero for the ZOH hold of y)
K_H = 62  #: H, 12 columns (y_k, feed-through)
K_ND1 = 74  #: Nd1, 12 columns (Phi correction, first-order hold of Phi)
K_COLS = 86
_N_IN = K_H  # the propagation input vector v = [z, U, Phi, y_prev, y] has 62 entries

# ---- per-vehicle observer state ``obs`` (1-D float64) -------------------------------------------
S_Z = 0  #: z (22)
S_Y = 22  #: y of the previous tick (12)
S_X = 34  #: x_hat of the previous tick (12)
S_Q = 46  #: filtered fault estimates q of the rate filter (10)
STATE_SIZE = 56

#: scratch length for :func:`nuio_step` (float64)
SCRATCH_SIZE = 104
_SC_PHI = K_ND  # Phi is written straight into v[26:38]
_SC_ZERO = 62  # 6 zeros (no additive acceleration in the observer's model)
_SC_ZNEW = 68  # 22
_SC_PHI1 = 90  # 12: Phi at the predicted end-of-step estimate

#: default time constant of the fault-rate filter [s] (docs/observer.md)
DEFAULT_DERIV_TAU = 0.02


@dataclass(frozen=True)
class NuioGains:
    """Everything a compiled loop needs for one observer design (shared by all vehicles).

    K (22x86): packed [Md | Gd | Nd | Ld0 | Ld1 | H | Nd1]; :attr:`KT` is derived from it.
    cfg (3): [a, a/dt, phi_corr]: the rate filter's coefficients and 1.0 when the Phi
    predictor-corrector (first-order hold of Phi) is on, 0.0 for a plain ZOH of Phi.
    P_nom (32): packed nominal airframe; A (12x12), B (12x4): its split (eq. 16).
    dt [s], deriv_tau [s], model_hash: the design's cache key.
    """

    K: np.ndarray
    cfg: np.ndarray
    P_nom: np.ndarray
    A: np.ndarray
    B: np.ndarray
    dt: float
    deriv_tau: float
    model_hash: str

    @functools.cached_property
    def KT(self) -> np.ndarray:
        """K transposed (86x22) and C-contiguous, as the compiled steps read it: a column of K
        is a contiguous row of KT, so the products run across the 22 rows at once, in SIMD,
        with each sum in the same order. Computed once, from K."""
        return np.ascontiguousarray(self.K.T)


def discretise(
    design: DesignResult,
    dt: float | None = None,
    deriv_tau: float = DEFAULT_DERIV_TAU,
    y_hold: str = "foh",
    phi_hold: str = "foh",
) -> NuioGains:
    """Discretise a verified design exactly at dt (default: the design's own dt).

    u and Phi are held over the step (ZOH). ``y_hold`` says how y is taken between samples:
    ``"foh"`` (default) linear from y_{k-1} to y_k, ``"zoh"`` held at y_{k-1}. With
    Gamma0 = int_0^dt e^{M s} ds and Gamma1 = int_0^dt e^{M s} (dt - s) ds / dt (both from one
    expm of [[M, I, 0], [0, 0, I], [0, 0, 0]] dt)::

        Ld0 = (Gamma0 - Gamma1) L,  Ld1 = Gamma1 L   (foh);   Ld0 = Gamma0 L, Ld1 = 0   (zoh)

    ZOH on y is what eq. 19 suggests but it is wrong in motion: L = L1 + M H is large
    (~1e5-1e6), and the intra-step change of y times L drives the error (docs/observer.md).

    ``phi_hold``: ``"foh"`` (default) adds one predictor-corrector pass, Phi linear from
    Phi(x_hat_{k-1}) to Phi(x_hat_k predicted) with u held: ``z_k += Nd1 (Phi_1 - Phi_0)``,
    ``Nd1 = Gamma1 N[:, :12]``; ``"zoh"`` holds Phi(x_hat_{k-1}) over the step.
    """
    if not design.verified:
        raise DesignError(f"refusing an unverified design (status {design.status})")
    dt = design.dt if dt is None else float(dt)
    if not (math.isfinite(dt) and dt > 0):
        raise ValueError(f"dt must be > 0 s, got {dt!r}")
    if not (math.isfinite(deriv_tau) and deriv_tau > 0):
        raise ValueError(f"deriv_tau must be > 0 s, got {deriv_tau!r}")
    if y_hold not in ("foh", "zoh") or phi_hold not in ("foh", "zoh"):
        raise ValueError(f"y_hold/phi_hold must be 'foh' or 'zoh', got {y_hold!r}/{phi_hold!r}")
    om = design.matrices()
    n = N_XBAR
    Z = np.zeros((n, n))
    I = np.eye(n)
    E = sla.expm(np.block([[om.M, I, Z], [Z, Z, I], [Z, Z, Z]]) * dt)
    Md = E[:n, :n]
    Gam0 = E[:n, n : 2 * n]
    Gam1 = E[:n, 2 * n :] / dt
    K = np.zeros((n, K_COLS))
    K[:, K_MD : K_MD + n] = Md
    K[:, K_GD : K_GD + 4] = Gam0 @ om.G
    K[:, K_ND : K_ND + 12] = Gam0 @ om.N[:, :12]
    if y_hold == "foh":
        K[:, K_LD0 : K_LD0 + 12] = (Gam0 - Gam1) @ om.L
        K[:, K_LD1 : K_LD1 + 12] = Gam1 @ om.L
    else:
        K[:, K_LD0 : K_LD0 + 12] = Gam0 @ om.L
    K[:, K_H : K_H + 12] = om.H
    K[:, K_ND1 : K_ND1 + 12] = Gam1 @ om.N[:, :12]
    a = -math.expm1(-dt / deriv_tau)
    P_nom = np.ascontiguousarray(design.P_nom, dtype=np.float64)
    A, B = linear_split(P_nom)
    return NuioGains(
        K=np.ascontiguousarray(K),
        cfg=np.array([a, a / dt, 1.0 if phi_hold == "foh" else 0.0]),
        P_nom=P_nom,
        A=np.ascontiguousarray(A),
        B=np.ascontiguousarray(B),
        dt=dt,
        deriv_tau=float(deriv_tau),
        model_hash=design.model_hash,
    )


# ---- compiled kernels ---------------------------------------------------------------------------
@njit(**JIT_OPTIONS)
def nuio_init(
    obs: np.ndarray,
    y0: np.ndarray,
    KT: np.ndarray,
    xbar_hat_out: np.ndarray,
    fdot_out: np.ndarray,
) -> None:
    """Start the observer from the first measurement y0 (12).

    Sets z_0 = (I - H Cbar) [y0; 0; 0] = [y0; 0; 0] - H y0, so xbar_hat_0 = [y0; 0; 0]: the state
    estimate is the measurement and the fault estimates start at zero (zero error if the vehicle
    starts fault-free and noise-free). fdot_out (10) is zeroed; obs (STATE_SIZE) is overwritten.
    """
    for i in range(N_XBAR):
        s = 0.0
        for j in range(N_Y):
            s += KT[K_H + j, i] * y0[j]
        base = y0[i] if i < N_Y else 0.0
        obs[S_Z + i] = base - s
        xbar_hat_out[i] = base
    for j in range(N_Y):
        obs[S_Y + j] = y0[j]
        obs[S_X + j] = y0[j]
    for j in range(N_F):
        obs[S_Q + j] = 0.0
        fdot_out[j] = 0.0


@njit(**JIT_OPTIONS)
def nuio_step(
    obs: np.ndarray,
    y: np.ndarray,
    U_prev: np.ndarray,
    omega_bar_prev: float,
    P_nom: np.ndarray,
    A: np.ndarray,
    B: np.ndarray,
    KT: np.ndarray,
    cfg: np.ndarray,
    xbar_hat_out: np.ndarray,
    fdot_out: np.ndarray,
    scratch: np.ndarray,
) -> None:
    """One observer tick for one vehicle (eq. 19 discretised, see :func:`discretise`);
    allocation-free.

    Args:
        obs: observer state (STATE_SIZE), updated in place.
        y: measurement y_k = C x + F_s f_s (+ noise) at this tick (12).
        U_prev: inputs (U1 [N], U2 [N], U3 [N], U4 [N m]) applied over the last step (4).
        omega_bar_prev: Omega bar (eq. 3) [rad/s] over the last step.
        P_nom, A, B: nominal packed airframe and its split (``NuioGains``).
        KT: the packed gains transposed (86 x 22, ``NuioGains.KT``). cfg: [a, a/dt,
            phi_corr] (``NuioGains.cfg``).
        xbar_hat_out: receives [x_hat (12), f_hat_a (4), f_hat_s (6)] at this tick (22).
        fdot_out: receives [d/dt f_hat_a (4), d/dt f_hat_s (6)] (10), filtered.
        scratch: float64 work array of at least SCRATCH_SIZE.
    """
    v = scratch[0:_N_IN]
    ph = scratch[_SC_PHI : _SC_PHI + 12]
    zero = scratch[_SC_ZERO : _SC_ZERO + 6]
    znew = scratch[_SC_ZNEW : _SC_ZNEW + N_XBAR]
    ph1 = scratch[_SC_PHI1 : _SC_PHI1 + 12]
    for j in range(6):
        zero[j] = 0.0
    # Phi_0 = Phi(x_hat_{k-1}, U_{k-1}) straight into v[26:38]
    phi(obs[S_X : S_X + 12], U_prev, omega_bar_prev, P_nom, A, B, ph, zero)
    for j in range(N_XBAR):
        v[j] = obs[S_Z + j]
    for j in range(4):
        v[K_GD + j] = U_prev[j]
    for j in range(N_Y):
        v[K_LD0 + j] = obs[S_Y + j]
        v[K_LD1 + j] = y[j]
    # predictor: z_k = Md z + Gd U + Nd Phi_0 + Ld0 y_{k-1} + Ld1 y_k ; xbar_hat_k = z_k + H y_k
    # column by column: each row's sum runs over j in order, as a dot product would
    for i in range(N_XBAR):
        znew[i] = 0.0
    for j in range(_N_IN):
        vj = v[j]
        for i in range(N_XBAR):
            znew[i] += KT[j, i] * vj
    for i in range(N_XBAR):
        xbar_hat_out[i] = znew[i]
    for j in range(N_Y):
        yj = y[j]
        for i in range(N_XBAR):
            xbar_hat_out[i] += KT[K_H + j, i] * yj
    if cfg[2] != 0.0:
        # corrector: Phi linear over the step, z_k += Nd1 (Phi(x_hat_k, U_{k-1}) - Phi_0)
        phi(xbar_hat_out[0:12], U_prev, omega_bar_prev, P_nom, A, B, ph1, zero)
        for j in range(12):
            ph1[j] -= ph[j]
        for i in range(N_XBAR):
            c = 0.0
            for j in range(12):
                c += KT[K_ND1 + j, i] * ph1[j]
            znew[i] += c
            xbar_hat_out[i] += c
    for i in range(N_XBAR):
        obs[S_Z + i] = znew[i]
    for j in range(N_Y):
        obs[S_Y + j] = y[j]
        obs[S_X + j] = xbar_hat_out[j]
    a = cfg[0]
    g = cfg[1]
    for j in range(N_F):
        e = xbar_hat_out[N_Y + j] - obs[S_Q + j]
        fdot_out[j] = g * e
        obs[S_Q + j] += a * e


# ---- one-array form for the stepper's observer hook ----------------------------------------------
#: length of the packed constant array of :func:`pack_mats`: KT (86x22), A (12x12), B (12x4), cfg
MATS_SIZE = N_XBAR * K_COLS + 144 + 48 + 3
_M_A = N_XBAR * K_COLS
_M_B = _M_A + 144
_M_CFG = _M_B + 48
#: per-vehicle state of :func:`nuio_hook_step`: [started flag, obs (56), scratch (104)]
HOOK_STATE_SIZE = 1 + STATE_SIZE + SCRATCH_SIZE


def pack_mats(gains: NuioGains) -> np.ndarray:
    """All constants of one design as one C-contiguous 1-D float64 array (MATS_SIZE)."""
    return np.ascontiguousarray(
        np.concatenate([gains.KT.ravel(), gains.A.ravel(), gains.B.ravel(), gains.cfg])
    )


@njit(**JIT_OPTIONS)
def nuio_hook_step(
    y: np.ndarray,
    u_prev: np.ndarray,
    om_prev: float,
    P_nom: np.ndarray,
    state: np.ndarray,
    mats: np.ndarray,
    est: np.ndarray,
) -> None:
    """:func:`nuio_step` with the observer hook's signature: ``state`` (HOOK_STATE_SIZE, zeroed
    before the first tick), ``mats`` from :func:`pack_mats`, ``est`` (32) receives
    ``[xbar_hat (22), fdot (10)]``. The first call (flag 0) runs :func:`nuio_init` on y and
    ignores the inputs."""
    KT = mats[:_M_A].reshape((K_COLS, N_XBAR))
    obs = state[1 : 1 + STATE_SIZE]
    if state[0] == 0.0:
        nuio_init(obs, y, KT, est[0:N_XBAR], est[N_XBAR : N_XBAR + N_F])
        state[0] = 1.0
        return
    A = mats[_M_A:_M_B].reshape((12, 12))
    B = mats[_M_B:_M_CFG].reshape((12, 4))
    cfg = mats[_M_CFG : _M_CFG + 3]
    nuio_step(
        obs,
        y,
        u_prev,
        om_prev,
        P_nom,
        A,
        B,
        KT,
        cfg,
        est[0:N_XBAR],
        est[N_XBAR : N_XBAR + N_F],
        state[1 + STATE_SIZE :],
    )


# ---- Python wrapper -----------------------------------------------------------------------------
class Nuio:
    """One observer with its own state, for tests and scripts (the stepper calls the kernels).

    ``reset(y0)`` starts it; each later tick ``step(y, U, omega_bar)`` takes the new measurement
    and the inputs applied over the step that just ended, and returns xbar_hat (22).
    """

    def __init__(self, gains: NuioGains) -> None:
        self.gains = gains
        self.obs = np.zeros(STATE_SIZE)
        self.xbar_hat = np.zeros(N_XBAR)
        self.fdot = np.zeros(N_F)
        self._scratch = np.zeros(SCRATCH_SIZE)
        self._U = np.zeros(4)
        self._y = np.zeros(N_Y)

    @property
    def x_hat(self) -> np.ndarray:
        """State estimate (12), eq. 13 order."""
        return self.xbar_hat[:12]

    @property
    def f_hat_a(self) -> np.ndarray:
        """Actuator-fault estimate (4) [rad/s^2, rad/s^2, rad/s^2, m/s^2]."""
        return self.xbar_hat[12:16]

    @property
    def f_hat_s(self) -> np.ndarray:
        """Sensor-fault estimate (6) on the velocity rows [rad/s x3, m/s x3]."""
        return self.xbar_hat[16:22]

    def reset(self, y0: np.ndarray) -> np.ndarray:
        """Start from the first measurement; returns xbar_hat_0 = [y0; 0; 0] (a copy)."""
        self._y[:] = y0
        nuio_init(self.obs, self._y, self.gains.KT, self.xbar_hat, self.fdot)
        return self.xbar_hat.copy()

    def step(self, y: np.ndarray, U: np.ndarray, omega_bar: float) -> np.ndarray:
        """Advance one tick; ``U`` (4) and ``omega_bar`` [rad/s] are the inputs applied over the
        step that ends now. Returns xbar_hat (22, a copy); ``self.fdot`` holds the rates."""
        g = self.gains
        self._y[:] = y
        self._U[:] = U
        nuio_step(
            self.obs,
            self._y,
            self._U,
            float(omega_bar),
            g.P_nom,
            g.A,
            g.B,
            g.KT,
            g.cfg,
            self.xbar_hat,
            self.fdot,
            self._scratch,
        )
        return self.xbar_hat.copy()


@njit(**JIT_OPTIONS)
def nuio_observer_step(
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
    """:func:`nuio_hook_step` as an observer plug-in step (``params``: :func:`pack_mats`)."""
    nuio_hook_step(y, u_prev, om_prev, P_nom, state, params, est)

"""Adaptive backstepping sliding-mode controller (ABSMC), eq. 32-53, corrected.

Each of the six second-order subsystems (phi, theta, psi, x, y, z) runs the integral surface of
eq. 38, the virtual control of eq. 41, a second surface on the fault-corrected velocity
``y_v - f_hat_s`` (eq. 46), the law of eq. 48 with the missing ``alpha_s1`` derivative restored,
the adaptive gain of eq. 36 with leakage and a bound, and the smooth sign of eq. 53. U1 comes
first (eq. 32f corrected), then eq. 32d-e become desired roll and pitch through eq. 5, their
derivatives from a second-order command filter. The variants ``absmc-paper`` (eq. 48 as printed)
and ``absmc-nofe`` (no fault estimates) share the gains. docs/paper-notes.md (section 4) gives
the derivation and every correction.
"""

from __future__ import annotations

import math
from collections.abc import Mapping
from dataclasses import dataclass, field

import numpy as np
from numba import njit

from firmware_sim.fcs.plugin import ControllerPlugin, Gain
from firmware_sim.jit_options import JIT_OPTIONS
from firmware_sim.model.airframe import P_M
from firmware_sim.model.dynamics import xdot

AXES = ("phi", "theta", "psi", "x", "y", "z")
# per-axis gain layout in the parameter vector
G_K, G_A1, G_A2, G_KS, G_BETA, G_SIGMA, G_GMAX, G_DELTA = range(8)
N_AXIS_GAINS = 8
# global entries after the 6 x 8 axis gains
P_VARIANT = 48  # 0 absmc, 1 absmc-paper, 2 absmc-nofe
P_WN = 49  # command-filter natural frequency [rad/s]
P_ZETA = 50
P_TILT = 51  # tilt limit on phi_d, theta_d [rad]
P_VEL_SRC = 52  # 0: y_v - f_hat_s, 1: the observer's x_hat
N_PARAMS = 53
# state layout
S_INT = 0  # integral of e1, 6
S_GAMMA = 6  # Gamma_hat, 6
S_FILT = 12  # phi_c, phi_c', theta_c, theta_c'
S_INIT = 16
S_SCRATCH = 17  # scratch for the tick, so the 1 kHz step allocates nothing
N_SCRATCH = 50
N_STATE = S_SCRATCH + N_SCRATCH

VARIANTS = {"absmc": 0, "absmc-paper": 1, "absmc-nofe": 2}

#: default gains (k1, A1, A2, k_s, beta, sigma, Gamma_max, delta) per axis. Chosen by us: the
#: paper gives none (docs/paper-notes.md).
DEFAULT_GAINS: dict[str, tuple[float, ...]] = {
    "phi": (2.0, 15.0, 15.0, 0.0, 0.5, 0.01, 20.0, 0.05),
    "theta": (2.0, 15.0, 15.0, 0.0, 0.5, 0.01, 20.0, 0.05),
    "psi": (0.5, 5.0, 8.0, 0.0, 0.2, 0.01, 5.0, 0.1),
    "x": (0.3, 2.0, 3.0, 0.0, 0.2, 0.01, 3.0, 0.1),
    "y": (0.3, 2.0, 3.0, 0.0, 0.2, 0.01, 3.0, 0.1),
    "z": (0.5, 3.0, 5.0, 0.0, 0.2, 0.01, 5.0, 0.1),
}
GAIN_NAMES = ("k", "A1", "A2", "k_s", "beta", "sigma", "Gamma_max", "delta")


@dataclass
class AbsmcConfig:
    """ABSMC settings. Gains per axis as in :data:`DEFAULT_GAINS` (units: 1/s for k and A's,
    axis acceleration units for k_s, Gamma_max; beta per axis velocity unit)."""

    variant: str = "absmc"
    gains: dict[str, tuple[float, ...]] = field(default_factory=lambda: dict(DEFAULT_GAINS))
    filter_wn: float = 20.0
    filter_zeta: float = 1.0
    tilt_max: float = 0.6
    velocity_source: str = "corrected"  # or "observer"

    def pack(self) -> np.ndarray:
        p = np.zeros(N_PARAMS)
        for a, name in enumerate(AXES):
            p[a * N_AXIS_GAINS : (a + 1) * N_AXIS_GAINS] = self.gains[name]
        p[P_VARIANT] = VARIANTS[self.variant]
        p[P_WN] = self.filter_wn
        p[P_ZETA] = self.filter_zeta
        p[P_TILT] = self.tilt_max
        p[P_VEL_SRC] = 1.0 if self.velocity_source == "observer" else 0.0
        return p


@njit(**JIT_OPTIONS)
def sgn(s: float, delta: float) -> float:
    """Smooth sign of eq. 53."""
    return s / (abs(s) + delta)


@njit(**JIT_OPTIONS)
def dsgn(s: float, delta: float) -> float:
    """Derivative of :func:`sgn` with respect to s."""
    a = abs(s) + delta
    return delta / (a * a)


@njit(**JIT_OPTIONS)
def axis_law(
    a: int,
    p: float,
    v_c: float,
    v_raw: float,
    pd: float,
    pd1: float,
    pd2: float,
    fs_dot: float,
    params: np.ndarray,
    state: np.ndarray,
    dt: float,
    variant: int,
    out: np.ndarray,
) -> float:
    """Backstepping + sliding mode for one axis; returns the desired acceleration of the axis.

    Writes s1, s2 to ``out[3 + 2a]``, ``out[4 + 2a]`` and Gamma_hat to ``out[15 + a]``, and
    advances this axis's integral and adaptive-gain states by dt.
    """
    g = params[a * N_AXIS_GAINS : (a + 1) * N_AXIS_GAINS]
    k1 = g[G_K]
    A1 = g[G_A1]
    A2 = g[G_A2]
    ks = g[G_KS]
    delta = g[G_DELTA]
    e1 = p - pd
    s1 = e1 + k1 * state[S_INT + a]
    v_e = v_raw if variant == 1 else v_c
    e1d = v_e - pd1
    s1d = e1d + k1 * e1
    alpha1 = pd1 - k1 * e1 - A1 * s1 - ks * sgn(s1, delta)
    s2 = v_c - alpha1
    alpha1d = pd2 - k1 * e1d - A1 * s1d - ks * dsgn(s1, delta) * s1d
    gam = state[S_GAMMA + a]
    acc = alpha1d - s1 - A2 * s2 - gam * sgn(s2, delta)
    if variant == 1:
        acc -= fs_dot
    # states
    state[S_INT + a] += e1 * dt
    gam += dt * (g[G_BETA] * abs(s2) - g[G_SIGMA] * gam)
    state[S_GAMMA + a] = min(max(gam, 0.0), g[G_GMAX])
    out[3 + 2 * a] = s1
    out[4 + 2 * a] = s2
    out[15 + a] = state[S_GAMMA + a]
    return acc


@njit(**JIT_OPTIONS)
def absmc_step(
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
    """One ABSMC tick: commanded U = (U1 [N], U2 [N], U3 [N], U4 [N m]) into ``U``.

    ``y`` measurement (eq. 16), ``est`` the estimate vector
    (:data:`~firmware_sim.fcs.plugin.N_EST`), ``ref`` the packed reference row, ``om_prev``
    Omega bar of the previous tick [rad/s].
    """
    variant = int(params[P_VARIANT])
    use_fe = variant != 2
    # corrected state: positions and angles are measured without sensor fault
    sc = state[S_SCRATCH:]
    xc = sc[0:12]
    vraw = sc[12:18]
    fsd = sc[18:24]
    fa = sc[24:28]
    f0 = sc[28:40]
    zero4 = sc[40:44]
    zero6 = sc[44:50]
    for j in range(6):
        fsd[j] = 0.0
        zero6[j] = 0.0
    for j in range(4):
        fa[j] = 0.0
        zero4[j] = 0.0
    for j in range(6):
        xc[2 * j] = y[2 * j]
        vraw[j] = y[2 * j + 1]
        if use_fe:
            if params[P_VEL_SRC] > 0.5:
                xc[2 * j + 1] = est[2 * j + 1]
            else:
                xc[2 * j + 1] = y[2 * j + 1] - est[16 + j]
            fsd[j] = est[26 + j]
        else:
            xc[2 * j + 1] = y[2 * j + 1]
    if use_fe:
        for j in range(4):
            fa[j] = est[12 + j]
    # drift terms of eq. 15 (zero input): f0[1], f0[3], f0[5] = Phi_1..3; f0[7,9,11] = drag (- g)
    xdot(xc, zero4, om_prev, zero6, P_nom, f0)
    m = P_nom[P_M]
    b1 = P_nom[29]
    b2 = P_nom[30]
    b3 = P_nom[31]

    # initialise the command filter at the current attitude on the first tick
    if state[S_INIT] < 0.5:
        state[S_FILT] = y[0]
        state[S_FILT + 1] = 0.0
        state[S_FILT + 2] = y[2]
        state[S_FILT + 3] = 0.0
        state[S_INIT] = 1.0

    # ---- outer loop: z first (U1), then x and y (eq. 32d-f corrected) ----
    az = axis_law(
        5, xc[10], xc[11], vraw[5], ref[2], ref[5], ref[8], fsd[5], params, state, dt, variant, out
    )
    ax = axis_law(
        3, xc[6], xc[7], vraw[3], ref[0], ref[3], ref[6], fsd[3], params, state, dt, variant, out
    )
    ay = axis_law(
        4, xc[8], xc[9], vraw[4], ref[1], ref[4], ref[7], fsd[4], params, state, dt, variant, out
    )
    Fx = ax - f0[7]
    Fy = ay - f0[9]
    Fz = az - f0[11] - fa[3]
    if Fz < 0.1 * P_nom[1]:
        Fz = 0.1 * P_nom[1]  # never command a thrust vector pointing down
    cc = math.cos(y[0]) * math.cos(y[2])
    if cc < 0.2:
        cc = 0.2
    U[0] = m * Fz / cc
    # eq. 5: desired roll and pitch from the thrust direction
    psi = y[4]
    cp = math.cos(psi)
    sp = math.sin(psi)
    nrm = math.sqrt(Fx * Fx + Fy * Fy + Fz * Fz)
    tilt = params[P_TILT]
    th_d = math.atan2(Fx * cp + Fy * sp, Fz)
    sphi = (Fx * sp - Fy * cp) / nrm
    ph_d = math.asin(min(max(sphi, -1.0), 1.0))
    th_d = min(max(th_d, -tilt), tilt)
    ph_d = min(max(ph_d, -tilt), tilt)

    # ---- command filter: phi_c, theta_c with derivatives ----
    wn = params[P_WN]
    z2 = 2.0 * params[P_ZETA] * wn
    phc = state[S_FILT]
    phc1 = state[S_FILT + 1]
    thc = state[S_FILT + 2]
    thc1 = state[S_FILT + 3]
    phc2 = wn * wn * (ph_d - phc) - z2 * phc1
    thc2 = wn * wn * (th_d - thc) - z2 * thc1

    # ---- inner loop (eq. 32a-c corrected) ----
    aphi = axis_law(
        0, xc[0], xc[1], vraw[0], phc, phc1, phc2, fsd[0], params, state, dt, variant, out
    )
    ath = axis_law(
        1, xc[2], xc[3], vraw[1], thc, thc1, thc2, fsd[1], params, state, dt, variant, out
    )
    apsi = axis_law(
        2, xc[4], xc[5], vraw[2], ref[15], ref[16], ref[17], fsd[2], params, state, dt, variant, out
    )
    U[1] = (aphi - f0[1] - fa[0]) / b1
    U[2] = (ath - f0[3] - fa[1]) / b2
    U[3] = (apsi - f0[5] - fa[2]) / b3

    # advance the command filter (semi-implicit Euler)
    phc1 += dt * phc2
    thc1 += dt * thc2
    state[S_FILT + 1] = phc1
    state[S_FILT + 3] = thc1
    state[S_FILT] = phc + dt * phc1
    state[S_FILT + 2] = thc + dt * thc1
    out[0] = phc
    out[1] = thc
    out[2] = ref[15]


# ---- the ABSMC as a plug-in ---------------------------------------------------------------------
#: ABSMC axis -> infix of its vehicle parameters (PX4's 16-character limit: QFTC_THE_DELTA is 14)
_AXIS_PARAM = {"phi": "PHI", "theta": "THE", "psi": "PSI", "x": "X", "y": "Y", "z": "Z"}
#: gain -> (parameter suffix, min, max, description): ranges wide enough for any sane tuning
#: that exclude what breaks the law (negative gains, delta <= 0)
_GAIN_RANGE: dict[str, tuple[str, float, float, str]] = {
    "k": ("K", 0.0, 100.0, "backstepping gain k1"),
    "A1": ("A1", 0.0, 500.0, "sliding-surface gain A1"),
    "A2": ("A2", 0.0, 500.0, "reaching-law gain A2"),
    "k_s": ("KS", 0.0, 500.0, "fixed switching gain k_s"),
    "beta": ("BETA", 0.0, 100.0, "adaptation rate beta of Gamma_hat"),
    "sigma": ("SIG", 0.0, 10.0, "sigma-modification leak of Gamma_hat"),
    "Gamma_max": ("GMAX", 0.0, 1000.0, "bound on the adaptive gain Gamma_hat"),
    "delta": ("DELTA", 1e-4, 10.0, "boundary-layer width of sgn()"),
}
#: the ABSMC's velocity sources (``velocity_source``), by their packed code
VELOCITY_SOURCES = ("corrected", "observer")


def _axis_units(axis: str, gain: str) -> str:
    """Units of one gain, read off :func:`axis_law` (s1 in the axis unit, s2 in its rate)."""
    u = "rad" if axis in ("phi", "theta", "psi") else "m"
    return {
        "k": "1/s", "A1": "1/s", "A2": "1/s", "k_s": f"{u}/s", "beta": "1/s^2",
        "sigma": "1/s", "Gamma_max": f"{u}/s^2", "delta": f"{u}, {u}/s",
    }[gain]  # fmt: skip


#: the ABSMC's gains, in packed order (per axis k, A1, A2, k_s, beta, sigma, Gamma_max, delta,
#: then the command filter, the tilt limit and the velocity source)
ABSMC_GAINS: tuple[Gain, ...] = (
    *(
        Gain(
            f"{axis}.{name}",
            DEFAULT_GAINS[axis][g],
            _GAIN_RANGE[name][1],
            _GAIN_RANGE[name][2],
            _axis_units(axis, name),
            f"ABSMC {axis}: {_GAIN_RANGE[name][3]}",
            param=f"QFTC_{_AXIS_PARAM[axis]}_{_GAIN_RANGE[name][0]}",
        )
        for axis in AXES
        for g, name in enumerate(GAIN_NAMES)
    ),
    Gain("filter_wn", 20.0, 1.0, 200.0, "rad/s", "ABSMC command filter natural frequency",
         param="QFTC_CF_WN"),
    Gain("filter_zeta", 1.0, 0.3, 3.0, "", "ABSMC command filter damping ratio",
         param="QFTC_CF_ZETA"),
    Gain("tilt_max", 0.6, 0.05, 1.5, "rad", "ABSMC tilt limit on phi_d, theta_d",
         param="QFTC_TILT_MAX"),
    Gain("velocity_source", 0, 0, 1, "", "ABSMC velocity: 0 y_v - f_hat_s, 1 observer x_hat",
         choices=VELOCITY_SOURCES, param="QFTC_VEL_SRC"),
)  # fmt: skip


#: what the ABSMC reports each tick (``out``): desired roll, pitch and yaw, the sliding surfaces
#: s1..s12 (two per axis, eq. 38 and 46) and the adaptive gains Gamma_hat_1..6 (eq. 36)
def _internals() -> tuple[tuple[str, ...], tuple[str, ...]]:
    """Names and units of what the ABSMC reports: the desired angles, the surface pair (s1 eq. 38,
    s2 eq. 46) of each axis, the adaptive gains Gamma_hat (eq. 36) of each axis."""
    names, units = ["phi_d", "theta_d", "psi_d"], ["rad", "rad", "rad"]
    for axis in AXES:
        unit = "rad" if axis in ("phi", "theta", "psi") else "m"
        names += [f"s1_{axis}", f"s2_{axis}"]
        units += [unit, unit + "/s"]
    for axis in AXES:
        names.append(f"Gamma_hat_{axis}")
        units.append("rad/s^2" if axis in ("phi", "theta", "psi") else "m/s^2")
    return tuple(names), tuple(units)


ABSMC_INTERNALS, ABSMC_INTERNAL_UNITS = _internals()


def config_from_values(variant: str, values: Mapping[str, float]) -> AbsmcConfig:
    """The :class:`AbsmcConfig` of one variant for gain values keyed as :data:`ABSMC_GAINS`."""
    return AbsmcConfig(
        variant=variant,
        gains={
            axis: tuple(float(values[f"{axis}.{name}"]) for name in GAIN_NAMES) for axis in AXES
        },
        filter_wn=float(values["filter_wn"]),
        filter_zeta=float(values["filter_zeta"]),
        tilt_max=float(values["tilt_max"]),
        velocity_source=VELOCITY_SOURCES[int(values["velocity_source"])],
    )


@njit(**JIT_OPTIONS)
def absmc_controller_step(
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
    """:func:`absmc_step` with the controller plug-in signature (tick k is not used)."""
    absmc_step(dt, y, est, ref, P_nom, om_prev, params, state, U, out)


def _plugin(variant: str, summary: str) -> ControllerPlugin:
    return ControllerPlugin(
        name=variant,
        summary=summary,
        gains=ABSMC_GAINS,
        state_size=N_STATE,
        internals=ABSMC_INTERNALS,
        internal_units=ABSMC_INTERNAL_UNITS,
        step=absmc_controller_step,
        pack=lambda values: config_from_values(variant, values).pack(),
        param_prefix="QFTC",
        family="absmc",
        compared=True,
    )


ABSMC = _plugin(
    "absmc",
    "ABSMC with the errata corrected, surfaces on the fault-corrected velocity, NUIO fault "
    "estimates",
)
ABSMC_PAPER = _plugin(
    "absmc-paper",
    "ABSMC as eq. 48 prints it: surface derivatives on the raw measurement, minus d/dt f̂_s",
)
ABSMC_NOFE = _plugin(
    "absmc-nofe", "ABSMC with every fault estimate set to zero (no fault tolerance)"
)

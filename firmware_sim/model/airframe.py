"""Draganfly IV airframe: parameters (paper section 5), rotor mixing (eq. 2), its inverse, per-rotor
saturation (eq. 4 is only an outer bound) and the rotor-unbalance speed Omega bar (eq. 3).

All values are SI: kg, m, s, N, rad. The paper's K_P and K_d are per (rad/s)^2 and its inertias are
kg m^2 (docs/paper-notes.md, M8).

Parameters reach the compiled kernels as one packed ``float64`` vector; the ``P_*`` constants below
are its indices, and :meth:`Airframe.pack` is the only place that fills it.
"""

from __future__ import annotations

import dataclasses
import math
from dataclasses import dataclass, field

import numpy as np
from numba import njit

from firmware_sim.jit_options import JIT_OPTIONS
from firmware_sim.model.errors import ParameterError

# ---- packed parameter vector layout -------------------------------------------------------------
P_M, P_G, P_D, P_KP, P_KD, P_IX, P_IY, P_IZ = range(8)
P_KFTX, P_KFTY, P_KFTZ, P_KFAX, P_KFAY, P_KFAZ, P_JR, P_WMAX = range(8, 16)
P_RR, P_RHO = 16, 17
# eq. 15 coefficients a1..a11, b1..b3
P_A1 = 18  # a_i lives at P_A1 + i - 1
P_B1 = 29  # b_i lives at P_B1 + i - 1
P_SIZE = 32

DRAG_KEYS = ("K_ftx", "K_fty", "K_ftz", "K_fax", "K_fay", "K_faz")


@dataclass(frozen=True)
class Airframe:
    """Immutable quadrotor parameter set (defaults: Draganfly IV, paper section 5).

    Attributes (SI units):
        m: total mass [kg]. g: gravity [m/s^2]. d: arm length, centre of mass to rotor axis [m].
        K_p: lift coefficient [N/(rad/s)^2]. K_d: drag-torque coefficient [N m/(rad/s)^2].
        I_x, I_y, I_z: principal inertias [kg m^2].
        K_ftx, K_fty, K_ftz: translational drag [N/(m/s)].
        K_fax, K_fay, K_faz: aerodynamic friction [N m/(rad/s)^2].
        J_r: rotor inertia [kg m^2].
        omega_max: maximum rotor speed [rad/s]. Not given by the paper; 350 rad/s is our
            assumption (thrust/weight 3.7), see docs/paper-notes.md.
        rotor_radius: rotor radius [m], used only by the wind-to-torque model (assumption).
        air_density: [kg/m^3], used only by the wind-to-torque model.
    """

    m: float = 0.400
    g: float = 9.81
    d: float = 0.205
    K_p: float = 2.9842e-5
    K_d: float = 3.232e-7
    I_x: float = 3.8278e-3
    I_y: float = 3.8278e-3
    I_z: float = 7.1345e-3
    K_ftx: float = 3.2e-2
    K_fty: float = 3.2e-2
    K_ftz: float = 4.8e-2
    K_fax: float = 5.567e-4
    K_fay: float = 5.567e-4
    K_faz: float = 6.354e-4
    J_r: float = 2.8385e-5
    omega_max: float = 350.0
    rotor_radius: float = 0.15
    air_density: float = 1.225
    units: dict[str, str] = field(
        default_factory=lambda: dict(_UNITS), compare=False, repr=False, hash=False
    )

    def __post_init__(self) -> None:
        for f in dataclasses.fields(self):
            if f.name == "units":
                continue
            v = getattr(self, f.name)
            if not isinstance(v, int | float) or isinstance(v, bool) or not math.isfinite(v):
                raise ParameterError(f.name, f"got {v!r}", "a finite number")
            if f.name in DRAG_KEYS:
                if v < 0:
                    raise ParameterError(f.name, f"got {v!r}", "a value >= 0")
            elif v <= 0:
                raise ParameterError(f.name, f"got {v!r}", "a value > 0")

    # ---- construction ----------------------------------------------------------------------
    def with_uncertainty(self, fractions: dict[str, float]) -> Airframe:
        """The truth airframe: each named drag/friction coefficient K scaled to K (1 + fraction).

        This realises the parametric uncertainty of eq. 7-8 (the paper uses +25 % on all six).
        """
        return dataclasses.replace(
            self, **{k: getattr(self, k) * (1.0 + fr) for k, fr in fractions.items()}
        )

    # ---- derived quantities ----------------------------------------------------------------
    @property
    def hover_thrust(self) -> float:
        """U1 at hover, m g [N]."""
        return self.m * self.g

    @property
    def hover_omega(self) -> float:
        """Rotor speed at hover [rad/s]."""
        return math.sqrt(self.hover_thrust / (4.0 * self.K_p))

    def coefficients(self) -> dict[str, float]:
        """The a1..a11 and b1..b3 of eq. 15."""
        return {
            "a1": (self.I_y - self.I_z) / self.I_x,
            "a2": -self.K_fax / self.I_x,
            "a3": -self.J_r / self.I_x,
            "a4": (self.I_z - self.I_x) / self.I_y,
            "a5": -self.K_fay / self.I_y,
            "a6": self.J_r / self.I_y,
            "a7": (self.I_x - self.I_y) / self.I_z,
            "a8": -self.K_faz / self.I_z,
            "a9": -self.K_ftx / self.m,
            "a10": -self.K_fty / self.m,
            "a11": -self.K_ftz / self.m,
            "b1": self.d / self.I_x,
            "b2": self.d / self.I_y,
            "b3": 1.0 / self.I_z,
        }

    def mixer_matrix(self) -> np.ndarray:
        """The 4x4 matrix of eq. 2 mapping rotor speeds squared to (U1, U2, U3, U4)."""
        kp, kd = self.K_p, self.K_d
        return np.array(
            [[kp, kp, kp, kp], [-kp, 0.0, kp, 0.0], [0.0, -kp, 0.0, kp], [kd, -kd, kd, -kd]]
        )

    def input_bounds(self) -> np.ndarray:
        """Eq. 4's outer box on U as an array of shape (4, 2): [lower, upper] per input."""
        w2 = self.omega_max**2
        return np.array(
            [
                [0.0, 4 * self.K_p * w2],
                [-self.K_p * w2, self.K_p * w2],
                [-self.K_p * w2, self.K_p * w2],
                [-2 * self.K_d * w2, 2 * self.K_d * w2],
            ]
        )

    def pack(self) -> np.ndarray:
        """The packed parameter vector the compiled kernels read (layout: ``P_*`` constants)."""
        p = np.zeros(P_SIZE)
        p[:18] = [
            self.m, self.g, self.d, self.K_p, self.K_d, self.I_x, self.I_y, self.I_z,
            self.K_ftx, self.K_fty, self.K_ftz, self.K_fax, self.K_fay, self.K_faz,
            self.J_r, self.omega_max, self.rotor_radius, self.air_density,
        ]  # fmt: skip
        c = self.coefficients()
        for i in range(11):
            p[P_A1 + i] = c[f"a{i + 1}"]
        for i in range(3):
            p[P_B1 + i] = c[f"b{i + 1}"]
        return p

    def to_dict(self) -> dict[str, float]:
        """The parameters as a plain dict (SI units), e.g. for reports."""
        fields = dataclasses.fields(self)
        return {f.name: getattr(self, f.name) for f in fields if f.name != "units"}


_UNITS = {
    "m": "kg", "g": "m/s^2", "d": "m", "K_p": "N/(rad/s)^2", "K_d": "N m/(rad/s)^2",
    "I_x": "kg m^2", "I_y": "kg m^2", "I_z": "kg m^2",
    "K_ftx": "N/(m/s)", "K_fty": "N/(m/s)", "K_ftz": "N/(m/s)",
    "K_fax": "N m/(rad/s)^2", "K_fay": "N m/(rad/s)^2", "K_faz": "N m/(rad/s)^2",
    "J_r": "kg m^2", "omega_max": "rad/s", "rotor_radius": "m", "air_density": "kg/m^3",
}  # fmt: skip


@njit(**JIT_OPTIONS)
def mix(U: np.ndarray, P: np.ndarray, omega2: np.ndarray) -> None:
    """Inverse of eq. 2: rotor speeds squared [(rad/s)^2] for the inputs U = (U1..U4), unclipped."""
    s = U[0] / P[P_KP]
    r = U[1] / P[P_KP]
    q = U[2] / P[P_KP]
    y = U[3] / P[P_KD]
    omega2[0] = 0.25 * (s + y) - 0.5 * r
    omega2[1] = 0.25 * (s - y) - 0.5 * q
    omega2[2] = 0.25 * (s + y) + 0.5 * r
    omega2[3] = 0.25 * (s - y) + 0.5 * q


@njit(**JIT_OPTIONS)
def unmix(omega2: np.ndarray, P: np.ndarray, U: np.ndarray) -> None:
    """Eq. 2: inputs U = (U1 [N], U2 [N], U3 [N], U4 [N m]) from rotor speeds squared."""
    kp = P[P_KP]
    kd = P[P_KD]
    U[0] = kp * (omega2[0] + omega2[1] + omega2[2] + omega2[3])
    U[1] = kp * (omega2[2] - omega2[0])
    U[2] = kp * (omega2[3] - omega2[1])
    U[3] = kd * (omega2[0] - omega2[1] + omega2[2] - omega2[3])


@njit(**JIT_OPTIONS)
def mix_saturate(
    U_cmd: np.ndarray, P: np.ndarray, omega: np.ndarray, U_out: np.ndarray, work: np.ndarray
) -> tuple[float, bool]:
    """Mix, clip each rotor to 0 <= omega_i^2 <= omega_max^2, and recompute the applied inputs.

    Returns (Omega bar [rad/s] of eq. 3, whether any rotor saturated). ``omega`` receives the
    rotor speeds [rad/s], ``U_out`` the inputs the rotors actually produce.
    """
    mix(U_cmd, P, work)
    w2max = P[P_WMAX] * P[P_WMAX]
    sat = False
    for i in range(4):
        v = work[i]
        if not (v >= 0.0):  # also catches NaN
            v = 0.0
            sat = True
        elif v > w2max:
            v = w2max
            sat = True
        work[i] = v
        omega[i] = math.sqrt(v)
    unmix(work, P, U_out)
    return omega[0] - omega[1] + omega[2] - omega[3], sat

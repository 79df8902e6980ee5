"""The wind the plant flies in: the discrete turbulence of two generators plus the mean wind
(:class:`WindModel`), the scenario's wind settings (:class:`WindConfig`), the compiled step of
the turbulence state, and the wind-to-disturbance mapping d0 of eq. 6 (docs/wind.md).

One ``numpy.random.Generator`` (the scenario's wind stream) supplies the initial state drawn from
the stationary distribution, then ``n`` standard normals per step; drawing them one step at a time
or in bulk gives the same numbers, so batch and real-time runs agree.
"""

from __future__ import annotations

import math
from dataclasses import dataclass, field

import numpy as np
import scipy.linalg as sla
from numba import njit

from firmware_sim.jit_options import JIT_OPTIONS
from firmware_sim.model.airframe import (
    P_D,
    P_G,
    P_IX,
    P_IY,
    P_IZ,
    P_KFTX,
    P_KFTY,
    P_KFTZ,
    P_M,
    P_RHO,
    P_RR,
    Airframe,
)
from firmware_sim.model.turbulence import (
    ContinuousGenerator,
    discretize_block,
    low_altitude_params,
    psd_factor,
    von_karman_generator,
)

#: the channels of d0 (eq. 6), in order [rad/s^2, rad/s^2, rad/s^2, m/s^2, m/s^2, m/s^2]
D0_NAMES = ("d_phi", "d_theta", "d_psi", "d_x", "d_y", "d_z")


# ---- the discrete wind model -----------------------------------------------------------------
@dataclass(frozen=True, eq=False)
class WindModel:
    """Discrete turbulence of two independent generators plus the mean wind.

    The state ``s`` (n,) is the concatenation of independent blocks: the position generator's
    ``[u] [v] [w]`` and then the attitude generator's ``[v+r] [w+q] [p]`` (see ``block_names``).
    Per step (dt): ``s <- Ad s + Ld z`` with ``z ~ N(0, I_n)``, and ``gust = C s`` =
    [u_g, v_g, w_g] [m/s] (position generator, turbulence axes) and [p_g, q_g, r_g] [rad/s]
    (attitude generator, turbulence axes). See :func:`wind_advance`, :func:`wind_disturbance`.

    All arrays are float64 (``blocks`` int64) and C-contiguous; treat them as read-only. A disabled
    or calm model has n = 0: ``Ad``/``Ld`` (0, 0), ``C`` (6, 0), ``blocks`` (0, 2).

    Attributes:
        Ad: (n, n) block-diagonal transition matrix expm(A dt).
        Ld: (n, n) block-diagonal, lower-triangular blocks, Ld Ld^T = Qd (process noise).
        C: (6, n) output matrix. blocks: (nb, 2) int64 rows (start, size).
        n_noise: standard normals per step (= n).
        mean_wind: (3,) inertial mean wind velocity [m/s] (zero if ``include_mean`` is false).
        direction_rad: direction the wind blows toward, CCW from +X toward +Y [rad].
        dt: step [s]. stationary_cov: (n, n) stationary covariance of s (discrete Lyapunov).
        L0: (n, n) lower-triangular factor of ``stationary_cov``.
        block_names: "position.u", ..., "attitude.p".
        position_params, attitude_params: :func:`low_altitude_params` of each generator (empty if
            the generator is off). position_V, attitude_V: airspeeds [m/s]. span_m: span b [m].
    """

    Ad: np.ndarray
    Ld: np.ndarray
    C: np.ndarray
    blocks: np.ndarray
    n_noise: int
    mean_wind: np.ndarray
    direction_rad: float
    dt: float
    stationary_cov: np.ndarray
    L0: np.ndarray
    block_names: tuple[str, ...] = ()
    position_params: dict[str, float] = field(default_factory=dict)
    attitude_params: dict[str, float] = field(default_factory=dict)
    position_V: float = 0.0
    attitude_V: float = 0.0
    span_m: float = 0.0

    @property
    def n(self) -> int:
        """Number of turbulence states."""
        return int(self.Ad.shape[0])

    @classmethod
    def from_generators(
        cls,
        position: ContinuousGenerator | None,
        attitude: ContinuousGenerator | None,
        dt: float,
        mean_wind: np.ndarray | tuple[float, float, float] = (0.0, 0.0, 0.0),
        direction_rad: float = 0.0,
        span_m: float | None = None,
    ) -> WindModel:
        """Discretise and combine two continuous generators (either may be None: switched off).

        The position generator contributes its u, v, w rows of C, the attitude generator its p,
        q, r rows; blocks feeding none of the used rows are dropped.
        """
        if not (math.isfinite(dt) and dt > 0.0):
            raise ValueError(f"dt must be finite and > 0, got {dt!r}")
        parts: list[tuple[str, np.ndarray, np.ndarray, np.ndarray]] = []  # name, Ad, Qd, C6
        for label, gen, rows in (
            ("position", position, (0, 1, 2)),
            ("attitude", attitude, (3, 4, 5)),
        ):
            if gen is None:
                continue
            for i, bname in enumerate(gen.block_names):
                A, b, Cb = gen.block(i)
                C6 = np.zeros_like(Cb)
                C6[list(rows)] = Cb[list(rows)]
                if not np.any(C6):
                    continue
                Ad, Qd = discretize_block(A, b, dt)
                parts.append((f"{label}.{bname}", Ad, Qd, C6))
        n = sum(p[1].shape[0] for p in parts)
        Ad = np.zeros((n, n))
        Ld = np.zeros((n, n))
        P0 = np.zeros((n, n))
        L0 = np.zeros((n, n))
        C = np.zeros((6, n))
        blocks = np.zeros((len(parts), 2), dtype=np.int64)
        s = 0
        for i, (_, Adb, Qdb, C6) in enumerate(parts):
            k = Adb.shape[0]
            sl = slice(s, s + k)
            Ad[sl, sl] = Adb
            Ld[sl, sl] = psd_factor(Qdb)
            Pb = sla.solve_discrete_lyapunov(Adb, Qdb)
            Pb = 0.5 * (Pb + Pb.T)
            P0[sl, sl] = Pb
            L0[sl, sl] = psd_factor(Pb)
            C[:, sl] = C6
            blocks[i] = (s, k)
            s += k
        mw = np.ascontiguousarray(np.asarray(mean_wind, dtype=np.float64).reshape(3))
        gen_span = next((g.span_m for g in (position, attitude) if g is not None), 0.0)
        return cls(
            Ad=np.ascontiguousarray(Ad),
            Ld=np.ascontiguousarray(Ld),
            C=np.ascontiguousarray(C),
            blocks=np.ascontiguousarray(blocks),
            n_noise=n,
            mean_wind=mw,
            direction_rad=float(direction_rad),
            dt=float(dt),
            stationary_cov=P0,
            L0=np.ascontiguousarray(L0),
            block_names=tuple(p[0] for p in parts),
            position_params=dict(position.params) if position is not None else {},
            attitude_params=dict(attitude.params) if attitude is not None else {},
            position_V=position.V if position is not None else 0.0,
            attitude_V=attitude.V if attitude is not None else 0.0,
            span_m=float(span_m) if span_m is not None else gen_span,
        )

    def initial_state(self, rng: np.random.Generator) -> np.ndarray:
        """A draw from the stationary distribution: ``L0 z`` with z = ``rng.standard_normal(n)``.

        Draws exactly n normals from ``rng`` (the same stream then feeds the steps), so the
        turbulence is stationary from t = 0.
        """
        z = rng.standard_normal(self.n_noise)
        return np.ascontiguousarray(self.L0 @ z)

    def gust_variance(self) -> np.ndarray:
        """Stationary variance of the 6 gust outputs [(m/s)^2 x3, (rad/s)^2 x3]."""
        return np.einsum("ij,jk,ik->i", self.C, self.stationary_cov, self.C)

    def simulate(self, rng: np.random.Generator, n_steps: int) -> np.ndarray:
        """Gust series (n_steps, 6) at t = k dt, k = 0..n_steps-1, starting from ``initial_state``.

        Row 0 is ``C s0``; row k is the output after k calls of :func:`wind_advance`, with the
        per-step normals drawn from ``rng`` after the initial ones (identical to a per-step loop).
        """
        out = np.zeros((n_steps, 6))
        if n_steps <= 0:
            return out
        s = self.initial_state(rng)
        Z = rng.standard_normal((n_steps - 1, self.n_noise))
        _run(s, Z, self.Ad, self.Ld, self.blocks, self.C, np.zeros(self.n_noise), out)
        return out


# ---- configuration ----------------------------------------------------------------------------


@dataclass(frozen=True)
class WindConfig:
    """The scenario's ``[wind]`` table.

    Attributes:
        enabled: wind on/off (default true).
        speed_mps: W20 (wind speed at 20 ft, sets the intensity) and the mean wind speed of the
            position generator; also its airspeed V for a hovering vehicle [m/s] (default 0).
        attitude_speed_mps: the same for the attitude generator (default: ``speed_mps``). The paper
            (section 5.1) uses 5 m/s for attitude and 8 m/s for position.
        direction_rad: direction the wind blows TOWARD, counter-clockwise from +X toward +Y in the
            paper frame [rad] (default 0). Shared by both generators.
        altitude_m: altitude for the scale lengths and intensities [m] (default 10). The filters
            are stationary, not scheduled on the vehicle's altitude.
        include_mean: add the mean wind ``speed_mps`` along ``direction_rad`` (default true).
        span_m: span b for the rotational filters [m] (default: 2 (d + rotor_radius), tip-to-tip).
        sample_period_s: the turbulence is sampled exactly (not approximated) every this many
            seconds and held in between [s] (default 0.01: 100 Hz, far above the forming filters'
            bandwidth of a few Hz; set it to the tick, 0.001, for a sample every tick).
    """

    enabled: bool = True
    speed_mps: float = 0.0
    attitude_speed_mps: float | None = None
    direction_rad: float = 0.0
    altitude_m: float = 10.0
    include_mean: bool = True
    span_m: float | None = None
    sample_period_s: float = 0.01

    @property
    def active(self) -> bool:
        """True when any wind (mean or turbulence) acts."""
        return self.enabled and (self.speed_mps > 0.0 or self.attitude_speed > 0.0)

    def describe(self) -> str:
        """Text for ``quadftc scenario check``: speeds, direction, scale lengths, intensities."""
        if not self.active:
            return "none"
        parts = [
            f"position generator {self.speed_mps:g} m/s, attitude generator "
            f"{self.attitude_speed:g} m/s, blowing toward {self.direction_rad:g} rad, "
            f"altitude {self.altitude_m:g} m, sampled every {self.sample_period_s:g} s"
        ]
        for label, V in (("position", self.speed_mps), ("attitude", self.attitude_speed)):
            if V > 0:
                q = low_altitude_params(self.altitude_m, V)
                parts.append(
                    f"{label}: Lu = Lv = {q['Lu']:.1f} m, Lw = {q['Lw']:.1f} m, "
                    f"sigma_u = sigma_v = {q['sigma_u']:.3f} m/s, sigma_w = {q['sigma_w']:.3f} m/s"
                )
        if self.enabled and self.include_mean and self.speed_mps > 0:
            parts.append(f"mean wind {self.speed_mps:g} m/s included")
        return "\n              ".join(parts)

    @property
    def attitude_speed(self) -> float:
        """Effective attitude-generator speed [m/s]."""
        return self.speed_mps if self.attitude_speed_mps is None else self.attitude_speed_mps

    def span_for(self, airframe: Airframe) -> float:
        """Span b [m]: ``span_m`` or the airframe's tip-to-tip 2 (d + rotor_radius)."""
        return (
            self.span_m if self.span_m is not None else 2.0 * (airframe.d + airframe.rotor_radius)
        )

    def build(self, airframe: Airframe, dt: float) -> WindModel:
        """The discrete :class:`WindModel` at step dt [s] for this airframe (span default)."""
        span = self.span_for(airframe)
        pos = att = None
        if self.enabled and self.speed_mps > 0.0:
            V = self.speed_mps
            pos = von_karman_generator(
                V, low_altitude_params(self.altitude_m, V), span, ("u", "v", "w")
            )
        if self.enabled and self.attitude_speed > 0.0:
            V = self.attitude_speed
            att = von_karman_generator(
                V, low_altitude_params(self.altitude_m, V), span, ("p", "q", "r")
            )
        mean = np.zeros(3)
        if self.enabled and self.include_mean:
            mean[0] = self.speed_mps * math.cos(self.direction_rad)
            mean[1] = self.speed_mps * math.sin(self.direction_rad)
        return WindModel.from_generators(pos, att, dt, mean, self.direction_rad, span)


# ---- compiled kernels -------------------------------------------------------------------------
@njit(**JIT_OPTIONS)
def wind_output(s: np.ndarray, C: np.ndarray, blocks: np.ndarray, gust_out6: np.ndarray) -> None:
    """gust_out6 = C s: [u_g, v_g, w_g] [m/s] and [p_g, q_g, r_g] [rad/s], turbulence axes."""
    g0 = 0.0
    g1 = 0.0
    g2 = 0.0
    g3 = 0.0
    g4 = 0.0
    g5 = 0.0
    for bi in range(blocks.shape[0]):
        for j in range(blocks[bi, 0], blocks[bi, 0] + blocks[bi, 1]):
            sj = s[j]
            g0 += C[0, j] * sj
            g1 += C[1, j] * sj
            g2 += C[2, j] * sj
            g3 += C[3, j] * sj
            g4 += C[4, j] * sj
            g5 += C[5, j] * sj
    gust_out6[0] = g0
    gust_out6[1] = g1
    gust_out6[2] = g2
    gust_out6[3] = g3
    gust_out6[4] = g4
    gust_out6[5] = g5


@njit(**JIT_OPTIONS)
def wind_advance(
    s: np.ndarray,
    z: np.ndarray,
    Ad: np.ndarray,
    Ld: np.ndarray,
    blocks: np.ndarray,
    C: np.ndarray,
    gust_out6: np.ndarray,
    scratch: np.ndarray,
) -> None:
    """One exact step of the turbulence: s <- Ad s + Ld z, then gust_out6 = C s.

    Args:
        s: (n,) turbulence state, updated in place.
        z: (n,) standard normals for this step.
        Ad, Ld: (n, n) from :class:`WindModel` (block diagonal; Ld blocks lower triangular).
        blocks: (nb, 2) int64 (start, size) rows; only these diagonal blocks are touched.
        C: (6, n). gust_out6: (6,) receives the gusts. scratch: (n,) work space.

    No allocation. The output is C times the *new* state (the gust at the end of the step).
    """
    for bi in range(blocks.shape[0]):
        b0 = blocks[bi, 0]
        b1 = b0 + blocks[bi, 1]
        for i in range(b0, b1):
            acc = 0.0
            for j in range(b0, b1):
                acc += Ad[i, j] * s[j]
            for j in range(b0, i + 1):
                acc += Ld[i, j] * z[j]
            scratch[i] = acc
        for i in range(b0, b1):
            s[i] = scratch[i]
    wind_output(s, C, blocks, gust_out6)


@njit(**JIT_OPTIONS)
def _run(
    s: np.ndarray,
    Z: np.ndarray,
    Ad: np.ndarray,
    Ld: np.ndarray,
    blocks: np.ndarray,
    C: np.ndarray,
    scratch: np.ndarray,
    out: np.ndarray,
) -> None:
    """out[0] = C s, out[k] = C s after k steps with normals Z[k-1]."""
    wind_output(s, C, blocks, out[0])
    for k in range(1, out.shape[0]):
        wind_advance(s, Z[k - 1], Ad, Ld, blocks, C, out[k], scratch)


@njit(**JIT_OPTIONS)
def wind_disturbance(
    gust6: np.ndarray,
    mean_wind3: np.ndarray,
    direction_rad: float,
    x: np.ndarray,
    P: np.ndarray,
    out6: np.ndarray,
) -> None:
    """Wind -> disturbance d0 = [d_phi, d_theta, d_psi, d_x, d_y, d_z] of eq. 6 (added in eq. 15).

    Translational [m/s^2]: the wind velocity in the inertial frame is
    ``v_w = mean_wind + Rz(direction) [u_g, v_g, w_g]`` (u_g along the mean wind, v_g 90 deg to its
    left, w_g up) and the translational drag acts on it:
    ``d_x = K_ftx v_wx / m``, ``d_y = K_fty v_wy / m``, ``d_z = K_ftz v_wz / m``.
    The plant's own drag ``-K_ft x_dot / m`` (a9..a11 of eq. 15) is already in the dynamics, so the
    total is ``-K_ft (x_dot - v_w) / m``.

    Rotational [rad/s^2]: the gust rates (p_g, q_g, r_g) are in turbulence axes (x along the mean
    wind, z up); they are rotated about Z by ``direction`` into the inertial frame and then into
    body axes, ``omega_b = R^T omega_I`` with ``R = Rz(psi) Ry(theta) Rx(phi)`` (ZYX, as eq. 1).
    A gust rate acts like the vehicle rotating at -omega_g in still air:

    * roll/pitch, differential rotor inflow: a rotor at arm d sees an axial gust velocity
      +-p_b d and its thrust changes by -c_w times that, with c_w = 2 rho A v_h the
      momentum-theory heave-damping limit of a stiff rotor at hover (A = pi R^2, R the rotor
      radius, v_h = sqrt(T_h / (2 rho A)), T_h = m g / 4; so c_w = sqrt(2 rho A T_h)). The two
      rotors on the axis give the torque 2 d^2 c_w p_b:
      ``d_phi = 2 d^2 c_w p_b / I_x``, ``d_theta = 2 d^2 c_w q_b / I_y``;
    * yaw, in-plane drag of the four hubs (K_ftx shared over them, each moving at r d):
      ``d_psi = K_ftx d^2 r_b / I_z``.

    Only the gust part is modelled: the paper's plant has no rate damping of its own (its
    aerodynamic friction is quadratic, -K_fa p|p|), so adding the vehicle's own rate damping here
    would change the plant.

    Args:
        gust6: [u_g, v_g, w_g] [m/s], [p_g, q_g, r_g] [rad/s] (``wind_advance`` output).
        mean_wind3: inertial mean wind [m/s] (``WindModel.mean_wind``).
        direction_rad: wind direction [rad] (``WindModel.direction_rad``).
        x: vehicle state (eq. 13); only phi, theta, psi (x[0], x[2], x[4]) are read.
        P: packed truth parameters (``Airframe.pack`` of the truth airframe).
        out6: receives d0. No allocation.
    """
    cd = math.cos(direction_rad)
    sd = math.sin(direction_rad)
    m = P[P_M]
    # translational
    vwx = mean_wind3[0] + cd * gust6[0] - sd * gust6[1]
    vwy = mean_wind3[1] + sd * gust6[0] + cd * gust6[1]
    vwz = mean_wind3[2] + gust6[2]
    out6[3] = P[P_KFTX] * vwx / m
    out6[4] = P[P_KFTY] * vwy / m
    out6[5] = P[P_KFTZ] * vwz / m
    # gust rates: turbulence axes -> inertial
    pI = cd * gust6[3] - sd * gust6[4]
    qI = sd * gust6[3] + cd * gust6[4]
    rI = gust6[5]
    # inertial -> body: omega_b = R^T omega_I, R = Rz(psi) Ry(theta) Rx(phi)
    cph = math.cos(x[0])
    sph = math.sin(x[0])
    cth = math.cos(x[2])
    sth = math.sin(x[2])
    cps = math.cos(x[4])
    sps = math.sin(x[4])
    pb = cps * cth * pI + sps * cth * qI - sth * rI
    qb = (cps * sth * sph - sps * cph) * pI + (sps * sth * sph + cps * cph) * qI + cth * sph * rI
    rb = (cps * sth * cph + sps * sph) * pI + (sps * sth * cph - cps * sph) * qI + cth * cph * rI
    d = P[P_D]
    rr = P[P_RR]
    cw = math.sqrt(2.0 * P[P_RHO] * math.pi * rr * rr * 0.25 * m * P[P_G])
    k = 2.0 * d * d * cw
    out6[0] = k * pb / P[P_IX]
    out6[1] = k * qb / P[P_IY]
    out6[2] = P[P_KFTX] * d * d * rb / P[P_IZ]


def rotor_heave_damping(airframe: Airframe) -> float:
    """c_w = 2 rho A v_h = sqrt(2 rho A m g / 4) [N/(m/s)], per rotor (:func:`wind_disturbance`)."""
    A = math.pi * airframe.rotor_radius**2
    return math.sqrt(2.0 * airframe.air_density * A * airframe.hover_thrust / 4.0)

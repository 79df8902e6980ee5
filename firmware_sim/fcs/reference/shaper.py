"""Streamed position, velocity, acceleration and yaw setpoints (SET_POSITION_TARGET_LOCAL_NED
semantics, in the paper frame) shaped into a reference smooth up to snap within per-axis
velocity and acceleration limits (docs/reference.md, "Setpoint shaping").
"""

from __future__ import annotations

import math

import numpy as np
import scipy.linalg
from numba import njit
from numpy.typing import ArrayLike, NDArray

from firmware_sim.fcs.reference.layout import (
    REF_SIZE,
    REF_YAW,
    FloatArray,
)
from firmware_sim.jit_options import JIT_OPTIONS

MODE_HOLD, MODE_POS, MODE_VEL, MODE_ACC = 0, 1, 2, 3
N_CH = 4  # x, y, z, yaw
N_ST = 7  # per channel: r, r_dot (rate-limited target), y, y', y'', y''', y'''' (filter)


@njit(**JIT_OPTIONS)
def _shaper_kernel(
    state: FloatArray,
    mode: NDArray[np.int64],
    tgt: FloatArray,
    age: float,
    vmax: FloatArray,
    amax: FloatArray,
    max_extrap: float,
    k_lin: float,
    lead1: float,
    lead2: float,
    dt: float,
    ad: FloatArray,
    bd: FloatArray,
    out: FloatArray,
) -> None:
    """One step for all 4 channels. ``tgt[c] = (P, V, A)`` as set; ``age`` = time since set [s]."""
    tmp = np.empty(N_ST)
    for c in range(N_CH):
        r = state[c, 0]
        rv = state[c, 1]
        m = mode[c]
        p_set, v_set, a_set = tgt[c, 0], tgt[c, 1], tgt[c, 2]
        # feed-forward dead-reckoning of the set target, for at most max_extrap seconds
        tau = min(age, max_extrap)
        tau_next = min(age + dt, max_extrap)
        if m == MODE_POS:
            vt = v_set + a_set * tau
            # lead the target by the filter's lag, (1 + s/omega)^5 ~ 1 + lead1 s + lead2 s^2, so
            # that a target moving at constant velocity or acceleration is followed without lag
            pt = p_set + v_set * tau + 0.5 * a_set * tau * tau + lead1 * vt + lead2 * a_set
            if age < max_extrap:
                vt_next = v_set + a_set * tau_next
            else:  # the extrapolated target has stopped (where it was, lead included)
                vt = 0.0
                vt_next = 0.0
            e = pt - r
            s = 1.0 if e >= 0.0 else -1.0
            d = s * e  # distance to the target, >= 0
            q = s * (rv - vt)  # approach speed
            # next approach speed on the braking curve q = sqrt(b^2 + 2 a d) - b (b = a / k_lin),
            # solved implicitly for the distance left after this step, d - (q + q_next) dt / 2
            a = amax[c]
            b = a / k_lin
            arg = 2.0 * a * d - a * dt * q
            if arg > 0.0:
                c1 = 2.0 * b + a * dt
                q_next = 0.5 * (-c1 + math.sqrt(c1 * c1 + 4.0 * arg))
            else:
                q_next = 0.0
            v_cmd = vt_next + s * q_next
        elif m == MODE_VEL:
            v_cmd = v_set + a_set * tau_next
        elif m == MODE_ACC:
            v_cmd = rv + a_set * dt
        else:
            v_cmd = 0.0
        v_cmd = min(max(v_cmd, -vmax[c]), vmax[c])
        u = min(max((v_cmd - rv) / dt, -amax[c]), amax[c])
        for i in range(N_ST):
            acc = bd[i] * u
            for j in range(N_ST):
                acc += ad[i, j] * state[c, j]
            tmp[i] = acc
        for i in range(N_ST):
            state[c, i] = tmp[i]
    for c in range(3):
        for k in range(5):
            out[3 * k + c] = state[c, 2 + k]
    out[15] = state[3, 2]
    out[16] = state[3, 3]
    out[17] = state[3, 4]


def _filter_matrices(omega: float, dt: float) -> tuple[FloatArray, FloatArray]:
    """Exact (zero-order-hold, expm) discretisation of one channel.

    States ``[r, r', y, y', y'', y''', y'''']``, input ``u = r''``. ``r`` is the rate-limited
    target; ``y`` follows it through ``omega^5 / (s + omega)^5``.
    """
    a = np.zeros((N_ST + 1, N_ST + 1))
    a[0, 1] = 1.0
    a[1, N_ST] = 1.0  # input column
    for i in range(2, 6):
        a[i, i + 1] = 1.0
    binom = [1.0, 5.0, 10.0, 10.0, 5.0]
    a[6, 0] = omega**5
    for k in range(5):
        a[6, 2 + k] = -binom[k] * omega ** (5 - k)
    m = scipy.linalg.expm(a * dt)
    return np.ascontiguousarray(m[:N_ST, :N_ST]), np.ascontiguousarray(m[:N_ST, N_ST])


def _wrap_pi(a: float) -> float:
    return (a + math.pi) % (2.0 * math.pi) - math.pi


class SetpointShaper:
    """Turns streamed setpoints into a reference smooth up to snap, within velocity/accel limits.

    Per channel (x, y, z, yaw) two stages run at the step ``dt``:

    1. a **rate-limited target** ``r``: a double integrator ``r'' = u`` with ``|u| <= a_max`` and
       ``|r'| <= v_max``, steered towards the latest setpoint (position: along the braking curve
       ``v = sqrt(b^2 + 2 a_max d) - b``, ``b = a_max / k``, ``k = 0.25 / dt``, which stops exactly
       at the target without reversing; velocity: accelerate at most ``a_max`` to it; acceleration:
       apply it, clipped);
    2. a **critically damped 5th-order reference model** ``y = omega^5 / (s + omega)^5 r``,
       discretised exactly (matrix exponential, zero-order hold on ``u``), whose states are the
       output and its derivatives up to snap.

    The filter's impulse response is non-negative with unit area, so ``|y'| <= v_max`` and
    ``|y''| <= a_max`` hold exactly (per axis), ``|y'''| <= 0.391 omega a_max``, ``|y''''| <=
    0.270 omega^2 a_max``; and a target reached without reversal (a position step) gives a
    monotone output: no overshoot (up to rounding, ~1e-12 m). Bandwidth of the linear stage:
    -3 dB at ``0.386 omega`` (3.09 rad/s = 0.49 Hz for the default omega = 8 rad/s), DC group
    delay ``5 / omega`` (0.625 s). Large steps are limited by ``v_max``/``a_max`` instead: a step
    of D > v_max^2 / a_max takes about ``D / v_max + v_max / a_max + 5 / omega`` seconds.

    Setpoint semantics (``set_target``), like SET_POSITION_TARGET_LOCAL_NED's type_mask: ``None``
    or NaN components are not controlled, and every call replaces the whole setpoint. Per axis:

    * finite position: tracked, with velocity and acceleration (if finite) as feed-forward: the
      target is dead-reckoned ``p + v tau + a tau^2 / 2`` for ``tau`` up to
      ``max_extrapolation_s`` after the call, then it stops there (so a stream at 20 Hz moves
      smoothly, and a lost stream does not run away);
    * else finite velocity: held (``+ a tau`` for ``tau`` up to ``max_extrapolation_s``); the
      position integrates;
    * else finite acceleration: applied (clipped to ``a_max``) until the velocity limit;
    * else: the axis brakes to rest and holds where it stops.

    Yaw: a finite ``yaw`` is tracked the short way round (with ``yaw_rate`` as feed-forward), else
    a finite ``yaw_rate`` is held, else yaw brakes and holds. The yaw output is continuous (not
    wrapped).

    Moving targets: where a position is tracked, the rate-limited target leads the set point by
    the filter's lag, ``+ (5 / omega) v + (10 / omega^2) a`` (the first terms of
    ``(1 + s / omega)^5``), so a target streamed at constant velocity (or acceleration) is
    followed without steady lag. For a step (v = a = 0) this changes nothing.

    Deterministic: the same calls give bit-identical outputs.
    """

    def __init__(
        self,
        dt: float,
        *,
        omega_rad_s: float = 8.0,
        max_velocity_mps: ArrayLike = (2.0, 2.0, 1.0),
        max_acceleration_mps2: ArrayLike = (2.0, 2.0, 2.0),
        max_yaw_rate_rad_s: float = 0.8,
        max_yaw_accel_rad_s2: float = 2.0,
        max_extrapolation_s: float = 0.5,
        position: ArrayLike = (0.0, 0.0, 0.0),
        yaw: float = 0.0,
    ) -> None:
        """
        Args:
            dt: step [s] (> 0), e.g. 1e-3 for the 1 kHz loop.
            omega_rad_s: pole of the 5th-order reference model [rad/s] (> 0).
            max_velocity_mps: per-axis |v| limits (x, y, z) [m/s], scalar or 3 values (> 0).
            max_acceleration_mps2: per-axis |a| limits [m/s^2] (> 0); see
                :func:`tilt_limited_acceleration` to derive them from a tilt limit. The defaults
                keep the tilt below atan(2 sqrt(2) / (9.81 - 2)) = 19.9 deg.
            max_yaw_rate_rad_s, max_yaw_accel_rad_s2: yaw limits (> 0).
            max_extrapolation_s: how long a setpoint is dead-reckoned from its derivatives [s].
            position, yaw: initial state (at rest) [m], [rad].
        """
        if not (isinstance(dt, int | float) and dt > 0.0 and math.isfinite(dt)):
            raise ValueError(f"dt must be a finite number > 0 s, got {dt!r}")
        if not omega_rad_s > 0.0:
            raise ValueError(f"omega_rad_s must be > 0, got {omega_rad_s!r}")
        vmax = np.broadcast_to(np.asarray(max_velocity_mps, dtype=float), (3,))
        amax = np.broadcast_to(np.asarray(max_acceleration_mps2, dtype=float), (3,))
        self._vmax = np.array([*vmax, max_yaw_rate_rad_s], dtype=float)
        self._amax = np.array([*amax, max_yaw_accel_rad_s2], dtype=float)
        if not (np.all(self._vmax > 0) and np.all(self._amax > 0)):
            raise ValueError("velocity and acceleration limits must all be > 0")
        if not max_extrapolation_s >= 0.0:
            raise ValueError(f"max_extrapolation_s must be >= 0, got {max_extrapolation_s!r}")
        self.dt = float(dt)
        self.omega = float(omega_rad_s)
        self.max_extrapolation_s = float(max_extrapolation_s)
        self._k_lin = 0.25 / self.dt
        self._ad, self._bd = _filter_matrices(self.omega, self.dt)
        self._state = np.zeros((N_CH, N_ST))
        self._mode = np.zeros(N_CH, dtype=np.int64)
        self._tgt = np.zeros((N_CH, 3))
        self._k = 0
        self._k_set = 0
        self._out = np.zeros(REF_SIZE)
        self.reset(position, yaw)

    # ---- properties ------------------------------------------------------------------------
    @property
    def t(self) -> float:
        """Shaper time [s] = steps taken x dt."""
        return self._k * self.dt

    @property
    def bandwidth_rad_s(self) -> float:
        """-3 dB bandwidth of the linear stage, ``omega sqrt(2^(1/5) - 1)`` [rad/s]."""
        return self.omega * math.sqrt(2.0**0.2 - 1.0)

    @property
    def group_delay_s(self) -> float:
        """DC group delay of the linear stage, ``5 / omega`` [s]."""
        return 5.0 / self.omega

    @property
    def max_velocity(self) -> FloatArray:
        return self._vmax.copy()

    @property
    def max_acceleration(self) -> FloatArray:
        return self._amax.copy()

    # ---- control ---------------------------------------------------------------------------
    def reset(self, position: ArrayLike = (0.0, 0.0, 0.0), yaw: float = 0.0) -> None:
        """Rest at ``position`` [m] / ``yaw`` [rad], every axis holding; time back to 0."""
        pos = np.asarray(position, dtype=float).reshape(3)
        self._state[:] = 0.0
        self._state[:3, 0] = pos
        self._state[:3, 2] = pos
        self._state[3, 0] = yaw
        self._state[3, 2] = yaw
        self._mode[:] = MODE_HOLD
        self._tgt[:] = 0.0
        self._k = 0
        self._k_set = 0
        self._refresh_output()

    def set_target(
        self,
        position: ArrayLike | None = None,
        velocity: ArrayLike | None = None,
        acceleration: ArrayLike | None = None,
        yaw: float | None = None,
        yaw_rate: float | None = None,
    ) -> None:
        """Replace the setpoint (all fields at once, like one MAVLink message).

        Args:
            position: (x, y, z) [m]; None or NaN components = not controlled.
            velocity: (vx, vy, vz) [m/s]; feed-forward where position is given, else the target.
            acceleration: (ax, ay, az) [m/s^2]; feed-forward, or the target where neither
                position nor velocity is given.
            yaw: psi [rad] (taken the short way round from the current target).
            yaw_rate: psi_dot [rad/s]; feed-forward with yaw, else the target.
        """
        nan3 = np.full(3, np.nan)
        p = nan3 if position is None else np.asarray(position, dtype=float).reshape(3)
        v = nan3 if velocity is None else np.asarray(velocity, dtype=float).reshape(3)
        a = nan3 if acceleration is None else np.asarray(acceleration, dtype=float).reshape(3)
        psi = math.nan if yaw is None else float(yaw)
        rate = math.nan if yaw_rate is None else float(yaw_rate)
        for c in range(3):
            self._set_channel(c, p[c], v[c], a[c])
        if math.isfinite(psi):
            psi = self._state[3, 0] + _wrap_pi(psi - self._state[3, 0])
        self._set_channel(3, psi, rate, math.nan)
        self._k_set = self._k

    def _set_channel(self, c: int, p: float, v: float, a: float) -> None:
        fp, fv, fa = math.isfinite(p), math.isfinite(v), math.isfinite(a)
        if fp:
            self._mode[c] = MODE_POS
        elif fv:
            self._mode[c] = MODE_VEL
        elif fa:
            self._mode[c] = MODE_ACC
        else:
            self._mode[c] = MODE_HOLD
        self._tgt[c] = (p if fp else 0.0, v if fv else 0.0, a if fa else 0.0)

    def step(self) -> FloatArray:
        """Advance by ``dt`` and return the reference at the new time, packed (18,) (``REF_*``).

        The returned array is a fresh copy.
        """
        age = (self._k - self._k_set) * self.dt
        _shaper_kernel(
            self._state,
            self._mode,
            self._tgt,
            age,
            self._vmax,
            self._amax,
            self.max_extrapolation_s,
            self._k_lin,
            5.0 / self.omega,
            10.0 / self.omega**2,
            self.dt,
            self._ad,
            self._bd,
            self._out,
        )
        self._k += 1
        return self._out.copy()

    def run(self, n: int) -> FloatArray:
        """``n`` steps; returns (n, 18)."""
        return np.array([self.step() for _ in range(n)]).reshape(n, REF_SIZE)

    def output(self) -> FloatArray:
        """The reference at the current time without stepping, packed (18,)."""
        return self._out.copy()

    def _refresh_output(self) -> None:
        s = self._state
        for c in range(3):
            for k in range(5):
                self._out[3 * k + c] = s[c, 2 + k]
        self._out[REF_YAW:REF_SIZE] = s[3, 2:5]

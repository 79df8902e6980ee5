"""PX4's ``LowPassFilter2p``: the second-order Butterworth low-pass (bilinear transform, Direct
Form II) that the PID and INDI run on the measured rates, with its two delay elements kept in a
controller's state vector (docs/pid.md, docs/indi.md)."""

from __future__ import annotations

import math

import numpy as np
from numba import njit

from firmware_sim.jit_options import JIT_OPTIONS


@njit(**JIT_OPTIONS)
def lp2p_coeffs(cutoff_hz: float, dt: float) -> tuple[float, float, float, float, float]:
    """PX4 ``LowPassFilter2p`` (2nd-order Butterworth, bilinear) coefficients (b0, b1, b2, a1,
    a2) for a cutoff [Hz] at the tick dt [s]; a pass-through if the cutoff is <= 0 or at/above
    Nyquist."""
    fs = 1.0 / dt
    if cutoff_hz <= 0.0 or cutoff_hz >= 0.5 * fs:
        return 1.0, 0.0, 0.0, 0.0, 0.0
    ohm = math.tan(math.pi * cutoff_hz / fs)
    c = 1.0 + 2.0 * math.cos(math.pi / 4.0) * ohm + ohm * ohm
    b0 = ohm * ohm / c
    a1 = 2.0 * (ohm * ohm - 1.0) / c
    a2 = (1.0 - 2.0 * math.cos(math.pi / 4.0) * ohm + ohm * ohm) / c
    return b0, 2.0 * b0, b0, a1, a2


@njit(**JIT_OPTIONS)
def lp2p_reset(state: np.ndarray, i: int, sample: float, a1: float, a2: float) -> None:
    """Set the delay elements at ``state[i], state[i + 1]`` to the steady state for ``sample``."""
    d = 1.0 + a1 + a2
    v = sample / d if abs(d) > 1e-12 else sample
    state[i] = v
    state[i + 1] = v


@njit(**JIT_OPTIONS)
def lp2p_apply(
    state: np.ndarray, i: int, x: float, b0: float, b1: float, b2: float, a1: float, a2: float
) -> float:
    """One Direct-Form-II step of the filter whose delay elements are ``state[i], state[i + 1]``."""
    d0 = x - state[i] * a1 - state[i + 1] * a2
    y = d0 * b0 + state[i] * b1 + state[i + 1] * b2
    state[i + 1] = state[i]
    state[i] = d0
    return y

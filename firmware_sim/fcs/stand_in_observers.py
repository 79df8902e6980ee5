"""The two observers that estimate nothing: ``none`` (the raw measurement, fault estimates zero)
and ``oracle`` (the true state and faults: what no estimator can beat; docs/plugins.md)."""

from __future__ import annotations

import numpy as np
from numba import njit

from firmware_sim.fcs.plugin import ObserverPlugin
from firmware_sim.jit_options import JIT_OPTIONS


@njit(**JIT_OPTIONS)
def none_step(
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
    """x_hat = y; every fault estimate and rate zero."""
    for j in range(12):
        est[j] = y[j]
    for j in range(12, est.shape[0]):
        est[j] = 0.0


@njit(**JIT_OPTIONS)
def oracle_step(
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
    """The true state, this tick's true sensor faults and the previous tick's true actuator
    faults (the latest an estimator could know); rates zero."""
    for j in range(12):
        est[j] = x_true[j]
    for j in range(4):
        est[12 + j] = fa_prev[j]
    for j in range(6):
        est[16 + j] = fs_true[j]
    for j in range(22, est.shape[0]):
        est[j] = 0.0


NONE = ObserverPlugin(
    name="none",
    summary="the raw measurement, fault estimates zero",
    gains=(),
    state_size=0,
    step=none_step,
)
ORACLE = ObserverPlugin(
    name="oracle",
    summary="the true state and faults (bounds what any fault estimator could give)",
    gains=(),
    state_size=0,
    step=oracle_step,
)

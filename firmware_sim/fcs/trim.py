"""``trim``: the hover inputs held, U = (m g, 0, 0, 0) of the nominal airframe, with no feedback
(the open-loop reference every controller should beat; docs/plugins.md)."""

from __future__ import annotations

import numpy as np
from numba import njit

from firmware_sim.fcs.plugin import ControllerPlugin
from firmware_sim.jit_options import JIT_OPTIONS
from firmware_sim.model.airframe import P_G, P_M


@njit(**JIT_OPTIONS)
def trim_step(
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
    """U1 = m g [N] of the nominal airframe, U2 = U3 = U4 = 0; desired angles level, yaw the
    reference's."""
    U[0] = P_nom[P_M] * P_nom[P_G]
    U[1] = 0.0
    U[2] = 0.0
    U[3] = 0.0
    out[0] = 0.0
    out[1] = 0.0
    out[2] = ref[15]


TRIM = ControllerPlugin(
    name="trim",
    summary="hover inputs held (no feedback)",
    gains=(),
    state_size=0,
    internals=("phi_d", "theta_d", "psi_d"),
    step=trim_step,
)

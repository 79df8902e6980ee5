"""The two open-loop "controllers" a :class:`~firmware_sim.sim.simulation.Simulation` flies for
itself: inputs held from Python (``input_fn``: the parameter vector is the 4 inputs, set each
tick) and the replay of recorded commands (``replay_inputs``: ``params[0]`` is the chunk's
first tick k0, ``params[1 + 4 (k - k0) : 5 + 4 (k - k0)]`` the inputs of tick k). They are not in
the registry: a scenario cannot name them.
"""

from __future__ import annotations

import numpy as np
from numba import njit

from firmware_sim.fcs.plugin import DESIRED_ANGLES, ControllerPlugin
from firmware_sim.jit_options import JIT_OPTIONS


@njit(**JIT_OPTIONS)
def held_step(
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
    """U = params[0:4] [N, N, N, N m]; desired angles level, yaw the reference's."""
    for j in range(4):
        U[j] = params[j]
    out[0] = 0.0
    out[1] = 0.0
    out[2] = ref[15]


@njit(**JIT_OPTIONS)
def replay_step(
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
    """U of tick k from the chunk's recorded inputs; desired yaw the reference's."""
    o = 1 + 4 * (k - int(params[0]))
    for j in range(4):
        U[j] = params[o + j]
    out[2] = ref[15]


HELD = ControllerPlugin(
    name="external",
    summary="inputs set from Python each tick (Simulation's input_fn)",
    gains=(),
    state_size=0,
    internals=DESIRED_ANGLES,
    step=held_step,
)
REPLAY = ControllerPlugin(
    name="replay",
    summary="recorded commands replayed open loop (Simulation's replay_inputs)",
    gains=(),
    state_size=0,
    internals=DESIRED_ANGLES,
    step=replay_step,
)

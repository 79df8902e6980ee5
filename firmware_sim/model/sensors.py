"""Sensor model: y = C x + F_s f_s + v (eq. 16), with C = I_12 and F_s holding unit columns on the
velocity rows (x2, x4, x6, x8, x10, x12).

Sign convention: eq. 14 prints ``y = x - f_s``, but eq. 11, eq. 16 and Table 2 only make sense with
``y = x + f_s`` (Table 2's LOE ``-0.6 phi_dot`` must leave ``y = 0.4 phi_dot``); we follow eq. 16
(docs/paper-notes.md, M1).
"""

from __future__ import annotations

import numpy as np
from numba import njit

from firmware_sim.jit_options import JIT_OPTIONS

#: state rows measured with a possible sensor fault f_s1..f_s6
FS_ROWS = np.array([1, 3, 5, 7, 9, 11])


def sensor_matrices() -> tuple[np.ndarray, np.ndarray]:
    """(C, F_s) of eq. 16: C = I_12, F_s (12 x 6) with unit entries on the velocity rows."""
    C = np.eye(12)
    Fs = np.zeros((12, 6))
    for j, r in enumerate(FS_ROWS):
        Fs[r, j] = 1.0
    return C, Fs


@njit(**JIT_OPTIONS)
def measure(x: np.ndarray, f_s: np.ndarray, v: np.ndarray, y: np.ndarray) -> None:
    """Eq. 16 output: ``y = x + F_s f_s + v`` for one vehicle (x, v, y of length 12; f_s of 6)."""
    for i in range(12):
        y[i] = x[i] + v[i]
    for j in range(6):
        y[2 * j + 1] += f_s[j]

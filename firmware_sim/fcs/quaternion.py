"""Quaternion helpers for the compiled PX4-style cascade, as PX4's matrix library defines them.

Quaternions are ``[w, x, y, z]`` arrays in the paper's frame (Z up, body FLU); every function
writes into an output array so the 1 kHz step allocates nothing.
"""

from __future__ import annotations

import math

import numpy as np
from numba import njit

from firmware_sim.jit_options import JIT_OPTIONS


@njit(**JIT_OPTIONS)
def qmul(a: np.ndarray, b: np.ndarray, out: np.ndarray) -> None:
    """Hamilton product ``out = a b`` (scalar first); out may not alias a or b."""
    out[0] = a[0] * b[0] - a[1] * b[1] - a[2] * b[2] - a[3] * b[3]
    out[1] = a[0] * b[1] + a[1] * b[0] + a[2] * b[3] - a[3] * b[2]
    out[2] = a[0] * b[2] - a[1] * b[3] + a[2] * b[0] + a[3] * b[1]
    out[3] = a[0] * b[3] + a[1] * b[2] - a[2] * b[1] + a[3] * b[0]


@njit(**JIT_OPTIONS)
def qinv(q: np.ndarray, out: np.ndarray) -> None:
    """Inverse of a unit quaternion (its conjugate)."""
    out[0] = q[0]
    out[1] = -q[1]
    out[2] = -q[2]
    out[3] = -q[3]


@njit(**JIT_OPTIONS)
def qcanonical(q: np.ndarray) -> None:
    """Make the first non-zero component positive, in place (PX4 ``canonical``)."""
    for i in range(4):
        if abs(q[i]) > 1e-12:
            if q[i] < 0.0:
                for j in range(4):
                    q[j] = -q[j]
            return


@njit(**JIT_OPTIONS)
def qnormalize(q: np.ndarray) -> None:
    n = math.sqrt(q[0] * q[0] + q[1] * q[1] + q[2] * q[2] + q[3] * q[3])
    for j in range(4):
        q[j] /= n


@njit(**JIT_OPTIONS)
def qdcm_z(q: np.ndarray, out: np.ndarray) -> None:
    """Third column of the rotation matrix of q (body z in the inertial frame)."""
    a, b, c, d = q[0], q[1], q[2], q[3]
    out[0] = 2.0 * (a * c + b * d)
    out[1] = 2.0 * (c * d - a * b)
    out[2] = a * a - b * b - c * c + d * d


@njit(**JIT_OPTIONS)
def qfrom_euler(phi: float, theta: float, psi: float, q: np.ndarray) -> None:
    """Quaternion of R = Rz(psi) Ry(theta) Rx(phi), the rotation of eq. 15 (body FLU to the
    Z-up inertial frame)."""
    cr = math.cos(0.5 * phi)
    sr = math.sin(0.5 * phi)
    cp = math.cos(0.5 * theta)
    sp = math.sin(0.5 * theta)
    cy = math.cos(0.5 * psi)
    sy = math.sin(0.5 * psi)
    q[0] = cr * cp * cy + sr * sp * sy
    q[1] = sr * cp * cy - cr * sp * sy
    q[2] = cr * sp * cy + sr * cp * sy
    q[3] = cr * cp * sy - sr * sp * cy


@njit(**JIT_OPTIONS)
def qfrom_dcm(R: np.ndarray, q: np.ndarray) -> None:
    """Quaternion of a rotation matrix (PX4 matrix library's ``Quaternion(Dcm)``)."""
    t = R[0, 0] + R[1, 1] + R[2, 2]
    if t > 0.0:
        t = math.sqrt(1.0 + t)
        q[0] = 0.5 * t
        t = 0.5 / t
        q[1] = (R[2, 1] - R[1, 2]) * t
        q[2] = (R[0, 2] - R[2, 0]) * t
        q[3] = (R[1, 0] - R[0, 1]) * t
    elif R[0, 0] > R[1, 1] and R[0, 0] > R[2, 2]:
        t = math.sqrt(1.0 + R[0, 0] - R[1, 1] - R[2, 2])
        q[1] = 0.5 * t
        t = 0.5 / t
        q[0] = (R[2, 1] - R[1, 2]) * t
        q[2] = (R[1, 0] + R[0, 1]) * t
        q[3] = (R[0, 2] + R[2, 0]) * t
    elif R[1, 1] > R[2, 2]:
        t = math.sqrt(1.0 - R[0, 0] + R[1, 1] - R[2, 2])
        q[2] = 0.5 * t
        t = 0.5 / t
        q[0] = (R[0, 2] - R[2, 0]) * t
        q[1] = (R[1, 0] + R[0, 1]) * t
        q[3] = (R[2, 1] + R[1, 2]) * t
    else:
        t = math.sqrt(1.0 - R[0, 0] - R[1, 1] + R[2, 2])
        q[3] = 0.5 * t
        t = 0.5 / t
        q[0] = (R[1, 0] - R[0, 1]) * t
        q[1] = (R[0, 2] + R[2, 0]) * t
        q[2] = (R[2, 1] + R[1, 2]) * t


@njit(**JIT_OPTIONS)
def qfrom_two_vectors(src: np.ndarray, dst: np.ndarray, q: np.ndarray) -> None:
    """Shortest-arc rotation taking src to dst (PX4's ``Quaternion(src, dst)``)."""
    cx = src[1] * dst[2] - src[2] * dst[1]
    cy = src[2] * dst[0] - src[0] * dst[2]
    cz = src[0] * dst[1] - src[1] * dst[0]
    dt = src[0] * dst[0] + src[1] * dst[1] + src[2] * dst[2]
    if math.sqrt(cx * cx + cy * cy + cz * cz) < 1e-5 and dt < 0.0:
        # opposite vectors: a half turn about any axis orthogonal to src
        ax, ay, az = abs(src[0]), abs(src[1]), abs(src[2])
        if ax < ay:
            if ax < az:
                cx, cy, cz = 0.0, src[2], -src[1]
            else:
                cx, cy, cz = src[1], -src[0], 0.0
        elif ay < az:
            cx, cy, cz = -src[2], 0.0, src[0]
        else:
            cx, cy, cz = src[1], -src[0], 0.0
        n = math.sqrt(cx * cx + cy * cy + cz * cz)
        q[0] = 0.0
        cx, cy, cz = cx / n, cy / n, cz / n
    else:
        n2s = src[0] * src[0] + src[1] * src[1] + src[2] * src[2]
        n2d = dst[0] * dst[0] + dst[1] * dst[1] + dst[2] * dst[2]
        q[0] = dt + math.sqrt(n2s * n2d)
    q[1] = cx
    q[2] = cy
    q[3] = cz
    qnormalize(q)

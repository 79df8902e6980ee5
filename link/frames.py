"""Frame conversions between the paper's frame and MAVLink's NED/FRD: the only place they happen.

Paper frame (internal, eq. 13): inertial X north, Y west, Z up; body axes forward-left-up (FLU);
state ``[phi, phi_dot, theta, theta_dot, psi, psi_dot, x, x_dot, y, y_dot, z, z_dot]``, Euler
angles in the ZYX order (R = Rz(psi) Ry(theta) Rx(phi)).

MAVLink: inertial north-east-down (NED), body forward-right-down (FRD), ZYX Euler angles.

Both changes of axes are the same reflection S = diag(1, -1, -1), so R_ned_frd = S R_paper_flu S =
Rz(-psi) Ry(-theta) Rx(phi). Hence, exactly (not a small-angle approximation):

=================  =============================  ==================================
quantity           paper -> MAVLink               MAVLink -> paper
=================  =============================  ==================================
position [m]       n = x,  e = -y,  d = -z         x = n,  y = -e,  z = -d
velocity [m/s]     vn = x_dot, ve = -y_dot, ...    same signs
angles [rad]       roll = phi, pitch = -theta,     phi = roll, theta = -pitch,
                   yaw = wrap(-psi)                psi = wrap(-yaw)
angle rates        same signs as the angles        same signs as the angles
body rates         p_frd = p_flu, q = -q, r = -r   same signs
=================  =============================  ==================================

``wrap`` maps to [-pi, pi). Yaw rates are not wrapped. Functions take scalars or numpy arrays
(element-wise) and return floats for scalar input, new float arrays otherwise.

:func:`ned_to_global` uses a local flat-earth (equirectangular) projection about home with the
WGS84 meridian and prime-vertical radii of curvature at the home latitude (as MATLAB's
``flat2lla``); altitude is ``alt0 - d`` (no curvature drop). The horizontal error against the
ellipsoid is below about 0.2 m at 1 km from home at mid latitudes, which is plenty for a simulated
vehicle whose world is flat. PX4 projects with an azimuthal-equidistant map on a 6371 km sphere;
the two differ by centimetres within a few hundred metres of home.
"""

from __future__ import annotations

import math
from typing import Any

import numpy as np
from numpy.typing import ArrayLike

__all__ = [
    "WGS84_A",
    "WGS84_E2",
    "att_frd_to_paper",
    "att_paper_to_frd",
    "body_rates_to_euler_rates",
    "euler_rates_to_body_rates",
    "global_to_ned",
    "ned_state_to_paper",
    "ned_to_global",
    "paper_state_to_ned",
    "pos_ned_to_paper",
    "pos_paper_to_ned",
    "quaternion_frd",
    "quaternion_to_euler",
    "rates_frd_to_paper",
    "rates_paper_to_frd",
    "vel_ned_to_paper",
    "vel_paper_to_ned",
    "wrap_pi",
]

#: WGS84 semi-major axis [m]
WGS84_A = 6378137.0
#: WGS84 first eccentricity squared
WGS84_F = 1.0 / 298.257223563
WGS84_E2 = WGS84_F * (2.0 - WGS84_F)

Num = Any  # float or numpy array


def _f(v: ArrayLike) -> Num:
    """float for scalars, a new float64 array otherwise."""
    if isinstance(v, float):  # a Python or numpy float: the telemetry's per-message case
        return float(v)
    a = np.array(v, dtype=float)
    return float(a) if a.ndim == 0 else a


def wrap_pi(a: ArrayLike) -> Num:
    """Wrap an angle [rad] to [-pi, pi)."""
    return _f(np.mod(np.asarray(a, dtype=float) + math.pi, 2.0 * math.pi) - math.pi)


# ---- translation -------------------------------------------------------------------------------
def pos_paper_to_ned(x: ArrayLike, y: ArrayLike, z: ArrayLike) -> tuple[Num, Num, Num]:
    """Paper position (x north, y west, z up) [m] -> NED (n, e, d) [m]."""
    return _f(x), -_f(y), -_f(z)


def pos_ned_to_paper(n: ArrayLike, e: ArrayLike, d: ArrayLike) -> tuple[Num, Num, Num]:
    """NED position (n, e, d) [m] -> paper (x north, y west, z up) [m]."""
    return _f(n), -_f(e), -_f(d)


def vel_paper_to_ned(x_dot: ArrayLike, y_dot: ArrayLike, z_dot: ArrayLike) -> tuple[Num, Num, Num]:
    """Paper velocity [m/s] -> NED velocity (vn, ve, vd) [m/s]."""
    return _f(x_dot), -_f(y_dot), -_f(z_dot)


def vel_ned_to_paper(vn: ArrayLike, ve: ArrayLike, vd: ArrayLike) -> tuple[Num, Num, Num]:
    """NED velocity (vn, ve, vd) [m/s] -> paper (x_dot, y_dot, z_dot) [m/s]."""
    return _f(vn), -_f(ve), -_f(vd)


# ---- rotation ----------------------------------------------------------------------------------
def att_paper_to_frd(phi: ArrayLike, theta: ArrayLike, psi: ArrayLike) -> tuple[Num, Num, Num]:
    """Paper ZYX Euler angles (FLU body, ENU-like frame with Y west) [rad] -> MAVLink
    (roll, pitch, yaw) [rad] of the FRD body in NED; yaw wrapped to [-pi, pi)."""
    return _f(phi), -_f(theta), wrap_pi(-np.asarray(psi, dtype=float))


def att_frd_to_paper(roll: ArrayLike, pitch: ArrayLike, yaw: ArrayLike) -> tuple[Num, Num, Num]:
    """MAVLink (roll, pitch, yaw) [rad] -> paper (phi, theta, psi) [rad]; psi wrapped to
    [-pi, pi) (the paper's state may carry an unwrapped psi: unwrap on your side if needed)."""
    return _f(roll), -_f(pitch), wrap_pi(-np.asarray(yaw, dtype=float))


def rates_paper_to_frd(
    phi_dot: ArrayLike, theta_dot: ArrayLike, psi_dot: ArrayLike
) -> tuple[Num, Num, Num]:
    """Paper angle rates [rad/s] -> MAVLink (roll, pitch, yaw) rates [rad/s]: same signs as the
    angles. Also valid for body rates (p, q, r) FLU -> FRD."""
    return _f(phi_dot), -_f(theta_dot), -_f(psi_dot)


def rates_frd_to_paper(
    roll_dot: ArrayLike, pitch_dot: ArrayLike, yaw_dot: ArrayLike
) -> tuple[Num, Num, Num]:
    """MAVLink (roll, pitch, yaw) rates [rad/s] -> paper (phi_dot, theta_dot, psi_dot) [rad/s]."""
    return _f(roll_dot), -_f(pitch_dot), -_f(yaw_dot)


def euler_rates_to_body_rates(
    roll: ArrayLike,
    pitch: ArrayLike,
    roll_dot: ArrayLike,
    pitch_dot: ArrayLike,
    yaw_dot: ArrayLike,
) -> tuple[Num, Num, Num]:
    """ZYX Euler-angle rates [rad/s] -> body rates (p, q, r) [rad/s] (kinematics, not a change of
    frame; valid in either frame pair). MAVLink's ATTITUDE ``rollspeed``, ``pitchspeed`` and
    ``yawspeed`` are body rates: ``p = roll_dot - sin(pitch) yaw_dot``,
    ``q = cos(roll) pitch_dot + sin(roll) cos(pitch) yaw_dot``,
    ``r = -sin(roll) pitch_dot + cos(roll) cos(pitch) yaw_dot``."""
    r, p = np.asarray(roll, dtype=float), np.asarray(pitch, dtype=float)
    rd, pd, yd = (np.asarray(v, dtype=float) for v in (roll_dot, pitch_dot, yaw_dot))
    sr, cr, sp, cp = np.sin(r), np.cos(r), np.sin(p), np.cos(p)
    return _f(rd - sp * yd), _f(cr * pd + sr * cp * yd), _f(-sr * pd + cr * cp * yd)


def body_rates_to_euler_rates(
    roll: ArrayLike, pitch: ArrayLike, p: ArrayLike, q: ArrayLike, r: ArrayLike
) -> tuple[Num, Num, Num]:
    """Inverse of :func:`euler_rates_to_body_rates` (singular at pitch = +-pi/2) [rad/s]."""
    ro, pi_ = np.asarray(roll, dtype=float), np.asarray(pitch, dtype=float)
    p_, q_, r_ = (np.asarray(v, dtype=float) for v in (p, q, r))
    sr, cr, cp, tp = np.sin(ro), np.cos(ro), np.cos(pi_), np.tan(pi_)
    yaw_dot = (sr * q_ + cr * r_) / cp
    return _f(p_ + tp * (sr * q_ + cr * r_)), _f(cr * q_ - sr * r_), _f(yaw_dot)


def quaternion_frd(roll: ArrayLike, pitch: ArrayLike, yaw: ArrayLike) -> tuple[Num, Num, Num, Num]:
    """ZYX Euler angles [rad] -> unit quaternion (w, x, y, z), Hamilton convention, rotating body
    to world (as ATTITUDE_QUATERNION's q1..q4 for FRD in NED). Sign chosen so that w >= 0."""
    hr, hp, hy = (np.asarray(v, dtype=float) / 2.0 for v in (roll, pitch, yaw))
    cr, sr, cp, sp, cy, sy = np.cos(hr), np.sin(hr), np.cos(hp), np.sin(hp), np.cos(hy), np.sin(hy)
    w = cr * cp * cy + sr * sp * sy
    x = sr * cp * cy - cr * sp * sy
    y = cr * sp * cy + sr * cp * sy
    z = cr * cp * sy - sr * sp * cy
    s = np.where(w < 0.0, -1.0, 1.0)
    return _f(s * w), _f(s * x), _f(s * y), _f(s * z)


def quaternion_to_euler(
    w: ArrayLike, x: ArrayLike, y: ArrayLike, z: ArrayLike
) -> tuple[Num, Num, Num]:
    """Unit quaternion (w, x, y, z) -> ZYX Euler angles (roll, pitch, yaw) [rad]; normalises the
    input; pitch clipped to [-pi/2, pi/2]."""
    w_, x_, y_, z_ = (np.asarray(v, dtype=float) for v in (w, x, y, z))
    nrm = np.sqrt(w_ * w_ + x_ * x_ + y_ * y_ + z_ * z_)
    w_, x_, y_, z_ = w_ / nrm, x_ / nrm, y_ / nrm, z_ / nrm
    roll = np.arctan2(2.0 * (w_ * x_ + y_ * z_), 1.0 - 2.0 * (x_ * x_ + y_ * y_))
    pitch = np.arcsin(np.clip(2.0 * (w_ * y_ - z_ * x_), -1.0, 1.0))
    yaw = np.arctan2(2.0 * (w_ * z_ + x_ * y_), 1.0 - 2.0 * (y_ * y_ + z_ * z_))
    return _f(roll), _f(pitch), _f(yaw)


# ---- whole state -------------------------------------------------------------------------------
def paper_state_to_ned(state: ArrayLike) -> dict[str, np.ndarray]:
    """Paper state (eq. 13; last axis of length 12) -> dict of arrays with a last axis of 3:
    ``pos_ned`` [m], ``vel_ned`` [m/s], ``att_frd`` (roll, pitch, yaw) [rad] and
    ``rates_frd`` (roll, pitch, yaw rates = Euler rates) [rad/s]."""
    s = np.asarray(state, dtype=float)
    if s.shape[-1] != 12:
        raise ValueError(f"state needs a last axis of 12, got shape {s.shape}")
    phi, phid, th, thd, psi, psid, x, xd, y, yd, z, zd = np.moveaxis(s, -1, 0)
    return {
        "pos_ned": np.stack(np.broadcast_arrays(*pos_paper_to_ned(x, y, z)), axis=-1),
        "vel_ned": np.stack(np.broadcast_arrays(*vel_paper_to_ned(xd, yd, zd)), axis=-1),
        "att_frd": np.stack(np.broadcast_arrays(*att_paper_to_frd(phi, th, psi)), axis=-1),
        "rates_frd": np.stack(np.broadcast_arrays(*rates_paper_to_frd(phid, thd, psid)), axis=-1),
    }


def ned_state_to_paper(
    pos_ned: ArrayLike, vel_ned: ArrayLike, att_frd: ArrayLike, rates_frd: ArrayLike
) -> np.ndarray:
    """Inverse of :func:`paper_state_to_ned`: arrays with a last axis of 3 -> paper state
    (last axis 12), psi wrapped to [-pi, pi)."""
    pn, vn, an, rn = (np.asarray(v, dtype=float) for v in (pos_ned, vel_ned, att_frd, rates_frd))
    x, y, z = pos_ned_to_paper(pn[..., 0], pn[..., 1], pn[..., 2])
    xd, yd, zd = vel_ned_to_paper(vn[..., 0], vn[..., 1], vn[..., 2])
    phi, th, psi = att_frd_to_paper(an[..., 0], an[..., 1], an[..., 2])
    phid, thd, psid = rates_frd_to_paper(rn[..., 0], rn[..., 1], rn[..., 2])
    cols = np.broadcast_arrays(phi, phid, th, thd, psi, psid, x, xd, y, yd, z, zd)
    return np.stack(cols, axis=-1)


# ---- geodesy -----------------------------------------------------------------------------------
def _radii(lat0_deg: float) -> tuple[float, float]:
    """WGS84 meridian (M) and prime-vertical (N) radii of curvature at a latitude [m]."""
    s = math.sin(math.radians(lat0_deg))
    w = 1.0 - WGS84_E2 * s * s
    return WGS84_A * (1.0 - WGS84_E2) / w**1.5, WGS84_A / math.sqrt(w)


def ned_to_global(
    n: ArrayLike, e: ArrayLike, d: ArrayLike, lat0_deg: float, lon0_deg: float, alt0_m: float
) -> tuple[Num, Num, Num]:
    """NED offset from home [m] -> (lat [deg], lon [deg], alt [m, same datum as alt0_m]) by the
    local flat-earth projection described in the module docstring. Not for the poles."""
    m_rad, n_rad = _radii(lat0_deg)
    coslat = math.cos(math.radians(lat0_deg))
    if coslat < 1e-9:
        raise ValueError("the flat-earth projection is undefined at the poles")
    lat = lat0_deg + np.degrees(np.asarray(n, dtype=float) / m_rad)
    lon = lon0_deg + np.degrees(np.asarray(e, dtype=float) / (n_rad * coslat))
    lon = np.mod(lon + 180.0, 360.0) - 180.0
    return _f(lat), _f(lon), _f(alt0_m - np.asarray(d, dtype=float))


def global_to_ned(
    lat_deg: ArrayLike,
    lon_deg: ArrayLike,
    alt_m: ArrayLike,
    lat0_deg: float,
    lon0_deg: float,
    alt0_m: float,
) -> tuple[Num, Num, Num]:
    """Inverse of :func:`ned_to_global`: (lat [deg], lon [deg], alt [m]) -> NED offset [m]."""
    m_rad, n_rad = _radii(lat0_deg)
    coslat = math.cos(math.radians(lat0_deg))
    if coslat < 1e-9:
        raise ValueError("the flat-earth projection is undefined at the poles")
    dlon = np.mod(np.asarray(lon_deg, dtype=float) - lon0_deg + 180.0, 360.0) - 180.0
    n = np.radians(np.asarray(lat_deg, dtype=float) - lat0_deg) * m_rad
    e = np.radians(dlon) * n_rad * coslat
    return _f(n), _f(e), _f(alt0_m - np.asarray(alt_m, dtype=float))

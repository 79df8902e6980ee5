"""Von Karman turbulence after MIL-F-8785C (the continuous form of Simulink's Von Karman block):
the low-altitude scale lengths and intensities, the spectra, the six forming filters, their
realisation as independent state-space blocks, and the exact discretisation of each block
(``Ad = expm(A dt)``, ``Qd`` by Van Loan's method). docs/wind.md has the formulas and the noise
convention.
"""

from __future__ import annotations

import math
from collections.abc import Mapping
from dataclasses import dataclass, field

import numpy as np
import scipy.linalg as sla

FT = 0.3048  # metres per foot
#: white-noise intensity giving unit one-sided PSD per rad/s: E[n(t) n(t+tau)] = pi delta(tau)
NOISE_INTENSITY = math.pi
#: the Simulink block's low-altitude range [ft]; altitudes outside are clamped to it
H_MIN_FT = 10.0
H_MAX_FT = 1000.0
OUTPUTS = ("u", "v", "w", "p", "q", "r")
#: row of the combined C matrix / gust vector for each output
GUST_INDEX = {name: i for i, name in enumerate(OUTPUTS)}
#: noise input of each forming-filter chain (u, v, w, p are independent; q rides on w, r on v)
NOISE_INPUTS = ("u", "v", "w", "p")


# ---- MIL-F-8785C low-altitude laws --------------------------------------------------------------
def low_altitude_params(altitude_m: float, w20_mps: float) -> dict[str, float]:
    """MIL-F-8785C low-altitude scale lengths and turbulence intensities.

    With h the altitude in feet::

        Lw = h,  Lu = Lv = h / (0.177 + 0.000823 h)^1.2                       [ft]
        sigma_w = 0.1 W20,  sigma_u = sigma_v = sigma_w / (0.177 + 0.000823 h)^0.4

    h is clamped to [10, 1000] ft, as Simulink's Von Karman block does at low altitude: below 10 ft
    the 10 ft values are used; above 1000 ft the 1000 ft values are used (the medium/high-altitude
    model and Simulink's 1000-2000 ft interpolation are not implemented; quadrotors fly low).

    Args:
        altitude_m: altitude above ground [m].
        w20_mps: wind speed at 20 ft (6.1 m) [m/s], which sets the intensity.

    Returns:
        ``{"Lu", "Lv", "Lw"}`` [m] and ``{"sigma_u", "sigma_v", "sigma_w"}`` [m/s].
    """
    if not (math.isfinite(altitude_m) and altitude_m > 0.0):
        raise ValueError(f"altitude_m must be finite and > 0, got {altitude_m!r}")
    if not (math.isfinite(w20_mps) and w20_mps >= 0.0):
        raise ValueError(f"w20_mps must be finite and >= 0, got {w20_mps!r}")
    h = min(max(altitude_m / FT, H_MIN_FT), H_MAX_FT)
    k = 0.177 + 0.000823 * h
    lw = h * FT
    lu = h / k**1.2 * FT
    sw = 0.1 * w20_mps
    su = sw / k**0.4
    return {"Lu": lu, "Lv": lu, "Lw": lw, "sigma_u": su, "sigma_v": su, "sigma_w": sw}


# ---- spectra and forming filters -----------------------------------------------------------
def von_karman_psd(
    component: str, omega: np.ndarray, V: float, L: float, sigma: float
) -> np.ndarray:
    """MIL-F-8785C Von Karman temporal spectrum Phi(omega) = Phi(Omega) / V, Omega = omega / V.

    One-sided per rad/s, integrating to sigma^2 over [0, inf) (docs/wind.md, section 1)::

        Phi_u(Omega) = su^2 (2 Lu / pi) / [1 + (1.339 Lu Omega)^2]^(5/6)
        Phi_v(Omega) = sv^2 (Lv / pi) [1 + (8/3)(1.339 Lv Omega)^2]
                       / [1 + (1.339 Lv Omega)^2]^(11/6)
        Phi_w like Phi_v with Lw, sw.

    Args:
        component: "u", "v" or "w".
        omega: angular frequencies [rad/s].
        V: airspeed [m/s]. L: scale length [m]. sigma: intensity [m/s].

    Returns:
        Phi(omega) [(m/s)^2 / (rad/s)].
    """
    x = (1.339 * L * np.asarray(omega, dtype=float) / V) ** 2
    if component == "u":
        return sigma**2 * (2.0 * L / math.pi) / (1.0 + x) ** (5.0 / 6.0) / V
    if component in ("v", "w"):
        return sigma**2 * (L / math.pi) * (1.0 + 8.0 / 3.0 * x) / (1.0 + x) ** (11.0 / 6.0) / V
    raise ValueError(f"component must be 'u', 'v' or 'w', got {component!r}")


def forming_filter_tf(
    name: str, V: float, params: Mapping[str, float], span_m: float
) -> tuple[np.ndarray, np.ndarray]:
    """Transfer function (num, den) in s, highest power first, of one MIL-F-8785C forming filter.

    MIL-F-8785C's forms (docs/wind.md, section 1; T = L / V)::

        Hu = su sqrt(2Lu/(pi V)) (1 + 0.25 T s) / (1 + 1.357 T s + 0.1987 T^2 s^2)
        Hv = sv sqrt(Lv/(pi V)) (1 + 2.7478 T s + 0.3398 T^2 s^2)
                                / (1 + 2.9958 T s + 1.9754 T^2 s^2 + 0.1539 T^3 s^3)
        Hw like Hv with Lw, sw
        Hp = sw sqrt(0.8/V) (pi/(4b))^(1/6) / (Lw^(1/3) (1 + (4b/(pi V)) s))
        Hq = +(s/V) / (1 + (4b/(pi V)) s) Hw
        Hr = -(s/V) / (1 + (3b/(pi V)) s) Hv

    Sign of Hq, Hr (MIL's +- / -+, upper signs): in turbulence axes (x along the mean wind, z up,
    y to its left) the air's rotation rate has q_g = -dw/dx and r_g = +dv/dx; a frozen field blown
    past a hovering vehicle at V along +x has d/dx = -(1/V) d/dt. With independent position and
    attitude generators the sign has no observable effect (q and r are zero-mean Gaussian and
    uncorrelated with everything else that is used).

    Args:
        name: one of "u", "v", "w", "p", "q", "r".
        V: airspeed [m/s] (> 0). params: from :func:`low_altitude_params`. span_m: span b [m].

    Returns:
        (num, den): numpy polynomial coefficient arrays. Output units: m/s for u, v, w and rad/s
        for p, q, r, per unit one-sided-PSD white noise.
    """
    if not V > 0.0:
        raise ValueError(f"airspeed V must be > 0, got {V!r}")
    b = span_m
    if name == "u":
        T = params["Lu"] / V
        k = params["sigma_u"] * math.sqrt(2.0 * params["Lu"] / (math.pi * V))
        return k * np.array([0.25 * T, 1.0]), np.array([0.1987 * T * T, 1.357 * T, 1.0])
    if name in ("v", "w"):
        L = params["Lv"] if name == "v" else params["Lw"]
        sig = params["sigma_v"] if name == "v" else params["sigma_w"]
        T = L / V
        k = sig * math.sqrt(L / (math.pi * V))
        num = k * np.array([0.3398 * T * T, 2.7478 * T, 1.0])
        den = np.array([0.1539 * T**3, 1.9754 * T * T, 2.9958 * T, 1.0])
        return num, den
    if name == "p":
        k = (
            params["sigma_w"]
            * math.sqrt(0.8 / V)
            * (math.pi / (4.0 * b)) ** (1.0 / 6.0)
            / params["Lw"] ** (1.0 / 3.0)
        )
        return np.array([k]), np.array([4.0 * b / (math.pi * V), 1.0])
    if name in ("q", "r"):
        base = "w" if name == "q" else "v"
        tau = (4.0 if name == "q" else 3.0) * b / (math.pi * V)
        sign = 1.0 if name == "q" else -1.0
        nb, db = forming_filter_tf(base, V, params, span_m)
        return np.polymul(nb, [sign / V, 0.0]), np.polymul(db, [tau, 1.0])
    raise ValueError(f"filter name must be one of {OUTPUTS}, got {name!r}")


def filter_psd(
    name: str, omega: np.ndarray, V: float, params: Mapping[str, float], span_m: float
) -> np.ndarray:
    """|H(j omega)|^2 of a forming filter: the one-sided PSD per rad/s it makes from unit noise."""
    num, den = forming_filter_tf(name, V, params, span_m)
    s = 1j * np.asarray(omega, dtype=float)
    return np.abs(np.polyval(num, s) / np.polyval(den, s)) ** 2


# ---- continuous generator ---------------------------------------------------------------------
@dataclass(frozen=True, eq=False)
class ContinuousGenerator:
    """A continuous Von Karman generator ``s' = A s + B n``, ``y = C s`` (no feedthrough).

    Attributes:
        A: (n, n) block-diagonal state matrix. B: (n, 4) input matrix for the unit white noises
            (u, v, w, p), each of one-sided PSD 1 per rad/s (intensity pi).
        C: (6, n) output matrix, rows (u, v, w, p, q, r); rows not requested are zero.
        blocks: (nb, 2) int64 rows (start, size); each block is driven by one noise input only.
        block_noise: (nb,) int64 noise input index (0..3 for u, v, w, p) driving each block.
        block_names: name of each block, e.g. "u", "v+r", "w+q", "p".
        V: airspeed [m/s]. span_m: span b [m]. params: :func:`low_altitude_params` output.
    """

    A: np.ndarray
    B: np.ndarray
    C: np.ndarray
    blocks: np.ndarray
    block_noise: np.ndarray
    block_names: tuple[str, ...]
    V: float
    span_m: float
    params: dict[str, float] = field(default_factory=dict)

    @property
    def n(self) -> int:
        return int(self.A.shape[0])

    def block(self, i: int) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
        """(A_b (k, k), B_b (k,), C_b (6, k)) of block i."""
        s, k = (int(v) for v in self.blocks[i])
        return (
            self.A[s : s + k, s : s + k],
            self.B[s : s + k, int(self.block_noise[i])],
            self.C[:, s : s + k],
        )

    def stationary_covariance(self) -> np.ndarray:
        """Continuous Lyapunov solution A P + P A^T + pi B B^T = 0, block by block: (n, n)."""
        P = np.zeros((self.n, self.n))
        for i, (s, k) in enumerate(self.blocks):
            A, b, _ = self.block(i)
            Pb = sla.solve_continuous_lyapunov(A, -NOISE_INTENSITY * np.outer(b, b))
            P[s : s + k, s : s + k] = 0.5 * (Pb + Pb.T)
        return P

    def output_variance(self) -> np.ndarray:
        """Stationary variance of each of the 6 outputs (u, v, w, p, q, r): C P C^T diagonal."""
        return np.einsum("ij,jk,ik->i", self.C, self.stationary_covariance(), self.C)


def tf2ss(
    num: np.ndarray, den: np.ndarray
) -> tuple[np.ndarray, np.ndarray, np.ndarray, np.ndarray]:
    """The controller canonical form (A, B, C, D) of a SISO transfer function ``num / den``
    (coefficients, highest power first), computed as ``scipy.signal.tf2ss`` computes it, to the
    bit (a test compares the two): the denominator's leading zeros trimmed, both divided by its
    leading coefficient, the numerator's leading coefficients of at most 1e-14 dropped, then
    padded to the denominator's length. Our own because importing ``scipy.signal`` for it
    cost about 0.9 s of every process's start (the vehicle's, each command's)."""
    den = np.trim_zeros(np.atleast_1d(np.asarray(den, dtype=float)), "f")
    num = np.atleast_1d(np.asarray(num, dtype=float))
    if den.size == 0:
        raise ValueError("the denominator must have a nonzero coefficient")
    num, den = num / den[0], den / den[0]
    lead = 0
    while lead < num.size - 1 and abs(num[lead]) <= 1e-14:
        lead += 1
    num = num[lead:]
    k = den.size
    if num.size > k:
        raise ValueError("improper transfer function: the numerator is longer than the denominator")
    num = np.concatenate((np.zeros(k - num.size), num))
    if k == 1:
        return np.zeros((1, 1)), np.zeros((1, 1)), np.zeros((1, 1)), num.reshape(1, 1)
    A = np.vstack((-den[1:][np.newaxis, :], np.eye(k - 2, k - 1)))
    B = np.eye(k - 1, 1)
    C = num[np.newaxis, 1:] - np.outer(num[:1], den[1:])
    return A, B, C, num[:1].reshape(1, 1)


def _balanced_ss(num: np.ndarray, den: np.ndarray) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    """A strictly proper SISO (A, b (k,), c (k,)) realisation, balanced for conditioning."""
    A, B, C, D = tf2ss(num, den)
    if np.any(np.abs(D) > 0.0):
        raise AssertionError("forming filters are strictly proper")
    Ab, T = sla.matrix_balance(A, permute=False, separate=False)
    Tinv = np.linalg.inv(T)
    return Ab, (Tinv @ B)[:, 0], (C @ T)[0]


def von_karman_generator(
    V: float,
    params: Mapping[str, float],
    span_m: float,
    outputs: tuple[str, ...] = OUTPUTS,
) -> ContinuousGenerator:
    """Realise the forming filters for ``outputs`` as one continuous block-diagonal state space.

    Blocks (each driven by its own unit white noise; only those ``outputs`` need are built):
    ``[u]`` (2 states, Hu), ``[v (+ r)]`` (3 states of Hv, +1 for r = -(s/V)/(1 + 3b/(pi V) s) v),
    ``[w (+ q)]`` (3 of Hw, +1 for q = +(s/V)/(1 + 4b/(pi V) s) w) and ``[p]`` (1 state, Hp).
    With x_f the extra state, x_f' = (y - x_f)/tau and (s/V)/(1 + tau s) y = (y - x_f)/(V tau).

    Args:
        V: airspeed [m/s] (> 0). params: :func:`low_altitude_params`. span_m: span b [m] (> 0).
        outputs: subset of ("u", "v", "w", "p", "q", "r") to expose through C.
    """
    if not (V > 0.0 and span_m > 0.0):
        raise ValueError(f"need V > 0 and span_m > 0, got V={V!r}, span_m={span_m!r}")
    bad = set(outputs) - set(OUTPUTS)
    if bad:
        raise ValueError(f"unknown outputs {sorted(bad)}; expected a subset of {OUTPUTS}")
    want = set(outputs)
    pieces: list[tuple[str, int, np.ndarray, np.ndarray, np.ndarray]] = []  # name, noise, A, B, C6

    if "u" in want:
        A, b, c = _balanced_ss(*forming_filter_tf("u", V, params, span_m))
        C6 = np.zeros((6, 2))
        C6[0] = c
        pieces.append(("u", 0, A, b, C6))
    for base, extra, noise, tau_k, sign in (("v", "r", 1, 3.0, -1.0), ("w", "q", 2, 4.0, 1.0)):
        if not ({base, extra} & want):
            continue
        A0, b0, c0 = _balanced_ss(*forming_filter_tf(base, V, params, span_m))
        k0 = A0.shape[0]
        if extra in want:
            tau = tau_k * span_m / (math.pi * V)
            A = np.zeros((k0 + 1, k0 + 1))
            A[:k0, :k0] = A0
            A[k0, :k0] = c0 / tau
            A[k0, k0] = -1.0 / tau
            b = np.append(b0, 0.0)
            C6 = np.zeros((6, k0 + 1))
            C6[GUST_INDEX[extra], :k0] = sign * c0 / (V * tau)
            C6[GUST_INDEX[extra], k0] = -sign / (V * tau)
            name = f"{base}+{extra}"
        else:
            A, b, C6 = A0, b0, np.zeros((6, k0))
            name = base
        if base in want:
            C6[GUST_INDEX[base], :k0] = c0
        pieces.append((name, noise, A, b, C6))
    if "p" in want:
        num, den = forming_filter_tf("p", V, params, span_m)
        tau = den[0]
        Cp = np.zeros((6, 1))
        Cp[GUST_INDEX["p"], 0] = num[0] / tau
        pieces.append(("p", 3, np.array([[-1.0 / tau]]), np.array([1.0]), Cp))

    n = sum(p[2].shape[0] for p in pieces)
    A = np.zeros((n, n))
    B = np.zeros((n, 4))
    C = np.zeros((6, n))
    blocks = np.zeros((len(pieces), 2), dtype=np.int64)
    s = 0
    for i, (_, noise, Ab, bb, Cb) in enumerate(pieces):
        k = Ab.shape[0]
        A[s : s + k, s : s + k] = Ab
        B[s : s + k, noise] = bb
        C[:, s : s + k] = Cb
        blocks[i] = (s, k)
        s += k
    return ContinuousGenerator(
        A=A,
        B=B,
        C=C,
        blocks=blocks,
        block_noise=np.array([p[1] for p in pieces], dtype=np.int64),
        block_names=tuple(p[0] for p in pieces),
        V=float(V),
        span_m=float(span_m),
        params=dict(params),
    )


# ---- exact discretisation -------------------------------------------------------------------
def discretize_block(
    A: np.ndarray, b: np.ndarray, dt: float, q: float = NOISE_INTENSITY
) -> tuple[np.ndarray, np.ndarray]:
    """Exact zero-order discretisation of ``s' = A s + b n`` with white noise of intensity q.

    ``Ad = expm(A dt)`` and ``Qd = int_0^dt expm(A t) b q b^T expm(A t)^T dt`` by Van Loan's method
    (C. F. Van Loan, IEEE TAC 23(3), 1978): with M = [[-A, q b b^T], [0, A^T]] dt and
    E = expm(M), ``Ad = E22^T`` and ``Qd = Ad E12``. When dt is long against the fastest time
    constant (dt |lambda|max > 5, where expm(-A dt) would lose precision), the equivalent exact
    identity ``Qd = P - Ad P Ad^T`` with the continuous stationary covariance P is used.

    Returns:
        (Ad (k, k), Qd (k, k) symmetric).
    """
    k = A.shape[0]
    G = q * np.outer(b, b)
    if dt * np.max(np.abs(np.linalg.eigvals(A))) > 5.0:
        P = sla.solve_continuous_lyapunov(A, -G)
        Ad = sla.expm(A * dt)
        Qd = P - Ad @ P @ Ad.T
    else:
        M = np.zeros((2 * k, 2 * k))
        M[:k, :k] = -A
        M[:k, k:] = G
        M[k:, k:] = A.T
        E = sla.expm(M * dt)
        Ad = E[k:, k:].T.copy()
        Qd = Ad @ E[:k, k:]
    return Ad, 0.5 * (Qd + Qd.T)


def psd_factor(Q: np.ndarray, rtol: float = 1e-9) -> np.ndarray:
    """Lower-triangular L with L L^T = Q for a symmetric positive semi-definite Q.

    Robust for near-singular Q (a short-step Qd has eigenvalues spread like dt, dt^3, dt^5): the
    eigen-decomposition is clipped at zero (removing rounding-level negative eigenvalues),
    M = V sqrt(lambda), and the QR decomposition M^T = Q_ R gives L = R^T (M M^T = R^T R). The
    result is checked: ``||L L^T - Q|| <= rtol ||Q||``.
    """
    k = Q.shape[0]
    if k == 0:
        return np.zeros((0, 0))
    Qs = 0.5 * (Q + Q.T)
    w, V = np.linalg.eigh(Qs)
    scale = max(float(np.max(np.abs(w))), np.finfo(float).tiny)
    if w.min() < -1e-8 * scale:
        raise ValueError(f"matrix is not positive semi-definite (eigenvalues {w})")
    M = V * np.sqrt(np.clip(w, 0.0, None))
    R = np.linalg.qr(M.T, mode="r")
    L = R.T
    L = L * np.where(np.diag(L) < 0.0, -1.0, 1.0)  # positive diagonal; L L^T unchanged
    L = np.tril(L)
    err = np.linalg.norm(L @ L.T - Qs)
    if err > rtol * max(np.linalg.norm(Qs), np.finfo(float).tiny):
        raise ValueError(f"factorisation check failed: ||L L^T - Q|| = {err:.3g}")
    return np.ascontiguousarray(L)

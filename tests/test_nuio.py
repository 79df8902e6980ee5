"""The discretised NUIO (firmware_sim.fcs.nuio) against the plant (firmware_sim.model.dynamics)."""

from __future__ import annotations

import math

import numpy as np
import pytest
from numba import njit

from firmware_sim import design_cache
from firmware_sim.fcs import lmi, nuio
from firmware_sim.model.airframe import P_B1, P_G, P_M, Airframe, mix_saturate
from firmware_sim.model.dynamics import rk4_step

DT = lmi.DEFAULT_DT
AF = Airframe()
P = AF.pack()


@pytest.fixture(scope="module")
def design() -> lmi.DesignResult:
    return design_cache.load_design(AF, lmi.DEFAULT_OPTIONS, DT)


@pytest.fixture(scope="module")
def gains(design: lmi.DesignResult) -> nuio.NuioGains:
    return nuio.discretise(design)


def _trim(fa: np.ndarray) -> np.ndarray:
    """Inputs that hold a level hover against the actuator faults (so the plant stays put)."""
    m, g = P[P_M], P[P_G]
    b1, b2, b3 = P[P_B1], P[P_B1 + 1], P[P_B1 + 2]
    return np.array([m * (g - fa[3]), -fa[0] / b1, -fa[1] / b2, -fa[2] / b3])


def _simulate_hover(
    g: nuio.NuioGains, fa_of_k, fs_of_k, n: int, x0: np.ndarray | None = None
) -> tuple[np.ndarray, np.ndarray, np.ndarray, np.ndarray]:
    """Plant at hover by trim inputs that cancel f_a (added as accelerations on rows
    x2, x4, x6, x12 -> acc indices 0, 1, 2, 5); y = x + F_s f_s. Returns (x, xbar_hat, fdot,
    true faults [f_a, f_s]) per tick, the faults being those acting over the last step."""
    x = np.zeros(12) if x0 is None else x0.copy()
    work = np.zeros((5, 12))
    om, Uo, w4 = np.zeros(4), np.zeros(4), np.zeros(4)
    ob = nuio.Nuio(g)
    X, XH, FD, F = (np.zeros((n, k)) for k in (12, 22, 10, 10))
    U_prev, omb_prev, f_prev = np.zeros(4), 0.0, np.zeros(10)
    for k in range(n):
        fs = fs_of_k(k)
        y = x.copy()
        y[1::2] += fs
        if k == 0:
            XH[k] = ob.reset(y)
        else:
            XH[k] = ob.step(y, U_prev, omb_prev)
        X[k], FD[k] = x, ob.fdot
        F[k, :4], F[k, 4:] = f_prev[:4], fs
        fa = fa_of_k(k)
        omb, _ = mix_saturate(_trim(fa), P, om, Uo, w4)
        acc = np.array([fa[0], fa[1], fa[2], 0.0, 0.0, fa[3]])
        rk4_step(x, Uo, omb, acc, P, DT, work)
        U_prev, omb_prev = Uo.copy(), omb
        f_prev[:4] = fa
    return X, XH, FD, F


def test_init_and_shapes(gains: nuio.NuioGains) -> None:
    assert gains.K.shape == (22, nuio.K_COLS) and gains.K.flags.c_contiguous
    assert np.array_equal(gains.KT, gains.K.T) and gains.KT.flags.c_contiguous
    assert gains.cfg.shape == (3,)
    ob = nuio.Nuio(gains)
    y0 = np.arange(12.0) * 0.1
    xb = ob.reset(y0)
    assert np.array_equal(xb, np.concatenate([y0, np.zeros(10)]))
    # z0 = (I - H Cbar) [y0; 0; 0]
    H = gains.K[:, nuio.K_H : nuio.K_H + 12]
    assert np.allclose(ob.obs[:22], np.concatenate([y0, np.zeros(10)]) - H @ y0)
    assert ob.step(y0, np.array([AF.hover_thrust, 0, 0, 0]), 0.0).shape == (22,)
    assert ob.fdot.shape == (10,)


def test_constant_faults_converge_noise_free(gains: nuio.NuioGains) -> None:
    fa = np.array([1.5, -0.8, 0.4, 2.0])  # rad/s^2 x3, m/s^2
    fs = np.array([0.3, -0.2, 0.1, 0.5, -0.4, 0.25])  # rad/s x3, m/s x3
    x0 = np.zeros(12)
    x0[[0, 2, 4, 6, 8, 10]] = [0.0, 0.0, 0.7, 1.0, -2.0, 3.0]  # yawed, away from the origin
    n = 1500
    X, XH, _, F = _simulate_hover(gains, lambda k: fa, lambda k: fs, n, x0)
    assert np.max(np.abs(X[-1] - x0)) < 1e-9  # the trim really holds the plant
    err = np.abs(XH[-100:, :12] - X[-100:]).max()
    ferr = np.abs(XH[-100:, 12:] - F[-100:]).max()
    assert err < 1e-6 and ferr < 1e-6, (err, ferr)


def _settle_bound(design: lmi.DesignResult) -> float:
    """2 % settling-time bound from the slowest eigenvalue: 4 / |Re| plus 50 % margin [s]."""
    slowest = -design.verification.eig_max_real
    return 1.5 * 4.0 / slowest


@pytest.mark.parametrize("ch", range(10))
def test_bias_step_tracked_within_settling_time(
    gains: nuio.NuioGains, design: lmi.DesignResult, ch: int
) -> None:
    k0, amp, n = 50, 1.0, 400
    zero4, zero6 = np.zeros(4), np.zeros(6)

    def fa_of(k: int) -> np.ndarray:
        f = zero4.copy()
        if ch < 4 and k >= k0:
            f[ch] = amp
        return f

    def fs_of(k: int) -> np.ndarray:
        f = zero6.copy()
        if ch >= 4 and k >= k0:
            f[ch - 4] = amp
        return f

    _, XH, _, F = _simulate_hover(gains, fa_of, fs_of, n)
    ts = _settle_bound(design)
    assert ts < (n - k0 - 10) * DT
    k_after = k0 + 1 + int(math.ceil(ts / DT))
    err = np.abs(XH[k_after:, 12:] - F[k_after:])
    assert err.max() < 0.02 * amp, (ch, err.max(), ts)


def test_fault_rate_estimate_follows_a_ramp(gains: nuio.NuioGains) -> None:
    rate = 2.0  # rad/s^3 on f_a1 and m/s^2 per s on f_s4

    def fa_of(k: int) -> np.ndarray:
        return np.array([rate * k * DT, 0.0, 0.0, 0.0])

    def fs_of(k: int) -> np.ndarray:
        return np.array([0.0, 0.0, 0.0, rate * k * DT, 0.0, 0.0])

    _, _, FD, _ = _simulate_hover(gains, fa_of, fs_of, 800)
    assert FD[-1, 0] == pytest.approx(rate, rel=1e-3)
    assert FD[-1, 7] == pytest.approx(rate, rel=1e-3)
    assert np.abs(FD[-1, [1, 2, 3, 4, 5, 6, 8, 9]]).max() < 1e-3


@njit(cache=True)
def _manoeuvre(P, Pn, A, B, K, cfg, T, amp, freq, dt, err):
    """PD on the true state tracks attitude sinusoids (z held); no faults. err: |f_hat| max."""
    n = int(T / dt)
    x = np.zeros(12)
    work = np.zeros((5, 12))
    acc = np.zeros(6)
    U, Uo, om, w4 = np.zeros(4), np.zeros(4), np.zeros(4), np.zeros(4)
    obs = np.zeros(nuio.STATE_SIZE)
    sc = np.zeros(nuio.SCRATCH_SIZE)
    xh, fd, Up = np.zeros(22), np.zeros(10), np.zeros(4)
    omb = 0.0
    m, g, b1, b2, b3 = P[0], P[1], P[29], P[30], P[31]
    for k in range(n):
        if k == 0:
            nuio.nuio_init(obs, x, K, xh, fd)
        else:
            nuio.nuio_step(obs, x, Up, omb, Pn, A, B, K, cfg, xh, fd, sc)
        if k * dt > 0.5:
            for i in range(10):
                err[i] = max(err[i], abs(xh[12 + i]))
        r = amp * math.sin(2 * math.pi * freq * k * dt)
        U[1] = (400.0 * (r - x[0]) - 40.0 * x[1]) / b1
        U[2] = (400.0 * (0.7 * r - x[2]) - 40.0 * x[3]) / b2
        U[3] = (100.0 * (r - x[4]) - 20.0 * x[5]) / b3
        U[0] = m * (g - 10.0 * x[11]) / (math.cos(x[0]) * math.cos(x[2]))
        omb, _ = mix_saturate(U, P, om, Uo, w4)
        rk4_step(x, Uo, omb, acc, P, dt, work)
        for i in range(4):
            Up[i] = Uo[i]


def test_manoeuvre_without_faults_gives_small_fault_estimates(design: lmi.DesignResult) -> None:
    """First-order hold of y (and the Phi corrector) is what keeps a moving vehicle's fault
    estimates near zero: with a zero-order hold of y the large L = L1 + M H turns the intra-step
    change of y into fault-estimate errors two orders of magnitude larger."""
    out = {}
    for mode in ("foh", "zoh"):
        g = nuio.discretise(design, y_hold=mode, phi_hold=mode)
        err = np.zeros(10)
        _manoeuvre(P, g.P_nom, g.A, g.B, g.KT, g.cfg, 2.5, 0.2, 0.5, DT, err)
        out[mode] = err.max()
    assert out["foh"] < 0.01, out
    assert out["zoh"] > 10 * out["foh"], out


def test_hook_form_matches_wrapper(gains: nuio.NuioGains) -> None:
    mats = nuio.pack_mats(gains)
    assert mats.shape == (nuio.MATS_SIZE,)
    state = np.zeros(nuio.HOOK_STATE_SIZE)
    est = np.zeros(32)
    ob = nuio.Nuio(gains)
    rng = np.random.default_rng(3)
    U = np.array([AF.hover_thrust, 0.01, -0.02, 0.001])
    for k in range(20):
        y = rng.normal(0, 0.1, 12)
        nuio.nuio_hook_step(y, U, 3.0, gains.P_nom, state, mats, est)
        xb = ob.reset(y) if k == 0 else ob.step(y, U, 3.0)
        assert np.array_equal(est[:22], xb) and np.array_equal(est[22:], ob.fdot)


def test_default_constructor_uses_shipped_design() -> None:
    ob = nuio.Nuio(design_cache.default_gains())
    assert ob.gains.model_hash == lmi.model_hash(P, DT, lmi.DEFAULT_OPTIONS)
    ob.reset(np.zeros(12))
    assert np.all(ob.f_hat_a == 0) and ob.x_hat.shape == (12,) and ob.f_hat_s.shape == (6,)


def test_refuses_unverified_design(design: lmi.DesignResult) -> None:
    import dataclasses

    with pytest.raises(lmi.DesignError):
        nuio.discretise(dataclasses.replace(design, status="refused"))

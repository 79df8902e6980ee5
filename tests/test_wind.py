"""Tests of firmware_sim.model.wind: MIL-F-8785C laws, forming filters, exact discretisation,
statistics of the generated turbulence, determinism, the wind -> d0 mapping and config parsing."""

from __future__ import annotations

import math
import warnings

import numpy as np
import pytest
import scipy.linalg as sla
import scipy.signal
from scipy.signal import welch

from firmware_sim.config.errors import ConfigError
from firmware_sim.config.wind import parse_wind
from firmware_sim.model.airframe import Airframe
from firmware_sim.model.turbulence import (
    GUST_INDEX,
    OUTPUTS,
    discretize_block,
    filter_psd,
    forming_filter_tf,
    low_altitude_params,
    psd_factor,
    tf2ss,
    von_karman_generator,
    von_karman_psd,
)
from firmware_sim.model.wind import (
    WindConfig,
    WindModel,
    rotor_heave_damping,
    wind_advance,
    wind_disturbance,
    wind_output,
)

AF = Airframe()
P = AF.pack()
SPAN = 2.0 * (AF.d + AF.rotor_radius)  # 0.71 m
# A test generator with L / V = 0.5 s for every component: the band omega L / V in [0.1, 10] is
# 0.03-3.2 Hz, resolved by a modest series at dt = 0.02 s.
V_T = 10.0
PAR_T = {"Lu": 5.0, "Lv": 5.0, "Lw": 5.0, "sigma_u": 1.0, "sigma_v": 1.0, "sigma_w": 1.0}


def _test_model(dt: float) -> WindModel:
    pos = von_karman_generator(V_T, PAR_T, SPAN, ("u", "v", "w"))
    att = von_karman_generator(V_T, PAR_T, SPAN, ("p", "q", "r"))
    return WindModel.from_generators(pos, att, dt)


def _paper_model(dt: float) -> WindModel:
    return WindConfig(speed_mps=8.0, attitude_speed_mps=5.0).build(AF, dt)


# ---- MIL-F-8785C low-altitude laws ----------------------------------------------------------
def test_low_altitude_values() -> None:
    # h = 10 m = 32.8084 ft; k = 0.177 + 0.000823 h = 0.2040013
    # Lu = h / k^1.2 = 32.8084 / 0.148461 = 221.02 ft = 67.366 m; su = 0.8 / k^0.4 = 0.8 / 0.52949
    p = low_altitude_params(10.0, 8.0)
    assert p["Lw"] == pytest.approx(10.0, rel=1e-12)
    assert p["Lu"] == pytest.approx(67.366, rel=1e-4)
    assert p["Lv"] == p["Lu"]
    assert p["sigma_w"] == pytest.approx(0.8, rel=1e-12)
    assert p["sigma_u"] == pytest.approx(1.51090, rel=1e-5)
    assert p["sigma_v"] == p["sigma_u"]
    # h = 1000 ft: k = 1, so L = h and sigma_u = sigma_w
    p = low_altitude_params(304.8, 15.0)
    assert p["Lu"] == pytest.approx(304.8) and p["Lw"] == pytest.approx(304.8)
    assert p["sigma_u"] == pytest.approx(1.5) and p["sigma_w"] == pytest.approx(1.5)
    # h = 100 ft: k = 0.2593, Lu = 100 / 0.2593^1.2 = 100 / 0.19795 = 505.17 ft;
    # su / sw = 0.2593^-0.4 = exp(0.4 * 1.34977) = 1.7159
    p = low_altitude_params(30.48, 10.0)
    assert p["Lu"] == pytest.approx(505.17 * 0.3048, rel=1e-4)
    assert p["sigma_u"] == pytest.approx(1.7159, rel=1e-4)


def test_low_altitude_clamped() -> None:
    lo = low_altitude_params(0.5, 5.0)  # 1.6 ft -> 10 ft
    assert lo == low_altitude_params(10 * 0.3048, 5.0)
    assert lo["Lw"] == pytest.approx(3.048)
    hi = low_altitude_params(5000.0, 5.0)  # -> 1000 ft
    assert hi == low_altitude_params(304.8, 5.0)
    with pytest.raises(ValueError):
        low_altitude_params(0.0, 5.0)
    with pytest.raises(ValueError):
        low_altitude_params(10.0, -1.0)


# ---- filters ---------------------------------------------------------------------------------
def test_filter_matches_mil_spectrum() -> None:
    """MIL-F-8785C's forming filters: |H|^2 within 0.07 dB of Phi for omega L/V <= 1 and about 0.2 dB up to 10."""
    V, L = 7.0, 40.0
    par = {"Lu": L, "Lv": L, "Lw": L, "sigma_u": 1.3, "sigma_v": 1.3, "sigma_w": 1.3}
    om = np.logspace(-2, 1, 400) * V / L
    for c in "uvw":
        err = 10 * np.log10(filter_psd(c, om, V, par, SPAN) / von_karman_psd(c, om, V, L, 1.3))
        assert np.max(np.abs(err[om * L / V <= 1.0])) < 0.07
        assert np.max(np.abs(err)) < 0.21


def test_mil_spectrum_integrates_to_sigma2() -> None:
    V, L, sig = 5.0, 20.0, 1.7
    for c in "uvw":
        # substitution omega = (V/L) tan(t) keeps the heavy tail on a finite interval
        t = np.linspace(0.0, math.pi / 2, 400001)[1:-1]
        om = V / L * np.tan(t)
        integral = np.trapezoid(von_karman_psd(c, om, V, L, sig) * V / L / np.cos(t) ** 2, t)
        assert integral == pytest.approx(sig**2, rel=2e-3)


def test_state_space_matches_transfer_functions() -> None:
    gen = von_karman_generator(V_T, PAR_T, SPAN)
    assert gen.block_names == ("u", "v+r", "w+q", "p")
    om = np.logspace(-2, 2, 13)
    for name in OUTPUTS:
        i = GUST_INDEX[name]
        H = np.array(
            [gen.C[i] @ np.linalg.solve(1j * w * np.eye(gen.n) - gen.A, gen.B) for w in om]
        )
        np.testing.assert_allclose(
            np.sum(np.abs(H) ** 2, axis=1), filter_psd(name, om, V_T, PAR_T, SPAN), rtol=1e-9
        )
    # q and r sit on w and v: the extra state of q adds 1 to the w block, r's to the v block
    num_q, den_q = forming_filter_tf("q", V_T, PAR_T, SPAN)
    assert len(den_q) == 5 and num_q[-1] == 0.0


def test_analytic_filter_variance() -> None:
    """The Lyapunov variance of the filters is 0.969 sigma^2 (u) and 0.962 sigma^2 (v, w)."""
    for V, L in ((V_T, 5.0), (8.0, 67.366), (3.0, 500.0)):
        par = {"Lu": L, "Lv": L, "Lw": L, "sigma_u": 2.0, "sigma_v": 2.0, "sigma_w": 2.0}
        var = von_karman_generator(V, par, SPAN).output_variance() / 4.0
        assert var[0] == pytest.approx(0.969, abs=1e-3)
        assert var[1] == pytest.approx(0.962, abs=1e-3)
        assert var[2] == pytest.approx(0.962, abs=1e-3)


# ---- discretisation --------------------------------------------------------------------------
@pytest.mark.parametrize("dt", [1e-4, 1e-3, 1e-2, 0.1, 1.0, 10.0])
def test_exact_discretisation_is_dt_independent(dt: float) -> None:
    """Discrete stationary covariance (discrete Lyapunov) = continuous one, for every dt."""
    for label, V in (("position", 8.0), ("attitude", 5.0)):
        gen = von_karman_generator(V, low_altitude_params(10.0, V), SPAN)
        Pc = gen.stationary_covariance()
        for i in range(len(gen.block_names)):
            A, b, _ = gen.block(i)
            s, k = gen.blocks[i]
            Ad, Qd = discretize_block(A, b, dt)
            np.testing.assert_allclose(Ad, sla.expm(A * dt), rtol=1e-10, atol=1e-13)
            Pd = sla.solve_discrete_lyapunov(Ad, Qd)
            Pcb = Pc[s : s + k, s : s + k]
            err = np.max(np.abs(Pd - Pcb)) / np.max(np.abs(Pcb))
            assert err < 1e-7, (label, gen.block_names[i], err)
            # and the identity Qd = P - Ad P Ad^T holds
            Qi = Pcb - Ad @ Pcb @ Ad.T
            assert np.max(np.abs(Qd - Qi)) < 1e-8 * np.max(np.abs(Pcb))
    m = _paper_model(dt)
    sig = np.sqrt(m.gust_variance())
    np.testing.assert_allclose(sig, np.sqrt(_paper_model(1e-3).gust_variance()), rtol=1e-7)


def test_two_half_steps_equal_one_step() -> None:
    gen = von_karman_generator(5.0, low_altitude_params(10.0, 5.0), SPAN)
    A, b, _ = gen.block(1)
    Ad1, Qd1 = discretize_block(A, b, 0.01)
    Ad2, Qd2 = discretize_block(A, b, 0.02)
    np.testing.assert_allclose(Ad1 @ Ad1, Ad2, rtol=1e-12, atol=1e-14)
    np.testing.assert_allclose(Ad1 @ Qd1 @ Ad1.T + Qd1, Qd2, rtol=1e-9, atol=1e-12 * Qd2.max())


@pytest.mark.parametrize("dt", [1e-4, 1e-3, 0.05])
def test_noise_factor(dt: float) -> None:
    m = _paper_model(dt)
    gen_p = von_karman_generator(8.0, low_altitude_params(10.0, 8.0), SPAN, ("u", "v", "w"))
    gen_a = von_karman_generator(5.0, low_altitude_params(10.0, 5.0), SPAN, ("p", "q", "r"))
    blocks = [gen_p.block(i) for i in range(3)] + [gen_a.block(i) for i in range(3)]
    assert m.blocks.tolist() == [[0, 2], [2, 3], [5, 3], [8, 4], [12, 4], [16, 1]]
    for (s, k), (A, b, _) in zip(m.blocks, blocks, strict=True):
        L = m.Ld[s : s + k, s : s + k]
        _, Qd = discretize_block(A, b, dt)
        assert np.allclose(np.triu(L, 1), 0.0)
        np.testing.assert_allclose(L @ L.T, Qd, rtol=0, atol=1e-10 * np.max(np.abs(Qd)))
    # block diagonal: nothing outside the blocks
    mask = np.zeros((m.n, m.n), dtype=bool)
    for s, k in m.blocks:
        mask[s : s + k, s : s + k] = True
    assert not np.any(m.Ad[~mask]) and not np.any(m.Ld[~mask])


def test_psd_factor_near_singular() -> None:
    v = np.array([1.0, 1e-3, 1e-6])
    Q = np.outer(v, v) + np.diag([0.0, 0.0, 1e-30])
    L = psd_factor(Q)
    assert np.allclose(np.triu(L, 1), 0.0) and np.all(np.diag(L) >= 0.0)
    np.testing.assert_allclose(L @ L.T, Q, atol=1e-15)
    with pytest.raises(ValueError):
        psd_factor(np.diag([1.0, -0.5]))


def test_arrays_for_the_stepper() -> None:
    m = _paper_model(1e-3)
    assert m.n == m.n_noise == 17
    for a, shape in ((m.Ad, (17, 17)), (m.Ld, (17, 17)), (m.C, (6, 17)), (m.mean_wind, (3,))):
        assert a.shape == shape and a.dtype == np.float64 and a.flags.c_contiguous
    assert m.blocks.dtype == np.int64 and m.blocks.shape == (6, 2) and m.blocks.flags.c_contiguous
    assert m.block_names[0] == "position.u" and m.block_names[-1] == "attitude.p"
    # position rows only from position blocks, attitude rows only from attitude blocks
    assert not np.any(m.C[3:, :8]) and not np.any(m.C[:3, 8:])
    np.testing.assert_allclose(m.mean_wind, [8.0, 0.0, 0.0])
    assert m.span_m == pytest.approx(0.71)


# ---- statistics of the generated series --------------------------------------------------------
def _log_bin_means(f: np.ndarray, y: np.ndarray, edges: np.ndarray) -> np.ndarray:
    out = np.empty(len(edges) - 1)
    for i in range(len(edges) - 1):
        sel = (f >= edges[i]) & (f < edges[i + 1])
        assert sel.sum() >= 3, "band not resolved"
        out[i] = y[sel].mean()
    return out


def _sampled_psd(m: WindModel, row: int, f: np.ndarray) -> np.ndarray:
    """Exact one-sided PSD per rad/s of the sampled sequence y_k = C s_k (aliasing included).

    With H(z) = C (z I - Ad)^-1 Ld and unit-variance z, the two-sided spectrum per sample is
    S = |H(e^{j omega dt})|^2, i.e. 2 dt S one-sided per Hz and dt S / pi one-sided per rad/s. As
    dt -> 0 it tends to |H_c(j omega)|^2 (Ld Ld^T -> pi B B^T dt).
    """
    out = np.empty(len(f))
    eye = np.eye(m.n)
    for i, fi in enumerate(f):
        zi = np.exp(2j * math.pi * fi * m.dt)
        h = np.linalg.solve((zi * eye - m.Ad).T, m.C[row]) @ m.Ld
        out[i] = m.dt * np.sum(np.abs(h) ** 2) / math.pi
    return out


def _welch_check(
    model: WindModel, V: dict[str, float], L: dict[str, float], sig: dict[str, float],
    names: tuple[str, ...], n_steps: int, nperseg: int, seed: int,
    params: dict[str, dict[str, float]], continuous: tuple[str, ...],
) -> None:  # fmt: skip
    """Welch / 2 pi vs the sampled spectrum (all ``names``), |H|^2 (``continuous``), MIL (u v w)."""
    y = model.simulate(np.random.default_rng(seed), n_steps)
    fs = 1.0 / model.dt
    for name in names:
        i = GUST_INDEX[name]
        f, Pxx = welch(y[:, i], fs=fs, nperseg=nperseg)  # one-sided, per Hz
        # one-sided per Hz -> one-sided per rad/s: integral P df = integral Phi domega, domega =
        # 2 pi df, so Phi(omega = 2 pi f) = P(f) / (2 pi)
        phi_est = Pxx / (2.0 * math.pi)
        om = 2.0 * math.pi * f
        # band omega L / V in [0.1, 10], 5 log bins per decade
        edges = np.logspace(-1, 1, 11) * V[name] / L[name] / (2.0 * math.pi)
        band = (f >= edges[0]) & (f < edges[-1])
        est = _log_bin_means(f, phi_est, edges)
        samp = np.zeros_like(f)
        samp[band] = _sampled_psd(model, i, f[band])
        err_d = 10 * np.log10(est / _log_bin_means(f, samp, edges))
        assert np.max(np.abs(err_d)) < 1.0, (name, "sampled", err_d)
        if name in continuous:
            h2 = _log_bin_means(f, filter_psd(name, om, V[name], params[name], SPAN), edges)
            err_h = 10 * np.log10(est / h2)
            assert np.max(np.abs(err_h)) < 1.0, (name, "|H|^2", err_h)
        if name in "uvw":
            mil = _log_bin_means(f, von_karman_psd(name, om, V[name], L[name], sig[name]), edges)
            err_m = 10 * np.log10(est / mil)
            assert np.max(np.abs(err_m)) < 1.0, (name, "MIL", err_m)


def test_welch_psd_matches_filters_and_mil() -> None:
    """Welch PSD / 2 pi against |H(j 2 pi f)|^2 and the MIL spectra over omega L/V in [0.1, 10].

    dt = 0.02 s (Nyquist 25 Hz, 8x the top of the band), 2^21 samples, segments of 2^14
    (df = 3 mHz, 256 half-overlapping segments): in the lowest bin about 6 Welch bins of 256
    segments each, a relative standard error of about 3 % (0.13 dB), so 1 dB is > 5 sigma.
    Aliasing of u, v, w, p is < 0.05 dB at this dt. q and r rise as omega^2 at low frequency and
    fall only as omega^-2, so at dt = 0.02 s their aliases add up to 3 dB in the lowest bin: they
    are compared with the exact sampled spectrum here, and with |H|^2 at dt = 1 ms in
    :func:`test_sampled_spectrum_at_1ms`.
    """
    m = _test_model(0.02)
    names = OUTPUTS
    par = {c: PAR_T for c in names}
    _welch_check(m, dict.fromkeys(names, V_T), {c: 5.0 for c in names},
                 dict.fromkeys(names, 1.0), names, 2**21, 2**14, 11, par,
                 ("u", "v", "w", "p"))  # fmt: skip


def test_welch_psd_paper_position_generator() -> None:
    """The paper's position generator (W20 = V = 8 m/s at 10 m: Lu = 67 m, Lw = 10 m), dt 0.1 s.

    2^22 samples (4.2e5 s), segments of 2^15 (df = 0.3 mHz, 255 segments): >= 3.6 Welch bins in
    the lowest log bin (0.0019-0.003 Hz), about 0.17 dB standard error.
    """
    m = WindConfig(speed_mps=8.0, attitude_speed_mps=0.0).build(AF, 0.1)
    p = low_altitude_params(10.0, 8.0)
    L = {"u": p["Lu"], "v": p["Lv"], "w": p["Lw"]}
    sig = {"u": p["sigma_u"], "v": p["sigma_v"], "w": p["sigma_w"]}
    _welch_check(m, dict.fromkeys("uvw", 8.0), L, sig, ("u", "v", "w"), 2**22, 2**15, 12,
                 dict.fromkeys("uvw", p), ("u", "v", "w"))  # fmt: skip


def test_sampled_spectrum_at_1ms() -> None:
    """At the simulation's dt = 1 ms the sampled spectra of all six outputs of the paper's
    generators equal |H(j omega)|^2 within 0.1 dB over omega L/V in [0.1, 10] (L = Lw for p, q, r).
    """
    m = _paper_model(1e-3)
    for name in OUTPUTS:
        V = m.position_V if name in "uvw" else m.attitude_V
        par = m.position_params if name in "uvw" else m.attitude_params
        L = {"u": par["Lu"], "v": par["Lv"]}.get(name, par["Lw"])
        f = np.logspace(-1, 1, 41) * V / L / (2.0 * math.pi)
        err = 10 * np.log10(
            _sampled_psd(m, GUST_INDEX[name], f) / filter_psd(name, 2 * math.pi * f, V, par, SPAN)
        )
        assert np.max(np.abs(err)) < 0.1, (name, err)


def _sample_var_std(m: WindModel, row: int, n: int) -> float:
    """Exact standard deviation of mean(y^2) over n samples of a stationary Gaussian y = c s.

    Var[mean(y^2)] = (2 / n^2) sum_{i,j} R(i - j)^2 with R(k) = c Ad^k P c^T (Isserlis).
    """
    c = m.C[row]
    v = m.stationary_cov @ c
    R = [c @ v]
    while abs(R[-1]) > 1e-7 * R[0] and len(R) < n:
        v = m.Ad @ v
        R.append(c @ v)
    R = np.array(R)
    k = np.arange(len(R))
    tot = n * R[0] ** 2 + 2.0 * np.sum((n - k[1:]) * R[1:] ** 2)
    return math.sqrt(2.0 * tot) / n


def test_output_variance() -> None:
    """Sample variance of the series vs the Lyapunov variance (and the 0.969 / 0.962 of MIL).

    2^21 samples at dt = 0.05 s are 2.1e5 correlation times L/V. The bound is 4 exact standard
    deviations of the estimator (Isserlis' theorem): 0.29 % of sigma^2 for u, so 4 sd = 1.2 %, and
    sigma^2 itself (3.1 % = 11 sd away for u) is excluded.
    """
    dt = 0.05
    n = 2**21
    m = _test_model(dt)
    y = m.simulate(np.random.default_rng(3), n)
    var_hat = np.mean(y**2, axis=0)
    var_lyap = m.gust_variance()
    for row, name in enumerate(OUTPUTS):
        sd = _sample_var_std(m, row, n)
        assert abs(var_hat[row] - var_lyap[row]) < 4.0 * sd, (name, var_hat[row], var_lyap[row])
    assert var_lyap[0] == pytest.approx(0.969, abs=1e-3)
    assert var_lyap[1] == pytest.approx(0.962, abs=1e-3)
    assert var_lyap[2] == pytest.approx(0.962, abs=1e-3)
    sd_u = _sample_var_std(m, 0, n)
    assert 1.0 - var_hat[0] > 4.0 * sd_u  # the filters' variance is not sigma^2


def test_initial_state_is_stationary() -> None:
    m = _paper_model(1e-3)
    rng = np.random.default_rng(0)
    S = np.array([m.initial_state(rng) for _ in range(20000)])
    cov = np.cov(S.T)
    var = np.diag(m.stationary_cov)
    # 20000 draws: relative standard error of a variance sqrt(2/20000) = 1 %
    np.testing.assert_allclose(np.diag(cov), var, rtol=0.05)
    np.testing.assert_allclose(m.L0 @ m.L0.T, m.stationary_cov, atol=1e-12 * var.max())


# ---- determinism, disabled wind ------------------------------------------------------------------
def test_determinism() -> None:
    m = _paper_model(1e-3)
    a = m.simulate(np.random.default_rng(42), 2000)
    b = m.simulate(np.random.default_rng(42), 2000)
    c = m.simulate(np.random.default_rng(43), 2000)
    assert np.array_equal(a, b)
    assert not np.allclose(a, c)
    assert np.all(np.std(a, axis=0) > 0.0)


def test_simulate_equals_step_loop() -> None:
    """Bulk draws in simulate() and per-step draws with wind_advance give identical numbers."""
    m = _paper_model(1e-3)
    y = m.simulate(np.random.default_rng(7), 300)
    rng = np.random.default_rng(7)
    s = m.initial_state(rng)
    g = np.zeros(6)
    scratch = np.zeros(m.n)
    wind_output(s, m.C, m.blocks, g)
    rows = [g.copy()]
    for _ in range(299):
        wind_advance(s, rng.standard_normal(m.n_noise), m.Ad, m.Ld, m.blocks, m.C, g, scratch)
        rows.append(g.copy())
    assert np.array_equal(y, np.array(rows))
    # the kernel equals the dense formula
    z = np.random.default_rng(1).standard_normal(m.n)
    s0 = s.copy()
    wind_advance(s, z, m.Ad, m.Ld, m.blocks, m.C, g, scratch)
    np.testing.assert_allclose(s, m.Ad @ s0 + m.Ld @ z, rtol=1e-12, atol=1e-15)
    np.testing.assert_allclose(g, m.C @ s, rtol=1e-12, atol=1e-15)


@pytest.mark.parametrize(
    "cfg",
    [{"enabled": False, "speed_mps": 8.0}, {"speed_mps": 0.0}, {}],
)
def test_disabled_or_calm_wind(cfg: dict) -> None:
    m = parse_wind(cfg, "test").build(AF, 1e-3)
    assert m.n == 0 and m.n_noise == 0
    assert m.Ad.shape == (0, 0) and m.Ld.shape == (0, 0) and m.C.shape == (6, 0)
    assert m.blocks.shape == (0, 2) and m.blocks.dtype == np.int64
    np.testing.assert_array_equal(m.mean_wind, 0.0)
    rng = np.random.default_rng(1)
    s = m.initial_state(rng)
    assert s.shape == (0,)
    g = np.full(6, 7.0)
    wind_advance(s, np.zeros(0), m.Ad, m.Ld, m.blocks, m.C, g, np.zeros(0))
    np.testing.assert_array_equal(g, 0.0)
    assert not np.any(m.simulate(rng, 100))
    out = np.full(6, 7.0)
    wind_disturbance(g, m.mean_wind, m.direction_rad, np.zeros(12), P, out)
    np.testing.assert_array_equal(out, 0.0)


def test_one_generator_only() -> None:
    m = WindConfig(speed_mps=0.0, attitude_speed_mps=5.0, include_mean=True).build(AF, 1e-3)
    assert m.n == 9 and m.block_names == ("attitude.v+r", "attitude.w+q", "attitude.p")
    np.testing.assert_array_equal(m.mean_wind, 0.0)
    y = m.simulate(np.random.default_rng(0), 500)
    assert not np.any(y[:, :3]) and np.all(np.std(y[:, 3:], axis=0) > 0)
    m = WindConfig(speed_mps=6.0, attitude_speed_mps=0.0, include_mean=False).build(AF, 1e-3)
    assert m.n == 8
    np.testing.assert_array_equal(m.mean_wind, 0.0)


# ---- mapping to d0 -----------------------------------------------------------------------------
C_W = 0.41217698798  # sqrt(2 rho pi R^2 m g / 4) = sqrt(2 * 1.225 * pi * 0.15^2 * 0.981)
K_ROLL = 9.0504927  # 2 d^2 c_w / I_x = 2 * 0.205^2 * 0.412177 / 3.8278e-3 [1/s]
K_YAW = 0.18849254  # K_ftx d^2 / I_z = 0.032 * 0.205^2 / 7.1345e-3 [1/s]


def _d0(gust, mean=(0.0, 0.0, 0.0), direction=0.0, att=(0.0, 0.0, 0.0), P_=P) -> np.ndarray:
    x = np.zeros(12)
    x[0], x[2], x[4] = att
    x[7], x[9], x[11] = 3.0, -2.0, 1.0  # velocities must not matter
    out = np.full(6, np.nan)
    wind_disturbance(np.asarray(gust, float), np.asarray(mean, float), direction, x, P_, out)
    return out


def test_heave_damping_coefficient() -> None:
    assert rotor_heave_damping(AF) == pytest.approx(C_W, rel=1e-10)
    A = math.pi * AF.rotor_radius**2
    v_h = math.sqrt(AF.m * AF.g / 4 / (2 * AF.air_density * A))
    assert rotor_heave_damping(AF) == pytest.approx(2 * AF.air_density * A * v_h, rel=1e-12)


def test_zero_wind_zero_disturbance() -> None:
    np.testing.assert_array_equal(_d0(np.zeros(6), att=(0.3, -0.2, 1.1), direction=0.7), 0.0)


def test_translational_mapping() -> None:
    d = _d0([1.0, 0, 0, 0, 0, 0])
    np.testing.assert_allclose(d, [0, 0, 0, 0.08, 0, 0], atol=1e-15)  # K_ftx / m = 0.032 / 0.4
    d = _d0([1.0, 0, 0, 0, 0, 0], mean=(8.0, 0, 0))
    np.testing.assert_allclose(d, [0, 0, 0, 0.72, 0, 0], atol=1e-15)
    d = _d0([0, 0, 1.0, 0, 0, 0], att=(0.4, 0.3, 2.0))  # translational part ignores attitude
    np.testing.assert_allclose(d, [0, 0, 0, 0, 0, 0.12], atol=1e-15)  # K_ftz / m
    # direction pi/2: the wind blows toward +Y; u_g along +Y, v_g (to its left) along -X
    d = _d0([1.0, 0, 0, 0, 0, 0], direction=math.pi / 2)
    np.testing.assert_allclose(d, [0, 0, 0, 0, 0.08, 0], atol=1e-15)
    d = _d0([0, 1.0, 0, 0, 0, 0], direction=math.pi / 2)
    np.testing.assert_allclose(d, [0, 0, 0, -0.08, 0, 0], atol=1e-15)
    # truth parameters scale it: +25 % drag
    Pt = AF.with_uncertainty({"K_ftx": 0.25}).pack()
    assert _d0([1.0, 0, 0, 0, 0, 0], P_=Pt)[3] == pytest.approx(0.1)


def test_rotational_mapping() -> None:
    d = _d0([0, 0, 0, 1.0, 0, 0])
    np.testing.assert_allclose(d, [K_ROLL, 0, 0, 0, 0, 0], rtol=1e-7, atol=1e-14)
    d = _d0([0, 0, 0, 0, 1.0, 0])
    np.testing.assert_allclose(d, [0, K_ROLL, 0, 0, 0, 0], rtol=1e-7, atol=1e-14)  # I_y = I_x
    d = _d0([0, 0, 0, 0, 0, 1.0])
    np.testing.assert_allclose(d, [0, 0, K_YAW, 0, 0, 0], rtol=1e-7, atol=1e-14)
    # direction pi/2: the turbulence x axis is inertial +Y, i.e. body y at psi = 0 -> pitch
    d = _d0([0, 0, 0, 1.0, 0, 0], direction=math.pi / 2)
    np.testing.assert_allclose(d, [0, K_ROLL, 0, 0, 0, 0], rtol=1e-7, atol=1e-14)
    # ... and back to roll when the vehicle also yaws by pi/2
    d = _d0([0, 0, 0, 1.0, 0, 0], direction=math.pi / 2, att=(0.0, 0.0, math.pi / 2))
    np.testing.assert_allclose(d, [K_ROLL, 0, 0, 0, 0, 0], rtol=1e-7, atol=1e-14)
    # rolled by pi/2 (body y points up): an inertial-z gust rate is a body pitch rate
    d = _d0([0, 0, 0, 0, 0, 1.0], att=(math.pi / 2, 0.0, 0.0))
    np.testing.assert_allclose(d, [0, K_ROLL, 0, 0, 0, 0], rtol=1e-7, atol=1e-14)


def test_rotational_mapping_general_rotation() -> None:
    """omega_b = R^T Rz(dir) omega_t, R = Rz(psi) Ry(theta) Rx(phi), against explicit matrices."""

    def rx(a: float) -> np.ndarray:
        c, s = math.cos(a), math.sin(a)
        return np.array([[1, 0, 0], [0, c, -s], [0, s, c]])

    def ry(a: float) -> np.ndarray:
        c, s = math.cos(a), math.sin(a)
        return np.array([[c, 0, s], [0, 1, 0], [-s, 0, c]])

    def rz(a: float) -> np.ndarray:
        c, s = math.cos(a), math.sin(a)
        return np.array([[c, -s, 0], [s, c, 0], [0, 0, 1]])

    rng = np.random.default_rng(5)
    for _ in range(20):
        phi, th, psi, dr = rng.uniform(-1.5, 1.5, 4)
        g = rng.normal(size=6)
        wb = (rz(psi) @ ry(th) @ rx(phi)).T @ rz(dr) @ g[3:]
        vw = rz(dr) @ g[:3]
        d = _d0(g, direction=dr, att=(phi, th, psi))
        expect = [K_ROLL * wb[0], K_ROLL * wb[1], K_YAW * wb[2], 0.08 * vw[0], 0.08 * vw[1],
                  0.12 * vw[2]]  # fmt: skip
        np.testing.assert_allclose(d, expect, rtol=1e-7, atol=1e-12)


# ---- configuration -------------------------------------------------------------------------------
def test_config_defaults() -> None:
    c = parse_wind({"speed_mps": 8, "attitude_speed_mps": 5.0}, "s.toml")
    assert c.enabled and c.include_mean and c.altitude_m == 10.0 and c.direction_rad == 0.0
    assert c.speed_mps == 8.0 and isinstance(c.speed_mps, float) and c.attitude_speed == 5.0
    assert c.span_for(AF) == pytest.approx(0.71)
    assert parse_wind({"speed_mps": 3.0}, "s").attitude_speed == 3.0
    assert parse_wind({"span_m": 1.2}, "s").span_for(AF) == 1.2
    assert parse_wind(None, "s") == WindConfig()
    m = parse_wind({"speed_mps": 4.0, "direction_rad": math.pi / 2}, "s").build(AF, 1e-3)
    np.testing.assert_allclose(m.mean_wind, [0.0, 4.0, 0.0], atol=1e-12)
    assert m.direction_rad == pytest.approx(math.pi / 2)


@pytest.mark.parametrize(
    ("d", "key"),
    [
        ({"speed": 3.0}, "wind.speed"),
        ({"speed_mps": -1.0}, "wind.speed_mps"),
        ({"speed_mps": "8"}, "wind.speed_mps"),
        ({"speed_mps": True}, "wind.speed_mps"),
        ({"speed_mps": float("nan")}, "wind.speed_mps"),
        ({"attitude_speed_mps": -0.1}, "wind.attitude_speed_mps"),
        ({"direction_rad": "north"}, "wind.direction_rad"),
        ({"direction_rad": float("inf")}, "wind.direction_rad"),
        ({"altitude_m": 0.0}, "wind.altitude_m"),
        ({"altitude_m": -5}, "wind.altitude_m"),
        ({"span_m": 0}, "wind.span_m"),
        ({"enabled": 1}, "wind.enabled"),
        ({"include_mean": "yes"}, "wind.include_mean"),
    ],
)
def test_config_errors(d: dict, key: str) -> None:
    with pytest.raises(ConfigError) as e:
        parse_wind(d, "scenario.toml")
    assert e.value.key == key and e.value.source == "scenario.toml"
    assert key in str(e.value)


def test_config_not_a_table() -> None:
    with pytest.raises(ConfigError) as e:
        parse_wind([1, 2], "scenario.toml")  # type: ignore[arg-type]
    assert e.value.key == "wind"


@pytest.mark.parametrize("V", [0.5, 2.0, 12.0, 40.0])
@pytest.mark.parametrize("altitude_m", [1.0, 30.0, 600.0])
def test_tf2ss_is_scipys_to_the_bit(V, altitude_m):
    """Our tf2ss (which spares every process scipy.signal's import) gives scipy.signal.tf2ss's
    arrays exactly, for every forming filter, and for the edge cases its normalisation has."""
    params = low_altitude_params(altitude_m, 8.0)
    cases = [forming_filter_tf(name, V, params, 0.6) for name in OUTPUTS]
    cases += [
        ([0.0, 0.0, 3.0], [0.0, 2.0, 1.0, 5.0]),  # leading zeros in both
        ([1e-15, 2.0, 1.0], [4.0, 1.0, 0.5]),  # a leading numerator coefficient under 1e-14
        ([2.0], [3.0]),  # a gain
    ]
    for num, den in cases:
        with warnings.catch_warnings():
            warnings.simplefilter("ignore", scipy.signal.BadCoefficients)
            theirs = scipy.signal.tf2ss(num, den)
        ours = tf2ss(np.asarray(num), np.asarray(den))
        for a, b in zip(ours, theirs, strict=True):
            assert a.shape == b.shape and np.array_equal(a, b), (num, den)
    with pytest.raises(ValueError, match="improper"):
        tf2ss(np.array([1.0, 2.0, 3.0]), np.array([1.0, 2.0]))

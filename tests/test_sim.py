"""The stepper: determinism, batch equality, chunk independence, divergence detection."""

import textwrap

import numpy as np
import pytest

from firmware_sim.config.scenario import load_scenario, paper_scenario_path
from firmware_sim.fcs.quaternion import qnormalize
from firmware_sim.sim.simulation import Simulation

# a short scenario with every random source active: wind, held fault noise on both sides,
# per-tick measurement noise, plus a stuck_hold that captures state at onset
SHORT = """
name = "short"
duration_s = 1.5
seed = 4
[uncertainty]
all = 0.25
[wind]
speed_mps = 8.0
attitude_speed_mps = 5.0
sample_period_s = 0.005
[reference]
type = "helix"
radius = 1.0
period = 10.0
climb_rate = 0.1
[controller]
type = "absmc"
[observer]
type = "none"
[sensors.noise_std]
phi = 0.001
x = 0.002
[[faults]]
channel = "fa1"
type = "noise"
mean = 0.05
std = 0.05
hold_s = 0.05
[[faults]]
channel = "fs4"
type = "noise"
std = 0.01
hold_s = 0.02
[[faults]]
channel = "fa4"
type = "stuck_hold"
start_s = 0.7
units = "input"
[[faults]]
channel = "fs1"
type = "drift"
rate = 0.1
start_s = 0.3
"""


@pytest.fixture(scope="module")
def short(tmp_path_factory):
    p = tmp_path_factory.mktemp("sc") / "short.toml"
    p.write_text(textwrap.dedent(SHORT))
    return load_scenario(p)


def test_same_seed_gives_bit_identical_arrays(short):
    a = Simulation(short).run()
    b = Simulation(short).run()
    assert np.array_equal(a.log, b.log, equal_nan=True)
    assert np.array_equal(a.metrics, b.metrics)
    c = Simulation(short, seeds=[5]).run()
    assert not np.array_equal(a.field("x"), c.field("x"))


def test_batch_of_n_equals_n_single_runs_serial_and_parallel(short):
    seeds = [0, 1, 2, 7]
    singles = [Simulation(short, seeds=[s]).run() for s in seeds]
    for parallel in (False, True):
        batch = Simulation(short, seeds=seeds, parallel=parallel).run()
        for i, s in enumerate(singles):
            assert np.array_equal(batch.log[i], s.log[0], equal_nan=True), (parallel, i)
            assert np.array_equal(batch.metrics[i], s.metrics[0])


def test_tick_by_tick_equals_chunked(short):
    ref = Simulation(short).run()
    sim = Simulation(short)
    rng = np.random.default_rng(0)
    while sim.k < sim.n_steps:
        sim.advance(int(rng.integers(1, 40)) if sim.k > 300 else 1)
    assert np.array_equal(sim.result().log, ref.log, equal_nan=True)


def test_open_loop_trim_falls_under_faults_and_divergence_is_reported(short):
    # trim inputs cannot hold the helix reference: position error passes 10 m or an angle
    # passes 1.5 rad, and the run stops there without NaN in the result
    res = Simulation(short, controller="trim").run()
    assert res.diverged_at_s[0] is None or res.diverged_at_s[0] > 0
    sc = load_scenario(paper_scenario_path(2))
    sim = Simulation(sc, controller="trim")
    res = sim.run()
    t_div = res.diverged_at_s[0]
    assert t_div is not None and 0 < t_div < 60
    assert all(np.isfinite(v) for v in res.rmse().values())
    t = res.field("t")[0]
    assert np.isnan(t[int(t_div / sc.dt_s) + 1 :]).all()


def test_hover_trim_without_wind_stays_put(tmp_path):
    p = tmp_path / "h.toml"
    p.write_text('duration_s = 3.0\n[reference]\ntype = "hover"\nposition = [1.0, 2.0, 3.0]\n')
    res = Simulation(load_scenario(p), controller="trim").run()
    x = res.field("x")[0]
    np.testing.assert_allclose(x[-1, [6, 8, 10]], [1.0, 2.0, 3.0], atol=1e-12)
    np.testing.assert_allclose(res.field("u")[0, :, 0], 0.4 * 9.81, rtol=1e-12)


def test_input_fn_path_and_its_errors(short):
    calls = []

    def fn(t, x):
        calls.append(t)
        return np.array([0.4 * 9.81, 0.0, 0.0, 0.0])

    sim = Simulation(short, input_fn=fn)
    sim.advance(10)
    assert calls == pytest.approx([k * 1e-3 for k in range(10)])
    bad = Simulation(short, input_fn=lambda t, x: np.array([np.nan, 0, 0, 0]))
    with pytest.raises(ValueError, match="input_fn returned"):
        bad.advance(1)


def test_log_fields_are_consistent(short):
    res = Simulation(short).run()
    y, x, fs = res.field("y")[0], res.field("x")[0], res.field("fs")[0]
    std = np.array(short.sensor_noise_std)
    # y = x + F_s f_s + v: on unfaulted, noise-free channels y equals x exactly
    clean = [j for j in range(12) if std[j] == 0 and j not in (1, 3, 5, 7, 9, 11)]
    np.testing.assert_array_equal(y[:, clean], x[:, clean])
    np.testing.assert_allclose(y[:, 7] - x[:, 7], fs[:, 3], atol=1e-15)
    # stuck_hold on fa4 in input units: U1 frozen from its onset
    u = res.field("u")[0]
    k_on = 700
    assert np.all(u[k_on:, 0] == u[k_on, 0])


def test_replaying_recorded_commands_reproduces_the_run(short):
    ref = Simulation(short).run()
    u_cmd = ref.field("u_cmd")[0]
    rep = Simulation(short, replay_inputs=u_cmd).run()
    np.testing.assert_array_equal(rep.field("x"), ref.field("x"))
    np.testing.assert_array_equal(rep.field("u"), ref.field("u"))
    with pytest.raises(ValueError, match="replay_inputs: got shape"):
        Simulation(short, replay_inputs=u_cmd[:10])


def test_a_division_by_zero_in_the_core_gives_nan_rather_than_raising():
    """JIT_OPTIONS' numpy error model: numba's default would raise ZeroDivisionError here and
    stop the whole batch; NaN is what the per-vehicle divergence check catches."""
    q = np.zeros(4)
    qnormalize(q)
    assert np.isnan(q).all()


def test_vehicle_k_flies_the_same_bits_alone_and_in_batches_of_7_and_1000():
    """Scenario 3 (wind, uncertainty, every fault) for 1 s: seed 37 alone, at index 3 of a
    batch of 7 (on the serial and on the multi-core kernel) and at index 37 of a batch of 1000
    (the multi-core kernel, its default from PARALLEL_MIN_N vehicles)."""
    sc = load_scenario(paper_scenario_path(3))
    sc.duration_s = 1.0
    alone = Simulation(sc, seeds=[37], log_every=0)
    alone.run()
    for seeds, i, parallel in (
        (list(range(34, 41)), 3, False),
        (list(range(34, 41)), 3, True),
        (list(range(1000)), 37, None),
    ):
        batch = Simulation(sc, seeds=seeds, log_every=0, parallel=parallel)
        batch.run()
        case = (len(seeds), batch.parallel)
        assert np.array_equal(batch.x[i], alone.x[0]), case
        assert np.array_equal(batch.est[i], alone.est[0]), case
        assert np.array_equal(batch.metrics[i], alone.metrics[0]), case
    assert batch.parallel

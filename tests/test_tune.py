"""``quadftc tune`` (docs/tune.md): the tune file reader's errors, a generation as one batch with
per-vehicle gains, determinism, resume after an interrupt, the outputs (gains.toml, the parameter
files) read back by their consumers, and the documented commands."""

from __future__ import annotations

import dataclasses
import json
import os
import re
import signal
import subprocess
import sys
import textwrap
import time
import tomllib
from pathlib import Path

import numpy as np
import pytest
from dask.distributed import Client, LocalCluster
from machine_kind import blas_architecture
from pymavlink.mavparm import MAVParmDict

from firmware_sim.config.controller import load_gains_file
from firmware_sim.config.errors import ConfigError
from firmware_sim.config.scenario import load_scenario, paper_scenario_path, parse_scenario
from firmware_sim.fcs.plugin import param_name, prefix_of
from firmware_sim.registry import controller
from firmware_sim.sim.simulation import Simulation
from ground_station.cli import main
from ground_station.demo import ROOT
from ground_station.lab.campaign.reader import parse_campaign
from ground_station.lab.metrics import QUANTITIES
from ground_station.lab.tune.flights import PoolFlights, open_flights
from ground_station.lab.tune.objective import Flight, flight_cost, fly, score
from ground_station.lab.tune.optimiser import run_generations, start
from ground_station.lab.tune.spec import load_tune

DOCS = Path(__file__).resolve().parents[1] / "docs" / "tune.md"
_DOC = DOCS.read_text()
#: docs/tune.md's example tune file and its commands
EXAMPLE = _DOC.split("<!-- tune-example -->\n```toml\n", 1)[1].split("```", 1)[0]
COMMANDS = [
    line.split()
    for line in _DOC.split("<!-- tune-commands -->\n```sh\n", 1)[1].split("```", 1)[0].splitlines()
    if line.startswith("quadftc ")
]

SMALL = """
name = "small"
controller = "absmc"
[gains]
"x.k" = { min = 0.1, max = 5.0, scale = "log" }
"y.k" = { min = 0.1, max = 5.0 }
[[scenarios]]
path = "paper:1"
set = { duration_s = 1.0 }
[seeds]
train = "0-1"
held_out = "2"
[optimiser]
generations = 2
population = 4
seed = 3
"""


def _write(tmp_path: Path, text: str, name: str = "t.toml") -> Path:
    p = tmp_path / name
    p.write_text(textwrap.dedent(text))
    return p


@pytest.mark.parametrize(
    ("change", "key"),
    [
        (('"x.k" = { min = 0.1, max = 5.0, scale = "log" }', '"x.k" = { min = -1.0, max = 5.0 }'),
         'gains."x.k".min'),
        (('"y.k" = { min = 0.1, max = 5.0 }', '"y.k" = { min = 0.1, max = 500.0 }'),
         'gains."y.k".max'),
        (('train = "0-1"', "train = []"), "seeds.train"),
        (('held_out = "2"', 'held_out = "1"'), "seeds.held_out"),
        (("[optimiser]", "[objective]\nweights = { pos = 1.0 }\n[optimiser]"),
         "objective.weights.pos"),
        (("[optimiser]", "[optimiser]\npopsize = 4"), "optimiser.popsize"),
        (('name = "small"', 'name = "small"\ncontroler = "pid"'), "controler"),
        (('"y.k" = { min = 0.1, max = 5.0 }', '"y.kk" = {}'), 'gains."y.kk"'),
        (('"y.k" = { min = 0.1, max = 5.0 }', "velocity_source = {}"), "gains.velocity_source"),
        (('controller = "absmc"', 'controller = "nope"'), "controller"),
        (("[optimiser]", "[objective]\naggregate = \"max\"\n[optimiser]"), "objective.aggregate"),
        (("[optimiser]", "[objective]\ncombine = \"min\"\n[optimiser]"), "objective.combine"),
        (('controller = "absmc"', 'controller = "absmc"\nstart = "missing.toml"'), "start"),
    ],
)  # fmt: skip
def test_bad_tune_files_name_the_key_and_exit_2_before_any_flight(tmp_path, capsys, change, key):
    text = SMALL.replace(*change)
    assert text != SMALL
    path = _write(tmp_path, text)
    with pytest.raises(ConfigError) as e:
        load_tune(path)
    assert e.value.key == key and e.value.expected
    out = tmp_path / "out"
    assert main(["tune", str(path), "--out", str(out)]) == 2
    assert key in capsys.readouterr().err
    assert not out.exists()  # nothing flew, nothing was written


def test_combine_max_costs_a_flight_its_worst_cell(tmp_path):
    """``combine = "max"``: a flight costs its largest weighted normalised RMSE, not their sum."""
    spec = load_tune(_write(tmp_path, SMALL))
    obj = dataclasses.replace(spec.objective, weights=dict.fromkeys(QUANTITIES, 1.0))
    rmse = {"phi": 1.0, "theta": 4.0, "psi": 2.0, "x": 3.0, "y": 0.5, "z": 1.0}
    f = Flight(rmse, None, 1.0, None, None, False)
    norm = dict.fromkeys(QUANTITIES, 2.0)
    assert flight_cost(obj, f, norm) == pytest.approx(11.5 / 2.0)
    worst = dataclasses.replace(obj, combine="max")
    assert flight_cost(worst, f, norm) == 2.0  # theta: 4 / 2
    diverged = Flight(rmse, 21.0, 0.35, None, None, False)
    assert flight_cost(worst, diverged, norm) == pytest.approx(2.0 + 100.0 * 1.65)
    # and a candidate scores its worst (weighted) scenario rather than the scenarios' mean
    (ts,) = spec.scenarios
    two = (ts, dataclasses.replace(ts, id="other", weight=2.0))
    calm = Flight(dict.fromkeys(QUANTITIES, 1.0), None, 1.0, None, None, False)
    flights = {ts.id: [f, f], "other": [calm, calm]}  # worst cells 2.0 and 2 x 0.5
    norms = {ts.id: norm, "other": norm}
    mean = dataclasses.replace(spec, scenarios=two, objective=dataclasses.replace(obj))
    assert score(mean, flights, norms) == pytest.approx((11.5 / 2 + 2.0 * 3.0) / 3.0)
    assert score(dataclasses.replace(mean, objective=worst), flights, norms) == 2.0


def test_tune_file_defaults_and_bounds(tmp_path):
    spec = load_tune(_write(tmp_path, SMALL))
    assert [g.gain.name for g in spec.gains] == ["x.k", "y.k"]
    xk, yk = spec.gains
    assert xk.scale == "log" and xk.value(0.0) == pytest.approx(0.1)
    assert xk.value(1.0) == pytest.approx(5.0) and xk.value(0.5) == pytest.approx(0.5**0.5 * 1.0)
    assert yk.value(yk.coordinate(2.0)) == pytest.approx(2.0)
    assert xk.value(xk.coordinate(0.3)) == pytest.approx(0.3)  # the default round-trips
    assert spec.start == controller("absmc").default_values()
    assert spec.train_seeds == (0, 1) and spec.held_out_seeds == (2,)
    # {} takes the declared range
    spec = load_tune(_write(tmp_path, SMALL.replace("{ min = 0.1, max = 5.0 }", "{}")))
    assert (spec.gains[1].lo, spec.gains[1].hi) == (0.0, 100.0)


def test_a_generation_is_one_batch_with_each_vehicles_gains(tmp_path):
    """Candidate c on seed j in the batch flies exactly as a single run with c's gains."""
    spec = load_tune(_write(tmp_path, SMALL))
    ts = spec.scenarios[0]
    cands = [spec.values([0.2, 0.9]), spec.values([0.8, 0.1])]
    flights, _wall = fly(spec, ts, cands, spec.train_seeds)
    assert flights[0][0].rmse != flights[1][0].rmse
    sc = ts.scenario
    for c, values in enumerate(cands):
        sc.controller = type(sc.controller)("absmc", dict(values), True)
        alone = Simulation(sc, seeds=[1], log_every=0).run()
        assert alone.rmse(0) == flights[c][1].rmse


def _tuned(spec, out: Path, interrupt_after: int | None = None, flights=None) -> dict[str, float]:
    state = start(spec, out, resume=False, flights=flights)

    def stop(s):
        if interrupt_after is not None and s.generation == interrupt_after:
            raise KeyboardInterrupt

    try:
        state = run_generations(spec, state, out, on_generation=stop, flights=flights)
    except KeyboardInterrupt:
        np.random.seed(12345)  # noqa: NPY002 (a new process: cma samples from this one)
        state = start(spec, out, resume=True)  # loads the saved state, numpy's included
        assert state.generation == interrupt_after
        state = run_generations(spec, state, out, flights=flights)
    return {"best": state.best_values, "history": [h["scores"] for h in state.history]}


def test_same_seed_same_result_and_resume_equals_uninterrupted(tmp_path):
    spec = load_tune(_write(tmp_path, SMALL))
    a = _tuned(spec, tmp_path / "a")
    b = _tuned(spec, tmp_path / "b")
    c = _tuned(spec, tmp_path / "c", interrupt_after=1)
    assert a == b == c
    assert len(a["history"]) == 2 and len(a["history"][0]) == 4
    other = _tuned(
        load_tune(_write(tmp_path, SMALL.replace("seed = 3", "seed = 4"))), tmp_path / "d"
    )
    assert other["history"] != a["history"]  # the seed matters


def test_workers_and_a_dask_cluster_tune_as_one_process_does(tmp_path, capsys):
    """--workers 2 (a process pool, two slices of the population per scenario) and a Dask
    cluster (two workers) fly every candidate to the same numbers as the one batch in this
    process: the same scores in every generation, the same gains."""
    spec = load_tune(_write(tmp_path, SMALL))
    inline = _tuned(spec, tmp_path / "inline")
    pool = open_flights(workers=2)
    try:
        assert isinstance(pool, PoolFlights) and pool.threads == max(1, (os.cpu_count() or 1) // 2)
        assert _tuned(spec, tmp_path / "pool", flights=pool) == inline
    finally:
        pool.close()
    cluster = LocalCluster(
        n_workers=2, threads_per_worker=1, processes=False, dashboard_address=None
    )
    client = Client(cluster)
    try:
        dask = open_flights(scheduler=client)
        assert dask.slots == 2
        assert _tuned(spec, tmp_path / "dask", flights=dask) == inline
        dask.close()
    finally:
        client.close()
        cluster.close()
    # the command line: the same summary; a count below 1 is refused before any flight
    out = tmp_path / "cli"
    argv = ["tune", str(tmp_path / "t.toml"), "--out", str(out), "--json", "--workers", "2"]
    assert main(argv) == 0
    summary = json.loads(capsys.readouterr().out)
    assert summary["tuned"] == {name: inline["best"][name] for name in ("x.k", "y.k")}
    assert main(["tune", str(tmp_path / "t.toml"), "--workers", "0"]) == 2
    err = capsys.readouterr().err
    assert "--workers" in err and "an integer >= 1" in err
    with pytest.raises(SystemExit):  # argparse: not allowed with each other
        main(["tune", str(tmp_path / "t.toml"), "--workers", "2", "--scheduler", "tcp://x:1"])
    assert "not allowed with argument" in capsys.readouterr().err


def test_ctrl_c_inside_cma_is_not_swallowed(tmp_path, monkeypatch):
    """``cma`` has bare ``except:`` clauses: a Ctrl-C arriving while it runs would be swallowed
    there and the run would go on. Here ``tell`` is wrapped in such a clause and the SIGINT sent
    from inside it: the run still stops, before that generation is saved."""
    spec = load_tune(_write(tmp_path, SMALL))
    out = tmp_path / "o"
    state = start(spec, out, resume=False)
    tell = type(state.es).tell

    def swallowing_tell(self, *args, **kwargs):
        try:
            os.kill(os.getpid(), signal.SIGINT)
            time.sleep(0.2)  # the handler runs here, as it would inside cma
        except:  # noqa: E722 (what cma does)
            pass
        return tell(self, *args, **kwargs)

    monkeypatch.setattr(type(state.es), "tell", swallowing_tell)
    with pytest.raises(KeyboardInterrupt):
        run_generations(spec, state, out)
    assert start(spec, out, resume=True).generation == 0  # stopped before it was saved


def test_resume_refuses_another_tune_file(tmp_path):
    spec = load_tune(_write(tmp_path, SMALL))
    start(spec, tmp_path / "o", resume=False)
    changed = load_tune(_write(tmp_path, SMALL.replace("population = 4", "population = 5")))
    with pytest.raises(ConfigError, match="changed"):
        start(changed, tmp_path / "o", resume=True)
    with pytest.raises(ConfigError, match="--resume"):
        start(spec, tmp_path / "o", resume=False)  # never overwrites a run silently


def test_documented_commands(tmp_path, monkeypatch, capsys):
    """docs/tune.md's example and commands, run as written; the outputs read back."""
    monkeypatch.chdir(tmp_path)
    name = re.search(r"^quadftc tune (\S+)", _DOC, re.M).group(1)
    (tmp_path / name).write_text(EXAMPLE)
    assert len(COMMANDS) >= 3
    for argv in COMMANDS:
        argv = [str(paper_scenario_path(1)) if a == "scenarios/paper/s1_wind.toml" else a
                for a in argv[1:]]  # fmt: skip
        assert main(argv) == 0, argv
        capsys.readouterr()
    out = next(p for p in tmp_path.iterdir() if (p / "gains.toml").exists())
    summary = json.loads((out / "summary.json").read_text())
    spec = load_tune(tmp_path / name)
    assert summary["generations"] == max(
        int(a[a.index("--generations") + 1]) if "--generations" in a else spec.generations
        for a in COMMANDS if a[1] == "tune"
    )  # fmt: skip
    assert summary["objective_tuned"] <= summary["objective_start"]
    # gains.toml: a scenario's [controller] table, and what `run --gains` flies
    gains = load_gains_file(out / "gains.toml")
    assert gains.name == spec.controller
    for k, v in summary["tuned"].items():
        assert gains.values[k] == v
    doc = tomllib.loads(paper_scenario_path(1).read_text())
    doc["controller"] = tomllib.loads((out / "gains.toml").read_text())["controller"]
    assert parse_scenario(doc, "s1").controller.values == gains.values
    # the parameter files: the vehicle's parameter names of every gain, the tuned values
    plugin = controller(spec.controller)
    names = {g.name: param_name(g, prefix_of(plugin)) for g in plugin.gains}
    parm = MAVParmDict()
    assert parm.load(str(out / "gains.parm"))
    qgc = {
        row.split("\t")[2]: float(row.split("\t")[3])
        for row in (out / "gains.params").read_text().splitlines()
        if row and not row.startswith("#")
    }
    for k, v in gains.values.items():
        assert parm[names[k]] == pytest.approx(v, rel=1e-8)
        assert qgc[names[k]] == pytest.approx(v, rel=1e-8)
    html = (out / "report.html").read_text()
    for part in ("Objective and gains per generation", "Before and after", "held-out"):
        assert part in html


def test_run_gains_refuses_another_family(tmp_path, capsys):
    path = _write(
        tmp_path, 'controller = { type = "absmc", gains = { x = { k = 1.5 } } }', "g.toml"
    )
    assert load_gains_file(path).values["x.k"] == 1.5
    sc = str(paper_scenario_path(1))
    assert main(["run", sc, "--gains", str(path), "--controller", "pid"]) == 2
    assert "controller.type" in capsys.readouterr().err
    bad = _write(tmp_path, 'controller = { type = "absmc", gains = { x = { k = -1 } } }', "b.toml")
    assert main(["run", sc, "--gains", str(bad)]) == 2
    assert "controller.gains.x.k" in capsys.readouterr().err
    assert load_scenario(sc).controller.values["x.k"] != 1.5


SHIPPED = sorted((Path(__file__).resolve().parents[1] / "scenarios" / "tune").glob("*.toml"))


#: the tune files whose results docs/tune.md compares controller against controller
COMPARED = ("absmc", "pid", "indi")


@pytest.mark.parametrize("path", SHIPPED, ids=lambda p: p.stem)
def test_shipped_tune_files_are_valid_with_the_same_budget(path):
    spec = load_tune(path)
    if path.stem in COMPARED:  # the three compared: ten gains each, the same budget
        assert len(spec.gains) == 10
        first = load_tune(SHIPPED[0].parent / f"{COMPARED[0]}.toml")
        for key in ("generations", "population", "train_seeds", "held_out_seeds", "objective"):
            assert getattr(spec, key) == getattr(first, key), key
    if path.stem == "absmc-s1-position":  # tunes on scenario 1 alone (docs/tune.md says why)
        assert [s.paper_n for s in spec.scenarios] == [1]
    else:
        assert sorted(s.paper_n for s in spec.scenarios) == [1, 2, 3]


def test_gains_file_in_a_campaign_entry(tmp_path):
    """docs/tune.md: a gains.toml's [controller] table as a campaign scenario entry's ``set``."""
    gains = _write(
        tmp_path, 'controller = { type = "absmc", gains = { x = { k = 1.5 } } }', "g.toml"
    )
    table = tomllib.loads(gains.read_text())["controller"]
    doc = {
        "controllers": ["absmc"],
        "seeds": [0],
        "scenarios": [{"path": "paper:1", "set": {"controller": table}}],
    }
    camp = parse_campaign(doc, "c.toml", tmp_path)
    (entry,) = camp.scenarios
    assert parse_scenario(entry.doc, "s").controller.values["x.k"] == 1.5


RESULTS = sorted(p for p in (SHIPPED[0].parent / "results").iterdir() if p.is_dir())


#: the OpenBLAS kernels the shipped tunes' summaries were flown with: figures match them bit for
#: bit there, and to 1e-9 relative elsewhere (docs/architecture.md, "Determinism")
SHIPPED_TUNES_BLAS = "Haswell"


@pytest.mark.parametrize("folder", RESULTS, ids=lambda p: p.name)
def test_shipped_results_load_as_the_summary_says(folder):
    summary = json.loads((folder / "summary.json").read_text())
    gains = load_gains_file(folder / "gains.toml")
    assert (
        gains.name
        == summary["controller"]
        == load_tune(SHIPPED[0].parent / f"{folder.name}.toml").controller
    )
    for k, v in summary["tuned"].items():
        assert gains.values[k] == v
    assert summary["objective_tuned"] <= summary["objective_start"]
    parm = MAVParmDict()
    assert parm.load(str(folder / "gains.parm"))
    assert len(parm) == len(controller(gains.name).gains)
    # the gains file flies scenario 1's held-out seeds exactly as the summary reports them
    sc = load_scenario(paper_scenario_path(1))
    sc.controller = gains
    held = summary["held_out_seeds"]
    res = Simulation(sc, seeds=held, log_every=0).run()
    after = summary["evaluation"]["scenarios"]["s1"]["after"]["held_out"]
    assert res.diverged_at_s == after["diverged_at_s"]
    flown = [i for i, t in enumerate(res.diverged_at_s) if t is None]  # the mean is theirs
    for q in ("phi", "x", "y"):
        got = float(np.mean([res.rmse(i)[q] for i in flown]))
        if blas_architecture() == SHIPPED_TUNES_BLAS:
            assert got == after["rmse_mean"][q], q
        else:  # other OpenBLAS kernels round the setup's sums otherwise (~1e-13 relative)
            assert got == pytest.approx(after["rmse_mean"][q], rel=1e-9), q


def test_json_summary_and_progress_with_eta(tmp_path, capsys):
    path = _write(tmp_path, SMALL)
    assert (
        main(["tune", str(path), "--out", str(tmp_path / "o"), "--generations", "1", "--json"]) == 0
    )
    cap = capsys.readouterr()
    summary = json.loads(cap.out)
    assert summary["generations"] == 1 and summary["s_per_generation"] > 0
    assert re.search(r"generation 1/1: best .* ETA 0m00s", cap.err)
    assert set(summary["evaluation"]["scenarios"]) == {"s1_wind"}


def _act_after_generation_1(cmd: list[str], cwd: Path, act) -> tuple[int, str]:
    """Run the tune command ``cmd`` (3 generations); once it reports generation 1, call
    ``act(proc)``; return its exit code and the rest of its stderr (bounded waits)."""
    env = {**os.environ, "PYTHONPATH": str(ROOT)}
    proc = subprocess.Popen(cmd, stderr=subprocess.PIPE, text=True, env=env, cwd=cwd)
    seen, acted = [], False
    try:
        for line in proc.stderr:
            seen.append(line)
            if "generation 1/3" in line:
                act(proc)
                acted = True
                break
        rest = proc.stderr.read()
        assert acted, "".join(seen)
        return proc.wait(timeout=300), rest
    finally:
        proc.kill()


def test_ctrl_c_then_resume_from_the_command_line(tmp_path):
    """SIGINT to a real `quadftc tune` after its first generation, then --resume: the gains of an
    uninterrupted run."""
    path = _write(tmp_path, SMALL.replace("generations = 2", "generations = 3"))
    out = tmp_path / "o"
    cmd = [sys.executable, "-m", "ground_station.cli", "tune", str(path), "--out", str(out)]
    env = {**os.environ, "PYTHONPATH": str(ROOT)}
    rc, rest = _act_after_generation_1(cmd, tmp_path, lambda proc: proc.send_signal(signal.SIGINT))
    assert rc == 130, rest
    assert "interrupted" in rest and not (out / "gains.toml").exists()
    done = subprocess.run([*cmd, "--resume"], capture_output=True, text=True, env=env, timeout=300)
    assert done.returncode == 0, done.stderr
    assert re.search(r"resuming after generation [12]\n", done.stderr)
    resumed = json.loads((out / "summary.json").read_text())
    straight = _tuned(load_tune(path), tmp_path / "straight")
    assert resumed["generations"] == 3
    assert {k: resumed["tuned"][k] for k in ("x.k", "y.k")} == {
        k: straight["best"][k] for k in ("x.k", "y.k")
    }


def _children(pid: int) -> list[int]:
    """The processes whose parent is ``pid`` (from /proc)."""
    out = []
    for stat in Path("/proc").glob("[0-9]*/stat"):
        try:
            fields = stat.read_text().rsplit(")", 1)[1].split()
        except OSError:  # gone meanwhile
            continue
        if int(fields[1]) == pid:
            out.append(int(stat.parent.name))
    return out


def test_a_killed_pool_worker_stops_the_tune_and_resume_goes_on(tmp_path):
    """SIGKILL to a pool worker of `quadftc tune --workers 2` after the first generation: the
    tune exits 1 saying --resume goes on (no traceback, no gains.toml), and --resume ends with
    the gains of an uninterrupted run."""
    path = _write(tmp_path, SMALL.replace("generations = 2", "generations = 3"))
    out = tmp_path / "o"
    cmd = [sys.executable, "-m", "ground_station.cli", "tune", str(path), "--out", str(out),
           "--workers", "2"]  # fmt: skip
    env = {**os.environ, "PYTHONPATH": str(ROOT)}

    def kill_a_worker(proc: subprocess.Popen) -> None:
        # the pool's workers are the children of its forkserver, itself our child
        workers = [w for c in _children(proc.pid) for w in _children(c)]
        assert workers, "no pool worker found"
        os.kill(workers[0], signal.SIGKILL)

    rc, rest = _act_after_generation_1(cmd, tmp_path, kill_a_worker)
    assert rc == 1, rest
    assert "a worker of the process pool died" in rest and "--resume" in rest, rest
    assert "Traceback" not in rest and not (out / "gains.toml").exists()
    done = subprocess.run([*cmd, "--resume"], capture_output=True, text=True, env=env, timeout=300)
    assert done.returncode == 0, done.stderr
    resumed = json.loads((out / "summary.json").read_text())
    straight = _tuned(load_tune(path), tmp_path / "straight")
    assert {k: resumed["tuned"][k] for k in ("x.k", "y.k")} == {
        k: straight["best"][k] for k in ("x.k", "y.k")
    }


@pytest.mark.slow
def test_s3_fault_groups_benchmark_shows_which_faults_bring_the_pid_down():
    """docs/tune.md's `python benchmarks/s3_faults.py` (one seed, the PID): the actuator faults
    alone are flown to the end; the velocity sensor faults bring it down at the drift's onset
    (20 s), the stuck phi_dot gyro in its stuck phase (40-50 s)."""
    script = Path(__file__).resolve().parents[1] / "benchmarks" / "s3_faults.py"
    out = subprocess.run(
        [sys.executable, str(script), "--controllers", "pid", "--seeds", "0", "--json"],
        capture_output=True, text=True, timeout=300, check=True,
    )  # fmt: skip
    rows = {"+".join(r["kept"]): r for r in json.loads(out.stdout)["rows"]}
    assert len(rows) == 16
    for kept in ("", "fa1", "fa4", "fa1+fa4"):
        assert rows[kept]["diverged"] == 0, kept
    assert rows["fs4+fs5"]["diverged"] == 1 and 20.0 < rows["fs4+fs5"]["first_s"] < 21.5
    assert rows["fs1"]["diverged"] == 1 and 40.0 < rows["fs1"]["first_s"] < 50.0
    assert rows["fa1+fa4+fs1+fs4+fs5"]["diverged"] == 1


@pytest.mark.slow
def test_s1_floor_benchmark_shows_the_wind_sets_the_position_rmse():
    """docs/tune.md's `python benchmarks/s1_floor.py` (one held-out seed, absmc.toml's gains):
    without the wind x and y RMSE fall several times; the mean wind (along +x) is most of x's
    and none of y's; the uncertainty moves both less than the wind does."""
    script = Path(__file__).resolve().parents[1] / "benchmarks" / "s1_floor.py"
    gains = Path(__file__).resolve().parents[1] / "scenarios/tune/results/absmc/gains.toml"
    out = subprocess.run(
        [sys.executable, str(script), "--gains", str(gains), "--seeds", "10", "--json"],
        capture_output=True, text=True, timeout=300, check=True,
    )  # fmt: skip
    rows = {r["variant"]: r for r in json.loads(out.stdout)["rows"]}
    paper, no_mean = rows["as the paper"], rows["turbulence only (no mean wind)"]
    no_wind, no_unc = rows["no wind"], rows["no uncertainty"]
    assert all(r["diverged"] == 0 for r in rows.values())
    assert no_wind["x_mean"] < paper["x_mean"] / 3 and no_wind["y_mean"] < paper["y_mean"] / 3
    assert no_mean["x_mean"] < 0.6 * paper["x_mean"]
    assert no_mean["y_mean"] == pytest.approx(paper["y_mean"], rel=0.01)
    for axis in ("x_mean", "y_mean"):
        assert paper[axis] - no_unc[axis] < paper[axis] - no_wind[axis]


@pytest.mark.slow
@pytest.mark.parametrize("scenario", ["s2_actuator.toml", "s3_actuator_sensor.toml"])
def test_scenario_1_position_gains_diverge_in_the_fault_scenarios(scenario, capsys):
    """docs/tune.md, "Table 3 cell by cell": the gains tuned on scenario 1 alone
    (absmc-s1-position) fly it at a fortieth of the paper's x RMSE but bring the vehicle down in
    scenarios 2 and 3, `quadftc run ... --gains ... --seed 10` as the page shows (exit 1)."""
    gains = ROOT / "scenarios/tune/results/absmc-s1-position/gains.toml"
    path = str(ROOT / "scenarios/paper" / scenario)
    args = ["run", path, "--gains", str(gains), "--seed", "10", "--json"]
    assert main(args) == 1
    assert json.loads(capsys.readouterr().out)["diverged"] is True
    assert main(["run", str(ROOT / "scenarios/paper/s1_wind.toml"), "--gains", str(gains),
                 "--seed", "11", "--json"]) == 0  # fmt: skip
    assert json.loads(capsys.readouterr().out)["rmse"]["x"] < 1.22e-3 / 10


def test_the_generation_benchmark_compares_worker_counts():
    """``benchmarks/tune.py --workers 1 2`` (docs/benchmarks.md, "Tuning"), cut to a small
    generation: both counts fly the same flights (the script checks) and are reported."""
    r = subprocess.run(
        [sys.executable, "benchmarks/tune.py", "--population", "4", "--seeds", "2",
         "--duration", "0.5", "--workers", "1", "2", "--json"],
        cwd=ROOT, capture_output=True, text=True, timeout=300,
    )  # fmt: skip
    assert r.returncode == 0, r.stderr
    out = json.loads(r.stdout)
    assert set(out["s_per_generation_by_workers"]) == {"1", "2"}
    assert out["vehicles"] == 8 and out["s_per_generation"] > 0

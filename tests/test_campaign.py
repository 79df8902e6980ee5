"""Fault-injection campaigns: files, running, determinism across executors, resume, reports."""

import argparse
import io
import json
import re
import statistics
import textwrap

import pytest

from firmware_sim.config.errors import ConfigError
from ground_station.lab.campaign.cli import (
    configure_campaign_parser,
    configure_report_parser,
    run_campaign_command,
    run_report_command,
)
from ground_station.lab.campaign.progress import Progress
from ground_station.lab.campaign.reader import load_campaign, paper_campaign_path, safe_relative
from ground_station.lab.campaign.report.figures import envelope_cells
from ground_station.lab.campaign.report.tables import envelope_limits
from ground_station.lab.campaign.results import (
    RESULTS_FILE,
    TIMING_FIELDS,
    load_plan,
    read_results,
    record_key,
)
from ground_station.lab.campaign.runner import run_campaign
from ground_station.lab.campaign.variants import expand_variants

# paper scenario 1 shortened to 2 s, and the same with one actuator fault that a sweep scales
BASE = """
name = "small"
controllers = ["absmc", "pid"]
seeds = "0-7"
scenario_overrides = { duration_s = 2.0 }

[[scenarios]]
path = "paper:1"

[[scenarios]]
id = "fa1"
path = "paper:1"
faults = [{ channel = "fa1", type = "bias", value = 0.05, start_s = 0.5, units = "input" }]

[[sweeps]]
scenarios = ["fa1"]
[[sweeps.params]]
kind = "fault_scale"
fault = 0
values = [1.0, 40.0]

[metrics.fail_above.rmse]
pos = 0.05

[output]
dir = "small"

[run]
batch_size = 8
"""


def _write(tmp_path, text, name="c.toml"):
    p = tmp_path / name
    p.write_text(textwrap.dedent(text))
    return p


def _strip(records):
    """Records without the execution-dependent fields, sorted by key."""
    out = [{k: v for k, v in r.items() if k not in TIMING_FIELDS} for r in records]
    return sorted(out, key=record_key)


def _jsonl_lines(path):
    return [json.loads(x) for x in path.read_text().splitlines() if x.strip()]


@pytest.fixture(scope="module")
def small_run(tmp_path_factory):
    """The small campaign flown once in this process, with its report."""
    tmp = tmp_path_factory.mktemp("small")
    camp = _write(tmp, BASE)
    res = run_campaign(camp, tmp / "out", progress=False, report=True, report_worst=1)
    return camp, res


# ---- files --------------------------------------------------------------------------------------
def test_paper_and_envelope_campaigns_load():
    c = load_campaign(paper_campaign_path())
    assert [e.id for e in c.scenarios] == ["s1", "s2", "s3"]
    assert [e.paper_n for e in c.scenarios] == [1, 2, 3]
    tuned = ["absmc-tuned", "pid-tuned", "indi-tuned"]
    assert c.controllers == ["absmc", "absmc-paper", "absmc-nofe", "pid", "indi", *tuned]
    assert [c.flown(t) for t in tuned] == ["absmc", "pid", "indi"]
    assert c.seeds == list(range(100))
    assert len(c.controllers) * 3 * len(c.seeds) == 2_400
    assert len(expand_variants(c)) == 3
    env = load_campaign(paper_campaign_path().parent / "fault-envelope.toml")
    vs = expand_variants(env)
    assert len(vs) == 40 * 6
    types = {v.doc["faults"][0]["type"] for v in vs}
    chans = {v.doc["faults"][0]["channel"] for v in vs}
    assert types == {"bias", "loe", "drift", "weierstrass"}
    assert chans == {f"fa{i}" for i in range(1, 5)} | {f"fs{i}" for i in range(1, 7)}
    v = next(v for v in vs if v.id == "fa1-loe[scale=8]")
    assert v.doc["faults"][0]["fraction"] == pytest.approx(0.8)
    assert all(v.duration_s == 30.0 for v in vs)
    assert env.controllers == c.controllers and env.tuned == c.tuned
    assert len(env.controllers) * len(vs) * len(env.seeds) == 19_200


def test_estimators_campaign_compares_the_observers_on_every_channel():
    est = load_campaign(paper_campaign_path().parent / "estimators.toml")
    assert est.controllers == ["absmc"] and est.observers == ["nuio", "kf"]
    vs = expand_variants(est)
    faults = {(v.doc["faults"][0]["channel"], v.doc["faults"][0]["type"]) for v in vs}
    chans = {f"fa{i}" for i in range(1, 5)} | {f"fs{i}" for i in range(1, 7)}
    assert faults == {(c, t) for c in chans for t in ("bias", "drift")}
    assert len(vs) * len(est.observers) * len(est.seeds) == 800
    assert all(v.duration_s == 30.0 for v in vs)


def test_references_campaign_flies_the_fields_references_on_scenario_3():
    ref = load_campaign(paper_campaign_path().parent / "references.toml")
    assert [e.paper_n for e in ref.scenarios] == [3]
    assert ref.controllers == ["absmc", "pid", "indi"] and ref.observers == ["nuio", "kf"]
    assert ref.seeds == list(range(10))


@pytest.mark.slow
def test_the_documented_references_command_flies(tmp_path):
    """docs/benchmarks.md's `quadftc campaign scenarios/campaigns/references.toml`, cut to its
    first batch by --max-runs: the ABSMC with the NUIO over seeds 0-9 of scenario 3 flies (the
    whole campaign is what docs/benchmarks.md quotes)."""
    path = paper_campaign_path().parent / "references.toml"
    res = run_campaign(load_campaign(path), tmp_path / "o", max_runs=10, progress=False,
                       report=False)  # fmt: skip
    recs = read_results(res.results)
    assert len(recs) == 10 and {(r["controller"], r["observer"]) for r in recs} == {
        ("absmc", "nuio")
    }
    assert all(r["status"] == "ok" and not r["diverged"] for r in recs)


def test_pid_envelope_campaign_scales_only_the_velocity_sensor_faults():
    """docs/tune.md's scenario-3 envelope: fs4 and fs5's Table 2 segments scaled 0-1, their
    noise and every other fault as scenario 3 has them, over a grid of two PX4 parameters."""
    env = load_campaign(paper_campaign_path().parent / "pid-envelope.toml")
    assert env.controllers == ["pid", "pid-tuned", "indi", "indi-tuned", "absmc"]
    vs = expand_variants(env)
    assert len(vs) * len(env.controllers) * len(env.seeds) == 1_800
    base = expand_variants(load_campaign(paper_campaign_path().parent / "tuned.toml"))[2].doc
    v = next(v for v in vs if v.id == "s3[vel_fault=0.4,MPC_XY_P=0.5,MPC_XY_VEL_MAX=20]")
    assert v.gains == {"controller": {"MPC_XY_P": 0.5, "MPC_XY_VEL_MAX": 20.0}}
    for i, (f, f0) in enumerate(zip(v.doc["faults"], base["faults"], strict=True)):
        if 17 <= i <= 26:  # fs4, fs5: bias 5 m/s, drift 0.6 m/s^2, loe, stuck, Weierstrass
            assert f["channel"] in ("fs4", "fs5")
            key = {"bias": "value", "drift": "rate", "loe": "fraction", "stuck": "value"}.get(
                f["type"], "amplitude"
            )
            assert f[key] == pytest.approx(0.4 * f0[key])
        else:
            assert f == f0, i


@pytest.mark.slow
def test_pid_envelope_first_batch_diverges_without_the_velocity_faults(tmp_path):
    """The envelope's first batch (the PID, velocity faults scaled to 0, MPC_XY_P 0.2,
    MPC_XY_VEL_MAX 6): every seed still diverges, after 40 s, when the phi_dot gyro (fs1) sticks
    (docs/tune.md, "Why the PID and INDI diverge in scenario 3")."""
    path = paper_campaign_path().parent / "pid-envelope.toml"
    res = run_campaign(load_campaign(path), tmp_path / "o", max_runs=5, progress=False,
                       report=False)  # fmt: skip
    recs = read_results(res.results)
    assert {r["variant"] for r in recs} == {"s3[vel_fault=0,MPC_XY_P=0.2,MPC_XY_VEL_MAX=6]"}
    assert {r["controller"] for r in recs} == {"pid"} and len(recs) == 5
    assert all(r["diverged"] and 40.0 < r["diverged_at_s"] < 50.0 for r in recs)


def test_tuned_campaign_flies_each_controller_as_shipped_and_tuned():
    tuned = load_campaign(paper_campaign_path().parent / "tuned.toml")
    assert [e.paper_n for e in tuned.scenarios] == [1, 2, 3]
    assert tuned.controllers == ["absmc", "absmc-tuned", "pid", "pid-tuned", "indi", "indi-tuned"]
    paper = load_campaign(paper_campaign_path())
    assert tuned.tuned == paper.tuned and tuned.seeds == list(range(10))


def test_sweep_kinds_apply_to_the_document(tmp_path):
    camp = _write(
        tmp_path,
        """
        controllers = ["absmc"]
        seeds = [0]
        scenarios = ["paper:2"]
        [[sweeps]]
        mode = "grid"
        [[sweeps.params]]
        kind = "fault_onset"
        channel = "fa4"
        type = "bias"
        values = [12.0]
        [[sweeps.params]]
        kind = "wind_speed"
        values = [4.0]
        [[sweeps.params]]
        kind = "uncertainty"
        values = [0.1]
        [[sweeps.params]]
        kind = "observer_preset"
        values = ["default"]
        [[sweeps.params]]
        kind = "fault_field"
        fault = 1
        field = "fraction"
        values = [0.2]
        """,
    )
    (v,) = expand_variants(load_campaign(camp))
    assert v.id == "s2[onset=12,wind=4,uncertainty=0.1,observer=default,fraction=0.2]"
    fa4_bias = next(f for f in v.doc["faults"] if f["channel"] == "fa4" and f["type"] == "bias")
    assert (fa4_bias["start_s"], fa4_bias["end_s"]) == (12.0, 22.0)  # shifted, same length
    assert v.doc["wind"]["speed_mps"] == 4.0
    assert v.doc["wind"]["attitude_speed_mps"] == pytest.approx(2.5)  # the 5:8 ratio kept
    assert v.doc["uncertainty"] == {"all": 0.1}
    assert v.doc["observer"]["design"]["preset"] == "default"
    assert v.doc["faults"][1]["fraction"] == 0.2
    assert v.paper_n is None and v.params["wind"] == 4.0


def test_random_sweep_is_seeded(tmp_path):
    text = """
        controllers = ["absmc"]
        seeds = [0]
        scenarios = ["paper:1"]
        [[sweeps]]
        mode = "random"
        samples = 5
        seed = 7
        [[sweeps.params]]
        kind = "wind_speed"
        range = [2.0, 10.0]
        [[sweeps.params]]
        kind = "uncertainty"
        values = [0.0, 0.25, 0.5]
        """
    a = expand_variants(load_campaign(_write(tmp_path, text, "a.toml")))
    b = expand_variants(load_campaign(_write(tmp_path, text, "b.toml")))
    assert [v.id for v in a] == [v.id for v in b] and len(a) == 5
    assert all(2.0 <= v.params["wind"] <= 10.0 for v in a)
    assert {v.params["uncertainty"] for v in a} <= {0.0, 0.25, 0.5}


def test_relative_scenario_paths(tmp_path):
    from firmware_sim.config.scenario import paper_scenario_path

    (tmp_path / "sc").mkdir()
    (tmp_path / "sc" / "mine.toml").write_text(paper_scenario_path(1).read_text())
    camp = _write(tmp_path, 'controllers = ["pid"]\nseeds = [1]\nscenarios = ["sc/mine.toml"]\n')
    c = load_campaign(camp)
    assert c.scenarios[0].id == "mine" and c.scenarios[0].paper_n is None  # a copy
    assert c.scenarios[0].source == str((tmp_path / "sc" / "mine.toml").resolve())
    camp = _write(
        tmp_path, f'controllers = ["pid"]\nseeds = [1]\nscenarios = ["{paper_scenario_path(2)}"]\n'
    )
    assert load_campaign(camp).scenarios[0].paper_n == 2


BAD = [
    ('bogus = 1\ncontrollers = ["pid"]\nseeds = [0]\nscenarios = ["paper:1"]', "bogus"),
    ('controllers = ["pid", "lqr"]\nseeds = [0]\nscenarios = ["paper:1"]', "controllers[1]"),
    ('controllers = ["pid"]\nseeds = "zero"\nscenarios = ["paper:1"]', "seeds"),
    ('controllers = ["pid"]\nscenarios = ["paper:1"]', "seeds"),
    ('controllers = ["pid"]\nseeds = [0]\nscenarios = ["paper:7"]', "scenarios[0].path"),
    ('controllers = ["pid"]\nseeds = [0]\nscenarios = ["nope.toml"]', "scenarios[0].path"),
    (
        'controllers = ["pid"]\nseeds = [0]\nscenarios = [{ path = "paper:1", set = { dt_s = 1.0 } }]',
        "scenarios[0]",
    ),
    (
        'controllers = ["pid"]\nseeds = [0]\nscenarios = ["paper:1"]\n[output]\ndir = "../up"',
        "output.dir",
    ),
    (
        'controllers = ["pid"]\nseeds = [0]\nscenarios = ["paper:1"]\n[output]\ndir = "/tmp/x"',
        "output.dir",
    ),
    (
        'controllers = ["pid"]\nseeds = [0]\nscenarios = ["paper:1"]\n[output]\nreport = "a/../../b"',
        "output.report",
    ),
    (
        'controllers = ["pid"]\nseeds = [0]\nscenarios = ["paper:1"]\n[run]\nbatch_size = 0',
        "run.batch_size",
    ),
    (
        'controllers = ["pid"]\nseeds = [0]\nscenarios = ["paper:1"]\n[metrics.fail_above.rmse]\nspeed = 1.0',
        "metrics.fail_above.rmse.speed",
    ),
    (
        'controllers = ["pid"]\nseeds = [0]\nscenarios = ["paper:1"]\n[[sweeps]]\n[[sweeps.params]]\nkind = "gravity"\nvalues = [1.0]',
        "sweeps[0].params[0].kind",
    ),
    (
        'controllers = ["pid"]\nseeds = [0]\nscenarios = ["paper:1"]\n[[sweeps]]\n[[sweeps.params]]\nkind = "fault_scale"\nfault = 0\nvalues = [2.0]',
        "sweeps[0].params[0].fault",
    ),
    (
        'controllers = ["pid"]\nseeds = [0]\nscenarios = ["paper:2"]\n[[sweeps]]\n[[sweeps.params]]\nkind = "fault_field"\nfault = 0\nfield = "colour"\nvalues = [2.0]',
        "sweeps[0].params[0].field",
    ),
    (
        'controllers = ["pid"]\nseeds = [0]\nscenarios = ["paper:2"]\n[[sweeps]]\n[[sweeps.params]]\nkind = "wind_speed"',
        "sweeps[0].params[0].values",
    ),
    (
        'controllers = ["pid"]\nseeds = [0]\nscenarios = ["paper:1"]\n[[sweeps]]\n[[sweeps.params]]\nkind = "observer_preset"\nvalues = ["loud"]',
        "sweeps[0].params[0].values[0]",
    ),
    ('controllers = ["pid"\nseeds = [0]', "<toml>"),
]


@pytest.mark.parametrize(("text", "key"), BAD)
def test_bad_campaign_files_name_the_key(tmp_path, text, key):
    with pytest.raises(ConfigError) as e:
        load_campaign(_write(tmp_path, text))
    assert e.value.key == key, str(e.value)
    assert str(e.value).startswith(str(tmp_path / "c.toml")) and e.value.expected


@pytest.mark.parametrize("bad", ["..", "a/../..", "/etc", "~/x", "C:\\x", "..\\x", "", "."])
def test_output_paths_cannot_escape(bad):
    with pytest.raises(ConfigError):
        safe_relative(bad, "f.toml", "output.dir")
    assert str(safe_relative("a/b", "f.toml", "output.dir")) == "a/b"


# ---- running ------------------------------------------------------------------------------------
def test_small_campaign_end_to_end(small_run):
    camp, res = small_run
    c = load_campaign(camp)
    assert res.complete and res.planned == 3 * 2 * 8 == res.ran and res.errors == 0
    recs = read_results(res.results)
    assert len(recs) == 48 == len(_jsonl_lines(res.results))
    assert {r["variant"] for r in recs} == {"s1", "fa1[scale=1]", "fa1[scale=40]"}
    r = next(r for r in recs if r["variant"] == "s1" and r["controller"] == "absmc")
    assert r["status"] == "ok" and set(r["rmse"]) == {"phi", "theta", "psi", "x", "y", "z"}
    assert r["sim_s"] == 2.0 and r["outcome"] in ("ok", "over") and len(r["fe_rmse"]) == 10
    # the 40x bias is a clear failure for both controllers, the nominal one is not
    big = [r for r in recs if r["variant"] == "fa1[scale=40]"]
    assert all(r["outcome"] in ("over", "diverged") for r in big)
    csv_text = res.csv.read_text().splitlines()
    assert len(csv_text) == 49 and "rmse.x" in csv_text[0] and "param.scale" in csv_text[0]
    plan = load_plan(res.out_dir)
    assert [v["id"] for v in plan["variants"]] == [v.id for v in expand_variants(c)]
    assert res.report is not None and res.report.exists()


def test_batch_equals_singles_and_workers_agree(small_run, tmp_path):
    camp, res = small_run
    ref = _strip(read_results(res.results))
    # 2 pool workers, one seed per unit: different batching (the serial kernel instead of the
    # multi-core one of the 8-seed batches), different processes
    r2 = run_campaign(camp, tmp_path / "w2", workers=2, batch_size=1, progress=False, report=False)
    assert r2.complete and r2.errors == 0
    assert _strip(read_results(r2.results)) == ref


def test_dask_local_cluster_agrees(small_run, tmp_path):
    distributed = pytest.importorskip("dask.distributed")
    camp, res = small_run
    ref = _strip(read_results(res.results))
    with distributed.LocalCluster(
        n_workers=1,
        threads_per_worker=2,
        processes=False,
        protocol="tcp://",
        host="127.0.0.1",
        dashboard_address=None,
    ) as cluster:
        r = run_campaign(
            camp,
            tmp_path / "dask",
            scheduler=cluster.scheduler_address,
            batch_size=3,
            progress=False,
            report=False,
        )
    assert r.complete and r.errors == 0
    assert _strip(read_results(r.results)) == ref


def test_resume_after_interruption_repeats_nothing(small_run, tmp_path):
    camp, res = small_run
    out = tmp_path / "resume"
    r1 = run_campaign(camp, out, max_runs=7, progress=False, report=False)
    assert r1.ran == 7 and not r1.complete and r1.csv is None
    # a crash in the middle of a write: half a line at the end of the file
    lines = (out / RESULTS_FILE).read_text().splitlines(keepends=True)
    (out / RESULTS_FILE).write_text("".join(lines[:-1]) + lines[-1][:40])
    with pytest.raises(ConfigError, match="--resume"):
        run_campaign(camp, out, progress=False, report=False)
    r2 = run_campaign(camp, out, resume=True, progress=False, report=False)
    assert r2.complete and r2.skipped == 6 and r2.ran == 48 - 6
    lines = _jsonl_lines(out / RESULTS_FILE)
    keys = [record_key(x) for x in lines]
    assert len(keys) == len(set(keys)) == 48
    assert _strip(lines) == _strip(read_results(res.results))
    r3 = run_campaign(camp, out, resume=True, progress=False, report=False)
    assert r3.ran == 0 and r3.complete


def test_interrupt_loses_only_runs_in_flight(tmp_path):
    camp = _write(tmp_path, BASE)
    out = tmp_path / "ctrl-c"
    seen = []

    def stop(recs):
        seen.extend(recs)
        if len(seen) >= 8:
            raise KeyboardInterrupt

    with pytest.raises(KeyboardInterrupt):
        run_campaign(camp, out, progress=False, report=False, on_records=stop)
    assert len(read_results(out)) == len(seen) == 8
    r = run_campaign(camp, out, resume=True, progress=False, report=False)
    assert r.complete and r.ran == 40


def test_a_run_that_raises_is_recorded_and_the_campaign_goes_on(tmp_path):
    camp = _write(
        tmp_path,
        """
        controllers = ["absmc", "pid"]
        seeds = [0, 1]
        scenario_overrides = { duration_s = 1.0 }
        [[scenarios]]
        id = "loe"
        path = "paper:1"
        faults = [{ channel = "fa1", type = "loe", fraction = 0.5, start_s = 0.2, units = "input" }]
        [[sweeps]]
        [[sweeps.params]]
        kind = "fault_scale"
        fault = 0
        values = [1.0, 3.0]
        """,
    )
    r = run_campaign(camp, tmp_path / "out", progress=False, report=True, report_worst=0)
    assert r.complete and r.errors == 4 and r.ran == 8
    recs = read_results(r.results)
    bad = [x for x in recs if x["status"] == "error"]
    assert {x["variant"] for x in bad} == {"loe[scale=3]"}
    assert all("faults[0].fraction" in x["error"] and x["outcome"] == "error" for x in bad)
    assert all(x["status"] == "ok" for x in recs if x["variant"] == "loe[scale=1]")
    html = r.report.read_text()
    assert "Runs that raised" in html and "faults[0].fraction" in html
    # recorded errors count as finished; --retry-errors flies them again
    again = run_campaign(camp, tmp_path / "out", resume=True, progress=False, report=False)
    assert again.ran == 0
    again = run_campaign(
        camp, tmp_path / "out", resume=True, retry_errors=True, progress=False, report=False
    )
    assert again.ran == 4 and again.errors == 4


def test_changed_scenario_is_flown_again_on_resume(small_run, tmp_path):
    camp, _ = small_run
    out = tmp_path / "changed"
    run_campaign(camp, out, progress=False, report=False)
    camp2 = _write(tmp_path, BASE.replace("value = 0.05", "value = 0.06"), "c2.toml")
    r = run_campaign(camp2, out, resume=True, progress=False, report=False)
    assert r.ran == 32 and r.skipped == 16  # only the unchanged s1 runs were kept


def test_progress_lines_when_not_a_terminal():
    buf = io.StringIO()
    p = Progress(10, buf, every_s=0.0)
    p.update([{"status": "ok", "diverged": True}] * 4)
    p.update([{"status": "error"}] * 6)
    p.close()
    last = buf.getvalue().strip().splitlines()[-1]
    assert "10/10 runs" in last and "runs/s" in last and "ETA" in last
    assert "6 failed" in last and "1 diverged" not in last and "4 diverged" in last
    assert "\r" not in buf.getvalue()


# ---- command line -------------------------------------------------------------------------------
def _args(configure, argv):
    p = argparse.ArgumentParser()
    configure(p)
    return p.parse_args(argv)


def test_live_mode_is_refused(tmp_path, capsys):
    # --live URL with no vehicle behind it: exit 2 before any output, naming the URL and what
    # it needs (a running vehicle is reset before each run: tests/test_campaign_live.py)
    from link.udp import free_port

    camp = _write(tmp_path, BASE)
    url = f"udp://127.0.0.1:{free_port()}"
    a = _args(configure_campaign_parser, [str(camp), "--live", url, "--live-timeout", "1"])
    assert run_campaign_command(a) == 2
    err = capsys.readouterr().err
    assert url in err and "--scripted --start-paused" in err and "--live spawn" in err
    assert not (tmp_path / "campaign-results").exists()


def test_commands(small_run, tmp_path, capsys):
    camp, _ = small_run
    out = tmp_path / "cli"
    a = _args(configure_campaign_parser, [str(camp), "--out", str(out), "--quiet", "--no-report"])
    assert run_campaign_command(a) == 0
    assert "48 run(s)" in capsys.readouterr().out
    assert run_campaign_command(a) == 2  # results exist, no --resume
    assert "--resume" in capsys.readouterr().err
    b = _args(configure_report_parser, [str(out), "--worst", "0"])
    assert run_report_command(b) == 0
    assert (out / "report" / "report.html").exists()
    bad = _write(tmp_path, 'controllers = ["x"]\nseeds = [0]\nscenarios = ["paper:1"]', "bad.toml")
    assert run_campaign_command(_args(configure_campaign_parser, [str(bad)])) == 2
    assert "controllers[0]" in capsys.readouterr().err
    assert run_report_command(_args(configure_report_parser, [str(tmp_path / "none")])) == 2


# ---- report -------------------------------------------------------------------------------------
def test_report_tables_match_results(small_run):
    _, res = small_run
    recs = read_results(res.results)
    rdir = res.out_dir / "report"
    summary = json.loads((rdir / "summary.json").read_text())["summary"]
    assert len(summary) == 3 * 2
    for s in summary:
        rs = [
            r for r in recs if r["variant"] == s["variant"] and r["controller"] == s["controller"]
        ]
        fin = [r for r in rs if not r["diverged"]]
        assert s["n"] == len(rs) == 8
        assert s["n_diverged"] == sum(r["diverged"] for r in rs)
        assert s["n_over"] == sum(r["outcome"] == "over" for r in rs)
        for q in ("phi", "x", "z"):
            vals = [r["rmse"][q] for r in fin]
            if vals:
                assert s["rmse"][q]["mean"] == statistics.fmean(vals)
                assert s["rmse"][q]["median"] == statistics.median(vals)
                assert s["rmse"][q]["worst"] == max(vals)
        pos = [r["pos_rmse"] for r in fin]
        if pos:
            assert s["rmse"]["pos"]["mean"] == statistics.fmean(pos)
    html = (rdir / "report.html").read_text()
    # every summary mean appears in the HTML table as formatted
    s1 = next(s for s in summary if s["variant"] == "s1" and s["controller"] == "pid")
    assert f"{s1['rmse']['x']['mean']:.2e} ± " in html
    # Table 3 against the paper (s1 is the paper's scenario 1, shortened), box plots, heat map
    assert "Table 3" in html and "1.22e-03" in html and "shortened" in html
    assert "Who wins where" in html and "★" in html
    assert "Fault envelope" in html and (rdir / "envelope_scale.png").exists()
    assert (rdir / "box_rmse.png").exists() and (rdir / "box_fe_rmse.png").exists()
    # the drill-down re-flew the worst run and found the same numbers
    assert "bit-identical to the campaign" in html
    assert (rdir / "worst" / "worst1_tracking.png").exists()
    # self-contained: every image is a data URI
    assert not re.search(r'<img[^>]+src="(?!data:image/png;base64,)', html)
    assert html.count("data:image/png;base64,") >= 3 + 7
    win = json.loads((rdir / "summary.json").read_text())["winners"]
    assert sum(a["winner"] for a in win["s1"].values()) == 1


def test_envelope_limits_and_cells():
    plan = {"controllers": ["a"], "variants": []}
    recs = []
    for v, outc in ((1.0, "ok"), (2.0, "ok"), (4.0, "over"), (8.0, "diverged")):
        recs.append(
            {
                "variant": f"x[scale={v:g}]",
                "scenario": "x",
                "controller": "a",
                "seed": 0,
                "params": {"scale": v},
                "status": "ok",
                "outcome": outc,
                "diverged": outc == "diverged",
            }
        )
    env = envelope_cells(recs, plan, "scale")
    assert env["values"] == [1.0, 2.0, 4.0, 8.0]
    assert env["cells"][("x", 8.0, "a")] == (1, 1, 1, 0)
    t = envelope_limits(env)
    assert t.rows[0][1] == "copes ≤ 2, fails at 4"

"""The reproduction report: figures, Table 3 against the paper, divergence and availability."""

import dataclasses
import json
import math
import re
import statistics

import numpy as np
import pytest
from PIL import Image

from firmware_sim.config.errors import ConfigError
from firmware_sim.config.scenario import load_scenario, paper_scenario_path
from firmware_sim.config.seeds import parse_seeds
from firmware_sim.model.faults import FaultSegment
from firmware_sim.sim.simulation import Simulation
from ground_station.lab.metrics import QUANTITIES, fmt_rmse
from ground_station.lab.plots import RUN_FIGURES, envelope, phase_boundaries, write_run_figures
from ground_station.lab.reproduce import load_rows, reproduce, reproduce_rows
from ground_station.lab.tables import (
    PAPER_TABLE3,
    injected_noise_rms,
    seed_stats_markdown,
    table3_markdown,
)

PNG_MAGIC = b"\x89PNG\r\n\x1a\n"


def _short(n: int, duration_s: float = 2.0):
    return dataclasses.replace(load_scenario(paper_scenario_path(n)), duration_s=duration_s)


def _exploding(duration_s: float = 2.0):
    """A short scenario no controller survives: a 5000 rad/s^2 roll-row bias from t = 0.3 s."""
    sc = _short(1, duration_s)
    return dataclasses.replace(
        sc, name="exploding", faults=[FaultSegment("fa1", "bias", start_s=0.3, value=5000.0)]
    )


def _check_png(p):
    data = p.read_bytes()
    assert data[:8] == PNG_MAGIC, p
    assert 2_000 < len(data) < 300_000, (p, len(data))
    with Image.open(p) as im:
        im.verify()
    with Image.open(p) as im:
        assert im.size[0] > 400 and im.size[1] > 300


@pytest.fixture(scope="module")
def full_report(tmp_path_factory):
    """One real 60 s scenario-3 report: absmc, absmc-nofe and a controller that does not exist."""
    out = tmp_path_factory.mktemp("report")
    sc = load_scenario(paper_scenario_path(3))
    ctrls = ("absmc", "absmc-nofe", "no-such-controller")
    path = reproduce(out, seeds=(0,), controllers=ctrls, scenarios={3: sc})
    data = json.loads((out / "report.json").read_text())
    return out, path, data, sc


def test_parse_seeds():
    assert parse_seeds("0-9") == list(range(10))
    assert parse_seeds("0,3,5-7") == [0, 3, 5, 6, 7]
    assert parse_seeds(" 4 ") == [4]
    for bad in ("", "a", "3-1", "-1", "1,1", "0-", "1.5"):
        with pytest.raises(ConfigError):
            parse_seeds(bad)


def test_run_figures_are_valid_pngs(tmp_path):
    res = Simulation(_short(3), controller="absmc").run()
    paths = write_run_figures(res, tmp_path, 0, "short s3", prefix="t_")
    assert [p.name for p in paths] == [f"t_{stem}.png" for stem, _, _ in RUN_FIGURES]
    for p in paths:
        _check_png(p)


def test_figures_of_a_diverged_run_and_no_log(tmp_path):
    res = Simulation(_exploding(), controller="absmc").run()
    assert res.diverged_at_s[0] is not None
    for p in write_run_figures(res, tmp_path):
        _check_png(p)
    nolog = Simulation(_short(1, 0.1), controller="absmc", log_every=0).run()
    with pytest.raises(ValueError, match="no log"):
        write_run_figures(nolog, tmp_path)


def test_envelope_keeps_extremes():
    t = np.arange(100_000) * 1e-3
    y = np.sin(t)
    y[12_345] = 7.0  # a one-tick spike a plain stride would miss
    tt, yy = envelope(t, y, 5000)
    assert tt.size == yy.size <= 5100
    assert yy.max() == 7.0 and yy.min() == pytest.approx(-1.0, abs=1e-6)
    assert np.all(np.diff(tt) >= 0)


def test_report_builds_with_paper_values_and_figures(full_report):
    out, path, data, _ = full_report
    assert path == out / "report.html" and path.exists()
    page = path.read_text()
    md = (out / "report.md").read_text()
    imgs = re.findall(r'src="data:image/png;base64,([A-Za-z0-9+/=]+)"', page)
    # seven run figures of scenario 3 / absmc plus the controller comparison
    assert len(imgs) == len(RUN_FIGURES) + 1
    import base64

    assert all(base64.b64decode(b)[:8] == PNG_MAGIC for b in imgs)
    for p in out.glob("*.png"):
        _check_png(p)
    assert (out / "s3_xy_error_controllers.png").exists()
    for q, v in PAPER_TABLE3[3].items():
        assert fmt_rmse(v) in page and fmt_rmse(v) in md, q
    assert "1.50e-01" in page and "3.38e-03" in page
    assert "1e-14" in page  # the fault-estimation claim is discussed
    assert "real-time factor" in page
    # the controller that does not exist is reported, not fatal
    rows = {r["controller"]: r for r in data["rows"]}
    assert rows["no-such-controller"]["available"] is False
    assert "not available" in md
    assert load_rows(out) == data["rows"]


def test_report_rmse_matches_simresult(full_report):
    out, path, data, sc = full_report
    page = path.read_text()
    md = (out / "report.md").read_text()
    ref = Simulation(sc, seeds=[0], controller="absmc", log_every=0).run()
    row = next(r for r in data["rows"] if r["controller"] == "absmc")
    assert row["diverged_at_s"] == [None]
    for q, v in ref.rmse(0).items():
        assert row["rmse"][q][0] == pytest.approx(v, rel=1e-12)
        assert row["rmse_mean"][q] == pytest.approx(v, rel=1e-12)
        assert fmt_rmse(v) in md and fmt_rmse(v) in page
        assert row["beats"][q] == (v <= PAPER_TABLE3[3][q])
    for c, v in ref.fe_rmse(0).items():
        assert row["fe_rmse"][c][0] == pytest.approx(v, rel=1e-12)
    for c, v in ref.fe_rmse(0, lumped=True).items():
        assert row["fe_rmse_lumped"][c][0] == pytest.approx(v, rel=1e-12)
    # the Table 3 line of absmc carries exactly these numbers, marked where they beat the paper
    line = next(ln for ln in md.splitlines() if ln.startswith("| Scenario 3 | absmc |"))
    for q, v in ref.rmse(0).items():
        mark = " ✓" if v <= PAPER_TABLE3[3][q] else ""
        assert f"| {fmt_rmse(v)}{mark} |" in line


def test_diverged_runs_show_as_diverged_never_nan(full_report, tmp_path):
    # synthetic: diverges under any controller
    rows = reproduce_rows((0, 1), ("absmc",), scenarios={1: _exploding()})
    (r,) = rows
    assert r["n_diverged"] == 2 and all(t is not None and 0.3 < t < 2.0 for t in r["diverged_at_s"])
    assert all(v is None for v in r["rmse_mean"].values())
    assert r["beats"] == dict.fromkeys(QUANTITIES)
    t3 = table3_markdown(rows)
    assert "diverged" in t3 and "2/2 diverged" in t3
    assert "nan" not in t3.lower()
    single = reproduce_rows((0,), ("absmc",), scenarios={1: _exploding()})
    t1 = table3_markdown(single)
    assert f"diverged at {single[0]['diverged_at_s'][0]:.2f} s" in t1
    # the full report: every text is free of NaN and shows any divergence with its time
    out, path, data, _ = full_report
    for text in (path.read_text(), (out / "report.md").read_text()):
        assert not re.search(r"\bnan\b", text, re.IGNORECASE)
    for row in data["rows"]:
        for t in row.get("diverged_at_s") or []:
            if t is not None:
                assert f"diverged at {t:.2f} s" in (out / "report.md").read_text()


def test_multi_seed_statistics_match_single_runs():
    sc = _short(2, 1.0)
    seeds = (0, 1, 2)
    (r,) = reproduce_rows(seeds, ("absmc",), scenarios={2: sc})
    singles = [
        Simulation(sc, seeds=[s], controller="absmc", log_every=0).run().rmse(0) for s in seeds
    ]
    for q in QUANTITIES:
        vals = [s[q] for s in singles]
        assert r["rmse"][q] == pytest.approx(vals, rel=1e-12)
        assert r["rmse_mean"][q] == pytest.approx(statistics.fmean(vals), rel=1e-12)
        assert r["rmse_std"][q] == pytest.approx(statistics.stdev(vals), rel=1e-9)
        assert r["rmse_worst"][q] == pytest.approx(max(vals), rel=1e-12)
    assert r["n_diverged"] == 0 and r["rtf"] > 0 and math.isclose(r["sim_s"], 3.0)
    md = seed_stats_markdown([r])
    assert "0/3" in md and "±" in md
    json.dumps(r)  # serialisable for the CLI


def test_injected_noise_rms_of_paper_scenario_3():
    nr = injected_noise_rms(load_scenario(paper_scenario_path(3)))
    assert nr["fa1"] == pytest.approx(math.hypot(0.05, 0.05))
    assert nr["fa4"] == pytest.approx(math.hypot(0.005, 0.005))
    assert nr["fs4"] == nr["fs5"] == pytest.approx(math.hypot(0.01, 0.01))
    assert nr["fa2"] == nr["fs1"] == 0.0
    assert phase_boundaries(load_scenario(paper_scenario_path(3))) == [10, 20, 30, 40, 50]

"""Live campaigns (``quadftc campaign --live spawn``): every run flown by a fresh vehicle process
over MAVLink on loopback, faults injected by message, scored from telemetry, must agree with
the batch run of the same seed.

Tolerance (why live and batch are not bit-identical, though the vehicle flies the very same
simulation: its 1 kHz state log reproduces the batch metrics): the ground station sees the
run through telemetry sampled at 50 Hz of simulation time (one tick in 20 of the 1 kHz batch
metric), in float32, with the fault parameters and onsets sent as float32 over the link. The
50 Hz sampling dominates: a RMSE over 400 samples instead of 8000 differs by a few per mille to
a few per cent (measured on this campaign: tracking <= 0.3 %, FE <= 1.5 %, both at the
smallest quantities). Bound: |live - batch| <= REL * batch + ABS, with REL = 5 %, and ABS a
floor (1e-5 rad or m, 1e-4 in the fault channels' units) for quantities near zero.
"""

import json
import subprocess
import sys
import textwrap

import pytest

from ground_station import campaign as C

CAMPAIGN = """
name = "live-small"
controllers = ["absmc"]
seeds = [0, 1]
scenario_overrides = { duration_s = 8.0 }

[[scenarios]]
id = "s1w"
path = "paper:1"
faults = [
  { channel = "fa1", type = "bias", value = 2.0, start_s = 2.0, end_s = 5.0 },
  { channel = "fa4", type = "noise", mean = 0.02, std = 0.02, hold_s = 0.05, start_s = 2.5 },
  { channel = "fs4", type = "drift", rate = 0.05, start_s = 3.0 },
  # due at t = 0, as the paper's noise is: the vehicle holds at t = 0 until all are injected.
  # (No sensor-fault *step* at t = 0 here: its estimation error is a ~20 ms spike that 50 Hz
  # telemetry cannot score to 5 %; docs/campaigns.md, "what agree means".)
  { channel = "fa1", type = "noise", mean = 0.05, std = 0.05, hold_s = 0.05, start_s = 0.0 },
]
"""
REL = 0.05
ABS_TRACK = 1e-5
ABS_FE = 1e-4


def _write(tmp_path, text=CAMPAIGN):
    p = tmp_path / "live.toml"
    p.write_text(textwrap.dedent(text))
    return p


def test_live_url_of_a_running_vehicle_is_refused(tmp_path):
    camp = _write(tmp_path)
    r = subprocess.run(
        [sys.executable, "-m", "ground_station.cli", "campaign", str(camp), "--live",
         "udp://127.0.0.1:14550", "--out", str(tmp_path / "o"), "--quiet"],
        capture_output=True, text=True, timeout=60,
    )  # fmt: skip
    assert r.returncode == 2
    assert "--live spawn" in r.stderr and "reset" in r.stderr
    with pytest.raises(C.ConfigError, match="reset"):
        C.check_live_url("udp://127.0.0.1:14550")
    assert C.check_live_url("spawn") == "spawn"
    assert C.check_live_url("udp://127.0.0.1:0") == "spawn"


def test_toml_round_trip_of_a_variant():
    c = C.load_campaign(C.paper_campaign_path())
    for v in C.expand_variants(c):
        doc = C.live_vehicle_doc(v.doc, "pid")
        assert "faults" not in doc and doc["controller"]["type"] == "pid"
        C.toml_dumps(doc)  # raises unless tomllib reads back the same document


@pytest.mark.slow
def test_live_and_batch_agree(tmp_path):
    camp = _write(tmp_path)
    rb = C.run_campaign(camp, tmp_path / "batch", progress=False, report=False)
    assert rb.complete and rb.errors == 0
    # live, interrupted after one run by the budget, then resumed: no run flown twice
    out = tmp_path / "live"
    # a moderate fixed speed rather than max: on a loaded machine (CI runs other tests before)
    # the client must keep up with every telemetry sample the scoring counts
    r1 = C.run_campaign(
        camp, out, live="spawn", live_speed="2", max_runs=1, progress=False, report=False
    )
    assert r1.ran == 1 and not r1.complete
    r2 = C.run_campaign(
        camp, out, live="spawn", live_speed="2", resume=True, progress=False, report=False
    )
    assert r2.skipped == 1 and r2.ran == 1 and r2.complete, r2
    lines = [json.loads(x) for x in (out / C.RESULTS_FILE).read_text().splitlines()]
    assert len(lines) == 2
    batch = {r["seed"]: r for r in C.read_results(tmp_path / "batch")}
    worst: dict[str, float] = {}
    for lv in lines:
        assert lv["status"] == "ok", lv["error"]
        assert lv["mode"] == "live" and lv["faults_sent"] == 4  # the four segments above
        # 8 s of 50 Hz telemetry
        assert lv["samples"]["rmse"] == 400 and lv["samples"]["fe"] == 400
        assert lv["link"]["seq_lost"] == 0
        b = batch[lv["seed"]]
        assert lv["diverged"] is b["diverged"] is False
        for group, floor in (("rmse", ABS_TRACK), ("fe_rmse", ABS_FE)):
            for q, want in b[group].items():
                got = lv[group][q]
                rel = abs(got - want) / want
                worst[group] = max(worst.get(group, 0.0), rel)
                assert abs(got - want) <= REL * want + floor, (lv["seed"], group, q, got, want)
        assert set(lv) >= set(b) - set(C.TIMING_FIELDS)
    print(f"\nlive vs batch, worst relative difference: {worst}")

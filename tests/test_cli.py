"""The command line explains itself: every --help has examples and shows its defaults, no RST
markup reaches a user, a mistyped command or bad option value says what was meant, ``run``
prints the paper's row, the FE units and where it wrote, an ``--out`` that cannot be written
fails before the flight, the live display names states and says LINK LOST, and ``--help`` and
the ground station start without the heavy rooms (docs/architecture.md, "Start-up")."""

from __future__ import annotations

import argparse
import io
import json
import re
import subprocess
import sys
from pathlib import Path

import numpy as np
import pytest
from numba import njit

from firmware_sim.config.errors import ConfigError
from firmware_sim.config.scenario import load_scenario, paper_scenario_path
from firmware_sim.config.seeds import parse_seeds
from firmware_sim.jit_cache import is_cached
from firmware_sim.registry import BUILTIN_CONTROLLERS, BUILTIN_OBSERVERS
from firmware_sim.sim.kernel import run_chunk, run_chunk_parallel
from firmware_sim.vehicle.config import parse_speed
from ground_station import gcs
from ground_station.batch import check_out_folder, print_summary
from ground_station.cli import COMMAND_NAMES, build_parser, main
from ground_station.gcs.display import LiveDisplay, param_text, plain_line, state_name
from ground_station.help_format import HelpFormatter
from ground_station.lab.kernels import compile_if_needed
from link.udp import free_port

ROOT = Path(__file__).resolve().parents[1]
RST = re.compile(r"``|:(func|class|data|mod|meth|attr):`")


def _parsers(p: argparse.ArgumentParser, path: str = "quadftc"):
    """(command path, parser) of ``p`` and every parser below it."""
    yield path, p
    for action in p._actions:
        if isinstance(action, argparse._SubParsersAction):
            for name, sub in action.choices.items():
                yield from _parsers(sub, f"{path} {name}")


ALL = dict(_parsers(build_parser(everything=True)))


def _is_leaf(p: argparse.ArgumentParser) -> bool:
    return not any(isinstance(a, argparse._SubParsersAction) for a in p._actions)


def test_every_help_has_examples_shows_defaults_and_no_rst():
    assert {path.split()[1] for path in ALL if path != "quadftc"} == set(COMMAND_NAMES)
    missing, rst, hidden = [], [], []
    for path, p in ALL.items():
        text = p.format_help()
        if (_is_leaf(p) or path.count(" ") <= 1) and "examples:\n  quadftc" not in text:
            missing.append(path)
        if RST.search(text):
            rst.append(path)
        for a in p._actions:
            if a.help == argparse.SUPPRESS or a.default in (None, False, [], argparse.SUPPRESS):
                continue
            if isinstance(a, argparse._HelpAction | argparse._VersionAction):
                continue
            if not a.option_strings and a.nargs not in ("?", "*"):
                continue
            shown = HelpFormatter("x")._get_help_string(a)
            if "default" not in shown:
                hidden.append(f"{path} {a.option_strings}")
    assert not missing, f"no examples in: {missing}"
    assert not rst, f"RST markup in: {rst}"
    assert not hidden, f"defaults not shown: {hidden}"
    assert "(default: 14550)" not in ALL["quadftc vehicle"].format_help()  # ports: as written
    assert "127.0.0.1:14550" in ALL["quadftc vehicle"].format_help()
    assert "(default: 5.0)" in ALL["quadftc gcs watch"].format_help()
    assert "else 50" in ALL["quadftc campaign"].format_help()  # the batch size's default


def test_gcs_params_positionals_described_and_replay_without_connection():
    params = ALL["quadftc gcs params"].format_help()
    assert "the parameter's name" in params and "the new value" in params
    replay = ALL["quadftc gcs replay"].format_help()
    assert "--url" not in replay and "--timeout" not in replay and "--impair" not in replay
    assert "--sysid" in replay  # which system's messages to plot
    assert "--url" in ALL["quadftc gcs status"].format_help()


@pytest.mark.parametrize(
    "argv, want",
    [(["rnu", "x"], "did you mean 'run'?"), (["gcs", "stauts"], "did you mean 'status'?")],
)
def test_a_mistyped_command_suggests_the_nearest(argv, want, capsys):
    with pytest.raises(SystemExit) as e:
        main(argv)
    assert e.value.code == 2
    assert want in capsys.readouterr().err


def test_bad_option_values_name_the_flag():
    with pytest.raises(ValueError, match=r"--speed: got 'fast'; expected a factor > 0"):
        parse_speed("fast")
    with pytest.raises(ConfigError, match=r"the range 9-0 runs backwards; expected .* 0-9"):
        parse_seeds("9-0")
    assert parse_seeds("0-2") == [0, 1, 2]


def test_the_demo_refuses_a_bad_speed_or_out_before_starting_a_vehicle(tmp_path, capsys):
    assert main(["demo", "--speed", "fast", "--out", str(tmp_path / "d")]) == 2
    assert "--speed: got 'fast'; expected a factor > 0 (1 = real time) or 'max'" in (
        capsys.readouterr().err
    )
    (tmp_path / "file").write_text("x")
    assert main(["demo", "--out", str(tmp_path / "file")]) == 2
    assert "exists and is not a folder" in capsys.readouterr().err


def test_inject_without_its_value_names_the_option(capsys):
    url = ["--url", f"udp://127.0.0.1:{free_port()}", "--timeout", "0.2"]
    assert gcs.main(["inject", "fa4", "bias", *url]) == gcs.EXIT_BAD_INPUT
    assert "inject fa4 bias: needs --value" in capsys.readouterr().err
    assert gcs.main(["inject", "fs1", "noise", *url]) == gcs.EXIT_BAD_INPUT
    assert "needs --std" in capsys.readouterr().err  # --hold defaults to one tick


def test_an_out_that_cannot_be_written_fails_before_the_flight(tmp_path, capsys):
    blocker = tmp_path / "file"
    blocker.write_text("x")
    scenario = str(paper_scenario_path(1))
    assert main(["run", scenario, "--out", str(blocker)]) == 2
    out, err = capsys.readouterr()
    assert f"--out: out: {blocker} exists and is not a folder" in err
    assert out == ""  # nothing flown
    with pytest.raises(ConfigError, match="cannot be written"):
        check_out_folder(blocker / "below")
    check_out_folder(tmp_path / "new" / "dir")  # created
    assert (tmp_path / "new" / "dir").is_dir()


def test_run_prints_the_paper_row_fe_units_and_where_it_wrote(tmp_path, capsys):
    assert main(["run", str(paper_scenario_path(1)), "--json"]) == 0
    summary = json.loads(capsys.readouterr().out)
    assert summary["paper_scenario"] == 1 and summary["startup_s"] >= 0
    assert summary["rtf"] == pytest.approx(60.0 / summary["wall_s"])
    print_summary(summary)
    text = capsys.readouterr().out
    assert re.search(
        r"^  Table 3    1\.380e-03   1\.450e-03 .* the paper's, scenario 1$", text, re.M
    )
    assert "  FE units  fa1-fa3 rad/s², fa4 m/s², fs1-fs3 rad/s, fs4-fs6 m/s" in text
    assert re.search(r"60 s simulated in [\d.]+ s wall \(real-time factor \d+\), after", text)
    assert is_cached(run_chunk) is True  # the kernel this run used is in numba's cache
    assert compile_if_needed(load_scenario(paper_scenario_path(1))) is None  # so the demo won't
    assert is_cached(njit(lambda x: x)) is None  # no cache=True: cannot tell
    short = tmp_path / "hover.toml"
    short.write_text('duration_s = 0.2\n[reference]\ntype = "hover"\n')
    out = tmp_path / "out"
    assert main(["run", str(short), "--out", str(out)]) == 0
    text = capsys.readouterr().out
    assert f"wrote run.npz, summary.json and the figures to {out}/" in text
    assert "Table 3 " not in text  # not one of the paper's scenarios
    assert json.loads((out / "summary.json").read_text())["paper_scenario"] is None


def test_compile_lists_every_builtin_kernel_and_leaves_them_in_the_cache(capsys):
    # in process: the kernels this worker has flown already are not compiled again
    assert main(["compile"]) == 0
    out = capsys.readouterr().out.splitlines()
    assert out[0].startswith("the built-in kernels, compiled into (or loaded from) ")
    names = [ln.split()[1] for ln in out[1:-1] if ln.split()[0] in ("controller", "observer")]
    assert names == [*BUILTIN_CONTROLLERS, *(o for o in BUILTIN_OBSERVERS if o != "nuio")]
    assert any("vehicles on both cores" in ln for ln in out)
    assert re.fullmatch(r"done in [\d.]+ s; every command loads them from there", out[-1])
    assert is_cached(run_chunk) is True and is_cached(run_chunk_parallel) is True


def test_compile_shares_the_kernels_among_processes_and_refuses_a_bad_job_count(capsys):
    assert main(["compile", "--jobs", "2"]) == 0
    out = capsys.readouterr().out.splitlines()
    names = {ln.split()[1] for ln in out[1:-1] if ln.split()[0] in ("controller", "observer")}
    assert names == {*BUILTIN_CONTROLLERS, *(o for o in BUILTIN_OBSERVERS if o != "nuio")}
    assert len(out) == 2 + len(names) + 2  # and the multi-core kernel and the shaper, once each
    for bad in ("0", "two"):
        with pytest.raises(SystemExit) as e:
            main(["compile", "--jobs", bad])
        assert e.value.code == 2
        assert f"--jobs: expected a whole number of processes >= 1, got '{bad}'" in (
            capsys.readouterr().err
        )


class _Link:
    """The parts of a client Vehicle the display reads."""

    sysid, url, sim_time, mode, armed = 1, "udp://127.0.0.1:14550", 12.5, "AUTO.LOITER", True
    position_ned, target_ned, attitude_frd = (0.0, 0.0, -2.0), None, (0.0, 0.0, 0.0)
    loop_stats = fault_estimate = fault_truth = None
    statustexts = ()

    def __init__(self, alive: bool) -> None:
        self.alive = alive
        self.fault_status = {"n_active": 1, "active": {"fa4": ("bias", 3.0)}}

    def latest(self, name: str):
        return type("Heartbeat", (), {"system_status": 3, "custom_mode": 0})()

    def link_quality(self) -> dict:
        return {
            "alive": self.alive,
            "heartbeat_age_s": 0.1 if self.alive else 4.2,
            "rx_rate_hz": 50.0,
            "seq_lost": 0,
            "loss_percent": 0.0,
        }


def test_the_live_display_names_states_says_link_lost_and_colours_a_terminal():
    assert state_name(3) == "STANDBY" and state_name(4) == "ACTIVE" and state_name(99) == "99"
    assert "STANDBY" in plain_line(_Link(alive=True))
    lost = plain_line(_Link(alive=False))
    assert lost.startswith(
        "LINK LOST: no heartbeat from system 1 at udp://127.0.0.1:14550 for 4.2 s"
    )
    buf = io.StringIO()
    LiveDisplay(buf, tty=True).show(_Link(alive=False))
    screen = buf.getvalue()
    assert "STANDBY" in screen and "LINK LOST" in screen
    assert re.search(r"\x1b\[[0-9;]*m\s*LINK LOST", screen)  # coloured
    assert re.search(r"\x1b\[[0-9;]*mARMED", screen)


def test_parameter_values_are_shown_as_their_float32():
    assert param_text(float(np.float32(0.3))) == "0.3"
    assert param_text(2.5) == "2.5"
    assert param_text(float(np.float32(1234567.0))) == "1234567"  # %g would say 1.23457e+06
    assert param_text(14550) == "14550"  # INT32 parameters as they are


HEAVY = {"numba", "llvmlite", "scipy", "cvxpy", "matplotlib", "clarabel", "PIL"}


@pytest.mark.parametrize(
    "argv, also_heavy",
    [(["--help"], {"pymavlink", "zenoh", "numpy"}), (["gcs", "status"], set())],
)
def test_help_and_the_ground_station_start_without_the_heavy_rooms(argv, also_heavy):
    """What ``quadftc --help`` and a ``gcs`` command import: no numba, scipy, cvxpy, matplotlib
    or the lab (their start-up time is measured by benchmarks/startup.py)."""
    code = (
        "import json, sys\n"
        "from ground_station.cli import build_parser\n"
        f"build_parser({argv!r})\n"
        "print(json.dumps(sorted(sys.modules)))\n"
    )
    r = subprocess.run(
        [sys.executable, "-c", code], cwd=ROOT, capture_output=True, text=True, timeout=120
    )
    assert r.returncode == 0, r.stderr
    modules = json.loads(r.stdout)
    roots = {m.split(".")[0] for m in modules}
    assert not roots & (HEAVY | also_heavy), sorted(roots & (HEAVY | also_heavy))
    light = {"ground_station.lab", "ground_station.lab.pyplot_agg"}  # a package, a lazy import
    ours = [
        m
        for m in modules
        if m.startswith(("ground_station.lab", "firmware_sim.sim", "firmware_sim.fcs.lmi"))
        and m not in light
    ]
    assert not ours, ours


@pytest.mark.parametrize(
    "fault, want",
    [
        ('channel = "fa1"\nstart_s = 0.5', r"\(\|phi\| = 1\.5\d\d rad > 1\.5 rad\)"),
        ('channel = "fa4"\nstart_s = 0.0', r"\(position error 10\.\d\d m > 10 m\)"),
    ],
)
def test_a_divergence_says_which_criterion_tripped_and_how_long_was_flown(
    fault, want, tmp_path, capsys
):
    """Hover on trim inputs with a 5 rad/s² roll bias tips over; a 5 m/s² bias on the z row
    climbs away: each names its criterion, with the value, and the time out of the duration."""
    path = tmp_path / "tips.toml"
    path.write_text(
        'duration_s = 6.0\n[reference]\ntype = "hover"\n[controller]\ntype = "trim"\n'
        f'[[faults]]\n{fault}\ntype = "bias"\nvalue = 5.0\n'
    )
    assert main(["run", str(path)]) == 1
    line = next(ln for ln in capsys.readouterr().out.splitlines() if "DIVERGED" in ln)
    assert re.match(r"  DIVERGED at t = \d\.\d{3} s of 6 s ", line), line
    assert re.search(want, line), line

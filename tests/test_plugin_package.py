"""quadftc as a user installs it, and the walkthrough of docs/plugins.md as a user follows it.

quadftc is built as a wheel and installed with its dependencies from pip's configured indexes
into a fresh virtual environment (nothing of the test environment in it). The wheel must hold
every file the commands need (the dialect XML, the shipped observer design, the scenarios) and
work outside the checkout. Then the example controller package is written from the page's blocks
into an empty folder outside the checkout and installed with ``pip install -e`` (python-control
comes from the package index), and every command of the page is run there: ``quadftc plugins``
finds ``lqr`` through its entry point, ``quadftc run`` flies it, a campaign compares it with the
ABSMC and ``quadftc report`` writes the report. Every command has a timeout. One environment
serves both (a second one, for the wheel alone, cost about 25 s of CPU).

The page's blocks are the files of ``examples/quadftc-lqr/`` (checked first, without installing
anything). The runs are cut to what a test can fly with numba's JIT off (:data:`SHORTER`):
compiling the kernels again for the installed files' paths would cost minutes on a loaded
machine, and the installed Python is what is under test (every other test runs compiled).
"""

from __future__ import annotations

import json
import re
import shlex
import shutil
import time
from pathlib import Path

import pytest
from fresh_venv import REPO, install_quadftc, run

DOC = REPO / "docs" / "plugins.md"
EXAMPLE = REPO / "examples" / "quadftc-lqr"
PACKAGE_FILES = ("pyproject.toml", "src/quadftc_lqr/__init__.py", "src/quadftc_lqr/controller.py")
#: the walkthrough's commands, in the page's order
RUNS = ("install", "plugins", "show", "by-path", "check", "fly", "campaign", "report")
#: (file, as the page writes it, as the test flies it): one-second runs, one scenario, one seed
SHORTER = (
    ("hover-lqr.toml", "duration_s = 10.0", "duration_s = 1.0"),
    ("compare.toml", 'scenarios = ["paper:1", "paper:2", "paper:3"]',
     'scenarios = ["paper:1"]\nscenario_overrides = { duration_s = 1.0 }'),
    ("compare.toml", 'seeds = "0-9"', 'seeds = "0"'),
)  # fmt: skip


def doc_blocks() -> tuple[dict[str, str], dict[str, str]]:
    """``({file name: content}, {command name: text})`` of docs/plugins.md; the blocks of one
    file, in the page's order, joined by a blank line (top-level Python parts: two)."""
    blocks = re.findall(r"<!-- (file|run): (\S+) -->\n```[\w-]*\n(.*?)```", DOC.read_text(), re.S)
    files: dict[str, list[str]] = {}
    runs: dict[str, str] = {}
    for kind, name, body in blocks:
        if kind == "file":
            files.setdefault(name, []).append(body)
        else:
            assert name not in runs, f"two commands named {name}"
            runs[name] = body
    return {name: "\n\n".join(parts) for name, parts in files.items()}, runs


def test_the_walkthrough_writes_the_example_package():
    files, runs = doc_blocks()
    package = {n.removeprefix("quadftc-lqr/"): t for n, t in files.items() if "/" in n}
    assert sorted(package) == sorted(PACKAGE_FILES)
    for name, text in package.items():
        assert text == (EXAMPLE / name).read_text(), f"docs/plugins.md's {name} differs"
    assert tuple(runs) == RUNS
    for name, old, _new in SHORTER:
        assert files[name].count(old) == 1, (name, old)
    # every shell block of the page is one the test runs
    assert DOC.read_text().count("```sh\n") == len(RUNS)


@pytest.fixture(scope="module")
def walked(tmp_path_factory: pytest.TempPathFactory) -> tuple[Path, dict[str, str], Path, dict]:
    """(bin folder, environment, the work folder, {command name: its output}) after following
    the walkthrough in a fresh environment."""
    root = tmp_path_factory.mktemp("plugin-package")
    t0 = time.perf_counter()
    # pytest: the example package's own tests run there too
    bin_dir, env = install_quadftc(root, also=("pytest",))
    env["PATH"] = f"{bin_dir}:{env.get('PATH', '')}"  # `pip` and `quadftc` are the fresh ones
    env["NUMBA_DISABLE_JIT"] = "1"
    work = root / "work"
    files, runs = doc_blocks()
    for name, old, new in SHORTER:
        files[name] = files[name].replace(old, new)
    for name, text in files.items():
        (work / name).parent.mkdir(parents=True, exist_ok=True)
        (work / name).write_text(text)
    outputs = {}
    seconds = {"install quadftc": time.perf_counter() - t0}
    for name in RUNS:
        (line,) = [ln for ln in runs[name].splitlines() if ln.strip()]
        argv = shlex.split(line)
        assert argv[0] in ("pip", "quadftc"), line
        if name == "report":
            outputs["before report"] = sorted(p.name for p in (work / "results").iterdir())
        t = time.perf_counter()
        outputs[name] = run([str(bin_dir / argv[0]), *argv[1:]], work, env, timeout=900)
        seconds[name] = time.perf_counter() - t
    (root / "seconds.json").write_text(json.dumps(seconds))  # where the time goes
    return bin_dir, env, work, outputs


@pytest.mark.slow
def test_the_installed_package_is_found_through_its_entry_point(walked):
    bin_dir, env, work, out = walked
    listed = [ln.split()[0] for ln in out["plugins"].splitlines() if ln.startswith("  ")]
    assert listed[:7] == ["absmc", "absmc-paper", "absmc-nofe", "pid", "trim", "indi", "lqr"]
    assert "LQR_Q_XY" in out["show"] and "a number in (0, 1e+06] [1/m^2]" in out["show"]
    # named by its module path, the same declaration
    assert out["by-path"].startswith("lqr (controller): ") and "LQR_Q_XY" in out["by-path"]
    where = run(
        [str(bin_dir / "python"), "-c", "import sys, control, firmware_sim, numba, quadftc_lqr; "
         "print(firmware_sim.__file__); print(quadftc_lqr.__file__); print(control.__file__); "
         "print(numba.__file__); print(*sys.path)"],
        work, env,
    ).split()  # fmt: skip
    venv = str(bin_dir.parent)
    assert "site-packages" in where[0] and str(REPO) not in where[0]
    assert where[1] == str(work / "quadftc-lqr" / "src" / "quadftc_lqr" / "__init__.py")
    # python-control and the rest came from the package index into the fresh environment
    assert where[2].startswith(venv) and where[3].startswith(venv)
    assert not [p for p in where[4:] if "site-packages" in p and not p.startswith(venv)]
    (work / "one_second.toml").write_text(
        'duration_s = 1.0\n[reference]\ntype = "hover"\nposition = [0.0, 0.0, 1.0]\n'
    )
    argv = [str(bin_dir / "quadftc"), "run", "one_second.toml", "--controller", "lqr", "--json"]
    summary = json.loads(run(argv, work, env))
    assert summary["controller"] == "lqr" and not summary["diverged"]
    assert summary["rmse"]["z"] < 0.01
    run([str(bin_dir / "python"), "-m", "pip", "check"], work, env)
    # the package's own tests that fly nothing (its gain matrix against scipy's Riccati solver)
    shutil.copytree(EXAMPLE / "tests", work / "quadftc-lqr" / "tests")
    tests = run([str(bin_dir / "python"), "-m", "pytest", "-q", "-p", "no:cacheprovider",
                 "quadftc-lqr/tests", "-k", "riccati or stiffer or entry_point"], work, env)  # fmt: skip
    assert "3 passed" in tests


@pytest.mark.slow
def test_the_walkthrough_flies_compares_and_reports(walked):
    _bin_dir, _env, work, out = walked
    assert out["check"].splitlines()[0] == "hover-lqr.toml: valid"
    assert out["fly"].startswith("hover-lqr  controller lqr  observer nuio  seed 0")
    assert "1 s simulated" in out["fly"]
    assert "results.jsonl" in out["before report"] and "report" not in out["before report"]
    report = work / "results" / "report"  # as `quadftc report` wrote it
    assert (report / "report.html").is_file() and "report.html" in out["report"]
    summary = json.loads((report / "summary.json").read_text())
    rows = {r["controller"]: r for r in summary["summary"]}
    assert sorted(rows) == ["absmc", "lqr"]
    assert all(r["n"] == 1 and r["n_error"] == 0 and r["n_diverged"] == 0 for r in rows.values())
    html = (report / "report.html").read_text()
    assert "lqr" in html and "absmc" in html


WHEEL_CHECK = """\
name = "wheel-check"
duration_s = 1.0
[reference]
type = "hover"
position = [0.0, 0.0, 1.0]
[wind]
speed_mps = 8.0
attitude_speed_mps = 5.0
"""


@pytest.mark.slow
def test_the_wheel_ships_what_the_commands_need_and_runs_outside_the_checkout(walked):
    """The built-in controller and observer fly the shipped files from site-packages."""
    bin_dir, env, work, _out = walked
    py = str(bin_dir / "python")
    version = run([str(bin_dir / "quadftc"), "--version"], work, env)
    assert version.strip().startswith("quadftc ")
    shipped = run(
        [
            py,
            "-c",
            "from firmware_sim.config.scenario import paper_scenario_path as p; print(p(3))",
        ],
        work,
        env,
    ).strip()
    assert "site-packages" in shipped and str(REPO) not in shipped
    check = run([str(bin_dir / "quadftc"), "scenario", "check", shipped], work, env)
    assert "valid" in check.splitlines()[0]
    (work / "wheel_check.toml").write_text(WHEEL_CHECK)
    out = run([str(bin_dir / "quadftc"), "run", "wheel_check.toml", "--json"], work, env)
    assert '"duration_s": 1.0' in out and '"diverged": false' in out
    record = run(
        [py, "-c",
         "import importlib.metadata as m; print('\\n'.join(str(f) for f in m.files('quadftc')))"],
        work,
        env,
    ).split()  # fmt: skip
    for needed in (
        "link/dialect/quadftc.xml",
        "firmware_sim/data/default_design.npz",
        "scenarios/paper/s1_wind.toml",
        "scenarios/campaigns/paper.toml",
    ):
        assert needed in record, needed
    assert not any(name.startswith(("tests/", "benchmarks/")) for name in record)

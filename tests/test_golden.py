"""Golden values: ``quadftc run --json`` of the three paper scenarios, seeds 0 and 1, every
built-in controller, and digests of the whole logged arrays, pinned bit for bit.

``tests/data/golden_paper_runs.json`` was recorded from the code before the house was
renovated, on a machine whose OpenBLAS ran its SkylakeX kernels. Two libraries pick their
kernels by CPU and move the last bits with them: OpenBLAS (the setup's linear algebra; kernels
that sum in another order move the flown numbers by about 1e-13 relative) and numpy's SIMD
dispatch (run with its ``X86_V3`` loops disabled, the same code logs other last bits; and the
logs of ``golden_paper_runs.Haswell.json`` are not those of an ``X86_V3`` machine with the same
OpenBLAS kernels, whose run figures and metrics match it bit for bit). So every record names
the OpenBLAS architecture it holds and, since the second was found, numpy's SIMD level (a
record without it is matched by its OpenBLAS architecture alone); ``golden_paper_runs.<arch>[.<simd>].json`` hold the others',
recorded from code that reproduces an earlier record bit for bit on its machine
(docs/architecture.md, "Determinism"). A machine with no matching record compares the run
figures to 1e-9 and skips the digests, saying why. A change that moves a number, however
little, fails here: if the change is meant to move it, record the files again (``python
tests/test_golden.py --record``, once per kind of machine) and say why in the commit.
"""

from __future__ import annotations

import argparse
import contextlib
import hashlib
import io
import json
import math
import os
from pathlib import Path

import numpy as np
import pytest
from machine_kind import blas_architecture, numpy_simd

from firmware_sim.config.scenario import load_scenario, paper_scenario_path
from firmware_sim.sim.simulation import Simulation
from ground_station.cli import main

DATA = Path(__file__).parent / "data"
#: the record made before the renovation
FIRST = DATA / "golden_paper_runs.json"
#: relative tolerance of the run figures where no record matches the machine's kernels
RTOL = 1e-9


def machine_key(doc: dict) -> str:
    """A record's kind of machine: ``<OpenBLAS architecture>[.<numpy SIMD level>]``."""
    simd = doc.get("numpy_simd")
    return doc["blas_architecture"] + (f".{simd}" if simd else "")


def golden_records() -> dict[str, dict]:
    """Every recorded kind of machine's golden values, by :func:`machine_key`."""
    out = {}
    for path in [FIRST, *sorted(DATA.glob("golden_paper_runs.*.json"))]:
        doc = json.loads(path.read_text())
        out[machine_key(doc)] = doc
    return out


ARCH = blas_architecture()
SIMD = numpy_simd()
RECORDS = golden_records()
#: this machine's record: the one of its OpenBLAS architecture and numpy SIMD level, else one
#: recorded before the SIMD level was (its architecture alone)
KEY = next((k for k in (f"{ARCH}.{SIMD}", ARCH) if k in RECORDS), None)
GOLDEN = RECORDS[KEY] if KEY else RECORDS[machine_key(json.loads(FIRST.read_text()))]
EXACT = KEY is not None


def _run_json(scenario: int, controller: str, seed: int) -> tuple[int, dict]:
    buf = io.StringIO()
    path = str(paper_scenario_path(scenario))
    with contextlib.redirect_stdout(buf):
        code = main(["run", path, "--controller", controller, "--seed", str(seed), "--json"])
    return code, json.loads(buf.getvalue())


def _close(got: object, want: object) -> bool:
    """Equal, floats to RTOL (nested dicts and lists alike)."""
    if isinstance(want, dict) and isinstance(got, dict):
        return got.keys() == want.keys() and all(_close(got[k], want[k]) for k in want)
    if isinstance(want, list) and isinstance(got, list):
        return len(got) == len(want) and all(map(_close, got, want))
    if isinstance(want, float) and isinstance(got, float):
        return math.isclose(got, want, rel_tol=RTOL, abs_tol=0.0)
    return got == want


def _arrays_digest(want: dict) -> tuple[str, str]:
    scenario = load_scenario(paper_scenario_path(want["paper_scenario"]))
    res = Simulation(scenario, seeds=want["seeds"], controller=want["controller"]).run()
    log = hashlib.sha256(np.ascontiguousarray(res.log).tobytes()).hexdigest()
    metrics = hashlib.sha256(np.ascontiguousarray(res.metrics).tobytes()).hexdigest()
    return log, metrics


def test_the_records_agree_on_what_they_pin():
    """Every architecture's record pins the same runs, outcomes and figures to within RTOL."""
    first = RECORDS[machine_key(json.loads(FIRST.read_text()))]
    for arch, doc in RECORDS.items():
        assert [(r["paper_scenario"], r["controller"], r["seed"]) for r in doc["runs"]] == [
            (r["paper_scenario"], r["controller"], r["seed"]) for r in first["runs"]
        ], arch
        for got, want in zip(doc["runs"], first["runs"], strict=True):
            assert _close(got, want), (arch, want["scenario"], want["controller"], want["seed"])


@pytest.mark.slow
@pytest.mark.parametrize(
    "want",
    GOLDEN["runs"],
    ids=[f"s{r['paper_scenario']}-{r['controller']}-seed{r['seed']}" for r in GOLDEN["runs"]],
)
def test_run_json_is_unchanged(want):
    code, got = _run_json(want["paper_scenario"], want["controller"], want["seed"])
    assert code == want["exit"]
    for key, value in want.items():
        if key in ("paper_scenario", "exit"):
            continue
        if EXACT:
            assert got[key] == value, key  # exact: floats survive JSON bit for bit
        else:
            assert _close(got[key], value), (key, ARCH)


@pytest.mark.slow
@pytest.mark.parametrize(
    "want",
    GOLDEN["arrays"],
    ids=[f"s{r['paper_scenario']}-{r['controller']}" for r in GOLDEN["arrays"]],
)
def test_logged_arrays_are_unchanged(want):
    if not EXACT:
        pytest.skip(
            f"no golden digests for OpenBLAS architecture {ARCH!r} with numpy SIMD level "
            f"{SIMD!r} (recorded: {', '.join(RECORDS)}); record them with `python "
            "tests/test_golden.py --record`"
        )
    assert _arrays_digest(want) == (want["log_sha256"], want["metrics_sha256"])


def record(path: Path) -> None:
    """Record this machine's golden values (the same runs as the first record) into ``path``."""
    first = json.loads(FIRST.read_text())
    runs = []
    for want in first["runs"]:
        code, got = _run_json(want["paper_scenario"], want["controller"], want["seed"])
        runs.append(
            {"paper_scenario": want["paper_scenario"], "exit": code}
            | {k: got[k] for k in want if k not in ("paper_scenario", "exit")}
        )
    arrays = []
    for want in first["arrays"]:
        log, metrics = _arrays_digest(want)
        keep = {k: want[k] for k in ("paper_scenario", "controller", "seeds")}
        arrays.append(keep | {"log_sha256": log, "metrics_sha256": metrics})
    doc = {"blas_architecture": ARCH, "numpy_simd": SIMD, "runs": runs, "arrays": arrays}
    path.write_text(json.dumps(doc, indent=1) + "\n")


if __name__ == "__main__":
    parser = argparse.ArgumentParser(
        description="Record the golden values of this machine's "
        "OpenBLAS architecture (set OPENBLAS_CORETYPE to choose one)."
    )
    parser.add_argument("--record", action="store_true", help="write the record")
    args = parser.parse_args()
    if not args.record:
        parser.error("nothing to do: pass --record")
    target = DATA / f"golden_paper_runs.{ARCH}.{SIMD}.json"
    record(target)
    print(f"wrote {target} (OPENBLAS_CORETYPE={os.environ.get('OPENBLAS_CORETYPE', 'unset')})")

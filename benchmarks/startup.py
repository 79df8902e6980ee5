"""How long ``quadftc`` takes to start: ``quadftc --help``, ``quadftc gcs --help`` and one ground
station command (``gcs status`` against a closed loopback port with ``--timeout 0.2``, so it
waits 0.2 s for a heartbeat that never comes and exits with 3).

Each command runs as a fresh ``python -m ground_station.cli`` process, ``--runs`` times after
one untimed warm-up (which writes the bytecode caches; ``PYTHONDONTWRITEBYTECODE`` is cleared
for the children, as a user's shell has it). Wall time and CPU time (user + system, of the child
alone) are reported as medians; CPU time is the steadier figure on a loaded machine.

``--before REV`` also measures the tree of git revision REV (extracted with ``git archive`` into
a temporary folder; the repository is not touched), the two trees' runs interleaved so that both
see the same load, and prints the ratio of the medians. Both use one temporary cache folder
(``QUADFTC_CACHE_DIR``), so that the other tree's sources never evict this tree's numba cache.

Usage: ``python benchmarks/startup.py [--runs 7] [--before REV] [--json]``.
"""

from __future__ import annotations

import argparse
import json
import os
import statistics
import subprocess
import sys
import tempfile
import time
from pathlib import Path

ROOT = Path(__file__).resolve().parents[1]
sys.path.insert(0, str(ROOT))

from link.udp import free_port  # noqa: E402

TIMEOUT_S = 0.2


def commands(port: int) -> dict[str, list[str]]:
    """The timed command lines (after ``python -m ground_station.cli``), by label."""
    return {
        "quadftc --help": ["--help"],
        "quadftc gcs --help": ["gcs", "--help"],
        f"quadftc gcs status (closed port, --timeout {TIMEOUT_S:g})": [
            "gcs", "status", "--url", f"udp://127.0.0.1:{port}", "--timeout", f"{TIMEOUT_S:g}",
        ],
    }  # fmt: skip


def run_once(tree: Path, argv: list[str], env: dict[str, str]) -> tuple[float, float, int]:
    """(wall s, CPU s of the child, exit code) of one ``python -m ground_station.cli argv``."""
    t0 = time.perf_counter()
    proc = subprocess.Popen(
        [sys.executable, "-m", "ground_station.cli", *argv],
        cwd=tree,
        env={**env, "PYTHONPATH": str(tree)},
        stdout=subprocess.DEVNULL,
        stderr=subprocess.DEVNULL,
    )
    _, status, usage = os.wait4(proc.pid, 0)
    wall = time.perf_counter() - t0
    proc.returncode = os.waitstatus_to_exitcode(status)
    return wall, usage.ru_utime + usage.ru_stime, proc.returncode


def extract(rev: str, into: Path) -> Path:
    """The tree of git revision ``rev`` in ``into`` (``git archive``; the checkout is untouched)."""
    archive = subprocess.run(
        ["git", "archive", "--format=tar", rev], cwd=ROOT, capture_output=True, check=True
    ).stdout
    into.mkdir(parents=True, exist_ok=True)
    subprocess.run(["tar", "-x", "-C", str(into)], input=archive, check=True)
    return into


def measure(trees: dict[str, Path], runs: int, env: dict[str, str]) -> dict:
    port = free_port()  # bound by nobody: the ground station listens there and hears nothing
    out: dict = {}
    for label, argv in commands(port).items():
        samples: dict[str, dict[str, list[float]]] = {t: {"wall": [], "cpu": []} for t in trees}
        codes: dict[str, int] = {}
        for name, tree in trees.items():
            codes[name] = run_once(tree, argv, env)[2]  # warm-up: bytecode, generated dialect
        for _ in range(runs):
            for name, tree in trees.items():  # interleaved: both trees see the same load
                wall, cpu, _ = run_once(tree, argv, env)
                samples[name]["wall"].append(wall)
                samples[name]["cpu"].append(cpu)
        out[label] = {
            name: {
                "wall_median_s": statistics.median(s["wall"]),
                "cpu_median_s": statistics.median(s["cpu"]),
                "wall_s": s["wall"],
                "exit": codes[name],
            }
            for name, s in samples.items()
        }
    return out


def main() -> int:
    ap = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    ap.add_argument("--runs", type=int, default=7, help="timed runs per command and tree")
    ap.add_argument("--before", metavar="REV", help="also measure git revision REV's tree")
    ap.add_argument("--json", action="store_true", help="print one JSON object")
    args = ap.parse_args()
    with tempfile.TemporaryDirectory(prefix="quadftc-startup-") as tmp:
        env = {k: v for k, v in os.environ.items() if k != "PYTHONDONTWRITEBYTECODE"}
        env["QUADFTC_CACHE_DIR"] = str(Path(tmp) / "cache")
        trees = {"this tree": ROOT}
        if args.before:
            trees = {f"before ({args.before})": extract(args.before, Path(tmp)), **trees}
        results = measure(trees, max(args.runs, 1), env)
    load = os.getloadavg()[0] if hasattr(os, "getloadavg") else None
    report = {
        "runs": args.runs,
        "cpus": os.cpu_count(),
        "load_1min": load,
        "python": sys.version.split()[0],
        "results": results,
    }
    if args.json:
        print(json.dumps(report, indent=2))
        return 0
    print(
        f"{args.runs} runs per command and tree, medians; {os.cpu_count()} cores, 1-minute load "
        f"{load:.1f}, Python {report['python']}"
    )
    for label, by_tree in results.items():
        print(f"\n{label}")
        for name, r in by_tree.items():
            print(
                f"  {name:24} wall {r['wall_median_s']:6.2f} s   cpu {r['cpu_median_s']:6.2f} s"
                f"   (exit {r['exit']})"
            )
        if len(by_tree) == 2:
            before, after = by_tree.values()
            print(
                f"  {'ratio before / after':24} wall "
                f"{before['wall_median_s'] / after['wall_median_s']:6.1f}     cpu "
                f"{before['cpu_median_s'] / after['cpu_median_s']:6.1f}"
            )
    return 0


if __name__ == "__main__":
    sys.exit(main())

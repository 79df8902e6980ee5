"""Vehicle processes for the end-to-end tests: ``python -m firmware_sim`` of this checkout, its
output discarded, and a bounded stop. Each test file passes the links it wants (loopback, free
ports)."""

from __future__ import annotations

import os
import subprocess
import sys
from pathlib import Path

ROOT = Path(__file__).resolve().parents[1]


def start_vehicle(*args: str, speed: str, log: Path | None = None) -> subprocess.Popen:
    """``python -m firmware_sim --speed SPEED ARGS`` (and ``--log LOG``), unbuffered."""
    cmd = [sys.executable, "-m", "firmware_sim", "--speed", speed, *args]
    if log is not None:
        cmd += ["--log", str(log)]
    env = {**os.environ, "PYTHONUNBUFFERED": "1"}
    return subprocess.Popen(
        cmd, cwd=ROOT, env=env, stdout=subprocess.DEVNULL, stderr=subprocess.DEVNULL
    )


def stop_process(p: subprocess.Popen) -> int | None:
    """SIGTERM, then SIGKILL after 10 s; the exit code."""
    if p.poll() is None:
        p.terminate()
        try:
            p.wait(10)
        except subprocess.TimeoutExpired:
            p.kill()
            p.wait(5)
    return p.returncode

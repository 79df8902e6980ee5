"""Vehicle processes for the end-to-end tests: ``python -m firmware_sim`` of this checkout, its
output discarded, a bounded stop, and the heartbeats of a fleet heard on a ground-station port.
Each test file passes the links it wants (loopback, free ports)."""

from __future__ import annotations

import os
import subprocess
import sys
import time
from pathlib import Path

from ground_station.gcs.fleet import UdpFleet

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


def heartbeats(port: int, seconds: float) -> dict[str, object]:
    """The latest HEARTBEAT of every vehicle heard on loopback ``port`` within ``seconds``, by
    system id (as a string)."""
    state: dict[str, dict] = {}
    listener = UdpFleet(("127.0.0.1", port), 190)
    try:
        end = time.monotonic() + seconds
        while time.monotonic() < end:
            listener.poll(state, 0.05)
    finally:
        listener.close()
    return {v: st["HEARTBEAT"] for v, st in state.items() if "HEARTBEAT" in st}

"""Real-time benchmark of the vehicle: pacing, CPU, telemetry latency and start-up time.

Starts ``python -m firmware_sim --speed SPEED --log DIR`` as a subprocess on free loopback ports,
receives every stream with a pymavlink client for ``--duration`` seconds of wall time (sending a
GCS heartbeat at 1 Hz), stops the vehicle with SIGTERM and reports:

* ``rtf``, ``lateness_p50_us``, ``lateness_p99_us``, ``lateness_max_us``, ``overruns``,
  ``cpu_percent``: the vehicle's own whole-run loop statistics (its ``events.jsonl`` "stop"
  record); ``drift_ms``: simulated time minus wall time over the run (0 = no drift);
* ``latency_p50_us``, ``latency_p99_us``: telemetry latency, from the end of the step that
  produced an ATTITUDE sample (the ``wall_unix`` column of the state log at tick
  ``k = time_boot_ms``) to that message's arrival at the client (same machine, same clock);
* ``startup_s``: process start to the first HEARTBEAT at the client;
* ``messages_per_s``: messages received per second; ``client_dropped``: sequence gaps seen.

With ``--rerun``, a ground station (``quadftc gcs watch``) listens on the vehicle's API link,
alternately without and with ``--rerun FILE.rrd``, ``--rerun-pairs`` times each for
``--rerun-window`` seconds (measured from a second after its first display line; the vehicle
flies on until they are done); the figures then add the medians ``watch_cpu_percent`` and
``watch_rerun_cpu_percent``, ``rerun_cost_percent`` (the median of the pairs' differences, in
percent of one core), each window's figure and the recording's bytes per second.

``--qgc``: after the first heartbeat the client sends QGroundControl's connect traffic
(PROTOCOL_VERSION, AUTOPILOT_VERSION and COMPONENT_METADATA requests, the whole parameter
list, the mission, fence and rally downloads, GET_MESSAGE_INTERVAL) and asks for our own
QFTC_* messages too (a SET_MESSAGE_INTERVAL of QFTC_FAULT_ESTIMATE), so every stream is on.

Usage: ``python benchmarks/realtime.py [--duration 60] [--speed 1] [--rerun] [--qgc] [--json]``.
"""

from __future__ import annotations

import argparse
import json
import os
import signal
import socket
import statistics
import subprocess
import sys
import tempfile
import threading
import time
from pathlib import Path
from typing import Any

import numpy as np

ROOT = Path(__file__).resolve().parents[1]
sys.path.insert(0, str(ROOT))

from pymavlink import mavutil  # noqa: E402  (sets MAVLINK20 before mavutil)

from firmware_sim.vehicle.statelog import read_state_log  # noqa: E402
from link import dialect  # noqa: E402
from link.processes import stop_process  # noqa: E402


def _free_port() -> int:
    s = socket.socket(socket.AF_INET, socket.SOCK_DGRAM)
    s.bind(("127.0.0.1", 0))
    p = s.getsockname()[1]
    s.close()
    return int(p)


def _cpu_s(pid: int) -> float:
    """User + system CPU time of a process so far [s] (Linux /proc)."""
    fields = Path(f"/proc/{pid}/stat").read_text().rsplit(")", 1)[1].split()
    return (int(fields[11]) + int(fields[12])) / os.sysconf("SC_CLK_TCK")


def _watch(api_port: int, window_s: float, rrd: Path | None) -> float:
    """CPU of ``quadftc gcs watch`` on the API link over ``window_s`` [% of one core], measured
    from one second after its first display line (it is connected, and Rerun's sink is open)."""
    cmd = [sys.executable, "-m", "ground_station.gcs", "watch", "--url",
           f"udp://127.0.0.1:{api_port}", "--timeout", "60", "--duration",
           str(window_s + 5)]  # fmt: skip
    if rrd is not None:
        cmd += ["--rerun", str(rrd)]
    p = subprocess.Popen(
        cmd, cwd=ROOT, stdout=subprocess.PIPE, stderr=subprocess.DEVNULL, text=True,
        env={**os.environ, "PYTHONUNBUFFERED": "1"},
    )  # fmt: skip
    try:
        if not p.stdout.readline():
            raise RuntimeError(f"gcs watch ended before showing anything: {cmd}")
        time.sleep(1.0)
        c0, t0 = _cpu_s(p.pid), time.perf_counter()
        time.sleep(window_s)
        c1, t1 = _cpu_s(p.pid), time.perf_counter()
    finally:
        stop_process(p, 15.0)
    return 100.0 * (c1 - c0) / (t1 - t0)


def _measure_rerun(
    api_port: int, pairs: int, window_s: float, folder: Path, out: dict[str, float]
) -> None:
    """``pairs`` windows of gcs watch without and with ``--rerun FILE.rrd``, alternating (so
    that a change of the machine's load falls on both); medians and the median difference."""
    plain, with_rerun, sizes = [], [], []
    for i in range(pairs):
        plain.append(_watch(api_port, window_s, None))
        rrd = folder / f"watch{i}.rrd"
        with_rerun.append(_watch(api_port, window_s, rrd))
        sizes.append(rrd.stat().st_size if rrd.exists() else 0)
    out["watch_cpu_percent"] = statistics.median(plain)
    out["watch_rerun_cpu_percent"] = statistics.median(with_rerun)
    out["rerun_cost_percent"] = statistics.median(
        [b - a for a, b in zip(plain, with_rerun, strict=True)]
    )
    out["rerun_pairs"] = pairs
    out["rerun_window_s"] = window_s
    out["rrd_bytes_per_s"] = statistics.median(sizes) / window_s
    out["watch_cpu_percent_each"] = plain  # type: ignore[assignment]
    out["watch_rerun_cpu_percent_each"] = with_rerun  # type: ignore[assignment]


def qgc_connect(conn: Any) -> None:
    """QGroundControl's connect requests (InitialConnectStateMachine, ParameterManager,
    PlanManager), then our messages asked for: every stream on."""
    mav = conn.mav
    for mid in (
        dialect.MAVLINK_MSG_ID_PROTOCOL_VERSION,
        dialect.MAVLINK_MSG_ID_AUTOPILOT_VERSION,
        dialect.MAVLINK_MSG_ID_COMPONENT_METADATA,
    ):
        mav.command_long_send(1, 1, dialect.MAV_CMD_REQUEST_MESSAGE, 0, mid, 0, 0, 0, 0, 0, 0)
    mav.command_long_send(1, 1, dialect.MAV_CMD_REQUEST_PROTOCOL_VERSION, 0, 0, 0, 0, 0, 0, 0, 0)
    mav.param_request_list_send(1, 1)
    for mtype in (
        dialect.MAV_MISSION_TYPE_MISSION,
        dialect.MAV_MISSION_TYPE_FENCE,
        dialect.MAV_MISSION_TYPE_RALLY,
    ):
        mav.mission_request_list_send(1, 1, mtype)
    mav.command_long_send(
        1, 1, dialect.MAV_CMD_GET_MESSAGE_INTERVAL, 0, dialect.MAVLINK_MSG_ID_ATTITUDE,
        0, 0, 0, 0, 0, 0,
    )  # fmt: skip
    # QFTC_FAULT_ESTIMATE at 50 Hz: turns our messages on
    mav.command_long_send(
        1, 1, dialect.MAV_CMD_SET_MESSAGE_INTERVAL, 0, dialect.MAVLINK_MSG_ID_QFTC_FAULT_ESTIMATE,
        20000, 0, 0, 0, 0, 0,
    )  # fmt: skip


def run(
    duration_s: float,
    speed: str = "1",
    rt_priority: int = 0,
    rerun: bool = False,
    rerun_pairs: int = 3,
    rerun_window_s: float = 10.0,
    qgc: bool = False,
) -> dict[str, float]:
    """Run the benchmark; returns the figures (see the module docstring)."""
    port = _free_port()
    api_port = _free_port()
    conn = mavutil.mavlink_connection(
        f"udpin:127.0.0.1:{port}", source_system=255, source_component=190
    )
    with tempfile.TemporaryDirectory(prefix="qftc-rt-") as tmp:
        t_start = time.time()
        proc = subprocess.Popen(
            [
                sys.executable,
                "-m",
                "firmware_sim",
                "--speed",
                speed,
                "--gcs-udp",
                f"127.0.0.1:{port}",
                "--bind-gcs",
                "0",
                *(
                    ("--api-udp", f"127.0.0.1:{api_port}", "--bind-api", "0")
                    if rerun
                    else ("--no-api",)
                ),
                "--log",
                tmp,
            ],
            cwd=ROOT,
            stdout=subprocess.PIPE,
            stderr=subprocess.PIPE,
            text=True,
            env={**os.environ, "PYTHONUNBUFFERED": "1"},
        )
        startup = None
        arrivals: list[tuple[int, float]] = []
        n_msgs = 0
        last_hb = 0.0
        t_end = None
        watch: dict[str, float] = {}
        watcher = None
        if rerun:  # the ground stations run one after the other, beside this client
            watcher = threading.Thread(
                target=_measure_rerun,
                args=(api_port, rerun_pairs, rerun_window_s, Path(tmp), watch),
            )
        try:
            while True:
                m = conn.recv_match(blocking=True, timeout=0.05)
                now = time.time()
                if m is not None:
                    n_msgs += 1
                    typ = m.get_type()
                    if typ == "HEARTBEAT" and startup is None and m.get_srcSystem() == 1:
                        startup = now - t_start
                        t_end = now + duration_s
                        if watcher is not None:
                            watcher.start()
                        if qgc:
                            conn.mav.heartbeat_send(6, 8, 0, 0, 4)
                            qgc_connect(conn)
                    elif typ == "ATTITUDE":
                        arrivals.append((int(m.time_boot_ms), now))
                if now - last_hb > 1.0 and startup is not None:
                    conn.mav.heartbeat_send(6, 8, 0, 0, 4)
                    last_hb = now
                if t_end is None and now - t_start > 300:  # a first start compiles the kernels
                    raise RuntimeError("no heartbeat from the vehicle within 300 s")
                if t_end is not None and now >= t_end:
                    if watcher is None or not watcher.is_alive():  # the vehicle flies on
                        t_stop = now
                        break
        finally:
            proc.send_signal(signal.SIGTERM)
            _out, err = proc.communicate(timeout=15)
            dropped = 0
            try:
                dropped = int(conn.mav_loss)
            except AttributeError:
                pass
            conn.close()
        if watcher is not None:
            watcher.join()
        if proc.returncode != 0:
            raise RuntimeError(f"vehicle exited with {proc.returncode}: {err}")
        stop = {}
        for line in (Path(tmp) / "events.jsonl").read_text().splitlines():
            rec = json.loads(line)
            if rec.get("event") == "stop":
                stop = rec
        log = read_state_log(Path(tmp) / "state.bin")
        k = log["k"].astype(np.int64)
        wall = log["wall_unix"]
        idx = {int(v): i for i, v in enumerate(k)}
        lat = np.array([t - wall[idx[ms]] for ms, t in arrivals if ms in idx]) * 1e6
    if lat.size == 0:
        lat = np.array([np.nan])
    return {
        "rtf": stop.get("rtf", float("nan")),
        "lateness_p50_us": stop.get("lateness_p50_us", float("nan")),
        "lateness_p99_us": stop.get("lateness_p99_us", float("nan")),
        "lateness_max_us": stop.get("lateness_max_us", float("nan")),
        "overruns": stop.get("overruns", -1),
        "cpu_percent": stop.get("cpu_percent", float("nan")),
        "drift_ms": (
            stop.get("ticks", 0) * 1e-3 / float(speed if speed != "max" else 1)
            - stop.get("wall_s", 0.0)
        )
        * 1e3
        if speed != "max"
        else float("nan"),
        "latency_p50_us": float(np.percentile(lat, 50)),
        "latency_p99_us": float(np.percentile(lat, 99)),
        "startup_s": float(startup) if startup is not None else float("nan"),
        "messages_per_s": n_msgs / (t_stop - t_start - startup),
        "client_dropped": dropped,
        "duration_s": duration_s,
        "speed": speed,
        "rt_priority": rt_priority,
        **watch,
        "qgc": qgc,
    }


def main(argv: list[str] | None = None) -> int:
    p = argparse.ArgumentParser(description=__doc__.split("\n")[0])
    p.add_argument("--duration", type=float, default=60.0, help="wall seconds (default 60)")
    p.add_argument("--speed", default="1", help="vehicle --speed (default 1)")
    p.add_argument("--rt-priority", type=int, default=0, help="vehicle --rt-priority (default 0)")
    p.add_argument("--rerun", action="store_true", help="measure gcs watch --rerun's CPU cost")
    p.add_argument("--rerun-pairs", type=int, default=3, help="--rerun: window pairs (default 3)")
    p.add_argument("--rerun-window", type=float, default=10.0, help="--rerun: window [s] (10)")
    p.add_argument("--qgc", action="store_true", help="QGC's connect traffic, every stream on")
    p.add_argument("--json", action="store_true", help="print JSON only")
    a = p.parse_args(argv)
    res = run(a.duration, a.speed, a.rt_priority, a.rerun, a.rerun_pairs, a.rerun_window, qgc=a.qgc)
    if a.json:
        print(json.dumps(res))
    else:
        for k, v in res.items():
            print(f"{k:18} {v}")
    return 0


if __name__ == "__main__":
    sys.exit(main())

"""Real-time benchmark of the swarm: N vehicles in one process, every ground-station stream
received by one client.

For each ``--count`` N, starts ``quadftc swarm --count N --speed SPEED --stats FILE`` with every
GCS link sending to a free loopback port, where this script receives every datagram for
``--duration`` seconds of wall time (it reads the MAVLink 2 frame headers, and the
``time_boot_ms`` of each ATTITUDE, without checking CRCs, so that the client keeps up with tens
of thousands of messages a second), then stops the swarm with SIGTERM and reports:

* ``vehicles``; ``rtf``, ``lateness_p50_us``, ``lateness_p99_us``, ``lateness_max_us``,
  ``overruns``, ``cpu_percent``: the swarm's whole-run loop figures (its ``--stats`` summary);
  ``kernel_percent``: its kernel calls' wall time, in percent of the run's;
* ``msgs_per_s``: messages received per second, all vehicles; ``heard``: vehicles heard;
* ``latency_p99_us`` (and p50): from the deadline of the logic tick that produced an ATTITUDE
  sample (the ``--stats`` start record gives the pacing origin) to its arrival, same clock;
* ``rss_mb``: the swarm's resident memory at the end.

``--find-max`` doubles N from the first count, then bisects, for the largest N that holds the
targets (RTF 1.000 +- 0.001, lateness p99 at most 1 ms, no overrun). ``--low-rate`` passes the
swarm's flag. ``--soak`` prints the swarm's per-second records summed up per minute instead.

Usage: ``python benchmarks/swarm.py [--count 10 100] [--duration 60] [--low-rate] [--json]``.
"""

from __future__ import annotations

import argparse
import json
import os
import platform
import socket
import struct
import subprocess
import sys
import tempfile
import time
from pathlib import Path
from typing import Any

import numpy as np

ROOT = Path(__file__).resolve().parents[1]
sys.path.insert(0, str(ROOT))

from link.dialect import MAVLINK_MSG_ID_ATTITUDE  # noqa: E402
from link.processes import stop_process  # noqa: E402

#: a free block of PX4 instances, away from PX4's own 0.. (ports 18570+i, 14580+i)
FIRST_INSTANCE = 0
TARGET_RTF_TOL = 0.001
TARGET_P99_US = 1000.0


def free_port() -> int:
    s = socket.socket(socket.AF_INET, socket.SOCK_DGRAM)
    s.bind(("127.0.0.1", 0))
    port = s.getsockname()[1]
    s.close()
    return port


def read_stats(path: Path) -> list[dict[str, Any]]:
    if not path.exists():
        return []
    return [json.loads(line) for line in path.read_text().splitlines() if line.strip()]


def receive(sock: socket.socket, seconds: float, start: dict[str, Any]):
    """Count every frame until ``seconds`` pass, and each ATTITUDE's latency from the deadline
    of its logic tick (``start``: the swarm's start record, with ``dt`` and ``n`` added).
    Returns (messages, sysids heard, latencies [us])."""
    n_msgs = 0
    heard: set[int] = set()
    lat: list[float] = []
    end = time.time() + seconds
    sock.settimeout(0.2)
    unpack_ms = struct.Struct("<I").unpack_from
    while time.time() < end:
        try:
            data = sock.recv(65536)
        except TimeoutError:
            continue
        now = time.time()
        i = 0
        while i + 12 <= len(data) and data[i] == 0xFD:
            plen, iflags, sysid = data[i + 1], data[i + 2], data[i + 5]
            msgid = data[i + 7] | data[i + 8] << 8 | data[i + 9] << 16
            n_msgs += 1
            heard.add(sysid)
            if msgid == MAVLINK_MSG_ID_ATTITUDE and plen >= 4:
                (t_ms,) = unpack_ms(data, i + 10)
                k = round(t_ms * 1e-3 / start["dt"])
                m = (k - start["k0"]) / start["n"] - 1
                if m >= 0:
                    lat.append((now - (start["t0_unix"] + m * start["period_s"])) * 1e6)
            i += 12 + plen + (13 if iflags & 1 else 0)
    return n_msgs, heard, lat


def run_once(count: int, args: argparse.Namespace) -> dict[str, Any]:
    """One swarm of ``count`` vehicles for ``args.duration`` s; its figures."""
    with tempfile.TemporaryDirectory() as tmp:
        stats = Path(tmp) / "stats.jsonl"
        port = free_port()
        sock = socket.socket(socket.AF_INET, socket.SOCK_DGRAM)
        sock.setsockopt(socket.SOL_SOCKET, socket.SO_RCVBUF, 8 << 20)
        sock.bind(("127.0.0.1", port))
        cmd = [
            sys.executable, "-m", "ground_station.cli", "swarm", "--count", str(count),
            "--speed", str(args.speed), "--gcs-udp", f"127.0.0.1:{port}",
            "--first-instance", str(args.first_instance), "--stats", str(stats),
            "--logic-hz", str(args.logic_hz),
        ]  # fmt: skip
        cmd += (["--low-rate"] if args.low_rate else []) + (["--no-api"] if args.no_api else [])
        env = {**os.environ, "PYTHONUNBUFFERED": "1"}
        proc = subprocess.Popen(
            cmd, cwd=ROOT, env=env, stdout=subprocess.DEVNULL, stderr=subprocess.PIPE
        )
        try:
            # the start record: the swarm is built, bound and flying
            t_end = time.time() + 120
            start = None
            while start is None and time.time() < t_end and proc.poll() is None:
                recs = [r for r in read_stats(stats) if r["kind"] == "start"]
                start = recs[0] if recs else None
                time.sleep(0.1)
            if start is None:
                raise RuntimeError(f"the swarm did not start: {proc.stderr.read().decode()}")
            start = {**start, "dt": 0.001, "n": 1000 // args.logic_hz}
            receive(sock, 2.0, start)  # settle: the first seconds' backlog
            t0 = time.time()
            n_msgs, heard, lat = receive(sock, args.duration, start)
            wall = time.time() - t0
        finally:
            stop_process(proc, 30.0)
            sock.close()
        recs = read_stats(stats)
    summary = next((r for r in recs if r["kind"] == "summary"), None)
    if summary is None:
        raise RuntimeError(f"no summary from the swarm of {count} (exit {proc.returncode})")
    lat_arr = np.asarray(lat) if lat else np.zeros(1)
    return {
        "vehicles": count,
        "heard": len(heard),
        "rtf": summary["rtf"],
        "lateness_p50_us": summary["lateness_p50_us"],
        "lateness_p99_us": summary["lateness_p99_us"],
        "lateness_max_us": summary["lateness_max_us"],
        "overruns": summary["overruns"],
        "cpu_percent": summary["cpu_percent"],
        "kernel_percent": summary.get("kernel_percent"),
        "msgs_per_s": n_msgs / wall,
        "latency_p50_us": float(np.percentile(lat_arr, 50)),
        "latency_p99_us": float(np.percentile(lat_arr, 99)),
        "rss_mb": summary["rss_mb"],
        "low_rate": args.low_rate,
        "logic_hz": args.logic_hz,
        "api_links": not args.no_api,
        "minutes": _per_minute(recs) if args.soak else None,
    }


def _per_minute(recs: list[dict[str, Any]]) -> list[dict[str, float]]:
    """The swarm's per-second windows, one row a minute: the worst RTF deviation, the worst
    lateness p99 and max, the overruns so far and the resident memory at the minute's end."""
    wins = [r for r in recs if r["kind"] == "window"]
    out = []
    for i in range(0, len(wins), 60):
        chunk = wins[i : i + 60]
        out.append(
            {
                "minute": i // 60 + 1,
                "rtf_min": min(w["rtf"] for w in chunk),
                "rtf_max": max(w["rtf"] for w in chunk),
                "lateness_p99_us_max": max(w["lateness_p99_us"] for w in chunk),
                "lateness_max_us": max(w["lateness_max_us"] for w in chunk),
                "overruns": chunk[-1]["overruns"],
                "rss_mb": chunk[-1]["rss_mb"],
            }
        )
    return out


def holds(res: dict[str, Any]) -> bool:
    """The targets: RTF 1.000 +- 0.001, lateness p99 at most 1 ms, no overrun, all heard."""
    return (
        abs(res["rtf"] - 1.0) <= TARGET_RTF_TOL
        and res["lateness_p99_us"] <= TARGET_P99_US
        and res["overruns"] == 0
        and res["heard"] == res["vehicles"]
    )


def find_max(args: argparse.Namespace, out: list[dict[str, Any]]) -> int:
    """The largest N that holds the targets: doubling from the first count, then bisecting."""
    lo, hi, n = 0, None, args.count[0]
    while hi is None or hi - lo > max(1, lo // 20):
        res = run_once(n, args)
        res["holds"] = holds(res)
        out.append(res)
        print(_line(res), file=sys.stderr, flush=True)
        if res["holds"]:
            lo = n
        else:
            hi = n
        n = 2 * n if hi is None else (lo + hi) // 2
        if n > 250 - args.first_instance:
            break
    return lo


def _line(r: dict[str, Any]) -> str:
    return (
        f"N={r['vehicles']:4d} heard {r['heard']:4d} rtf {r['rtf']:.4f} lateness p50 "
        f"{r['lateness_p50_us']:.0f} p99 {r['lateness_p99_us']:.0f} max "
        f"{r['lateness_max_us']:.0f} us, overruns {r['overruns']}, cpu {r['cpu_percent']:.0f} % "
        f"(kernel {r['kernel_percent'] or 0:.0f} %), "
        f"{r['msgs_per_s']:.0f} msg/s, latency p99 {r['latency_p99_us']:.0f} us, "
        f"rss {r['rss_mb']:.0f} MB" + ("" if r.get("holds", True) else "  (misses)")
    )


def main(argv: list[str] | None = None) -> int:
    p = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    p.add_argument("--count", type=int, nargs="+", default=[10, 100])
    p.add_argument("--duration", type=float, default=60.0, help="wall seconds per run")
    p.add_argument("--speed", default="1")
    p.add_argument("--logic-hz", type=int, default=50)
    p.add_argument("--low-rate", action="store_true")
    p.add_argument("--no-api", action="store_true", help="the swarm's --no-api (GCS links only)")
    p.add_argument("--first-instance", type=int, default=FIRST_INSTANCE)
    p.add_argument("--find-max", action="store_true")
    p.add_argument("--soak", action="store_true", help="also a per-minute table of the run")
    p.add_argument("--json", action="store_true")
    args = p.parse_args(argv)
    runs: list[dict[str, Any]] = []
    result: dict[str, Any] = {
        "machine": platform.machine(),
        "processor": _cpu_model(),
        "cpus": os.cpu_count(),
        "load_average_before": os.getloadavg(),
        "duration_s": args.duration,
        "low_rate": args.low_rate,
        "runs": runs,
    }
    if args.find_max:
        result["largest_n"] = find_max(args, runs)
    else:
        for n in args.count:
            res = run_once(n, args)
            res["holds"] = holds(res)
            runs.append(res)
            print(_line(res), file=sys.stderr, flush=True)
    result["load_average_after"] = os.getloadavg()
    if args.json:
        print(json.dumps(result, indent=2))
    else:
        for r in runs:
            print(_line(r))
            for row in r["minutes"] or []:
                print(f"  {row}")
        if "largest_n" in result:
            print(f"largest N holding the targets: {result['largest_n']}")
    return 0


def _cpu_model() -> str:
    try:
        for line in Path("/proc/cpuinfo").read_text().splitlines():
            if line.startswith("model name"):
                return line.split(":", 1)[1].strip()
    except OSError:
        pass
    return platform.processor()


if __name__ == "__main__":
    raise SystemExit(main())

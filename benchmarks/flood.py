"""Flood benchmark: the vehicle's 1 kHz loop and its answers while its GCS port is flooded.

Starts ``python -m firmware_sim --speed SPEED --log DIR`` on free loopback ports, connects a
ground station (:class:`ground_station.client.Vehicle`, heartbeats at 1 Hz) to the GCS link,
arms and takes off to 2.5 m, then runs two phases of the same length in the same vehicle
process:

1. **unloaded**: real commands only (a ``hold`` mode command, a HOME_POSITION request, a
   PARAM_SET and a PARAM_REQUEST_READ, in turn, ``--cmd-hz`` a second);
2. **loaded**: the same real commands while a *separate process* (no shared GIL) sends
   ``--rate`` datagrams per second to the vehicle's GCS port for ``--duration`` seconds, at
   most ``--max-total`` datagrams: a mix of random junk, MAVLink 2 packets with a bad CRC,
   MAVLink 1 heartbeats of another vehicle, valid ATTITUDE packets from another system and
   valid COMMAND_LONGs
   addressed to another system (``--mix``).

Printed, per phase: the vehicle's loop figures from its ``events.jsonl`` ``loop_stats`` records
(the 1 s windows QFTC_LOOP_STATS also carries: rtf, lateness p50 = median of the window p50s,
p99 = median and worst window p99, max, overruns, CPU %), the real commands sent, the attempts
(retransmissions every 0.3 s included), answered and answered at the first attempt, the
largest height error against the reference; for the flood: the achieved rate, total sent, send
errors, the sender's CPU, the vehicle's receive totals (datagrams read, dropped when a receive
backlog overflowed, polls that hit the read cap) and the kernel's drops on the vehicle's socket
(``/proc/net/udp``).

Usage: ``python benchmarks/flood.py [--rate 20000] [--duration 30] [--json]``. Bounded: the
flood stops after ``--duration`` s or ``--max-total`` datagrams, whichever comes first, and the
whole run after about ``2 * duration + 30`` s.
"""

from __future__ import annotations

import argparse
import json
import os
import random
import re
import resource
import socket
import struct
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

from ground_station.demo import stop_vehicle  # noqa: E402

MIX_DEFAULT = "junk=40,badcrc=20,v1=10,other=20,foreign_cmd=10"


# ---- the sender (a separate process) ------------------------------------------------------
def _datagram_pool(mix: dict[str, float], seed: int, n: int = 4096) -> list[bytes]:
    """``n`` datagrams drawn from the mix (weights by kind), built once before the flood."""
    from pymavlink.generator.mavcrc import x25crc

    from link.codec import Codec
    from link.dialect import dialect

    mav = dialect()
    rng = random.Random(seed)
    other = Codec(200, 1)  # another vehicle's telemetry
    gcs2 = Codec(250, 190)  # another ground station commanding another system
    kinds = [k for k in mix if mix[k] > 0]
    weights = [mix[k] for k in kinds]
    pool: list[bytes] = []
    for i in range(n):
        kind = rng.choices(kinds, weights)[0]
        if kind == "junk":
            d = bytes(rng.getrandbits(8) for _ in range(rng.randint(8, 280)))
        elif kind == "badcrc":
            b = bytearray(other.encode(mav.MAVLink_attitude_message(i, 0.1, 0.2, 0.3, 0, 0, 0)))
            b[-1] ^= 0x5A
            d = bytes(b)
        elif kind == "v1":
            # a valid MAVLink 1 HEARTBEAT of another vehicle (accepted, as PX4 does; not a GCS
            # heartbeat, so it does not take the streams)
            body = bytes([9, i % 256, 201, 1, 0]) + struct.pack("<IBBBBB", 0, 2, 12, 0, 4, 3)
            crc = x25crc(body)
            crc.accumulate(bytes([mav.MAVLink_heartbeat_message.crc_extra]))
            d = b"\xfe" + body + struct.pack("<H", crc.crc)
        elif kind == "other":
            d = other.encode(mav.MAVLink_attitude_message(i, 0.1, 0.2, 0.3, 0, 0, 0))
        elif kind == "foreign_cmd":
            d = gcs2.encode(mav.MAVLink_command_long_message(42, 1, 400, 0, 1, 0, 0, 0, 0, 0, 0))
        else:
            raise ValueError(f"--mix: unknown kind {kind!r}; expected {MIX_DEFAULT}")
        pool.append(d)
    return pool


def parse_mix(text: str) -> dict[str, float]:
    """``"junk=40,badcrc=20,..."`` -> {kind: weight}."""
    out: dict[str, float] = {}
    for part in text.split(","):
        k, _, v = part.partition("=")
        try:
            out[k.strip()] = float(v)
        except ValueError:
            raise ValueError(f"--mix: {part!r}: expected KIND=WEIGHT") from None
    return out


def sender(
    host: str, port: int, rate: float, duration: float, max_total: int, mix: str, seed: int
) -> dict[str, Any]:
    """Send ``rate`` datagrams/s to host:port for ``duration`` s (at most ``max_total``), paced
    in 1 ms batches by absolute deadlines. Returns what was sent."""
    pool = _datagram_pool(parse_mix(mix), seed)
    s = socket.socket(socket.AF_INET, socket.SOCK_DGRAM)
    s.bind(("127.0.0.1", 0))
    s.setblocking(False)
    addr = (host, port)
    sent = errors = 0
    nbytes = 0
    i = 0
    cpu0 = time.process_time()
    t0 = time.perf_counter()
    t_end = t0 + duration
    n_batch = 0
    while sent + errors < max_total:
        now = time.perf_counter()
        if now >= t_end:
            break
        n_batch += 1
        target = min(max_total, int((now - t0) * rate) + 1)
        owed = target - (sent + errors)
        for _ in range(int(owed)):
            d = pool[i % len(pool)]
            i += 1
            try:
                s.sendto(d, addr)
                sent += 1
                nbytes += len(d)
            except OSError:  # EAGAIN (buffer full), ECONNREFUSED (vehicle gone): count it
                errors += 1
        left = t0 + n_batch / 1000.0 - time.perf_counter()
        if left > 0:
            time.sleep(left)
    wall = time.perf_counter() - t0
    s.close()
    return {
        "sent": sent,
        "send_errors": errors,
        "bytes": nbytes,
        "wall_s": wall,
        "rate_per_s": sent / wall if wall > 0 else 0.0,
        "cpu_percent": 100.0 * (time.process_time() - cpu0) / wall if wall > 0 else 0.0,
        "t_start_unix": time.time() - wall,
    }


# ---- helpers ---------------------------------------------------------------------------------
def _free_port() -> int:
    s = socket.socket(socket.AF_INET, socket.SOCK_DGRAM)
    s.bind(("127.0.0.1", 0))
    p = s.getsockname()[1]
    s.close()
    return int(p)


def udp_socket_drops(port: int) -> int | None:
    """The kernel's receive drops on the UDP socket bound to 127.0.0.1:``port`` (/proc/net/udp
    ``drops`` column), or None when not on Linux or not found."""
    try:
        lines = Path("/proc/net/udp").read_text().splitlines()[1:]
    except OSError:
        return None
    want = f"0100007F:{port:04X}"
    for ln in lines:
        f = ln.split()
        if len(f) > 12 and f[1] == want:
            return int(f[-1])
    return None


def start_vehicle(
    gcs_port: int, log_dir: str, speed: str = "1", extra: tuple[str, ...] = ()
) -> tuple[subprocess.Popen[str], int, list[str]]:
    """Start the vehicle process; returns (process, its bound GCS port, its output lines so far
    and later: a thread keeps reading stdout and stderr into that list)."""
    proc = subprocess.Popen(
        [
            sys.executable,
            "-m",
            "firmware_sim",
            "--speed",
            speed,
            "--gcs-udp",
            f"127.0.0.1:{gcs_port}",
            "--bind-gcs",
            "0",
            "--no-api",
            "--log",
            log_dir,
            *extra,
        ],
        cwd=ROOT,
        stdout=subprocess.PIPE,
        stderr=subprocess.STDOUT,
        text=True,
        env={**os.environ, "PYTHONUNBUFFERED": "1"},
    )
    lines: list[str] = []
    bound: list[int] = []
    ready = threading.Event()

    def drain() -> None:
        assert proc.stdout is not None
        for ln in proc.stdout:
            lines.append(ln.rstrip("\n"))
            m = re.match(r"GCS\s+127\.0\.0\.1:(\d+)", ln)
            if m:
                bound.append(int(m.group(1)))
                ready.set()
        ready.set()

    threading.Thread(target=drain, daemon=True).start()
    if not ready.wait(120) or not bound:
        proc.kill()
        raise RuntimeError("the vehicle did not start: " + "\n".join(lines[-20:]))
    return proc, bound[0], lines


def read_events(log_dir: str | Path) -> list[dict[str, Any]]:
    out = []
    for ln in (Path(log_dir) / "events.jsonl").read_text().splitlines():
        try:
            out.append(json.loads(ln))
        except json.JSONDecodeError:
            pass
    return out


def phase_loop_stats(events: list[dict[str, Any]], t0: float, t1: float) -> dict[str, float]:
    """Aggregate the 1 s ``loop_stats`` windows that ended in [t0 + 1, t1] (wall, unix s)."""
    w = [e for e in events if e.get("event") == "loop_stats" and t0 + 1.0 <= e["wall_unix"] <= t1]
    if not w:
        return {"windows": 0}
    p50 = np.array([e["lateness_p50_us"] for e in w])
    p99 = np.array([e["lateness_p99_us"] for e in w])
    return {
        "windows": len(w),
        "rtf": float(np.mean([e["rtf"] for e in w])),
        "lateness_p50_us": float(np.median(p50)),
        "lateness_p99_us_median": float(np.median(p99)),
        "lateness_p99_us_worst": float(p99.max()),
        "lateness_max_us": float(max(e["lateness_max_us"] for e in w)),
        "overruns": int(w[-1]["overruns"] - w[0]["overruns"]),
        "cpu_percent": float(np.mean([e["cpu_percent"] for e in w])),
    }


class CommandRunner:
    """Real commands, in turn, ``hz`` a second, from the ground station ``v``; counts them
    (``first_attempt``: COMMAND_LONGs answered without a retransmission; the PARAM_SET and
    PARAM_REQUEST_READ are counted as answered or failed only)."""

    def __init__(self, v: Any, hz: float) -> None:
        self.v = v
        self.period = 1.0 / hz
        self.stats = {"sent": 0, "answered": 0, "first_attempt": 0, "attempts": 0, "failed": 0}
        self.errors: list[str] = []
        self._i = 0

    def one(self) -> None:
        v, st = self.v, self.stats
        kind = self._i % 4
        self._i += 1
        a0 = v.stats["command_attempts"]
        st["sent"] += 1
        try:
            if kind == 0:
                v.command(176, 1, 4, 3, timeout=10.0, name="hold")  # AUTO.LOITER (no change)
                attempts = v.stats["command_attempts"] - a0
            elif kind == 1:
                v.command(512, 242, timeout=10.0)  # request HOME_POSITION
                attempts = v.stats["command_attempts"] - a0
            elif kind == 2:
                v.param_set("MPC_XY_CRUISE", 1.0 + 0.1 * (self._i % 3), timeout=10.0)
                attempts = 1
            else:
                v.param_get("MIS_TAKEOFF_ALT", timeout=10.0)
                attempts = 1
            st["answered"] += 1
            st["attempts"] += attempts
            st["first_attempt"] += attempts <= 1
        except Exception as e:  # a timeout or refusal: counted, the run goes on
            st["failed"] += 1
            self.errors.append(repr(e)[:200])

    def run_for(self, seconds: float) -> None:
        end = time.monotonic() + seconds
        nxt = time.monotonic()
        while time.monotonic() < end:
            self.one()
            nxt += self.period
            time.sleep(max(0.0, min(nxt, end) - time.monotonic()))


def height_error(log_dir: str | Path, t0: float, t1: float) -> dict[str, float]:
    """Largest |z - z_ref| and the lowest height over the ticks that ended in [t0, t1]."""
    from firmware_sim.vehicle.statelog import read_state_log

    log = read_state_log(Path(log_dir) / "state.bin")
    sel = (log["wall_unix"] >= t0) & (log["wall_unix"] <= t1)
    if not sel.any():
        return {"ticks": 0}
    z = log["x"][sel, 10]
    zr = log["ref"][sel, 2]  # the reference row: position first (x, y, z)
    return {
        "ticks": int(sel.sum()),
        "max_abs_z_err_m": float(np.max(np.abs(z - zr))),
        "min_z_m": float(z.min()),
        "armed_all": bool(np.all(log["armed"][sel] == 1.0)),
    }


# ---- the benchmark ---------------------------------------------------------------------------
def run(
    rate: float = 20000.0,
    duration: float = 30.0,
    max_total: int | None = None,
    mix: str = MIX_DEFAULT,
    cmd_hz: float = 5.0,
    speed: str = "1",
    seed: int = 1,
    log_dir: str | None = None,
    unloaded_s: float | None = None,
    takeoff_m: float = 2.5,
) -> dict[str, Any]:
    """Run both phases (the unloaded one ``unloaded_s`` long, default ``duration``); returns
    the figures (see the module docstring)."""
    from ground_station.client import Vehicle

    if max_total is None:
        max_total = int(rate * duration * 1.05) + 1
    parse_mix(mix)
    tmpctx = tempfile.TemporaryDirectory(prefix="qftc-flood-") if log_dir is None else None
    tmp = log_dir or (tmpctx.name if tmpctx else "")
    port = _free_port()
    proc, vport, out_lines = start_vehicle(port, tmp, speed)
    res: dict[str, Any] = {"rate_asked": rate, "duration_s": duration, "max_total": max_total}
    v = None
    try:
        v = Vehicle.connect(f"udp://127.0.0.1:{port}", timeout=60.0)
        v.wait_ready(30.0)
        v.arm()
        v.takeoff(takeoff_m)
        v.wait_mode("AUTO.LOITER", timeout=30.0)
        time.sleep(1.0)
        # phase 1: unloaded
        runner = CommandRunner(v, cmd_hz)
        u0 = time.time()
        runner.run_for(duration if unloaded_s is None else unloaded_s)
        u1 = time.time()
        res["unloaded_commands"] = dict(runner.stats)
        # phase 2: loaded (the sender is another process)
        drops0 = udp_socket_drops(vport)
        runner = CommandRunner(v, cmd_hz)
        snd = subprocess.Popen(
            [
                sys.executable,
                str(Path(__file__).resolve()),
                "--sender",
                "127.0.0.1",
                str(vport),
                str(rate),
                str(duration),
                str(max_total),
                mix,
                str(seed),
            ],
            cwd=ROOT,
            stdout=subprocess.PIPE,
            text=True,
        )
        l0 = time.time()
        runner.run_for(duration)
        try:
            sout, _ = snd.communicate(timeout=duration + 30)
        except subprocess.TimeoutExpired:
            snd.kill()
            sout, _ = snd.communicate()
        l1 = time.time()
        drops1 = udp_socket_drops(vport)
        res["loaded_commands"] = dict(runner.stats)
        res["command_errors"] = runner.errors[:5]
        fl = json.loads(sout.strip().splitlines()[-1]) if sout.strip() else {}
        res["flood"] = fl
        res["kernel_drops"] = (
            None if drops0 is None or drops1 is None else int(drops1) - int(drops0)
        )
        time.sleep(1.5)  # one more loop_stats window after the flood
        res["still_armed"] = bool(v.armed)
        res["mode_after"] = v.mode
    finally:
        if v is not None:
            v.close()
        rc = stop_vehicle(proc)
    res["vehicle_exit"] = rc
    ev = read_events(tmp)
    res["unloaded_loop"] = phase_loop_stats(ev, u0, u1)
    f0 = res.get("flood", {}).get("t_start_unix", l0)
    f1 = f0 + res.get("flood", {}).get("wall_s", duration)
    res["loaded_loop"] = phase_loop_stats(ev, f0, f1)
    res["unloaded_height"] = height_error(tmp, u0, u1)
    res["loaded_height"] = height_error(tmp, f0, f1)
    tot = [e for e in ev if e.get("event") == "link_totals"]
    if tot:
        t = tot[-1]
        res["vehicle_rx"] = {k: t.get(k) for k in ("datagrams", "dropped", "polls_at_cap")} | {
            "codec_gcs": t.get("links", {}).get("GCS")
        }
    res["vehicle_output_tail"] = [ln for ln in out_lines if ln.startswith("stopped")][-1:]
    if tmpctx is not None:
        tmpctx.cleanup()
    res["loaded_phase_wall_s"] = l1 - l0
    return res


def _print(res: dict[str, Any]) -> None:
    fl = res.get("flood", {})
    print(
        f"flood: {fl.get('sent', 0)} datagrams in {fl.get('wall_s', 0):.1f} s = "
        f"{fl.get('rate_per_s', 0):.0f}/s (asked {res['rate_asked']:.0f}/s, cap "
        f"{res['max_total']}), send errors {fl.get('send_errors')}, sender cpu "
        f"{fl.get('cpu_percent', 0):.0f} %"
    )
    print(f"vehicle rx: {res.get('vehicle_rx')}; kernel drops on its socket: "
          f"{res.get('kernel_drops')}")  # fmt: skip
    print(f"{'':26}{'unloaded':>12}{'loaded':>12}")
    for key, label in (
        ("rtf", "real-time factor"),
        ("lateness_p50_us", "lateness p50 [us]"),
        ("lateness_p99_us_median", "lateness p99 [us] (med)"),
        ("lateness_p99_us_worst", "lateness p99 [us] (worst)"),
        ("lateness_max_us", "lateness max [us]"),
        ("overruns", "overruns"),
        ("cpu_percent", "vehicle cpu [%]"),
    ):
        a = res["unloaded_loop"].get(key, float("nan"))
        b = res["loaded_loop"].get(key, float("nan"))
        print(f"{label:26}{a:12.3f}{b:12.3f}" if key == "rtf" else f"{label:26}{a:12.0f}{b:12.0f}")
    for key in ("sent", "answered", "first_attempt", "failed"):
        a = res["unloaded_commands"][key]
        b = res["loaded_commands"][key]
        print(f"{'commands ' + key:26}{a:12d}{b:12d}")
    for key in ("max_abs_z_err_m", "min_z_m"):
        a = res["unloaded_height"].get(key, float("nan"))
        b = res["loaded_height"].get(key, float("nan"))
        print(f"{key:26}{a:12.4f}{b:12.4f}")
    print(
        f"after: armed {res['still_armed']}, mode {res['mode_after']}, vehicle exit "
        f"{res['vehicle_exit']}; {' '.join(res['vehicle_output_tail'])}"
    )


def main(argv: list[str] | None = None) -> int:
    argv = sys.argv[1:] if argv is None else argv
    if argv and argv[0] == "--sender":
        host, port, rate, dur, mx, mix, seed = argv[1:8]
        r = sender(host, int(port), float(rate), float(dur), int(mx), mix, int(seed))
        print(json.dumps(r), flush=True)
        return 0
    p = argparse.ArgumentParser(description=__doc__.split("\n")[0])
    p.add_argument("--rate", type=float, default=20000.0, help="datagrams/s (default 20000)")
    p.add_argument("--duration", type=float, default=30.0, help="s per phase (default 30)")
    p.add_argument("--max-total", type=int, default=None, help="flood cap (default 1.05 x)")
    p.add_argument("--mix", default=MIX_DEFAULT, help=f"KIND=WEIGHT,... (default {MIX_DEFAULT})")
    p.add_argument("--cmd-hz", type=float, default=5.0, help="real commands/s (default 5)")
    p.add_argument("--speed", default="1", help="vehicle --speed (default 1)")
    p.add_argument("--log", default=None, help="keep the vehicle's logs in this folder")
    p.add_argument("--json", action="store_true", help="print JSON only")
    a = p.parse_args(argv)
    res = run(a.rate, a.duration, a.max_total, a.mix, a.cmd_hz, a.speed, log_dir=a.log)
    res["usage"] = {"benchmark_cpu_s": resource.getrusage(resource.RUSAGE_SELF).ru_utime}
    if a.json:
        print(json.dumps(res))
    else:
        _print(res)
    return 0


if __name__ == "__main__":
    sys.exit(main())

"""``quadftc demo``: the paper's scenario 3 flown live by a ground station over MAVLink.

1. Writes a copy of ``scenarios/paper/s3_actuator_sensor.toml`` without its ``[[faults]]``
   and starts a vehicle process on it (``python -m firmware_sim --speed S``) on free UDP
   loopback ports, logging to ``OUT/vehicle/``.
2. Connects (``ground_station.client.Vehicle``), records the link to ``OUT/flight.tlog``,
   arms and takes off to the helix's start point (the vehicle starts on the ground below it).
3. Streams the scenario's helix (``firmware_sim.config.reference.make_reference``) as OFFBOARD
   setpoints (position, velocity and acceleration feed-forward, yaw, yaw rate) from the
   simulation time ``t0`` (a whole second, so every onset below is exact in float32), and
   injects every Table 1 / Table 2 segment of the original file over the link with
   QFTC_FAULT_INJECT, each sent a second ahead with its onset ``t0 + start_s`` (so it acts
   on exactly the tick the batch run has it, whatever the link latency). A drift with
   ``time_origin = "run_start"`` (f = rate t) is sent as a drift from its onset plus a bias of
   ``rate * start_s``, the same function of the helix's time.
4. Shows the live display, then holds, lands and stops the vehicle.
5. Writes ``OUT/report.md`` (Table 3's tracking RMSE against the paper's, the fault-estimation
   RMSE against the injected truth) and figures (from the vehicle's 1 kHz state log and the
   recorded ``.tlog``), and prints where it is.

Wiring (ground_station/cli.py)::

    from ground_station.demo import configure_demo_parser, run_demo
    dp = sub.add_parser("demo", help="...")
    configure_demo_parser(dp)
    dp.set_defaults(func=run_demo)
"""

from __future__ import annotations

import argparse
import contextlib
import json
import math
import os
import re
import subprocess
import sys
import tempfile
import threading
import time
from pathlib import Path
from typing import Any

import numpy as np

from firmware_sim.config.errors import ConfigError
from firmware_sim.config.scenario import load_scenario, paper_scenario_path
from firmware_sim.model.faults import KIND_PARAMS
from firmware_sim.vehicle.config import parse_speed
from firmware_sim.vehicle.statelog import read_state_log
from ground_station.batch import check_out_folder
from ground_station.client import (
    FAULT_CHANNELS,
    CommandTimeout,
    ConnectionTimeout,
    GroundStationError,
    Vehicle,
)
from ground_station.gcs import LiveDisplay, replay_tlog, save_figure
from ground_station.gcs.flight_file import reference_setpoint_fn
from ground_station.lab.kernels import compile_if_needed
from ground_station.lab.pyplot_agg import pyplot
from ground_station.lab.tables import PAPER_TABLE3
from link.processes import stop_process
from link.udp import free_port

__all__ = ["configure_demo_parser", "run_demo", "strip_faults", "table3_from_state"]

ROOT = Path(__file__).resolve().parents[1]
DEFAULT_SPEED = 3.0
#: a fault request is sent this long (simulation time) before its onset
FAULT_LEAD_S = 1.0
#: how long a vehicle is given to exit on SIGTERM before it is killed [s]
VEHICLE_STOP_GRACE_S = 15.0


def strip_faults(text: str) -> str:
    """A scenario's TOML text without its ``[[faults]]`` tables (comments kept)."""
    out: list[str] = []
    skipping = False
    for line in text.splitlines():
        s = line.strip()
        if re.match(r"^\[\[\s*faults\s*\]\]", s):
            skipping = True
            continue
        if skipping and s.startswith("["):
            skipping = False
        if skipping and s and not s.startswith("#"):
            continue
        out.append(line)
    return "\n".join(out) + "\n"


def fault_requests(segments: list[Any], t0: float) -> list[tuple[float, str, str, dict]]:
    """(onset sim time, channel, type, params) for every segment, started at ``t0``."""
    reqs: list[tuple[float, str, str, dict]] = []
    for s in segments:
        start = t0 + s.start_s
        p: dict[str, Any] = {"start": start}
        if math.isfinite(s.end_s):
            p["duration"] = s.end_s - s.start_s
        if s.is_actuator:
            p["units"] = s.units
        # the kind's parameters (KIND_PARAMS); a drift's time origin is its onset here
        values = {name: getattr(s, name) for name in KIND_PARAMS[s.kind] if name != "time_origin"}
        reqs.append((start, s.channel, s.kind, {**p, **values}))
        if s.kind == "drift" and s.time_origin == "run_start" and s.start_s != 0:
            reqs.append((start, s.channel, "bias", {**p, "value": s.rate * s.start_s}))
    reqs.sort(key=lambda r: r[0])
    return reqs


def table3_from_state(
    log: dict[str, np.ndarray], traj: Any, t0: float, duration_s: float
) -> dict[str, Any]:
    """Table 3's RMSE (phi, theta against the controller's desired angles; psi, x, y, z
    against the scenario's reference evaluated at ``t - t0``) and the fault-estimation RMSE
    against the injected faults, over ``t0 <= t < t0 + duration_s`` of a vehicle state log."""

    t = log["t"][:, 0] if log["t"].ndim == 2 else log["t"]
    sel = (t >= t0 - 1e-9) & (t < t0 + duration_s - 1e-9)
    if not sel.any():
        raise ValueError("the state log does not cover the helix")
    x = log["x"][sel]
    ref = traj.evaluate_packed(t[sel] - t0)
    ctrl = log["ctrl"][sel]
    e = {
        "phi": x[:, 0] - ctrl[:, 0],
        "theta": x[:, 2] - ctrl[:, 1],
        "psi": x[:, 4] - ref[:, 15],
        "x": x[:, 6] - ref[:, 0],
        "y": x[:, 8] - ref[:, 1],
        "z": x[:, 10] - ref[:, 2],
    }
    rmse = {k: float(np.sqrt(np.mean(v**2))) for k, v in e.items()}
    est = log["est"][sel]
    fa, fs = log["fa"][sel], log["fs"][sel]
    truth = np.concatenate([np.nan_to_num(fa), np.nan_to_num(fs)], axis=1)
    fhat = est[:, 12:22]
    fe = {
        n: float(np.sqrt(np.mean((fhat[:, j] - truth[:, j]) ** 2)))
        for j, n in enumerate(FAULT_CHANNELS)
    }
    return {"rmse": rmse, "fe_rmse": fe, "ticks": int(sel.sum()), "t0": t0}


def _state_figures(
    log: dict[str, np.ndarray], traj: Any, t0: float, duration_s: float, out: Path
) -> list[str]:
    plt = pyplot()
    t = log["t"][:, 0] if log["t"].ndim == 2 else log["t"]
    stride = max(1, len(t) // 6000)
    t, x = t[::stride], log["x"][::stride]
    sel = (t >= t0) & (t < t0 + duration_s)
    ref = traj.evaluate_packed(np.clip(t - t0, 0.0, duration_s))
    files = []
    fig, axes = plt.subplots(4, 1, figsize=(10, 8), sharex=True)
    for ax, (j, rj, lab) in zip(
        axes,
        ((6, 0, "x [m]"), (8, 1, "y [m]"), (10, 2, "z [m]"), (4, 15, "psi [rad]")),
        strict=True,
    ):
        ax.plot(t, x[:, j], lw=1.0, label="vehicle (state log)")
        ax.plot(t[sel], ref[sel, rj], "--", lw=1.0, label="helix reference")
        ax.set_ylabel(lab)
        ax.grid(alpha=0.3)
        for k in range(0, int(duration_s) + 1, 10):
            ax.axvline(t0 + k, color="0.8", lw=0.6)
    axes[0].legend(loc="upper right")
    axes[-1].set_xlabel("simulation time [s] (grey lines: fault phases of Tables 1-2)")
    fig.suptitle("demo: scenario 3 flown over MAVLink (paper frame)")
    files.append(save_figure(fig, out / "demo_tracking.png"))
    est, fa, fs = log["est"][::stride], log["fa"][::stride], log["fs"][::stride]
    chans = (("fa1", 0, 12, fa), ("fa4", 3, 15, fa), ("fs1", 0, 16, fs), ("fs4", 3, 19, fs))
    chans += (("fs5", 4, 20, fs),)
    fig, axes = plt.subplots(len(chans), 1, figsize=(10, 10), sharex=True)
    for ax, (name, ti, ei, arr) in zip(axes, chans, strict=True):
        ax.plot(t, np.nan_to_num(arr[:, ti]), lw=1.0, color="k", label="injected")
        ax.plot(t, est[:, ei], "--", lw=0.9, color="tab:red", label="NUIO estimate")
        ax.set_ylabel(name)
        ax.grid(alpha=0.3)
    axes[0].legend(loc="upper right")
    axes[-1].set_xlabel("simulation time [s]")
    fig.suptitle("demo: fault estimates against the faults injected over the link")
    files.append(save_figure(fig, out / "demo_estimates.png"))
    return files


def configure_demo_parser(p: argparse.ArgumentParser) -> None:
    """Add the demo's options to a parser."""
    p.add_argument(
        "--speed",
        default=str(DEFAULT_SPEED),
        help=f"vehicle speed factor (default {DEFAULT_SPEED:g}: three times real time)",
    )
    p.add_argument("--out", default="out/demo", help="report folder (default out/demo)")
    p.add_argument(
        "--scenario",
        default=None,
        help="scenario whose [reference] and [[faults]] to fly (default: the paper's scenario 3)",
    )
    p.add_argument(
        "--duration", type=float, default=None, help="simulated seconds of helix (default: all)"
    )
    p.add_argument("--no-display", action="store_true", help="no live display")
    p.add_argument("--timeout", type=float, default=60.0, help="vehicle start-up timeout [s]")


def stop_vehicle(proc: subprocess.Popen) -> int | None:
    """Stop a vehicle subprocess: SIGTERM (it flushes its logs and exits within a second), then
    SIGKILL if it has not exited after 15 s; returns its exit code. Bounded: never waits more
    than 20 s."""
    return stop_process(proc, VEHICLE_STOP_GRACE_S)


def run_demo(args: argparse.Namespace) -> int:
    """Run the demo (see the module docstring). Returns the exit code (0 success, 2 bad input,
    3 the vehicle did not start or answer, 1 a failure during the flight)."""
    src = Path(getattr(args, "scenario", None) or paper_scenario_path(3))
    out = Path(getattr(args, "out", None) or "out/demo")
    speed_s = str(getattr(args, "speed", DEFAULT_SPEED))
    display = not getattr(args, "no_display", False)
    try:
        parse_speed(speed_s)  # the vehicle would refuse it only after it was started
        sc = load_scenario(src)
    except Exception as e:
        print(f"quadftc demo: {e}", file=sys.stderr)
        return 2
    duration = float(getattr(args, "duration", None) or sc.duration_s)
    try:
        check_out_folder(out)
    except ConfigError as e:
        print(f"quadftc demo: {e}", file=sys.stderr)
        return 2
    tmp = Path(tempfile.mkdtemp(prefix="quadftc-demo-"))
    no_faults = tmp / src.name
    no_faults.write_text(strip_faults(src.read_text(encoding="utf-8")), encoding="utf-8")
    vlog = out / "vehicle"
    if vlog.exists():
        for f in ("state.bin", "events.jsonl", "vehicle.tlog"):
            with contextlib.suppress(FileNotFoundError):
                (vlog / f).unlink()
    tlog = out / "flight.tlog"
    with contextlib.suppress(FileNotFoundError):
        tlog.unlink()
    compile_if_needed(sc)  # the vehicle then loads the kernels from the cache in about a second
    port = free_port()
    cmd = [
        sys.executable, "-m", "firmware_sim", "--scenario", str(no_faults), "--speed", speed_s,
        "--gcs-udp", f"127.0.0.1:{port}", "--bind-gcs", "0", "--no-api", "--log", str(vlog),
    ]  # fmt: skip
    env = {**os.environ, "PYTHONUNBUFFERED": "1"}
    env["PYTHONPATH"] = str(ROOT) + os.pathsep + env.get("PYTHONPATH", "")
    print(f"quadftc demo: {sc.name}: {sc.description}")
    print(f"  vehicle: {' '.join(cmd[1:])}")
    vout = open(tmp / "vehicle.out", "w+")  # closed below
    proc = subprocess.Popen(cmd, cwd=ROOT, env=env, stdout=vout, stderr=subprocess.STDOUT)
    wall0 = time.monotonic()
    t0 = math.nan
    injected: list[tuple[str, str, int]] = []
    v: Vehicle | None = None
    try:
        try:
            v = Vehicle.connect(f"udp://127.0.0.1:{port}", timeout=args.timeout)
            v.record(tlog)
            v.wait_ready(30.0)
        except (ConnectionTimeout, CommandTimeout) as e:
            vout.seek(0)
            print(f"quadftc demo: {e}\n{vout.read()[-2000:]}", file=sys.stderr)
            return 3
        traj = sc.reference
        start = traj.evaluate_packed(np.array([0.0]))[0]
        print(f"  connected to the vehicle on udp://127.0.0.1:{port}; arming, taking off")
        v.arm()
        v.takeoff(float(start[2]))
        v.wait_mode("AUTO.LOITER", 60.0)
        t0 = float(math.ceil(v.sim_time + 1.0))
        fn = reference_setpoint_fn(traj, t0)
        speed = (v.loop_stats or {}).get("speed") or 10.0
        rate = 20.0 * (speed if speed > 0 else 10.0)
        stream = v.offboard(
            lambda t: fn(t) if t < t0 + duration + 0.5 else None, rate_hz=rate, frame="paper"
        )
        print(f"  OFFBOARD: following the helix from t0 = {t0:g} s for {duration:g} s")
        reqs = [r for r in fault_requests(sc.faults, t0) if r[0] < t0 + duration]
        errors: list[str] = []

        def injector() -> None:
            for onset, ch, kind, params in reqs:
                while v is not None and not v.closed and v.sim_time < onset - FAULT_LEAD_S:
                    time.sleep(0.01)
                try:
                    seg = v.inject_fault(ch, kind, **params)  # type: ignore[union-attr]
                    injected.append((ch, kind, seg))
                except GroundStationError as e:
                    errors.append(f"{ch} {kind} at {onset - t0:g} s: {e}")

        th = threading.Thread(target=injector, name="demo-faults", daemon=True)
        th.start()
        disp = LiveDisplay() if display else None
        while stream.running:
            if disp is not None:
                phase = max(0.0, v.sim_time - t0)
                note = f"helix t = {phase:5.1f} / {duration:g} s, faults sent "
                disp.show(v, [note + f"{len(injected)}/{len(reqs)}"])
            time.sleep(0.2)
        th.join(5.0)
        if stream.error is not None:
            raise stream.error
        v.hold()
        print("  helix done; landing")
        v.land()
        v.wait_disarmed(120.0)
        if errors:
            print("  fault requests refused:\n    " + "\n    ".join(errors), file=sys.stderr)
    except GroundStationError as e:
        print(f"quadftc demo: {e}", file=sys.stderr)
        return 1
    finally:
        if v is not None:
            v.close()
        stop_vehicle(proc)
        vout.close()
    # ---- report
    log = read_state_log(vlog / "state.bin")
    res = table3_from_state(log, sc.reference, t0, duration)
    figs = _state_figures(log, sc.reference, t0, duration, out)
    rep = replay_tlog(tlog, out / "link", title="demo: recorded link")
    figs += rep["figures"]
    paper = PAPER_TABLE3.get(3, {})
    names = ("phi", "theta", "psi", "x", "y", "z")
    lines = [
        f"# quadftc demo: {sc.name} flown over MAVLink",
        "",
        f"Vehicle at speed {speed_s}, ground station over UDP loopback; helix from t0 = {t0:g} s "
        f"for {duration:g} s of simulation time; {len(injected)} fault segments injected over "
        f"the link (Tables 1-2); wall time {time.monotonic() - wall0:.1f} s.",
        "",
        "## Table 3: tracking RMSE (phi, theta [rad] against the desired angles; psi [rad], "
        "x, y, z [m] against the helix)",
        "",
        "| | " + " | ".join(names) + " |",
        "|---|" + "---|" * len(names),
        "| paper | " + " | ".join(f"{paper.get(n, math.nan):.3e}" for n in names) + " |",
        "| this demo | " + " | ".join(f"{res['rmse'][n]:.3e}" for n in names) + " |",
        "",
        "## Fault estimation RMSE against the injected faults",
        "",
        "| " + " | ".join(res["fe_rmse"]) + " |",
        "|" + "---|" * len(res["fe_rmse"]),
        "| " + " | ".join(f"{v_:.3g}" for v_ in res["fe_rmse"].values()) + " |",
        "",
        "## Figures",
        "",
        *[f"![{Path(f).stem}]({Path(f).relative_to(out)})" for f in figs],
        "",
    ]
    (out / "report.md").write_text("\n".join(lines), encoding="utf-8")
    summary = {
        "scenario": sc.name,
        "speed": speed_s,
        "t0": t0,
        "duration_s": duration,
        "rmse": res["rmse"],
        "paper_rmse": paper,
        "fe_rmse": res["fe_rmse"],
        "faults_injected": len(injected),
        "wall_s": time.monotonic() - wall0,
        "figures": figs,
    }
    (out / "summary.json").write_text(json.dumps(summary, indent=2) + "\n", encoding="utf-8")
    print("\n".join(lines[6:10]))
    print(f"report: {out / 'report.md'}")
    return 0

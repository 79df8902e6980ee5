"""Live mode: every run flown over MAVLink by a real vehicle process, a fresh one per run
(``--live spawn``) or a running one reset before each run (``--live URL``), and scored from its
telemetry (docs/campaigns.md, "Live mode")."""

from __future__ import annotations

import contextlib
import copy
import json
import os
import shutil
import subprocess
import sys
import tempfile
import time
from collections.abc import Sequence
from pathlib import Path
from typing import Any

from firmware_sim.config.errors import ConfigError
from firmware_sim.config.scenario import Scenario, parse_scenario
from ground_station.client import CommandRejected, CommandTimeout, ConnectionTimeout, Vehicle
from ground_station.demo import ROOT, fault_requests, stop_vehicle
from ground_station.lab.campaign.live_score import LiveTelemetry, live_score
from ground_station.lab.campaign.toml_writer import toml_dumps
from ground_station.lab.campaign.units import base_record, outcome
from ground_station.lab.metrics import position_rmse
from link.dialect import MAV_CMD_MISSION_START, MAV_RESULT_UNSUPPORTED
from link.open import parse_url
from link.udp import GCS_RCVBUF_BYTES, UdpTransport

#: ``--live`` values that mean "start a fresh vehicle process per run on a free loopback port"
LIVE_SPAWN_URLS = ("spawn", "udp://127.0.0.1:0", "udp://localhost:0")
#: default ``--live-speed``: the vehicle's loop unpaced. Telemetry is scheduled in simulation
#: ticks (50 Hz of simulation time whatever the speed), so the speed changes only the wall time
DEFAULT_LIVE_SPEED = "max"
#: default bound on one live run's wall time beyond its vehicle's start-up [s]
DEFAULT_LIVE_TIMEOUT_S = 300.0
#: the vehicle flies this much simulation time past the scenario's end (the last samples)
LIVE_TAIL_S = 0.2
#: telemetry rate asked of the vehicle for the streams the score uses [Hz of simulation time]
LIVE_RATE_HZ = 50.0
#: stream rates raised for scoring [Hz]: the controller state (10 Hz by default) to 50 Hz. The
#: fault estimate and truth stay at 50 Hz: at 500 Hz, at several times real speed, the client's
#: receiver falls behind and drops samples, which costs more than the finer sampling gains
LIVE_STREAM_RATES = {"QFTC_SR_CTRL": LIVE_RATE_HZ}
#: an injected segment whose onset the vehicle moved by more than this was late [s]
LIVE_ONSET_TOL_S = 0.5e-3
#: what a running vehicle flown with ``--live URL`` needs (it is reset before every run)
LIVE_TARGET_NEEDS = (
    "a vehicle started with `quadftc vehicle --scripted --start-paused --gcs-udp HOST:PORT` "
    "(it sends to the port the URL names, where the campaign listens), or --live spawn"
)
#: how the vehicle's divergence failsafe STATUSTEXT starts (SimVehicle._diverged)
FAILSAFE_PREFIX = "FAILSAFE: "
#: bound on waiting for a running vehicle's first HEARTBEAT (``--live URL``) [s]
LIVE_CONNECT_TIMEOUT_S = 10.0
#: one QFTC_FAULT_INJECT request: (onset [s], channel, kind, parameters)
FaultRequest = tuple[float, str, str, dict]


def check_live_url(url: str) -> str:
    """Validate a ``--live`` value: returns ``"spawn"`` (a fresh vehicle process per run) or
    the URL of a running vehicle (``udp://HOST:PORT``, where the campaign listens as a ground
    station does, or ``zenoh://PROTO/HOST:PORT[/VEHICLE]``). Raises :class:`ConfigError`
    naming the value and what was expected."""
    u = str(url).strip()
    if u.lower() in LIVE_SPAWN_URLS:
        return "spawn"
    if u.startswith(("udp://", "zenoh://")):
        try:
            parse_url(u)
        except ValueError as e:
            raise ConfigError("--live", "live", str(e), "spawn, or udp://HOST:PORT") from None
        return u
    raise ConfigError(
        "--live",
        "live",
        f"got {u!r}",
        "spawn (a vehicle per run), or the URL of a running vehicle: udp://HOST:PORT or "
        "zenoh://PROTO/HOST:PORT",
    )


class PluginFailsafe(RuntimeError):
    """A live run's vehicle stopped by its divergence failsafe because a plug-in wrote a
    non-finite command or estimate (or raised): recorded as an error, not a divergence;
    ``at_s``: the failsafe's simulation time [s]."""

    def __init__(self, at_s: float, why: str) -> None:
        super().__init__(f"the vehicle's failsafe at t = {at_s:g} s: {why}")
        self.at_s = at_s
        self.why = why


class LiveTargetError(ConfigError):
    """The running vehicle of ``--live URL`` cannot fly the campaign (unreachable, gone, or
    not resettable): the campaign stops (finished runs stay on disk; ``--resume``)."""

    def __init__(self, url: str, problem: str) -> None:
        super().__init__("--live", url, problem, LIVE_TARGET_NEEDS)


def open_live_target(
    url: str,
    sysid: int = 1,
    signing_key: bytes | None = None,
    *,
    timeout_s: float = LIVE_CONNECT_TIMEOUT_S,
) -> Any:
    """Connect to the running vehicle at ``url`` (:meth:`ground_station.client.Vehicle.connect`)
    and wait for its HEARTBEAT for ``timeout_s`` [s]. Raises :class:`LiveTargetError` naming
    the URL and what the campaign needs."""
    try:
        return Vehicle.connect(url, sysid=sysid, timeout=timeout_s, signing_key=signing_key)
    except ConnectionTimeout:
        raise LiveTargetError(
            url, f"no HEARTBEAT from system {sysid} within {timeout_s:g} s"
        ) from None
    except (OSError, ValueError) as e:
        raise LiveTargetError(url, f"cannot listen there: {e}") from None


def live_vehicle_doc(
    doc: dict[str, Any], controller: str, observer: str | None = None
) -> dict[str, Any]:
    """The scenario document a live run's vehicle flies: the run's document (a gain sweep's
    values in it) without its ``[[faults]]`` (they are injected over the link), with the run's
    controller and observer (None: the scenario's own)."""
    out = copy.deepcopy(doc)
    out.pop("faults", None)
    out["controller"] = {**out.get("controller", {}), "type": controller}
    if observer is not None:
        out["observer"] = {**out.get("observer", {}), "type": observer}
    return out


def plugin_failsafe(what: str | None) -> str | None:
    """The reason of a vehicle's divergence failsafe when a plug-in caused it (a non-finite
    command or estimate, a step that raised: the kernel's reasons, as the vehicle names them in
    its STATUSTEXT and ``failsafe`` event), else None (its state diverged)."""
    if what is None or what in ("diverging state", "non-finite state"):
        return None
    return what


def live_fault_requests(segments: Sequence[Any]) -> list[list[FaultRequest]]:
    """The QFTC_FAULT_INJECT requests of each fault segment, in file order, from
    :func:`ground_station.demo.fault_requests` with ``t0 = 0`` (a scripted vehicle's clock is
    the batch run's). File order keeps each segment's index, hence its noise stream, the same
    as in batch mode; for the same reason a drift with ``time_origin = "run_start"`` goes as one
    segment with that origin (the demo's drift-plus-bias pair is for a helix started at
    ``t0 > 0``; here the vehicle's run start is the batch run's, and an extra segment would
    shift the noise streams of the segments after it)."""
    out = []
    for s in segments:
        reqs = fault_requests([s], 0.0)
        if s.kind == "drift" and s.time_origin == "run_start":
            onset, ch, kind, params = reqs[0]
            reqs = [(onset, ch, kind, {**params, "time_origin": "run_start"})]
        out.append(reqs)
    return out


def _read_events(path: Path) -> list[dict[str, Any]]:
    if not path.exists():
        return []
    out = []
    for line in path.read_text(encoding="utf-8").splitlines():
        with contextlib.suppress(json.JSONDecodeError):
            out.append(json.loads(line))
    return out


def fly_live(
    p: dict[str, Any],
    seed: int,
    *,
    speed: str = DEFAULT_LIVE_SPEED,
    timeout_s: float = DEFAULT_LIVE_TIMEOUT_S,
    workdir: Path | None = None,
) -> dict[str, Any]:
    """Fly one run of a unit payload live and return its record (``mode: "live"``).

    Starts ``python -m firmware_sim --scripted --start-paused`` on the run's scenario variant
    without its faults, with the run's controller and seed, on a free loopback port, after
    binding the ground station there (so no telemetry is missed). While the vehicle holds at
    t = 0 it injects every fault segment over the link (QFTC_FAULT_INJECT, in file order, so
    faults due at t = 0 act at t = 0), then starts the flight with MAV_CMD_MISSION_START;
    scores from the telemetry (:func:`live_score`); stops the vehicle. Raises on failure (a
    vehicle that does not start, a refused or misplaced fault, no telemetry); every wait is
    bounded by ``timeout_s``."""
    sc, vdoc, reqs = _run_documents(p)
    own_tmp = workdir is None
    wd = Path(tempfile.mkdtemp(prefix="quadftc-live-")) if workdir is None else Path(workdir)
    wd.mkdir(parents=True, exist_ok=True)
    scen_file = wd / "scenario.toml"
    scen_file.write_text(toml_dumps(vdoc), encoding="utf-8")
    logdir = wd / "vehicle"
    t = UdpTransport.open(("127.0.0.1", 0), rcvbuf=GCS_RCVBUF_BYTES)
    port = int(t.endpoint.local_address[1])
    url = f"udp://127.0.0.1:{port}"
    v = Vehicle(t, url)
    tel = LiveTelemetry()
    removers = tel.attach(v)
    cmd = [
        sys.executable, "-m", "firmware_sim", "--scenario", str(scen_file), "--seed", str(seed),
        "--speed", str(speed), "--scripted", "--start-paused",
        "--duration", repr(sc.duration_s + LIVE_TAIL_S),
        "--gcs-udp", f"127.0.0.1:{port}", "--bind-gcs", "0", "--no-api", "--log", str(logdir),
    ]  # fmt: skip
    env = {**os.environ, "PYTHONUNBUFFERED": "1"}
    env["PYTHONPATH"] = str(ROOT) + os.pathsep + env.get("PYTHONPATH", "")
    vout = open(wd / "vehicle.out", "w+", encoding="utf-8")  # closed below
    proc = subprocess.Popen(cmd, cwd=ROOT, env=env, stdout=vout, stderr=subprocess.STDOUT)
    t_start = time.monotonic()
    deadline = t_start + timeout_s
    sent: list[tuple[str, str, float, int]] = []  # channel, kind, onset, segment id

    def tail() -> str:
        vout.flush()
        vout.seek(0)
        return vout.read()[-1500:]

    try:
        try:
            v.wait_message("HEARTBEAT", timeout=min(60.0, timeout_s))
        except TimeoutError:
            raise RuntimeError(f"the vehicle did not start: {tail()}") from None
        # its scored streams are our messages, which it sends only to a peer that asks (a run
        # without faults injects none, whose messages would turn them on too)
        v.request_own_messages()
        # the vehicle holds at t = 0 (--start-paused): the whole schedule goes first, then
        # MISSION_START starts the flight
        sent = _send_schedule(v, reqs)
        v.command(MAV_CMD_MISSION_START, name="MISSION_START")
        while proc.poll() is None and time.monotonic() < deadline:
            time.sleep(0.01)
        try:
            proc.wait(max(deadline - time.monotonic(), 0.1))
        except subprocess.TimeoutExpired:
            raise TimeoutError(f"live run over {timeout_s:g} s") from None
        # the vehicle has exited: all it sent is waiting at our socket. A fixed pause lost the
        # last quarter second of telemetry when the receiver ran behind on a loaded machine
        v.drain(timeout=max(deadline - time.monotonic(), 1.0))
    finally:
        for r in removers:
            r()
        v.close()
        stop_vehicle(proc)
        vout.close()
    events = _read_events(logdir / "events.jsonl")
    applied = [e for e in events if e.get("event") == "fault_inject"]
    if len(applied) != len(sent):
        raise RuntimeError(f"{len(sent)} fault requests sent, {len(applied)} applied")
    for (ch, kind, onset, _seg), e in zip(sent, applied, strict=True):
        got = float(e["segment"]["start_s"])
        if abs(got - onset) > LIVE_ONSET_TOL_S:  # every request went while it held at t = 0
            raise RuntimeError(
                f"fault {ch} {kind} at {onset:g} s was applied from {got:.3f} s (sent at "
                "t = 0.000 s): the vehicle moved its onset"
            )
    div = [e for e in events if e.get("event") == "failsafe" and e.get("kind") == "divergence"]
    div_at = float(div[0]["t_sim"]) if div else None
    if div and (why := plugin_failsafe(div[0].get("what"))):
        raise PluginFailsafe(div_at, why)
    link = {k: v.stats[k] for k in ("rx_messages", "seq_lost")}
    out = _scored(tel, sc, p["metrics"], div_at, len(sent), link)
    if own_tmp:
        shutil.rmtree(wd, ignore_errors=True)
    return out


def fly_live_target(
    v: Any,
    p: dict[str, Any],
    seed: int,
    *,
    timeout_s: float = DEFAULT_LIVE_TIMEOUT_S,
) -> dict[str, Any]:
    """Fly one run of a unit payload on a running vehicle (``--live URL``) and return what
    :func:`fly_live` returns.

    ``v`` is a connected :class:`ground_station.client.Vehicle`. The vehicle is reset for the
    run (:meth:`~ground_station.client.Vehicle.reset_run`: the document of
    :func:`live_vehicle_doc`, the run's seed, the run length ``duration_s`` +
    :data:`LIVE_TAIL_S`; docs/vehicle.md, "Run resets"), so it stands at t = 0, paused, exactly
    as the fresh process of spawn mode does. Then as in spawn mode: stream rates, the fault schedule
    in file order, MISSION_START, scoring from telemetry. The run ends on the vehicle, which
    reports it (QFTC_RUN_STATUS: ended, or diverged with its time). A vehicle that refuses
    resets for good (not ``--scripted``, UNSUPPORTED) or stops answering raises
    :class:`LiveTargetError` (the campaign stops); anything else raises for this run."""
    sc, vdoc, reqs = _run_documents(p)
    deadline = time.monotonic() + timeout_s
    url = v.url
    rx0, lost0 = v.stats["rx_messages"], v.stats["seq_lost"]
    texts0 = time.monotonic()
    try:
        st = v.reset_run(
            toml_dumps(vdoc), seed, sc.duration_s + LIVE_TAIL_S, timeout=timeout_s, wait=True
        )
    except CommandTimeout as e:
        raise LiveTargetError(url, f"the vehicle does not answer the run reset: {e}") from None
    except CommandRejected as e:
        if e.result == MAV_RESULT_UNSUPPORTED:  # not --scripted, or a vehicle without run resets
            raise LiveTargetError(url, f"the vehicle refuses run resets: {e}") from None
        now = v.run_status()
        if now is not None and now["state"] == "flying" and now["run_end_s"] is None:
            # a run without an end (MISSION_START before any reset) never becomes resettable
            raise LiveTargetError(url, f"the vehicle cannot be reset now: {e}") from None
        raise RuntimeError(f"{url}: run reset refused: {e}") from None
    tid = st["transfer_id"]
    tel = LiveTelemetry()
    removers = tel.attach(v)
    try:
        sent = _send_schedule(v, reqs)
        # the reset emptied the schedule: segment i must be the batch run's segment i (its
        # index seeds its noise); injected at t = 0, no onset can have been moved
        ids = [seg for *_, seg in sent]
        if ids != list(range(len(ids))):
            raise RuntimeError(f"fault segments got ids {ids}; expected 0..{len(ids) - 1}")
        v.command(MAV_CMD_MISSION_START, name="MISSION_START")
        end = v.wait_run_end(tid, timeout=max(deadline - time.monotonic(), 0.1))
    except TimeoutError:
        raise TimeoutError(f"live run over {timeout_s:g} s") from None
    finally:
        for r in removers:
            r()
    if end["faults"] != len(sent):
        raise RuntimeError(f"{len(sent)} fault segments injected, the run had {end['faults']}")
    div_at = None if end["diverged_s"] is None else round(end["diverged_s"], 6)
    if div_at is not None and (why := _failsafe_text(v, texts0)):
        raise PluginFailsafe(div_at, why)
    link = {"rx_messages": v.stats["rx_messages"] - rx0, "seq_lost": v.stats["seq_lost"] - lost0}
    return _scored(tel, sc, p["metrics"], div_at, len(sent), link)


def _failsafe_text(v: Any, since: float) -> str | None:
    """A plug-in's failsafe reason from the run's STATUSTEXTs (``FAILSAFE: <what> at t=...``,
    received from ``since``, a ``time.monotonic()``; :func:`plugin_failsafe`), else None."""
    for arrived, _, text in list(v.statustexts):
        if arrived >= since and text.startswith(FAILSAFE_PREFIX):
            what = text[len(FAILSAFE_PREFIX) :].rpartition(" at t=")[0]
            return plugin_failsafe(what)
    return None


def _run_documents(p: dict[str, Any]) -> tuple[Scenario, dict[str, Any], list[FaultRequest]]:
    """A live run's scenario, the document its vehicle flies (checked valid too) and its fault
    requests, flat, in file order."""
    sc = parse_scenario(p["doc"], p["source"])
    vdoc = live_vehicle_doc(p["doc"], p.get("flown_controller", p["controller"]), p.get("observer"))
    parse_scenario(vdoc, p["source"])  # the vehicle's document is valid too
    return sc, vdoc, [r for seg in live_fault_requests(sc.faults) for r in seg]


def _send_schedule(v: Any, reqs: Sequence[FaultRequest]) -> list[tuple[str, str, float, int]]:
    """Raise the scored streams' rates, then inject every fault request in file order (a
    segment's index seeds its noise): (channel, kind, onset, segment id) of each."""
    for name, hz in LIVE_STREAM_RATES.items():
        v.param_set(name, hz)
    return [(ch, kind, onset, v.inject_fault(ch, kind, **prm)) for onset, ch, kind, prm in reqs]


def _scored(
    tel: LiveTelemetry,
    sc: Scenario,
    metrics: Sequence[str],
    div_at: float | None,
    faults_sent: int,
    link: dict[str, int],
) -> dict[str, Any]:
    """What a live run returns: its score over the ticks the batch metric covers (up to a
    divergence at ``div_at`` [s]), the divergence inside the run, the faults sent and the
    link's counters."""
    n_ticks = sc.n_steps
    n_score = n_ticks if div_at is None else min(n_ticks, round(div_at / sc.dt_s))
    return {
        **live_score(tel, sc, n_score, metrics),
        "diverged_at_s": div_at if (div_at is not None and div_at <= sc.duration_s) else None,
        "faults_sent": faults_sent,
        "link": link,
        "sim_s": sc.duration_s,
    }


def run_live_unit(
    p: dict[str, Any],
    speed: str = DEFAULT_LIVE_SPEED,
    timeout_s: float = DEFAULT_LIVE_TIMEOUT_S,
    target: Any = None,
) -> list[dict[str, Any]]:
    """Fly a unit's seeds live, one at a time: each on a fresh vehicle process, or, with
    ``target`` (a connected client of a running vehicle), each on that vehicle after a run
    reset. Records like :func:`run_unit` plus ``mode: "live"``, ``live_target`` (the URL or
    ``"spawn"``), ``samples`` (telemetry samples scored), ``faults_sent`` and ``link``
    (messages received, sequence gaps). A run that fails becomes an ``error`` record; a
    :class:`LiveTargetError` stops the campaign."""
    out = []
    for s in p["seeds"]:
        t0 = time.perf_counter()
        r = base_record(p, s)
        r["mode"] = "live"
        r["live_target"] = "spawn" if target is None else target.url
        try:
            if target is None:
                res = fly_live(p, s, speed=speed, timeout_s=timeout_s)
            else:
                res = fly_live_target(target, p, s, timeout_s=timeout_s)
        except LiveTargetError:
            raise
        except PluginFailsafe as e:  # the plug-in's failure, not a divergence
            estimate = e.why.startswith("non-finite estimate")
            who = (p.get("observer") or "the scenario's observer") if estimate else p["controller"]
            r.update(status="error", error=f"{who}: {e}", outcome="error", stopped_at_s=e.at_s)
        except Exception as e:  # recorded, the campaign goes on
            r.update(status="error", error=f"{type(e).__name__}: {e}", outcome="error")
        else:
            div = res["diverged_at_s"]
            r.update(status="ok", error=None, diverged=div is not None, diverged_at_s=div)
            if "rmse" in res:
                rm = res["rmse"]
                r["rmse"] = rm
                r["pos_rmse"] = position_rmse(rm)
            for g in ("fe_rmse", "fe_rmse_lumped"):
                if g in res:
                    r[g] = res[g]
            r["sim_s"] = div if div is not None else res["sim_s"]
            r["samples"] = res["samples"]
            r["faults_sent"] = res["faults_sent"]
            r["link"] = res["link"]
            r["outcome"], r["over"] = outcome(r, p["fail_above"])
        r["wall_s"] = time.perf_counter() - t0
        r["batch"] = 1
        out.append(r)
    return out


class LiveExecutor:
    """Flies units live, one run at a time, in this process: each run a vehicle process, or
    each on the running vehicle ``target`` (a connected client, closed by :meth:`close`)."""

    def __init__(self, speed: str, timeout_s: float, target: Any = None) -> None:
        self.slots = 1
        self.speed = speed
        self.timeout_s = timeout_s
        self.target = target

    def submit(self, payload: dict) -> Any:
        return payload

    def wait_any(self, pending: list) -> tuple[list, list]:
        p = pending[0]
        return [(p, run_live_unit(p, self.speed, self.timeout_s, self.target))], pending[1:]

    def close(self, cancel: bool = False) -> None:
        if self.target is not None:
            self.target.close()

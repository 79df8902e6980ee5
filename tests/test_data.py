"""Where people look at a run (docs/data.md): the schema, ULog read back by pyulog against the
state log, the vehicle's --ulog as it flies, CSV and Parquet with names and units, quadftc plot
of every log kind, Rerun recordings read back by Rerun's own reader, and bad input."""

from __future__ import annotations

import asyncio
import base64
import contextlib
import io
import json
import os
import shutil
import signal
import socket
import subprocess
import sys
import time
import urllib.request
from pathlib import Path
from typing import Any

import matplotlib.image
import numpy as np
import pytest
from pyulog import ULog

from firmware_sim.config.scenario import parse_scenario
from firmware_sim.sim.kernel import LOG_FIELDS
from firmware_sim.sim.results import save_run
from firmware_sim.sim.schema import (
    VEHICLE_EXTRA_FIELDS,
    controller_internals,
    field_columns,
    schema,
    schema_markdown,
)
from firmware_sim.sim.simulation import Simulation
from firmware_sim.vehicle.config import VehicleConfig
from firmware_sim.vehicle.core import SimVehicle
from firmware_sim.vehicle.mavlink.node import MavNode
from firmware_sim.vehicle.statelog import STATE_EXTRA, read_state_log
from firmware_sim.vehicle.ulog import UlogLayout, UlogStream, ulog_bytes
from ground_station.cli import main
from ground_station.data.sources import LogError, open_log
from link import frames
from link.dialect import MSG_IDS

REPO = Path(__file__).resolve().parents[1]
DOC = {
    "duration_s": 2.0,
    "reference": {
        "type": "helix",
        "centre": [0.0, 0.0],
        "radius": 1.0,
        "period": 10.0,
        "altitude": 1.0,
        "climb_rate": 0.0,
        "ramp_time": 1.0,
    },
    "wind": {"speed_mps": 4.0},
    "faults": [
        {"channel": "fa4", "type": "bias", "value": 1.5, "start_s": 0.5, "end_s": 1.5},
        {"channel": "fs4", "type": "drift", "rate": 0.1, "start_s": 1.0},
    ],
}


def free_port() -> int:
    s = socket.socket(socket.AF_INET, socket.SOCK_DGRAM)
    s.bind(("127.0.0.1", 0))
    p = s.getsockname()[1]
    s.close()
    return p


@pytest.fixture(scope="module")
def run_dir(tmp_path_factory):
    """A 2 s batch run saved as quadftc run --out does."""
    sc = parse_scenario(DOC, "short.toml")
    res = Simulation(sc).run()
    out = tmp_path_factory.mktemp("run")
    save_run(res, out, {"controller": "absmc", "scenario": sc.name})
    return out, res


@pytest.fixture(scope="module")
def vehicle_dir(tmp_path_factory):
    """The same scenario flown by the real-time vehicle at max speed with --log --ulog."""
    sc = parse_scenario(DOC, "short.toml")
    d = tmp_path_factory.mktemp("veh")
    cfg = VehicleConfig(
        scenario=sc, speed=0.0, scripted=True, gcs_udp=("127.0.0.1", free_port()),
        bind_gcs=("127.0.0.1", 0), api_udp=None, bind_api=None, log_dir=d, ulog=True,
        max_sim_s=sc.duration_s,
    )  # fmt: skip
    veh = SimVehicle(cfg)
    node = MavNode(veh)
    veh.attach_node(node)
    for lk in node.links:  # as `quadftc gcs` asks on connect: our messages (d0 in the truth) too
        node.qftc_requested(lk, MSG_IDS["QFTC_FAULT_TRUTH"])
    veh.run()
    veh.close()
    return d


# ---- the schema ----------------------------------------------------------------------------------
def test_schema_names_every_logged_column_once_with_a_unit():
    sch = schema(LOG_FIELDS + VEHICLE_EXTRA_FIELDS)
    assert [n for n, _ in LOG_FIELDS] == list(sch)[: len(LOG_FIELDS)]
    for name, width in LOG_FIELDS:
        names = [c for c, _ in sch[name]]
        assert len(names) == width and len(set(names)) == width
    assert sch["x"][0] == ["phi", "rad"] and sch["est"][12] == ["f_hat_a1", "rad/s^2"]
    assert sch["ref"][15] == ["psi", "rad"] and sch["u"][3] == ["U4", "N m"]
    assert STATE_EXTRA == VEHICLE_EXTRA_FIELDS
    assert [c.name for c in controller_internals("absmc")][:4] == ["phi_d", "theta_d", "psi_d",
                                                                   "s1_phi"]  # fmt: skip
    assert controller_internals("pid")[3].name == "unused3"


def test_schema_refuses_unknown_names():
    with pytest.raises(ValueError, match="controller 'lqr': expected one of absmc"):
        controller_internals("lqr")
    with pytest.raises(ValueError, match="field 'nope': expected one of t, x"):
        field_columns("nope")


def test_docs_hold_the_schema_table():
    assert schema_markdown() in (REPO / "docs" / "data.md").read_text()


def test_run_npz_keeps_its_arrays_and_gains_names(run_dir):
    out, res = run_dir
    with np.load(out / "run.npz") as z:
        assert np.array_equal(z["x"], res.field("x"))
        cols = json.loads(str(z["columns"]))
        meta = json.loads(str(z["meta"]))
    assert cols["x"][6] == ["x", "m"] and meta["faults"][0]["channel"] == "fa4"


# ---- ULog ----------------------------------------------------------------------------------------
def test_vehicle_ulog_read_back_by_pyulog_matches_the_state_log(vehicle_dir):
    log = read_state_log(vehicle_dir / "state.bin")
    ul = ULog(str(vehicle_dir / "state.ulg"))
    assert not ul.file_corruption
    info = ul.msg_info_dict
    assert info["sys_name"] == "quadftc" and info["ver_sw"].startswith("quadftc ")
    assert ul.initial_parameters["SYS_AUTOSTART"] == 4001
    st = ul.get_dataset("quadftc_state").data
    n = log["t"].shape[0]
    assert st["timestamp"].shape[0] == n
    assert np.array_equal(st["timestamp"], np.rint(log["t"] * 1e6).astype(np.uint64))
    for j, c in enumerate(field_columns("x")):
        np.testing.assert_array_equal(st[c.name], log["x"][:, j].astype(np.float32))
    est = ul.get_dataset("quadftc_fault_estimate").data
    np.testing.assert_array_equal(est["f_hat_a4"], log["est"][:, 15].astype(np.float32))
    # PX4 topics: NED/FRD from the same rows
    lp = ul.get_dataset("vehicle_local_position").data
    _n, e_, d_ = frames.pos_paper_to_ned(log["x"][:, 6], log["x"][:, 8], log["x"][:, 10])
    np.testing.assert_allclose(lp["y"], e_, atol=1e-6)
    np.testing.assert_allclose(lp["z"], d_, atol=1e-6)
    att = ul.get_dataset("vehicle_attitude").data
    q = np.column_stack([att[f"q[{j}]"] for j in range(4)])
    roll, pitch, _yaw = frames.quaternion_to_euler(*q.astype(float).T)
    np.testing.assert_allclose(roll, log["x"][:, 0], atol=1e-5)
    np.testing.assert_allclose(pitch, -log["x"][:, 2], atol=1e-5)
    ao = ul.get_dataset("actuator_outputs").data
    np.testing.assert_allclose(ao["output[2]"], log["omega"][:, 2], rtol=1e-6)
    assert ul.get_dataset("vehicle_status").data["arming_state"][-1] == 2
    assert any("Fault" in m.message or "fault" in m.message for m in ul.logged_messages)


def test_vehicle_ulog_equals_the_export_of_its_state_log(vehicle_dir, tmp_path):
    """Written block by block as it flew, or exported afterwards: the same data messages."""
    flown = ULog(str(vehicle_dir / "state.ulg"))
    assert main(["log", "export", str(vehicle_dir), "--format", "ulog", "--out",
                 str(tmp_path / "x.ulg")]) == 0  # fmt: skip
    exported = ULog(str(tmp_path / "x.ulg"))
    for d in flown.data_list:
        other = exported.get_dataset(d.name).data
        for k, v in d.data.items():
            assert np.array_equal(v, other[k], equal_nan=True), (d.name, k)


def test_our_packing_is_byte_for_byte_pyulogs_own_writer(run_dir):
    """The data section packed with numpy equals ULog.write_ulog of the same ULog object."""
    _out, res = run_dir
    rows = res.log[0][:300]
    layout = UlogLayout(LOG_FIELDS, {"dt_s": res.dt, "home": (47.0, 8.0, 400.0)})
    msgs = [(0.1, ord("6"), "hello"), (0.15, ord("4"), "fault fa4")]
    ours = ulog_bytes(layout, rows, msgs, [(0.2, "MPC_XY_CRUISE", 2.0)])
    ul = ULog(io.BytesIO(ours))
    buf = io.BytesIO()
    ul.write_ulog(buf)
    assert buf.getvalue() == ours
    # and in blocks, as the vehicle writes it
    stream = UlogStream(layout)
    blocks = stream.start() + stream.rows(rows[:137]) + stream.rows(rows[137:])
    assert blocks == ulog_bytes(layout, rows)


# ---- CSV and Parquet -----------------------------------------------------------------------------
def test_csv_has_names_and_units_and_round_trips(run_dir, tmp_path):
    out, res = run_dir
    f = tmp_path / "r.csv"
    assert main(["log", "export", str(out), "--format", "csv", "--out", str(f),
                 "--fields", "x.phi,est"]) == 0  # fmt: skip
    head = f.read_text().splitlines()[0].split(",")
    assert head[:3] == ["t [s]", "x.phi [rad]", "est.phi_hat [rad]"] and len(head) == 2 + 32
    a = np.loadtxt(f, delimiter=",", skiprows=1)
    np.testing.assert_allclose(a[:, 1], res.field("x")[0][:, 0], rtol=1e-8, atol=1e-12)


def test_parquet_carries_units(run_dir, tmp_path):
    pq = pytest.importorskip("pyarrow.parquet")
    out, res = run_dir
    f = tmp_path / "r.parquet"
    assert main(["log", "export", str(out), "--format", "parquet", "--out", str(f)]) == 0
    t = pq.read_table(f)
    assert t.schema.field("ref.psi_dot").metadata[b"unit"] == b"rad/s"
    np.testing.assert_array_equal(t.column("u.U1").to_numpy(), res.field("u")[0][:, 0])


# ---- plots ---------------------------------------------------------------------------------------
def test_plot_every_log_kind(run_dir, vehicle_dir, tmp_path, capsys):
    out, _ = run_dir
    assert main(["plot", str(out), "--what", "estimates", "--out", str(tmp_path / "a")]) == 0
    assert {p.name for p in (tmp_path / "a").iterdir()} == {"actuator_fe.png", "sensor_fe.png"}
    assert main(["plot", str(vehicle_dir / "state.ulg"), "--what", "tracking", "--out",
                 str(tmp_path / "u.png")]) == 0  # fmt: skip
    assert (tmp_path / "u_tracking.png").stat().st_size > 10_000
    assert main(["plot", str(vehicle_dir), "--what", "inputs", "--out", str(tmp_path / "v")]) == 0
    assert (tmp_path / "v" / "inputs.png").is_file()
    assert main(["plot", str(vehicle_dir / "vehicle.tlog"), "--what", "wind", "--out",
                 str(tmp_path / "w.png")]) == 0  # fmt: skip
    assert (tmp_path / "w.png").is_file()
    assert main(["plot", str(vehicle_dir / "vehicle.tlog"), "--what", "inputs", "--out",
                 str(tmp_path / "i.png")]) == 0  # fmt: skip
    assert "skipped inputs: the log has no u, u_cmd" in capsys.readouterr().err


# ---- bad input -----------------------------------------------------------------------------------
def test_unknown_paths_and_fields_are_named(tmp_path, run_dir, capsys):
    (tmp_path / "notes.txt").write_text("hello")
    assert main(["plot", str(tmp_path / "notes.txt")]) == 2
    err = capsys.readouterr().err
    assert "notes.txt: not a known log kind (expected a batch run folder with run.npz" in err
    assert main(["log", "export", str(tmp_path), "--format", "csv"]) == 2
    assert "a folder with neither run.npz nor state.bin" in capsys.readouterr().err
    assert main(["log", "export", str(run_dir[0]), "--format", "csv", "--fields", "x.nope"]) == 2
    assert "no field or column 'x.nope' (expected one of the fields t, x" in capsys.readouterr().err
    (tmp_path / "bad.ulg").write_bytes(b"not a ulog at all")
    with pytest.raises(LogError, match=r"bad\.ulg: cannot be read"):
        open_log(tmp_path / "bad.ulg")
    (tmp_path / "bad.bin").write_bytes(b"QFTCSTATE1\n\x10\x00\x00\x00{not json")
    with pytest.raises(LogError) as e:
        open_log(tmp_path / "bad.bin")
    assert str(e.value) == (
        f"{tmp_path / 'bad.bin'}: cannot be read: the state log ends inside its 16-byte JSON header"
    )
    (tmp_path / "empty").mkdir()
    (tmp_path / "empty" / "state.bin").write_bytes(b"")  # a vehicle killed as it started
    assert main(["log", "columns", str(tmp_path / "empty")]) == 2
    assert "empty/state.bin: cannot be read: empty (its writer stopped before the header" \
        in capsys.readouterr().err  # fmt: skip


def test_a_killed_vehicles_log_exports_what_it_holds_and_says_where_it_ends(
    vehicle_dir, tmp_path, capsys
):
    d = tmp_path / "killed"
    d.mkdir()
    data = (vehicle_dir / "state.bin").read_bytes()
    (d / "state.bin").write_bytes(data[: len(data) - 500])  # a torn last row
    shutil.copy(vehicle_dir / "events.jsonl", d / "events.jsonl")
    assert main(["log", "export", str(d), "--format", "ulog"]) == 0
    err = capsys.readouterr().err
    assert (
        "state.bin: truncated: " in err
        and "bytes are a torn row" in err
        and "ending at t = " in err
    )
    ul = ULog(str(d / "state.ulg"))
    n = read_state_log(d / "state.bin")["t"].shape[0]
    assert ul.get_dataset("quadftc_state").data["timestamp"].shape[0] == n


def test_a_killed_writers_ulog_and_tlog_read_what_they_hold_and_say_where_they_end(
    vehicle_dir, tmp_path, capsys
):
    data = (vehicle_dir / "state.ulg").read_bytes()
    cut = tmp_path / "cut.ulg"
    cut.write_bytes(data[: len(data) * 2 // 3 + 1])  # inside a message, most likely
    full = ULog(str(vehicle_dir / "state.ulg")).get_dataset("quadftc_state").data["timestamp"]
    assert main(["log", "export", str(cut), "--format", "csv", "--fields", "x.phi"]) == 0
    err = capsys.readouterr().err
    assert f"cut.ulg: truncated: it ends inside a message at byte {cut.stat().st_size}" in err
    rows = np.loadtxt(tmp_path / "cut.csv", delimiter=",", skiprows=1)
    assert 0 < rows.shape[0] < full.shape[0] and f"rows read end at t = {rows[-1, 0]:.3f} s" in err
    np.testing.assert_allclose(rows[:, 0], full[: rows.shape[0]] * 1e-6, rtol=0, atol=1e-9)
    # the complete file: nothing to say
    assert main(["log", "columns", str(vehicle_dir / "state.ulg")]) == 0
    assert "truncated" not in capsys.readouterr().err
    (tmp_path / "defs.ulg").write_bytes(data[:40])  # cut in its definitions: nothing to read
    assert main(["plot", str(tmp_path / "defs.ulg")]) == 2
    assert "defs.ulg: neither quadftc_state" in capsys.readouterr().err
    tlog = (vehicle_dir / "vehicle.tlog").read_bytes()
    (tmp_path / "cut.tlog").write_bytes(tlog[: len(tlog) // 2] + b"\x00\x00\x01")
    assert main(["log", "columns", str(tmp_path / "cut.tlog")]) == 0
    err = capsys.readouterr().err
    assert "cut.tlog: truncated: its records stop at byte" in err and "ends at t = " in err


def test_a_corrupt_run_npz_is_named(run_dir, tmp_path, capsys):
    d = tmp_path / "torn"
    d.mkdir()
    (d / "run.npz").write_bytes((run_dir[0] / "run.npz").read_bytes()[:5000])
    assert main(["plot", str(d)]) == 2
    assert "run.npz: cannot be read: File is not a zip file (expected a run.npz as quadftc run" \
        in capsys.readouterr().err  # fmt: skip


# ---- Rerun ---------------------------------------------------------------------------------------
def test_run_to_rrd_read_back_by_rerun(tmp_path, run_dir):
    pytest.importorskip("rerun")
    from rerun.chunk import RrdReader  # rerun's own .rrd reader (optional extra)

    sc_file = tmp_path / "short.toml"
    sc_file.write_text(
        'duration_s = 1.0\n[reference]\ntype = "hover"\nposition = [0.0, 0.0, 1.0]\n'
        '[[faults]]\nchannel = "fa1"\ntype = "bias"\nvalue = 0.5\nstart_s = 0.5\n'
    )
    rrd = tmp_path / "run.rrd"
    assert main(["run", str(sc_file), "--rerun", str(rrd)]) == 0
    chunks = RrdReader(rrd).stream().to_chunks()
    paths = {c.entity_path for c in chunks}
    for p in ("/world/vehicle", "/world/reference", "/world/path", "/attitude/phi",
              "/rotors/omega1", "/faults/fa1/estimate", "/faults/fa1/truth",
              "/faults/fa1/truth_plus_d0", "/wind/d0/d_x", "/events", "/world/events"):  # fmt: skip
        assert p in paths, p
    truth = next(c for c in chunks if c.entity_path == "/faults/fa1/truth").to_record_batch()
    vals = np.array([v[0] for v in truth.column("Scalars:scalars").to_pylist()])
    t = np.array([d.total_seconds() for d in truth.column("sim_time").to_pylist()])
    assert np.all(vals[t < 0.499] == 0.0) and np.all(vals[t > 0.501] == 0.5)
    events = next(c for c in chunks if c.entity_path == "/events").to_record_batch()
    texts = events.column("TextLog:text").to_pylist()
    assert any("fault fa1" in str(x) for x in texts)


@pytest.mark.slow
def test_gcs_watch_streams_a_flying_vehicle_to_rrd(tmp_path):
    """``quadftc gcs watch --rerun FILE.rrd`` on a vehicle flying a fault: Rerun's reader finds
    the live entities, the attitude equal to the vehicle's state log at the same ticks, and the
    fault's truth."""
    pytest.importorskip("rerun")
    from rerun.chunk import RrdReader  # rerun's own .rrd reader (optional extra)

    sc_file = tmp_path / "live.toml"
    sc_file.write_text(
        'duration_s = 60.0\n[reference]\ntype = "hover"\nposition = [0.0, 0.0, 1.0]\n'
        '[wind]\nspeed_mps = 3.0\n[[faults]]\nchannel = "fa1"\ntype = "bias"\nvalue = 0.5\n'
        "start_s = 0.0\n"
    )
    port, rrd, log_dir = free_port(), tmp_path / "watch.rrd", tmp_path / "veh"
    p = subprocess.Popen(
        [sys.executable, "-m", "firmware_sim", "--scenario", str(sc_file), "--scripted",
         "--gcs-udp", f"127.0.0.1:{port}", "--bind-gcs", "0", "--no-api", "--log", str(log_dir),
         "--ulog"],
        cwd=REPO, stdout=subprocess.DEVNULL, stderr=subprocess.DEVNULL,
    )  # fmt: skip
    try:
        assert main(["gcs", "watch", "--url", f"udp://127.0.0.1:{port}", "--timeout", "60",
                     "--duration", "1.5", "--rerun", str(rrd)]) == 0  # fmt: skip
    finally:
        p.terminate()
        p.wait(15)
    chunks = RrdReader(rrd).stream().to_chunks()
    paths = {c.entity_path for c in chunks}
    for path in ("/world/vehicle", "/world/path", "/world/reference", "/attitude/phi",
                 "/attitude/phi_d", "/rotors/pwm1", "/faults/fa1/estimate", "/faults/fa1/truth",
                 "/faults/fs6/truth", "/wind/d0/d_x"):  # fmt: skip
        assert path in paths, path

    def series(entity: str) -> tuple[np.ndarray, np.ndarray]:
        ts, vs = [], []
        for c in chunks:
            if c.entity_path == entity:
                b = c.to_record_batch()
                ts += [d.total_seconds() for d in b.column("sim_time").to_pylist()]
                vs += [v[0] for v in b.column("Scalars:scalars").to_pylist()]
        return np.array(ts), np.array(vs)

    t, phi = series("/attitude/phi")
    assert t.size >= 10  # ATTITUDE at its default 50 Hz over 1.5 s
    state = read_state_log(log_dir / "state.bin")
    i = np.searchsorted(state["t"], t - 1e-6)
    np.testing.assert_allclose(state["t"][i], t, atol=1e-6)
    np.testing.assert_allclose(phi, state["x"][i, 0], atol=1e-6)  # float32 over MAVLink
    _t, truth = series("/faults/fa1/truth")
    assert truth.size >= 10 and np.all(truth == 0.5)
    # quadftc vehicle --log DIR --ulog: state.ulg written as it flew, whole after SIGTERM
    ul = open_log(log_dir / "state.ulg")
    assert not ul.notes and ul.fields["t"].shape == state["t"].shape
    np.testing.assert_array_equal(ul.fields["x"], state["x"].astype(np.float32))


def _chromium() -> str | None:
    return shutil.which("chromium") or shutil.which("chromium-browser")


@contextlib.contextmanager
def _serving_web_viewer(tmp_path: Path):
    """``quadftc run --rerun-web`` on a short run; yields (the viewer's URL, its port, the
    process)."""
    pytest.importorskip("rerun")
    port = free_port()
    sc_file = tmp_path / "short.toml"
    sc_file.write_text(
        'duration_s = 0.5\n[reference]\ntype = "hover"\nposition = [0.0, 0.0, 1.0]\n'
    )
    env = {**os.environ, "PYTHONUNBUFFERED": "1"}
    p = subprocess.Popen(
        [sys.executable, "-m", "ground_station.cli", "run", str(sc_file), "--rerun-web",
         "--rerun-web-port", str(port)],
        stdout=subprocess.PIPE, stderr=subprocess.PIPE, text=True, env=env, cwd=REPO,
    )  # fmt: skip
    try:
        url = ""
        for line in p.stdout:
            if line.startswith("Rerun web viewer: "):
                url = line.split(": ", 1)[1].strip()
                break
        assert url.startswith(f"http://127.0.0.1:{port}/?url=rerun+http://127.0.0.1:"), url
        yield url, port, p
    finally:
        p.send_signal(signal.SIGINT)  # what Ctrl-C sends: it stops Rerun's server too
        try:  # a first run in a fresh clone may be compiling the kernel: SIGINT waits for it
            p.wait(180)
        finally:
            p.kill()


def _listening(port: int) -> set[str]:
    """Local addresses (hex, as /proc/net/tcp writes them) listening on a TCP port."""
    out = set()
    for table in ("/proc/net/tcp", "/proc/net/tcp6"):
        for line in Path(table).read_text().splitlines()[1:]:
            local, state = line.split()[1], line.split()[3]
            if state == "0A" and int(local.rsplit(":", 1)[1], 16) == port:
                out.add(local.rsplit(":", 1)[0])
    return out


@pytest.mark.skipif(not Path("/proc/net/tcp").exists(), reason="needs Linux's /proc/net/tcp")
def test_rerun_web_serves_the_viewer_on_loopback_only(tmp_path):
    with _serving_web_viewer(tmp_path) as (url, port, _proc):
        page = urllib.request.urlopen(url, timeout=10).read().decode()
        assert "<html" in page and "Rerun" in page
        grpc_port = int(url.rsplit(":", 1)[1].split("/")[0])
        for p in (port, grpc_port):
            assert _listening(p) == {"0100007F"}, (p, _listening(p))  # 127.0.0.1 only
    time.sleep(0.5)
    assert not _listening(port) and not _listening(grpc_port)  # the server went with the run


@pytest.mark.skipif(not sys.platform.startswith("linux"), reason="PR_SET_PDEATHSIG is Linux's")
def test_a_killed_rerun_web_leaves_no_server_behind(tmp_path):
    """SIGKILL runs no cleanup: the kernel ends Rerun's server with the ground station."""
    with _serving_web_viewer(tmp_path) as (url, port, proc):
        grpc_port = int(url.rsplit(":", 1)[1].split("/")[0])
        assert _listening(port) and _listening(grpc_port)
        proc.kill()
        proc.wait(10)
        deadline = time.monotonic() + 10.0
        while (_listening(port) or _listening(grpc_port)) and time.monotonic() < deadline:
            time.sleep(0.1)
        assert not _listening(port) and not _listening(grpc_port)


def _plotted(png: bytes) -> int:
    """Strongly coloured pixels in the view area of a 1280x800 screenshot of Rerun's viewer
    (right of its left panels, left of the selection panel, above the time panel): the plots'
    curves, about 4,000 for this run's, where the viewer loading or empty has a few hundred."""
    img = matplotlib.image.imread(io.BytesIO(png), format="png")
    rgb = (img[40:610, 205:975, :3] * 255).astype(int)
    return int(np.sum(rgb.max(axis=-1) - rgb.min(axis=-1) > 80))


async def _screenshot_when_drawn(url: str, profile: Path, timeout_s: float) -> tuple[bytes, int]:
    """Headless Chromium on ``url``, driven over its DevTools protocol on a loopback port
    (tornado's websocket client): a screenshot a second until the view shows curves or
    ``timeout_s`` passes (the viewer's WebAssembly loads and draws in its own time, which a
    one-shot ``--screenshot`` does not wait for). Returns the last one and its count."""
    websocket = pytest.importorskip("tornado.websocket")
    port = free_port()
    chrome = subprocess.Popen(
        [_chromium(), "--headless", "--no-sandbox", "--disable-gpu", "--window-size=1280,800",
         "--remote-debugging-address=127.0.0.1", f"--remote-debugging-port={port}",
         f"--user-data-dir={profile}", "about:blank"],
        stdout=subprocess.DEVNULL, stderr=subprocess.DEVNULL,
    )  # fmt: skip
    try:
        deadline = time.monotonic() + timeout_s
        while True:
            try:
                targets = json.load(urllib.request.urlopen(f"http://127.0.0.1:{port}/json/list"))
                break
            except OSError:
                assert time.monotonic() < deadline, "Chromium's DevTools did not answer"
                time.sleep(0.2)
        page = next(t for t in targets if t["type"] == "page")
        ws = await websocket.websocket_connect(
            page["webSocketDebuggerUrl"], max_message_size=1 << 26
        )
        ids = iter(range(1, 1_000_000))

        async def call(method: str, **params: Any) -> dict:
            n = next(ids)
            await ws.write_message(json.dumps({"id": n, "method": method, "params": params}))
            while True:  # events come in between: skip them
                reply = json.loads(await ws.read_message())
                if reply.get("id") == n:
                    return reply["result"]

        await call("Page.navigate", url=url)
        png, count = b"", 0
        while count <= 2000 and time.monotonic() < deadline:
            await asyncio.sleep(1.0)
            png = base64.b64decode((await call("Page.captureScreenshot", format="png"))["data"])
            count = _plotted(png)
        ws.close()
        return png, count
    finally:
        chrome.terminate()
        chrome.wait(10)


@pytest.mark.skipif(_chromium() is None, reason="no headless Chromium on this machine")
def test_web_viewer_screenshot(tmp_path):
    """``quadftc run --rerun-web`` serves Rerun's web viewer; headless Chromium draws the run's
    plots in it (the screenshot is left in the test's folder)."""
    with _serving_web_viewer(tmp_path) as (url, _port, _proc):
        png, count = asyncio.run(_screenshot_when_drawn(url, tmp_path / "chromium", 120.0))
        (tmp_path / "viewer.png").write_bytes(png)
        assert count > 2000, f"the view shows no plots: {tmp_path / 'viewer.png'}"


# ---- the notebook --------------------------------------------------------------------------------
def test_quickstart_notebook_runs():
    """examples/quickstart.ipynb, executed as CI does (nbclient), never goes stale."""
    nbformat = pytest.importorskip("nbformat")
    nbclient = pytest.importorskip("nbclient")
    nb = nbformat.read(REPO / "examples" / "quickstart.ipynb", as_version=4)
    nbclient.NotebookClient(nb, timeout=300, kernel_name="python3",
                            resources={"metadata": {"path": str(REPO)}}).execute()  # fmt: skip
    text = "".join(o.get("text", "") for c in nb.cells for o in c.get("outputs", []))
    assert "x, y, z RMSE over seeds" in text and "absmc-nofe" in text


def test_the_docs_commands_run(tmp_path, capsys):
    """The commands of docs/data.md and the README on a short run (their paths under tmp)."""
    sc = tmp_path / "s.toml"
    sc.write_text('duration_s = 1.0\n[reference]\ntype = "hover"\nposition = [0.0, 0.0, 1.0]\n')
    out = tmp_path / "out" / "s3"
    assert main(["run", str(sc), "--out", str(out)]) == 0
    assert main(["log", "columns", str(out)]) == 0
    assert "est.f_hat_a1" in capsys.readouterr().out
    assert main(["log", "export", str(out), "--format", "ulog"]) == 0
    assert (out / "run.ulg").is_file()
    assert main(["log", "export", str(out), "--format", "csv", "--fields", "x,est.f_hat_a1"]) == 0
    assert main(["log", "export", str(out), "--format", "csv", "--fields", "x,est"]) == 0
    assert main(["log", "export", str(out), "--format", "parquet"]) == 0
    assert main(["plot", str(out), "--what", "estimates", "--out", str(out / "fe.png")]) == 0
    assert (out / "fe_actuator_fe.png").is_file() and (out / "fe_sensor_fe.png").is_file()
    assert main(["run", str(sc), "--rerun", str(tmp_path / "out" / "s3.rrd")]) == 0
    # quadftc vehicle --log DIR --ulog: test_vehicle_ulog_read_back_by_pyulog_matches_the_state_log

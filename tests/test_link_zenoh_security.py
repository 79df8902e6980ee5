"""Zenoh router security over loopback: user/password authentication, a read-only ground
station (access control: no commands, no forged telemetry or vehicles), TLS with a self-signed
CA made with openssl, and the complete setup of docs/zenoh.md run from the page itself."""

from __future__ import annotations

import json
import re
import shlex
import shutil
import subprocess
import sys
import textwrap
import time
from pathlib import Path

import pytest
import zenoh

from link.processes import stop_process
from link.router import readonly_acl, start_router_process
from link.udp import free_port
from link.zenoh_link import ZenohOpenError, ZenohTransport, build_config, key_exprs

TIMEOUT_S = 3.0


def _cred(user: str, pw: str) -> dict[str, str]:
    return {"transport/auth/usrpwd/user": user, "transport/auth/usrpwd/password": pw}


@pytest.fixture
def secured_router(tmp_path: Path):
    """A router with usrpwd (vehicle1, gcs, viewer) and viewer read-only."""
    creds = tmp_path / "creds.txt"
    creds.write_text("vehicle1:vpass\ngcs:gpass\nviewer:vwpass\n")
    cfg = tmp_path / "router.json5"
    cfg.write_text(json.dumps({"access_control": readonly_acl(["viewer"])}))
    ep = f"tcp/127.0.0.1:{free_port()}"
    p = start_router_process(ep, "--usrpwd-dict", str(creds), "--config", str(cfg))
    yield ep
    p.terminate()
    p.wait(5)


def _client(role: str, ep: str, user: str, pw: str) -> ZenohTransport:
    return ZenohTransport(role, "1", connect=[ep], mode="client", config_overrides=_cred(user, pw))


def test_readonly_ground_station_watches_but_cannot_command(secured_router):
    ep = secured_router
    with (
        _client("vehicle", ep, "vehicle1", "vpass") as veh,
        _client("gcs", ep, "gcs", "gpass") as gcs,
        _client("gcs", ep, "viewer", "vwpass") as ro,
    ):
        # the viewer sees the vehicle (liveliness) and its telemetry (down)
        assert ro.wait_event("1", "join", TIMEOUT_S) and ro.vehicles() == ["1"]
        deadline = time.monotonic() + TIMEOUT_S
        got_ro: list[bytes] = []
        while not got_ro and time.monotonic() < deadline:
            veh.send(b"telemetry")
            ro.wait(0.05)
            got_ro += ro.recv_all()
        assert set(got_ro) == {b"telemetry"}
        # the full gcs can command
        deadline = time.monotonic() + TIMEOUT_S
        got_v: list[bytes] = []
        while b"cmd-gcs" not in got_v and time.monotonic() < deadline:
            gcs.send(b"cmd-gcs", reliable=True)
            veh.wait(0.05)
            got_v += veh.recv_all()
        assert b"cmd-gcs" in got_v
        # the viewer's puts on up never reach the vehicle
        for _ in range(50):
            ro.send(b"cmd-viewer", reliable=True)
            ro.send(b"cmd-viewer")
        gcs.send(b"marker", reliable=True)  # sent after: once it arrives, the others would have
        deadline = time.monotonic() + TIMEOUT_S
        while b"marker" not in got_v and time.monotonic() < deadline:
            veh.wait(0.05)
            got_v += veh.recv_all()
        time.sleep(0.2)
        got_v += veh.recv_all()
        assert b"marker" in got_v and b"cmd-viewer" not in got_v
        assert ro.stats["sent"] == 100  # it did try


def test_client_without_or_with_wrong_credentials_cannot_join(secured_router):
    ep = secured_router
    with pytest.raises(ZenohOpenError, match="credentials"):
        ZenohTransport("gcs", "1", connect=[ep], mode="client")
    with pytest.raises(ZenohOpenError):
        _client("gcs", ep, "gcs", "wrong")
    with _client("gcs", ep, "gcs", "gpass") as ok:  # the right ones do
        assert not ok.closed


def _make_ca(d: Path) -> dict[str, Path]:
    """The CA and the router's certificate (localhost, 127.0.0.1) made by the openssl
    commands of docs/zenoh.md, run as written there."""
    subprocess.run(["sh", "-e", "-c", _doc_blocks()[1]["certs"]], cwd=d, check=True,
                   capture_output=True, timeout=60)  # fmt: skip
    return {"ca": d / "ca.pem", "key": d / "router.key", "cert": d / "router.pem"}


@pytest.mark.skipif(
    shutil.which("openssl") is None,
    reason="needs the openssl command to make a self-signed CA (the cryptography package is "
    "not a dependency); see docs/zenoh.md for the TLS setup",
)
def test_tls_router_with_self_signed_ca(tmp_path: Path):
    pem = _make_ca(tmp_path)
    ep = f"tls/localhost:{free_port()}"
    p = start_router_process(ep, "--tls-cert", str(pem["cert"]), "--tls-key", str(pem["key"]))
    try:
        ca = {"transport/link/tls/root_ca_certificate": str(pem["ca"])}
        with (
            ZenohTransport("vehicle", "1", connect=[ep], mode="client", config_overrides=ca) as veh,
            ZenohTransport("gcs", "1", connect=[ep], mode="client", config_overrides=ca) as gcs,
        ):
            assert gcs.wait_event("1", "join", TIMEOUT_S)
            deadline = time.monotonic() + TIMEOUT_S
            got: list[bytes] = []
            while not got and time.monotonic() < deadline:
                gcs.send(b"over-tls", reliable=True)
                veh.wait(0.05)
                got += veh.recv_all()
            assert b"over-tls" in got
        with pytest.raises(ZenohOpenError):  # without our CA the router is not trusted
            ZenohTransport("gcs", "1", connect=[ep], mode="client")
    finally:
        p.terminate()
        p.wait(5)


@pytest.mark.skipif(shutil.which("openssl") is None, reason="the documented setup uses openssl")
def test_mutual_tls(tmp_path: Path):
    """The documented mutual-TLS variation: the router (``--tls-ca --tls-mtls``) takes a
    client with a certificate signed by the CA (made by the page's ``client-cert`` commands)
    and refuses one with the CA but no certificate."""
    pem = _make_ca(tmp_path)
    subprocess.run(["sh", "-e", "-c", _doc_blocks()[1]["client-cert"]], cwd=tmp_path,
                   check=True, capture_output=True, timeout=60)  # fmt: skip
    ep = f"tls/localhost:{free_port()}"
    p = start_router_process(
        ep, "--tls-cert", str(pem["cert"]), "--tls-key", str(pem["key"]),
        "--tls-ca", str(pem["ca"]), "--tls-mtls",
    )  # fmt: skip
    try:
        ca = {"transport/link/tls/root_ca_certificate": str(pem["ca"])}
        mine = {
            **ca,
            "transport/link/tls/enable_mtls": True,
            "transport/link/tls/connect_certificate": str(tmp_path / "gcs.pem"),
            "transport/link/tls/connect_private_key": str(tmp_path / "gcs.key"),
        }
        with pytest.raises(ZenohOpenError):  # the CA alone is not enough: no certificate
            ZenohTransport("gcs", "1", connect=[ep], mode="client", config_overrides=ca)
        with (
            ZenohTransport(
                "vehicle", "1", connect=[ep], mode="client", config_overrides=mine
            ) as veh,
            ZenohTransport("gcs", "1", connect=[ep], mode="client", config_overrides=mine) as gcs,
        ):
            assert gcs.wait_event("1", "join", TIMEOUT_S)
            deadline = time.monotonic() + TIMEOUT_S
            got: list[bytes] = []
            while not got and time.monotonic() < deadline:
                gcs.send(b"over-mtls", reliable=True)
                veh.wait(0.05)
                got += veh.recv_all()
            assert b"over-mtls" in got
    finally:
        p.terminate()
        p.wait(5)


def test_readonly_user_cannot_forge_telemetry_or_a_vehicle(secured_router):
    """Beyond commands: the read-only user's puts on ``down`` (forged telemetry) and its
    liveliness tokens (a forged vehicle) are denied too; the same by the full user arrive,
    so the check can fail."""
    ep = secured_router
    forged = {}
    with (
        _client("vehicle", ep, "vehicle1", "vpass") as veh,
        ZenohTransport(
            "gcs", "*", connect=[ep], mode="client", config_overrides=_cred("gcs", "gpass")
        ) as gcs,
    ):
        assert gcs.wait_event("1", "join", TIMEOUT_S)
        for user, pw, vid in (("viewer", "vwpass", "7"), ("gcs", "gpass", "8")):
            cfg = build_config(mode="client", connect=[ep], overrides=_cred(user, pw))
            with zenoh.open(cfg) as s:
                token = s.liveliness().declare_token(key_exprs(vid)["alive"])
                pub = s.declare_publisher(key_exprs("1")["down"])
                joined = gcs.wait_event(vid, "join", 1.5 if user == "viewer" else TIMEOUT_S)
                fake = f"forged-{user}".encode()
                got: list[bytes] = []
                deadline = time.monotonic() + (1.0 if user == "viewer" else TIMEOUT_S)
                while time.monotonic() < deadline and not (fake in got and b"real" in got):
                    pub.put(fake)
                    veh.send(b"real")  # the vehicle's telemetry keeps arriving meanwhile
                    gcs.wait(0.05)
                    got += [d for _, d in gcs.recv_from()]
                forged[user] = (joined, fake in got, b"real" in got)
                token.undeclare()
    assert forged["viewer"] == (False, False, True), forged
    assert forged["gcs"] == (True, True, True), forged


# ---- the setup of docs/zenoh.md, as written there ---------------------------------------------
DOC = Path(__file__).resolve().parents[1] / "docs" / "zenoh.md"
DOC_PORT = "7448"
QUADFTC = [sys.executable, "-m", "ground_station.cli"]  # the `quadftc` console script


def _doc_blocks() -> tuple[dict[str, str], dict[str, str]]:
    """``({file name: content}, {command name: text})`` of the secure-setup section."""
    text = DOC.read_text()
    text = text[text.index("## Secure setup") : text.index("## Router restarts")]
    blocks = re.findall(r"<!-- (file|run): (\S+) -->\n *```[\w-]*\n(.*?)```", text, re.S)
    blocks = [(k, n, textwrap.dedent(b)) for k, n, b in blocks]  # a block may sit in a list
    files = {name: body for kind, name, body in blocks if kind == "file"}
    runs = {name: body for kind, name, body in blocks if kind == "run"}
    return files, runs


def _doc_command(runs: dict[str, str], name: str, port: str) -> tuple[dict[str, str], list[str]]:
    """The documented command ``name``: its leading ``VAR=value`` words and its argv."""
    (line,) = [ln for ln in runs[name].splitlines() if ln.strip() and not ln.startswith("#")]
    words = shlex.split(line.replace(DOC_PORT, port))
    env = {}
    while "=" in words[0] and not words[0].startswith("-"):
        k, _, v = words.pop(0).partition("=")
        env[k] = v
    assert words[0] == "quadftc", line
    return env, words


def test_doc_secure_setup_is_complete():
    files, runs = _doc_blocks()
    assert set(files) == {"creds.txt", "router.json5", "vehicle1.json5", "client.json5"}
    assert set(runs) >= {"certs", "router", "vehicle", "gcs-status", "gcs-inject", "viewer-status",
                         "viewer-arm", "viewer-inject", "nocreds"}  # fmt: skip
    # the documented router block is exactly what readonly_acl builds (zenoh normalizes both)
    doc_cfg = zenoh.Config.from_json5(files["router.json5"])
    ref = zenoh.Config()
    ref.insert_json5("access_control", json.dumps(readonly_acl(["viewer"])))
    assert json.loads(doc_cfg.get_json("access_control")) == json.loads(
        ref.get_json("access_control")
    )


@pytest.mark.slow
@pytest.mark.skipif(shutil.which("openssl") is None, reason="the documented setup uses openssl")
def test_documented_secure_setup(tmp_path: Path, monkeypatch, capsys):
    """docs/zenoh.md "Secure setup", its files and commands as written (the port 7448 made a
    free one; the vehicle's UDP ports kept off the defaults): the full ground station watches
    and injects; the read-only one watches, and its command and fault injection never reach
    the vehicle (no answer, nothing in the vehicle's event log, its state unchanged); a
    client without credentials, with a wrong password or without the CA cannot join."""
    from ground_station import cli
    from ground_station.client import Vehicle

    port = str(free_port())
    files, runs = _doc_blocks()
    for name, body in files.items():
        (tmp_path / name).write_text(body.replace(DOC_PORT, port))
    _make_ca(tmp_path)
    monkeypatch.chdir(tmp_path)  # the configs name their files relative to it

    def run(name: str, *, env: dict[str, str] | None = None, url_edit=None) -> tuple[int, str]:
        doc_env, argv = _doc_command(runs, name, port)
        monkeypatch.delenv("QUADFTC_ZENOH_PASSWORD", raising=False)
        for k, v in {**doc_env, **(env or {})}.items():
            monkeypatch.setenv(k, v)
        if url_edit is not None:
            i = argv.index("--url") + 1
            argv[i] = url_edit(argv[i])
        capsys.readouterr()
        rc = cli.main(argv[1:])
        out, err = capsys.readouterr()
        return rc, out + err

    _, r_argv = _doc_command(runs, "router", port)
    assert r_argv[1] == "router"
    router = start_router_process(None, *r_argv[2:], cmd=[*QUADFTC, "router"], cwd=tmp_path)
    log_dir = tmp_path / "vlog"
    _, v_argv = _doc_command(runs, "vehicle", port)
    test_only = ["--no-api", "--bind-gcs", "0", "--gcs-udp", f"127.0.0.1:{free_port()}",
                 "--log", str(log_dir)]  # fmt: skip
    veh = subprocess.Popen([*QUADFTC, *v_argv[1:], *test_only], cwd=tmp_path,
                           stdout=subprocess.DEVNULL, stderr=subprocess.DEVNULL)  # fmt: skip

    def faults_injected() -> list[dict]:
        lines = (log_dir / "events.jsonl").read_text().splitlines()
        return [r for r in map(json.loads, lines) if r["event"] == "fault_inject"]

    try:
        viewer_url = _doc_command(runs, "viewer-status", port)[1][-1]
        monkeypatch.setenv("QUADFTC_ZENOH_PASSWORD", "viewer-secret")
        with Vehicle.connect(viewer_url, timeout=60) as watcher:  # the vehicle is up
            watcher.wait_ready(30)
            assert run("gcs-status")[0] == 0
            rc, text = run("viewer-status")
            assert rc == 0 and "disarmed" in text.lower(), text
            # the viewer's arm and fault injection: no answer, and nothing changes
            rc, text = run("viewer-arm")
            assert rc == 3 and "no answer from the vehicle" in text, text
            rc, text = run("viewer-inject")
            assert rc == 3 and "no answer from the vehicle" in text, text
            st = watcher.wait_message("QFTC_FAULT_STATUS", timeout=10)  # sent after them
            assert st.n_active == 0 and watcher.wait_message("HEARTBEAT").base_mode & 128 == 0
            assert faults_injected() == []
            # the full ground station's injection arrives, and the viewer watches it
            rc, text = run("gcs-inject")
            assert rc == 0 and "injected on fa1" in text, text
            watcher.wait_for(lambda v: "fa1" in ((v.fault_status or {}).get("active") or {}), 10)
            assert [f["segment"]["channel"] for f in faults_injected()] == ["fa1"]
        # who cannot join: no credentials, a wrong password, no CA
        rc, text = run("nocreds")
        assert rc == 2 and "cannot open a Zenoh client session" in text and "credentials" in text
        rc, text = run("gcs-status", env={"QUADFTC_ZENOH_PASSWORD": "wrong"})
        assert rc == 2 and "cannot open a Zenoh client session" in text, text
        rc, text = run("gcs-status", url_edit=lambda u: u.replace("&config=client.json5", ""))
        assert rc == 2 and "cannot open a Zenoh client session" in text, text
    finally:
        stop_process(veh)
        router.terminate()
        router.wait(5)
    assert veh.returncode == 0

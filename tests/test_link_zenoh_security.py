"""Zenoh router security over loopback: user/password authentication, a read-only ground
station (access control) and TLS with a self-signed CA made with openssl."""

from __future__ import annotations

import json
import shutil
import subprocess
import time
from pathlib import Path

import pytest

from link.router import readonly_acl
from link.transport import free_port, start_router_process
from link.zenoh_link import ZenohOpenError, ZenohTransport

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
    """A self-signed CA and a server certificate for localhost/127.0.0.1 (openssl)."""
    ca_key, ca, key, csr, crt, ext = (
        d / n for n in ("ca.key", "ca.pem", "srv.key", "srv.csr", "srv.pem", "ext.cnf")
    )
    ext.write_text("subjectAltName=DNS:localhost,IP:127.0.0.1\n")
    run = lambda *a: subprocess.run(["openssl", *a], check=True, capture_output=True, timeout=30)  # noqa: E731
    run(
        "req",
        "-x509",
        "-newkey",
        "rsa:2048",
        "-nodes",
        "-keyout",
        str(ca_key),
        "-out",
        str(ca),
        "-days",
        "2",
        "-subj",
        "/CN=quadftc test CA",
    )
    run(
        "req",
        "-newkey",
        "rsa:2048",
        "-nodes",
        "-keyout",
        str(key),
        "-out",
        str(csr),
        "-subj",
        "/CN=localhost",
    )
    run(
        "x509",
        "-req",
        "-in",
        str(csr),
        "-CA",
        str(ca),
        "-CAkey",
        str(ca_key),
        "-CAcreateserial",
        "-out",
        str(crt),
        "-days",
        "2",
        "-extfile",
        str(ext),
    )
    return {"ca": ca, "key": key, "cert": crt}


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

"""A flight in Rerun (the ``rerun-sdk`` extra): the 3D pose and path against the reference,
the attitude against its setpoint, the rotor speeds, every fault estimate against its truth
(and truth + disturbance), the wind, and the events as markers; to an ``.rrd`` file, Rerun's
viewer, or its web viewer served locally (docs/data.md, "Rerun").

Entity paths (paper frame, Z up; time line ``sim_time``): ``world/vehicle`` (Transform3D and a
box), ``world/path``, ``world/reference``, ``world/events``; ``attitude/{phi,theta,psi}`` and
``attitude/{phi,theta,psi}_d``; ``rotors/omega1..4``; ``faults/{fa1..fs6}/{estimate,truth,
truth_plus_d0}``; ``wind/gust/*``, ``wind/d0/*``; ``events`` (TextLog).
"""

from __future__ import annotations

import ctypes
import math
import os
import signal
import socket
import subprocess
import sys
import tempfile
import time
from collections.abc import Mapping, Sequence
from pathlib import Path
from typing import Any

import numpy as np

from firmware_sim.model.faults import ACTUATOR_CHANNELS, SENSOR_CHANNELS
from firmware_sim.model.wind import D0_NAMES
from firmware_sim.sim.schema import field_columns
from ground_station.data.rerun_defaults import WEB_PORT
from link import frames
from link.processes import stop_process

TIMELINE = "sim_time"
#: d0 channel added to each actuator channel's truth (fa1 -> d_phi, ..., fa4 -> d_z)
D0_OF_FA = (0, 1, 2, 5)
#: the flown path is re-sent with at most this many points
PATH_POINTS = 2000
#: ``--rerun-web``: the web viewer's address, and how long its server may take to start [s]
LOOPBACK = "127.0.0.1"
SERVER_START_S = 30.0
#: closing: how long the last flush to the sinks may take [s] (Rerun's default waits forever
#: on a server that stopped reading; a file sink flushes in milliseconds)
FLUSH_TIMEOUT_S = 30.0


def rerun() -> Any:
    """The ``rerun`` module, or a clear error when the extra is not installed."""
    try:
        import rerun as rr  # optional (pip install 'quadftc[rerun]'): only the Rerun view needs it
    except ImportError:
        raise SystemExit(
            "error: --rerun needs the rerun-sdk package: pip install 'quadftc[rerun]'"
        ) from None
    return rr


def rerun_binary() -> str:
    """The ``rerun`` executable that the rerun-sdk wheel bundles (``RERUN_CLI_PATH`` overrides
    it, as for ``python -m rerun_cli``, whose wrapper process we skip: terminating it would
    orphan the viewer server)."""
    import rerun_cli  # optional, with rerun-sdk: only --rerun-web needs it

    if os.environ.get("RERUN_CLI_PATH"):
        return os.environ["RERUN_CLI_PATH"]
    path = Path(rerun_cli.__file__).parent / ("rerun.exe" if sys.platform == "win32" else "rerun")
    if not path.is_file():
        raise SystemExit(f"error: --rerun-web: no rerun executable at {path} (reinstall rerun-sdk)")
    return str(path)


def _die_with_parent(parent: int) -> Any:
    """A ``preexec_fn`` for the server child: on Linux the kernel sends it SIGTERM when the
    thread that started it ends (``prctl(PR_SET_PDEATHSIG)``), so a ground station stopped by
    SIGTERM or SIGKILL, which runs no cleanup, leaves no server behind; None elsewhere."""
    if not sys.platform.startswith("linux"):
        return None
    # looked up here: the child of a threaded process should do no more than call it
    prctl = ctypes.CDLL(None, use_errno=True).prctl

    def preexec() -> None:
        prctl(1, int(signal.SIGTERM))  # 1: PR_SET_PDEATHSIG
        if os.getppid() != parent:  # the parent died before prctl: nothing would signal us
            os._exit(0)

    return preexec


def quaternion_xyzw(phi: Any, theta: Any, psi: Any) -> np.ndarray:
    """Body-to-world quaternion (x, y, z, w) of paper-frame ZYX Euler angles [rad]."""
    w, x, y, z = frames.quaternion_frd(phi, theta, psi)  # the same ZYX formula, any frame pair
    return np.stack(np.broadcast_arrays(x, y, z, w), axis=-1)


class RerunView:
    """One Rerun recording of a flight.

    Args:
        name: the recording's name (shown in the viewer).
        rrd: write the recording to this ``.rrd`` file.
        web: serve it to a browser: Rerun's own server (``rerun --serve-web``, a child
            process) hosts the web viewer (``web_port``, default Rerun's 9090) and a gRPC proxy
            on a free port, both bound to 127.0.0.1 (the SDK's in-process servers bind every
            interface); the proxy's URL is in :attr:`url`, the browser's in :attr:`web_url`.
            :meth:`close` stops the server; on Linux it also ends with the thread that made
            the view (a killed ground station leaves none behind).
        spawn: open Rerun's native viewer (when neither ``rrd`` nor ``web`` is given).
    """

    def __init__(
        self,
        name: str,
        rrd: str | Path | None = None,
        *,
        web: bool = False,
        web_port: int | None = None,
        spawn: bool = True,
    ) -> None:
        rr = self.rr = rerun()
        # we send whole columns at most twice a second: the batcher need not wake every 8 ms
        batcher = rr.ChunkBatcherConfig(flush_tick=0.5)
        self.rec = rr.RecordingStream("quadftc", recording_id=None, batcher_config=batcher)
        self.rec.send_recording_name(name)
        self.url: str | None = None
        self.web_url: str | None = None  # the address to open in a browser (with ``web``)
        self._server: subprocess.Popen[bytes] | None = None
        sinks: list[Any] = []
        if rrd is not None:
            sinks.append(rr.FileSink(str(rrd)))
        if web:
            self.url = self._serve_web(web_port or WEB_PORT)
            self.web_url = f"http://{LOOPBACK}:{web_port or WEB_PORT}/?url={self.url}"
            sinks.append(rr.GrpcSink(self.url))
        if sinks:
            self.rec.set_sinks(*sinks)
        elif spawn:
            self.rec.spawn()
        self.rec.log("world", rr.ViewCoordinates.RIGHT_HAND_Z_UP, static=True)
        self.rec.log(
            "world/vehicle/body",
            rr.Boxes3D(half_sizes=[[0.3, 0.3, 0.06]], colors=[[60, 120, 220]]),
            static=True,
        )
        self.path: list[tuple[float, float, float]] = []
        self.ref_path: list[tuple[float, float, float]] = []
        # live telemetry (log_message): queued series, poses (t, position, attitude), the last
        # attitude [rad] and message time [s]
        self._pending: dict[str, tuple[list[float], list[float]]] = {}
        self._poses: tuple[list[float], list[Any], list[Any]] = ([], [], [])
        self.att = (0.0, 0.0, 0.0)
        self.t_last = 0.0

    def _serve_web(self, web_port: int) -> str:
        """Start ``rerun --serve-web`` on loopback; wait until its gRPC proxy accepts."""
        with socket.socket() as probe:
            probe.bind((LOOPBACK, 0))
            grpc_port = probe.getsockname()[1]
        cmd = [rerun_binary(), "--serve-web", "--bind", LOOPBACK,
               "--web-viewer-port", str(web_port), "--port", str(grpc_port)]  # fmt: skip
        # its log to a file, not a pipe nobody reads once it runs (a full pipe would stall it)
        log = tempfile.TemporaryFile()
        self._server = subprocess.Popen(
            cmd,
            stdin=subprocess.DEVNULL,
            stdout=subprocess.DEVNULL,
            stderr=log,
            preexec_fn=_die_with_parent(os.getpid()),
        )
        deadline = time.monotonic() + SERVER_START_S
        while time.monotonic() < deadline:
            if self._server.poll() is not None:
                log.seek(0)
                err = log.read().decode(errors="replace")
                raise SystemExit(
                    f"error: --rerun-web: Rerun's web viewer server exited ({' '.join(cmd[1:])}): "
                    f"{err.strip()[-400:] or 'no message'} (is port {web_port} in use?)"
                )
            try:
                for port in (grpc_port, web_port):
                    socket.create_connection((LOOPBACK, port), timeout=0.2).close()
                return f"rerun+http://{LOOPBACK}:{grpc_port}/proxy"
            except OSError:
                time.sleep(0.1)
        self._stop_server()
        raise SystemExit(
            f"error: --rerun-web: Rerun's server did not listen within {SERVER_START_S} s"
        )

    def _stop_server(self) -> None:
        if self._server is not None:
            stop_process(self._server, 10.0)

    # ---- a whole run at once --------------------------------------------------------------
    def _series(self, path: str, t: np.ndarray, values: np.ndarray) -> None:
        keep = np.isfinite(values)
        if keep.any():
            rr = self.rr
            self.rec.send_columns(
                path,
                indexes=[rr.TimeColumn(TIMELINE, duration=t[keep])],
                columns=rr.Scalars.columns(scalars=values[keep]),
            )

    def log_fields(self, fields: Mapping[str, np.ndarray], controller: str = "absmc") -> None:
        """Send a logged run (schema fields of one vehicle, ``t`` among them) as columns."""
        rr = self.rr
        t = fields["t"]
        ok = np.isfinite(t)
        f = {k: v[ok] for k, v in fields.items()}
        t = t[ok]
        x = f["x"]
        self.rec.send_columns(
            "world/vehicle",
            indexes=[rr.TimeColumn(TIMELINE, duration=t)],
            columns=rr.Transform3D.columns(
                translation=x[:, [6, 8, 10]], quaternion=quaternion_xyzw(x[:, 0], x[:, 2], x[:, 4])
            ),
        )
        step = max(1, x.shape[0] // PATH_POINTS)
        self.rec.log("world/path", rr.LineStrips3D([x[::step][:, [6, 8, 10]]]), static=True)
        if "ref" in f:
            ref = f["ref"]
            self.rec.log(
                "world/reference",
                rr.LineStrips3D([ref[::step, 0:3]], colors=[[230, 140, 30]]),
                static=True,
            )
        for j, name in enumerate(("phi", "theta", "psi")):
            self._series(f"attitude/{name}", t, x[:, 2 * j])
        if "ctrl" in f:
            for j, name in enumerate(("phi_d", "theta_d", "psi_d")):
                self._series(f"attitude/{name}", t, f["ctrl"][:, j])
        if "omega" in f:
            for j in range(4):
                self._series(f"rotors/omega{j + 1}", t, f["omega"][:, j])
        if "est" in f:
            for j, ch in enumerate(ACTUATOR_CHANNELS + SENSOR_CHANNELS):
                self._series(f"faults/{ch}/estimate", t, f["est"][:, 12 + j])
        if "fa" in f:
            for j, ch in enumerate(ACTUATOR_CHANNELS):
                self._series(f"faults/{ch}/truth", t, f["fa"][:, j])
                if "d0" in f:
                    lumped = f["fa"][:, j] + f["d0"][:, D0_OF_FA[j]]
                    self._series(f"faults/{ch}/truth_plus_d0", t, lumped)
        if "fs" in f:
            for j, ch in enumerate(SENSOR_CHANNELS):
                self._series(f"faults/{ch}/truth", t, f["fs"][:, j])
        if "gust" in f:
            for j, c in enumerate(field_columns("gust", controller)):
                self._series(f"wind/gust/{c.name}", t, f["gust"][:, j])
        if "d0" in f:
            for j, name in enumerate(D0_NAMES):
                self._series(f"wind/d0/{name}", t, f["d0"][:, j])

    def log_events(
        self, events: Sequence[tuple[float, str]], fields: Mapping[str, np.ndarray] | None = None
    ) -> None:
        """Events (t [s], text) as TextLog entries and, with the run's fields, as red markers
        at the vehicle's position at that time."""
        rr = self.rr
        for t_s, text in events:
            self.rec.set_time(TIMELINE, duration=float(t_s))
            level = "WARN" if text.startswith("fault") else "INFO"
            self.rec.log("events", rr.TextLog(text, level=level))
            if fields is not None and fields["t"].size:
                i = int(np.clip(np.searchsorted(fields["t"], t_s), 0, fields["t"].size - 1))
                p = fields["x"][i, [6, 8, 10]]
                if np.isfinite(p).all():
                    self.rec.log(
                        "world/events",
                        rr.Points3D([p], radii=[0.08], colors=[[220, 40, 40]], labels=[text]),
                    )

    # ---- live telemetry -------------------------------------------------------------------
    def _put(self, path: str, t: float, value: float) -> None:
        ts, vs = self._pending.setdefault(path, ([], []))
        ts.append(t)
        vs.append(value)

    def log_message(self, m: Any) -> None:
        """Queue one telemetry message (ATTITUDE, LOCAL_POSITION_NED, POSITION_TARGET_LOCAL_NED,
        SERVO_OUTPUT_RAW, QFTC_FAULT_ESTIMATE, QFTC_FAULT_TRUTH, QFTC_CONTROLLER_STATE,
        STATUSTEXT) at its simulation time; :meth:`flush_live` sends what was queued, one
        column per entity (a message at a time would cost several times the CPU)."""
        typ = m.get_type()
        if hasattr(m, "time_boot_ms"):
            t = m.time_boot_ms * 1e-3
        elif hasattr(m, "time_usec"):
            t = m.time_usec * 1e-6
        else:
            t = self.t_last
        self.t_last = t
        put = self._put
        if typ == "ATTITUDE":
            self.att = frames.att_frd_to_paper(m.roll, m.pitch, m.yaw)
            for name, v in zip(("phi", "theta", "psi"), self.att, strict=True):
                put(f"attitude/{name}", t, v)
        elif typ == "LOCAL_POSITION_NED":
            p = frames.pos_ned_to_paper(m.x, m.y, m.z)
            self._poses[0].append(t)
            self._poses[1].append(p)
            self._poses[2].append(self.att)
            self.path.append(p)
        elif typ == "POSITION_TARGET_LOCAL_NED":
            p = frames.pos_ned_to_paper(m.x, m.y, m.z)
            if all(math.isfinite(v) for v in p):
                self.ref_path.append(p)
        elif typ == "QFTC_CONTROLLER_STATE":
            for name, v in (("phi_d", m.phi_d), ("theta_d", m.theta_d), ("psi_d", m.psi_d)):
                put(f"attitude/{name}", t, v)
        elif typ == "SERVO_OUTPUT_RAW":
            for j in range(4):
                put(f"rotors/pwm{j + 1}", t, getattr(m, f"servo{j + 1}_raw"))
        elif typ == "QFTC_FAULT_ESTIMATE":
            for ch, v in zip(ACTUATOR_CHANNELS + SENSOR_CHANNELS, [*m.f_hat_a, *m.f_hat_s],
                             strict=True):  # fmt: skip
                put(f"faults/{ch}/estimate", t, v)
        elif typ == "QFTC_FAULT_TRUTH":
            for j, ch in enumerate(ACTUATOR_CHANNELS):
                put(f"faults/{ch}/truth", t, m.f_a[j])
                put(f"faults/{ch}/truth_plus_d0", t, m.f_a[j] + m.d0[D0_OF_FA[j]])
            for j, ch in enumerate(SENSOR_CHANNELS):
                put(f"faults/{ch}/truth", t, m.f_s[j])
            for name, v in zip(D0_NAMES, m.d0, strict=True):
                put(f"wind/d0/{name}", t, v)
        elif typ == "STATUSTEXT":
            rr = self.rr
            text = m.text if isinstance(m.text, str) else bytes(m.text).decode(errors="replace")
            self.rec.set_time(TIMELINE, duration=t)
            level = "WARN" if m.severity <= 4 else "INFO"
            self.rec.log("events", rr.TextLog(text.rstrip("\x00"), level=level))
            if self.path:
                self.rec.log(
                    "world/events",
                    rr.Points3D([self.path[-1]], radii=[0.08], colors=[[220, 40, 40]]),
                )

    def flush_live(self) -> None:
        """Send the queued telemetry: one column per entity, the pose, the two paths."""
        rr = self.rr
        for path, (ts, vs) in self._pending.items():
            if ts:
                self._series(path, np.asarray(ts), np.asarray(vs, dtype=float))
        self._pending = {}
        ts, ps, atts = self._poses
        if ts:
            a = np.asarray(atts)
            self.rec.send_columns(
                "world/vehicle",
                indexes=[rr.TimeColumn(TIMELINE, duration=np.asarray(ts))],
                columns=rr.Transform3D.columns(
                    translation=np.asarray(ps),
                    quaternion=quaternion_xyzw(a[:, 0], a[:, 1], a[:, 2]),
                ),
            )
            self.rec.set_time(TIMELINE, duration=ts[-1])
            step = max(1, len(self.path) // PATH_POINTS)
            self.rec.log("world/path", rr.LineStrips3D([self.path[::step]]))
            if self.ref_path:
                step = max(1, len(self.ref_path) // PATH_POINTS)
                self.rec.log(
                    "world/reference",
                    rr.LineStrips3D([self.ref_path[::step]], colors=[[230, 140, 30]]),
                )
        self._poses = ([], [], [])

    def close(self) -> None:
        """Flush and close the sinks (the ``.rrd`` gets its footer)."""
        self.flush_live()
        self.rec.flush(timeout_sec=FLUSH_TIMEOUT_S)
        self.rec.disconnect()
        self._stop_server()

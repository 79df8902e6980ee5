"""link.processes.stop_process: SIGTERM, then SIGKILL after the grace, never a hang."""

from __future__ import annotations

import signal
import subprocess
import sys
import time

from link.processes import stop_process


def _child(code: str) -> subprocess.Popen:
    proc = subprocess.Popen(
        [sys.executable, "-c", f"import signal, sys, time\n{code}\nprint('up', flush=True)\n"
         "time.sleep(60)"],
        stdout=subprocess.PIPE,
        text=True,
    )  # fmt: skip
    assert proc.stdout is not None and proc.stdout.readline() == "up\n"
    return proc


def test_a_process_that_exits_on_sigterm_is_not_killed():
    assert stop_process(_child("")) == -signal.SIGTERM


def test_a_process_that_ignores_sigterm_is_killed_after_the_grace():
    proc = _child("signal.signal(signal.SIGTERM, signal.SIG_IGN)")
    t0 = time.monotonic()
    assert stop_process(proc, grace_s=0.5) == -signal.SIGKILL
    assert 0.5 <= time.monotonic() - t0 < 5.0


def test_a_process_that_has_exited_keeps_its_exit_code():
    proc = subprocess.Popen([sys.executable, "-c", "raise SystemExit(3)"])
    proc.wait(10)
    assert stop_process(proc) == 3

"""Stopping a child process quadftc started (a vehicle, a swarm, a Zenoh router, a viewer):
SIGTERM first, so that it flushes its logs, then SIGKILL; bounded, it never hangs the caller."""

from __future__ import annotations

import subprocess

#: how long a process SIGKILLed is waited for [s]
KILL_WAIT_S = 5.0


def stop_process(proc: subprocess.Popen, grace_s: float = 10.0) -> int | None:
    """Stop ``proc``: SIGTERM, then SIGKILL if it has not exited within ``grace_s`` [s].
    Returns its exit code (None only if it outlived SIGKILL by :data:`KILL_WAIT_S`); a process
    that has exited already is left as it is."""
    if proc.poll() is None:
        proc.terminate()
        try:
            proc.wait(grace_s)
        except subprocess.TimeoutExpired:
            proc.kill()
            try:
                proc.wait(KILL_WAIT_S)
            except subprocess.TimeoutExpired:
                return None
    return proc.returncode

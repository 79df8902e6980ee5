"""Suite-wide set-up: Ctrl-C reaches every process the suite starts.

A shell without job control starts a background command with SIGINT ignored (``( make test & )``
in a script, some CI runners), and every process the suite starts inherits that. The tests of
Ctrl-C (a tune stopped and resumed, a run serving the Rerun viewer) would then wait for a signal
that never arrives. Python's own handler is put back here, in the main process and in each
pytest-xdist worker, before any test runs.
"""

from __future__ import annotations

import signal

import pytest


def pytest_configure(config: pytest.Config) -> None:
    if signal.getsignal(signal.SIGINT) is signal.SIG_IGN:
        signal.signal(signal.SIGINT, signal.default_int_handler)

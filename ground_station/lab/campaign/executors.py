"""Where units run: in this process, on a local process pool or on a Dask cluster
(docs/campaigns.md, "Running"; docs/reliability.md).

Every executor has ``slots`` (the units it keeps in flight), ``submit(payload)``,
``wait_any(pending)`` -> (the finished ``(payload, records)`` pairs, those still pending), a
dead worker's units answered as ``lost`` records, and ``close(cancel)``. Live mode's executor is
:class:`ground_station.lab.campaign.live.LiveExecutor`."""

from __future__ import annotations

import multiprocessing
from concurrent.futures import FIRST_COMPLETED, ProcessPoolExecutor, wait
from concurrent.futures.process import BrokenProcessPool
from typing import Any

from firmware_sim.config.errors import ConfigError
from ground_station.lab.campaign.units import lost_records, run_unit


def default_workers() -> int:
    """The default ``--workers``: 1, i.e. in this process with the stepper's own multi-core
    kernel (measured on the 2-core machine, docs/campaigns.md: the batch kernel already uses
    both cores, and one process avoids the pool's start-up and its second copy of the compiled
    code; two pool workers with one kernel thread each give the same throughput within noise)."""
    return 1


def pool_context() -> Any:
    """The start method of our process pools: forkserver where there is one, else spawn (never
    fork: the parent's numba threads and open sockets must not be copied)."""
    methods = multiprocessing.get_all_start_methods()
    return multiprocessing.get_context("forkserver" if "forkserver" in methods else "spawn")


class InlineExecutor:
    """Runs units in this process, one at a time (parallel kernel inside)."""

    def __init__(self) -> None:
        self.slots = 1

    def submit(self, payload: dict) -> Any:
        return payload

    def wait_any(self, pending: list) -> tuple[list, list]:
        p = pending[0]
        return [(p, run_unit(p))], pending[1:]

    def close(self, cancel: bool = False) -> None:
        pass


class PoolExecutor:
    """A local :class:`concurrent.futures.ProcessPoolExecutor` (forkserver, else spawn).

    A worker that dies (SIGKILL, the out-of-memory killer, a crash in compiled code) breaks the
    whole pool: the units in flight on it come back as ``lost`` records (those that finished
    before the break keep their results), and the next submission starts a fresh pool.
    ``retry_lost``: the campaign flies each lost unit once more, alone on the pool."""

    retry_lost = True
    #: seconds the other units of a broken pool get to report the break (a broken pool fails
    #: all its futures at once); one still running after that is recorded lost, not waited for
    break_wait_s = 60.0

    def __init__(self, workers: int) -> None:
        self.workers = workers
        self.slots = 2 * workers
        self.breaks = 0
        self._new_pool()

    def _new_pool(self) -> None:
        self.pool = ProcessPoolExecutor(max_workers=self.workers, mp_context=pool_context())

    def _restart(self) -> None:
        self.breaks += 1
        self.pool.shutdown(wait=False, cancel_futures=True)
        self._new_pool()

    def submit(self, payload: dict) -> Any:
        try:
            fut = self.pool.submit(run_unit, payload)
        except BrokenProcessPool:  # broke since the last wait: its futures report it there
            self._restart()
            fut = self.pool.submit(run_unit, payload)
        fut.payload = payload  # type: ignore[attr-defined]
        fut.pool = self.pool  # type: ignore[attr-defined]
        return fut

    def wait_any(self, pending: list) -> tuple[list, list]:
        done, rest = wait(pending, return_when=FIRST_COMPLETED)
        broken = {
            f.pool
            for f in done
            if not f.cancelled() and isinstance(f.exception(), BrokenProcessPool)
        }
        hung: set = set()
        if broken:
            # every unit on a broken pool ends at once: take what finished before the break
            same = {f for f in rest if f.pool in broken}
            fin, hung = wait(same, timeout=self.break_wait_s)
            for f in hung:  # not expected: a broken pool fails all its futures
                f.cancel()  # False for one running: it stays in `hung`, lost below
            late = {f for f in hung if f.done()}  # cancelled, or finished since the wait
            done, rest, hung = done | fin | late, rest - same, hung - late
            if self.pool in broken:
                self._restart()
        out = [
            # never f.exception() or f.result() here: they would block until it ends (or never)
            (
                f.payload,
                lost_records(f.payload, f"no answer {self.break_wait_s:g} s after its pool broke"),
            )
            for f in hung
        ]
        for f in done:
            if f.cancelled():
                out.append((f.payload, lost_records(f.payload, "cancelled with its broken pool")))
            elif f.exception() is None:
                out.append((f.payload, f.result()))
            else:
                e = f.exception()
                out.append((f.payload, lost_records(f.payload, f"{type(e).__name__}: {e}")))
        return out, list(rest)

    def close(self, cancel: bool = False) -> None:
        self.pool.shutdown(wait=not cancel, cancel_futures=cancel)


def dask_client(scheduler: Any) -> tuple[Any, bool]:
    """``(client, opened here)`` for ``--scheduler``: a Dask scheduler's address, connected to
    (30 s at most), or a ``dask.distributed.Client`` given as is. Raises :class:`ConfigError`
    when dask.distributed is not installed or the scheduler cannot be reached."""
    try:  # lazy: an optional dependency (the campaign extra), heavy to import
        from dask.distributed import Client
    except ImportError:
        raise ConfigError(
            "--scheduler",
            "scheduler",
            "dask.distributed is not installed",
            "pip install 'dask[distributed]'",
        ) from None
    if not isinstance(scheduler, str):
        return scheduler, False
    try:
        return Client(scheduler, timeout=30), True
    except (OSError, TimeoutError, ValueError) as e:
        raise ConfigError(
            "--scheduler",
            "scheduler",
            f"cannot reach the Dask scheduler {scheduler!r} ({e})",
            "the address of a running scheduler, tcp://HOST:8786",
        ) from None


class DaskExecutor:
    """Units as tasks on a Dask distributed cluster (``dask.distributed.Client``)."""

    def __init__(self, scheduler: Any) -> None:
        self.client, self._own = dask_client(scheduler)  # says so if dask is not installed
        from dask.distributed import wait  # lazy, as in dask_client

        n = sum(self.client.nthreads().values()) or 1
        self.slots = 2 * n
        self.fatal: str | None = None  # set when the cluster is gone: the campaign stops
        self._wait = wait

    def submit(self, payload: dict) -> Any:
        fut = self.client.submit(run_unit, payload, pure=False)
        fut.payload = payload
        return fut

    def wait_any(self, pending: list) -> tuple[list, list]:
        try:
            res = self._wait(pending, return_when="FIRST_COMPLETED")
        except Exception as e:  # the scheduler is gone: every future in flight was cancelled
            lines = [x.strip() for x in str(e).splitlines() if x.strip()] or [type(e).__name__]
            why = next((x for x in lines if x.startswith("Message:")), lines[0])[:300]
            self.fatal = f"lost the Dask scheduler ({why})"
            return [(f.payload, lost_records(f.payload, self.fatal)) for f in pending], []
        out = []
        for f in res.done:
            try:
                out.append((f.payload, f.result()))
            except Exception as e:  # run_unit never raises: the worker or the cluster failed
                # (KilledWorker: the task's workers died allowed-failures + 1 times; Dask
                # itself re-runs a task whose worker died before that)
                out.append((f.payload, lost_records(f.payload, f"{type(e).__name__}: {e}")))
        return out, list(res.not_done)

    def close(self, cancel: bool = False) -> None:
        if self._own:
            self.client.close()

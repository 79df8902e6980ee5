"""The first run after an install or an upgrade compiles the stepper's numba kernels (a minute
or more on a loaded 2-core machine): the commands say so, and time it apart from the flight;
``quadftc compile`` compiles every built-in one into the cache ahead of time."""

from __future__ import annotations

import argparse
import multiprocessing
import os
import sys
import time
from collections.abc import Callable
from concurrent.futures import ProcessPoolExecutor, as_completed

from firmware_sim.config.scenario import Scenario, load_scenario, paper_scenario_path
from firmware_sim.fcs.reference.shaper import SetpointShaper
from firmware_sim.jit_cache import is_cached
from firmware_sim.registry import BUILTIN_CONTROLLERS, BUILTIN_OBSERVERS
from firmware_sim.sim.kernel import run_chunk, run_chunk_parallel
from firmware_sim.sim.simulation import PARALLEL_MIN_N, Simulation

__all__ = ["COMPILING", "compile_all", "compile_if_needed", "first_tick"]

COMPILING = (
    "compiling the simulation kernels (first run after an install or an upgrade; "
    "about a minute on 2 cores, then they load from the cache)..."
)


def compile_if_needed(sc: Scenario, n_vehicles: int = 1) -> float | None:
    """When numba's cache lacks a kernel that ``n_vehicles`` vehicles of ``sc`` will run (the
    serial one; the multi-core one too from ``PARALLEL_MIN_N`` vehicles), compile it here with
    one tick of a throwaway simulation, saying so on stderr, and return the time it took [s];
    else None at once. ``quadftc demo`` calls it before it starts a vehicle, whose first
    heartbeat would otherwise wait for the compile (a minute or more on a loaded 2-core machine)
    past the demo's start-up timeout; ``quadftc reproduce`` and a local campaign
    (:func:`~ground_station.lab.campaign.runner.run_campaign`) before they fly."""
    wanted = [run_chunk] + ([run_chunk_parallel] if n_vehicles >= PARALLEL_MIN_N else [])
    missing = [k for k in wanted if is_cached(k) is False and not k.signatures]
    if not missing:
        return None
    print(COMPILING, file=sys.stderr, flush=True)
    t0 = time.perf_counter()
    for kernel in missing:
        _one_tick(sc, parallel=kernel is run_chunk_parallel)()
    took = time.perf_counter() - t0
    print(f"compiled the kernels in {took:.0f} s", file=sys.stderr, flush=True)
    return took


def first_tick(sim: Simulation) -> float:
    """Fly the first tick alone and return its wall time [s]: numba compiles the kernel (the
    first run after an install or an upgrade, said on stderr first) or loads it from its cache
    there, so the real-time factor of the rest measures the flight only. A tick at a time gives
    the same numbers as a chunk at a time (tests/test_sim.py)."""
    kernel = run_chunk_parallel if sim.parallel else run_chunk
    compiling = is_cached(kernel) is False and not kernel.signatures
    if compiling:
        print(COMPILING, file=sys.stderr, flush=True)
    t0 = time.perf_counter()
    sim.advance(1)
    startup_s = time.perf_counter() - t0
    if compiling:
        print(f"compiled the kernels in {startup_s:.0f} s", file=sys.stderr, flush=True)
    return startup_s


def compile_all(
    progress: Callable[[str], None] | None = None, jobs: int = 1
) -> list[tuple[str, float]]:
    """Compile (or load from numba's cache) every kernel the built-ins fly: one tick of the
    paper's scenario 3 with each built-in controller (observer ``nuio``) and each built-in
    observer (controller ``absmc``) on the serial kernel, ``PARALLEL_MIN_N`` vehicles on the
    multi-core one, and a step of the vehicle's setpoint shaper. Returns ``(what, seconds)``
    per item, in that order; ``progress`` gets one line per item as it ends.

    ``jobs`` > 1: the items are shared among that many fresh processes (numba compiles in one
    thread, holding the GIL), each writing what it compiles into the same cache; an item's time
    is then its own process's."""
    items = _items()
    if jobs <= 1:
        return [_fly_item(items, i, progress) for i in range(len(items))]
    # the costliest items first, dealt round so that each process starts on a heavy one
    order = sorted(range(len(items)), key=lambda i: -items[i][2])
    shares = [order[j::jobs] for j in range(jobs) if order[j::jobs]]
    out: dict[int, tuple[str, float]] = {}
    spawn = multiprocessing.get_context("spawn")  # a clean interpreter: no LLVM state is forked
    with ProcessPoolExecutor(max_workers=len(shares), mp_context=spawn) as pool:
        for done in as_completed([pool.submit(_compile_share, share) for share in shares]):
            for i, what, took in done.result():
                out[i] = (what, took)
                if progress is not None:
                    progress(_line(what, took))
    return [out[i] for i in range(len(items))]


def _items() -> list[tuple[str, Callable[[], object], int]]:
    """``(what, how to fly it, rank)`` of every item :func:`compile_all` compiles; the rank
    orders the items by their compile time (measured: the ABSMC with the NUIO, which also pays
    for the plant's functions, about 17 s on an idle 2-core machine; the PID 12 s; the multi-core
    kernel 9 s; the KF 3 s; every other under 1 s)."""
    sc = load_scenario(paper_scenario_path(3))
    heavy = {"absmc": 5, "pid": 3, "kf": 2, "indi": 1}
    items: list[tuple[str, Callable[[], object], int]] = []
    for name in BUILTIN_CONTROLLERS:
        what = f"controller {name} (observer nuio)"
        items.append((what, _one_tick(sc, name, "nuio"), heavy.get(name, 0)))
    for name in BUILTIN_OBSERVERS:
        if name != "nuio":
            what = f"observer {name} (controller absmc)"
            items.append((what, _one_tick(sc, "absmc", name), heavy.get(name, 0)))
    what = f"{PARALLEL_MIN_N} vehicles on both cores"
    items.append((what, _one_tick(sc, "absmc", "nuio", True), 4))
    items.append(("the vehicle's setpoint shaper", lambda: SetpointShaper(sc.dt_s).step(), 0))
    return items


def _fly_item(
    items: list[tuple[str, Callable[[], object], int]],
    i: int,
    progress: Callable[[str], None] | None = None,
) -> tuple[str, float]:
    what, fly, _rank = items[i]
    t0 = time.perf_counter()
    fly()
    took = time.perf_counter() - t0
    if progress is not None:
        progress(_line(what, took))
    return what, took


def _compile_share(share: list[int]) -> list[tuple[int, str, float]]:
    """In a pool process: compile items ``share`` (indices into :func:`_items`)."""
    items = _items()
    return [(i, *_fly_item(items, i)) for i in share]


def _line(what: str, took: float) -> str:
    return f"  {what:<44} {took:6.1f} s"


def _one_tick(
    sc: Scenario,
    controller: str | None = None,
    observer: str | None = None,
    parallel: bool = False,
) -> Callable[[], None]:
    """One tick of ``sc`` (its own controller and observer unless named), for one vehicle on
    the serial kernel or ``PARALLEL_MIN_N`` on the multi-core one: what compiles them."""

    def fly() -> None:
        n = PARALLEL_MIN_N if parallel else 1
        sim = Simulation(
            sc,
            list(range(n)),
            controller=controller,
            observer=observer,
            log_capacity=4,
            unbounded=True,
            parallel=parallel,
        )
        sim.advance(1)

    return fly


def configure_compile_parser(p: argparse.ArgumentParser) -> None:
    """``quadftc compile [--jobs N]``."""
    p.add_argument(
        "--jobs",
        type=_jobs,
        default=1,
        metavar="N",
        help="compile in N processes at once (default 1; 2 on a 2-core machine takes about "
        "half the time)",
    )


def _jobs(text: str) -> int:
    try:
        n = int(text)
    except ValueError:
        n = 0
    if n < 1:
        raise argparse.ArgumentTypeError(f"expected a whole number of processes >= 1, got {text!r}")
    return n


def cmd_compile(args: argparse.Namespace) -> int:
    """``quadftc compile``: compile every built-in kernel into the cache, one line each."""
    where = os.environ.get("NUMBA_CACHE_DIR") or "numba's default cache folder"
    print(f"the built-in kernels, compiled into (or loaded from) {where}:")
    t0 = time.perf_counter()
    compile_all(lambda line: print(line, flush=True), jobs=args.jobs)
    print(f"done in {time.perf_counter() - t0:.1f} s; every command loads them from there")
    return 0

"""What packing the telemetry without message objects saves a swarm's logic tick, in one process.

A swarm of ``--count`` vehicles at PX4's stream rates (50 Hz logic, every link sending to one
loopback socket this process drains) steps with its vehicles' high-rate messages packed as it
flies them (``Streams.packed``: per batch, or from each vehicle's fields), then with every
message built as a pymavlink object and packed by pymavlink (the path a message the packing
cannot carry still takes), swapping every ``--every`` logic ticks for ``--rounds`` rounds (each
round both, their order alternating). Both run in the same process on the same swarm, so a
machine whose speed drifts moves both alike: the figure is the median of the rounds' own ratios
of CPU time per logic tick (packed over built).

Usage: ``python benchmarks/telemetry_packing.py [--count 50] [--rounds 40] [--every 10]
[--json]``.
"""

from __future__ import annotations

import argparse
import json
import os
import platform
import statistics
import time

# benchmarks/swarm_tick.py: run as a script, this folder is on sys.path
from swarm_tick import LoopbackSwarm

from firmware_sim.vehicle.mavlink.streams import Streams

#: instances the measured swarm uses (ports 18570 + i, 14580 + i): clear of the tests' ranges
#: and of swarm_tick.py's (150), whose documented command the suite may run at the same time
FIRST_INSTANCE = 170


def measure(count: int, rounds: int, every: int) -> dict[str, object]:
    """CPU time per logic tick [ms] of both paths, round by round."""
    bench = LoopbackSwarm(count, FIRST_INSTANCE)
    swarm, drain = bench.swarm, bench.drain
    packed = Streams.packed
    paths = {"packed": packed, "built": lambda _streams, _mid: None}
    figures: dict[str, list[float]] = {name: [] for name in paths}
    received = 0
    try:
        for _ in range(30):  # untimed: kernel load, first messages
            swarm.step()
            drain()
        for r in range(rounds):
            order = list(paths) if r % 2 == 0 else list(reversed(paths))
            for name in order:
                Streams.packed = paths[name]  # type: ignore[method-assign]
                swarm.step()  # the tick that changes over is not timed
                drain()
                cpu0 = time.process_time()
                for _ in range(every):
                    swarm.step()
                    received += drain()
                figures[name].append(1e3 * (time.process_time() - cpu0) / every)
    finally:
        Streams.packed = packed  # type: ignore[method-assign]
        bench.close()
    ratios = [p / b for p, b in zip(figures["packed"], figures["built"], strict=True)]
    return {
        "vehicles": count,
        "rounds": rounds,
        "ticks_per_round": every,
        "cpu_ms_per_tick_packed": statistics.median(figures["packed"]),
        "cpu_ms_per_tick_built": statistics.median(figures["built"]),
        "ratio_paired": statistics.median(ratios),
        "ratio_min": min(ratios),
        "ratio_max": max(ratios),
        "bytes_received": received,
    }


def main(argv: list[str] | None = None) -> int:
    p = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    p.add_argument("--count", type=int, default=50, help="vehicles in the swarm")
    p.add_argument("--rounds", type=int, default=40, help="rounds of both paths")
    p.add_argument("--every", type=int, default=10, help="timed logic ticks per path and round")
    p.add_argument("--json", action="store_true")
    args = p.parse_args(argv)
    if args.count < 1 or args.rounds < 1 or args.every < 1:
        p.error("--count, --rounds and --every: expected at least 1")
    out = {
        "machine": f"{platform.machine()} {os.cpu_count()} cores",
        "load_average_before": os.getloadavg()[0],
        **measure(args.count, args.rounds, args.every),
        "load_average_after": os.getloadavg()[0],
    }
    if args.json:
        print(json.dumps(out, indent=2))
    else:
        print(
            f"{out['vehicles']} vehicles: {out['cpu_ms_per_tick_packed']:.2f} ms of CPU per logic "
            f"tick packed, {out['cpu_ms_per_tick_built']:.2f} ms built; paired ratio "
            f"{out['ratio_paired']:.3f} ({out['ratio_min']:.3f}-{out['ratio_max']:.3f})"
        )
    return 0


if __name__ == "__main__":
    raise SystemExit(main())

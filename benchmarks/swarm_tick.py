"""What one logic tick of a swarm costs, in process: N vehicles stepped back to back (no pacing),
every ground-station and API link sending to one loopback socket that this process drains.

Each round is a fresh process (``--child``) that builds the swarm (``--count`` vehicles of the
default scenario, PX4's stream rates unless ``--low-rate``, 50 Hz logic), steps 20 logic ticks
untimed, then ``--ticks`` timed ones, and reports the wall and CPU time per logic tick and the
kernel calls' share. A logic tick is 20 ms of simulated time: a swarm holds real time while its
tick costs well under that.

``--before REV`` also measures git revision REV's tree (``git archive`` into a temporary folder),
the rounds of the two trees interleaved so that both see the same load, and prints the ratio of
the medians (after / before) and the median of each round's own ratio. REV's kernels compile
into a temporary cache folder (``QUADFTC_CACHE_DIR``); this tree's load from the user's cache.
On a shared VM whose speed drifts by tens of per cent within seconds, a difference under about
a third may not show: read the per-round figures (``--json``) beside the medians.

Usage: ``python benchmarks/swarm_tick.py [--count 50] [--ticks 250] [--rounds 5] [--low-rate]
[--before REV] [--json]``.
"""

from __future__ import annotations

import argparse
import json
import os
import platform
import socket
import statistics
import subprocess
import sys
import tempfile
import time
from pathlib import Path

ROOT = Path(__file__).resolve().parents[1]

#: instances the measured swarms use (ports 18570 + i, 14580 + i): clear of the tests' ranges
FIRST_INSTANCE = 150


class LoopbackSwarm:
    """A swarm of ``count`` vehicles of the default scenario (PX4's stream rates unless
    ``low_rate``) from instance ``first_instance``, every link sending to one loopback socket
    that :meth:`drain` empties; the tree it is built from is the one on ``sys.path``."""

    def __init__(self, count: int, first_instance: int, low_rate: bool = False) -> None:
        from firmware_sim.vehicle.config import default_scenario
        from firmware_sim.vehicle.swarm import Swarm, SwarmConfig, members_for

        self.sink = socket.socket(socket.AF_INET, socket.SOCK_DGRAM)
        self.sink.bind(("127.0.0.1", 0))
        self.sink.setsockopt(socket.SOL_SOCKET, socket.SO_RCVBUF, 1 << 24)
        self.sink.setblocking(False)
        port = self.sink.getsockname()[1]
        cfg = SwarmConfig(
            members=members_for([default_scenario()], count, None, first_instance),
            gcs_udp=("127.0.0.1", port),
            api_udp_base=("127.0.0.1", port),
            low_rate=low_rate,
        )
        self.swarm = Swarm(cfg)
        try:
            self.swarm.open()
        except BaseException:
            self.sink.close()
            raise

    def drain(self) -> int:
        """Empty the socket; returns the bytes received."""
        n = 0
        try:
            while True:
                n += len(self.sink.recv(65536))
        except BlockingIOError:
            return n

    def close(self) -> None:
        self.swarm.close_links()
        self.sink.close()


def child(count: int, ticks: int, low_rate: bool) -> dict[str, float]:
    """Build the swarm from the tree on ``sys.path`` (``PYTHONPATH``: the round's tree) and
    time ``ticks`` logic ticks."""
    bench = LoopbackSwarm(count, FIRST_INSTANCE, low_rate)
    swarm, drain = bench.swarm, bench.drain
    try:
        for _ in range(20):
            swarm.step()
            drain()
        kernel0, wall0, cpu0 = swarm.kernel_s, time.perf_counter(), time.process_time()
        for _ in range(ticks):
            swarm.step()
            drain()
        wall, cpu = time.perf_counter() - wall0, time.process_time() - cpu0
        kernel = swarm.kernel_s - kernel0
    finally:
        bench.close()
    return {
        "wall_ms_per_tick": 1e3 * wall / ticks,
        "cpu_ms_per_tick": 1e3 * cpu / ticks,
        "kernel_ms_per_tick": 1e3 * kernel / ticks,
    }


def run_round(tree: Path, args: argparse.Namespace, env: dict[str, str]) -> dict[str, float]:
    argv = [sys.executable, str(Path(__file__).resolve()), "--child", "--count", str(args.count)]
    argv += ["--ticks", str(args.ticks)] + (["--low-rate"] if args.low_rate else [])
    done = subprocess.run(
        argv,
        cwd=tree,
        env={**env, "PYTHONPATH": str(tree)},
        capture_output=True,
        text=True,
        timeout=900,
    )
    if done.returncode != 0:
        raise RuntimeError(f"the round on {tree} failed:\n{done.stderr[-2000:]}")
    figures = json.loads(done.stdout.strip().splitlines()[-1])
    flew = figures.pop("tree")
    if Path(flew).resolve() != tree.resolve():  # each tree's round must fly that tree's code
        raise RuntimeError(f"the round meant for {tree} imported the code of {flew}")
    return figures


def main(argv: list[str] | None = None) -> int:
    p = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    p.add_argument("--count", type=int, default=50, help="vehicles in the swarm")
    p.add_argument("--ticks", type=int, default=250, help="timed logic ticks per round")
    p.add_argument("--rounds", type=int, default=5, help="rounds per tree (medians over them)")
    p.add_argument("--low-rate", action="store_true", help="the swarm's --low-rate")
    p.add_argument("--before", metavar="REV", help="also measure git revision REV's tree")
    p.add_argument("--json", action="store_true")
    p.add_argument("--child", action="store_true", help=argparse.SUPPRESS)
    args = p.parse_args(argv)
    if args.count < 1 or args.ticks < 1 or args.rounds < 1:
        p.error("--count, --ticks and --rounds: expected at least 1")
    if args.child:
        import firmware_sim

        figures = child(args.count, args.ticks, args.low_rate)
        print(json.dumps({**figures, "tree": str(Path(firmware_sim.__file__).parents[1])}))
        return 0
    with tempfile.TemporaryDirectory() as tmp:
        env = {**os.environ, "OMP_WAIT_POLICY": "PASSIVE"}  # as quadftc swarm sets it
        trees = {"after (this tree)": (ROOT, env)}
        if args.before:
            # here, not at the top: benchmarks/startup.py (run as a script, its folder is on
            # sys.path) puts this checkout first on sys.path, and a round's process, which
            # imports the module too, would fly this tree's code for REV's
            from startup import extract

            try:
                before = extract(args.before, Path(tmp) / "before")
            except subprocess.CalledProcessError as e:
                why = e.stderr.decode(errors="replace").strip()
                p.error(
                    f"--before {args.before}: git cannot archive it ({why}); expected a "
                    "revision of this repository"
                )
            # its kernels compile into a cache of its own, leaving the user's cache as it is
            before_env = {**env, "QUADFTC_CACHE_DIR": str(Path(tmp) / "cache")}
            trees = {f"before ({args.before})": (before, before_env), **trees}
        for tree, tree_env in trees.values():  # untimed: compiles or loads the kernels
            run_round(tree, argparse.Namespace(**{**vars(args), "ticks": 2}), tree_env)
        rounds: dict[str, list[dict[str, float]]] = {name: [] for name in trees}
        for _ in range(args.rounds):
            for name, (tree, tree_env) in trees.items():  # interleaved: the same load for both
                rounds[name].append(run_round(tree, args, tree_env))
    out: dict = {
        "vehicles": args.count,
        "ticks": args.ticks,
        "low_rate": args.low_rate,
        "machine": f"{platform.machine()} {os.cpu_count()} cores",
        "load_average": os.getloadavg()[0],
        "trees": {},
    }
    for name, rs in rounds.items():
        out["trees"][name] = {key: statistics.median(r[key] for r in rs) for key in rs[0]} | {
            "wall_ms_per_tick_rounds": [round(r["wall_ms_per_tick"], 3) for r in rs]
        }
    if args.before:
        before_fig, after_fig = out["trees"].values()
        out["ratio_wall"] = after_fig["wall_ms_per_tick"] / before_fig["wall_ms_per_tick"]
        out["ratio_cpu"] = after_fig["cpu_ms_per_tick"] / before_fig["cpu_ms_per_tick"]
        # the median of each round's own ratio: the two trees of a round ran back to back, so a
        # machine whose speed drifts between rounds (a shared VM) moves both
        before_rounds, after_rounds = rounds.values()
        out["ratio_cpu_paired"] = statistics.median(
            a["cpu_ms_per_tick"] / b["cpu_ms_per_tick"]
            for b, a in zip(before_rounds, after_rounds, strict=True)
        )
    if args.json:
        print(json.dumps(out))
        return 0
    rate = "--low-rate" if args.low_rate else "PX4's stream rates"
    print(f"swarm logic tick (20 ms simulated), {args.count} vehicles, {rate}, medians of")
    load = out["load_average"]
    print(f"{args.rounds} rounds of {args.ticks} ticks ({out['machine']}, load {load:.2f})")
    for name, fig in out["trees"].items():
        print(
            f"  {name:28} wall {fig['wall_ms_per_tick']:7.2f} ms  cpu "
            f"{fig['cpu_ms_per_tick']:7.2f} ms  kernel {fig['kernel_ms_per_tick']:6.2f} ms"
        )
    if args.before:
        wall, cpu, paired = out["ratio_wall"], out["ratio_cpu"], out["ratio_cpu_paired"]
        print(f"  ratio after / before         wall {wall:.2f}  cpu {cpu:.2f}")
        print(f"  median of the rounds' own ratios (cpu)   {paired:.2f}")
    return 0


if __name__ == "__main__":
    sys.exit(main())

"""Coverage-guided fuzzing of the vehicle's MAVLink input, in process, through the real path.

The target is a real :class:`firmware_sim.vehicle.core.SimVehicle` with its
:class:`firmware_sim.vehicle.mavlink.node.MavNode` and one UDP link bound on 127.0.0.1. Each
fuzz input is one UDP datagram, sent from a client socket to the vehicle's port; then
``node.poll()`` reads it and decodes and dispatches it exactly as in flight (``Codec.parse`` ->
``MavNode.handle``), the vehicle steps a few 1 ms ticks (``SimVehicle.tick``) and
``node.emit()`` sends the telemetry due. Nothing of the dispatch is reimplemented here.

Inputs come from three sources:

* **structured**: valid frames (correct CRC) of every message the vehicle handles, and of a few it
  does not, with fields drawn from NaN, +-inf, float32 extremes, denormals, out-of-range and
  boundary integers, wrong target system/component, unknown command ids, parameter names and
  enum values; plus multi-message datagrams (a whole mission upload, arm + takeoff, setpoints
  + OFFBOARD, fault injections) that drive the protocol state machines deep;
* **raw**: random bytes, truncated and oversized frames, bad CRCs, unknown message ids, MAVLink 1
  frames, signed frames with junk signatures;
* **mutation** (the coverage-guided part): byte-level mutations of inputs kept in the corpus
  (bit flips, interesting bytes, inserts, deletes, truncation, splicing), and payload mutations
  that re-compute the CRC so the mutated fields reach the handlers.

Coverage feedback is built in (``--engine builtin``, the default): coverage.py's C tracer (or,
without it, a ``sys.settrace`` function) records line arcs in the node, the codec, the vehicle,
the fault parser and the generated dialect module; an input that reaches an arc never seen
before is kept in the corpus and mutated further.
``--engine atheris`` runs the same target under libFuzzer's engine instead, if ``atheris`` is
installed (``pip install atheris``; optional, not a dependency of quadftc).

After every input the invariants are checked: no exception escaped (``poll``, ``tick``,
``emit``) and no handler raised (``handler_error``); the state, the estimate, the inputs and the
reference are finite; every parameter is finite and within its spec; every fault segment has
finite parameters within the parser's limits; every non-empty datagram was accounted for by the
codec (decoded or counted as rejected); and, for the structured inputs whose outcome is known
(e.g. a PARAM_SET with NaN, a fault with loe 1.5), the input was refused, the matching rejection
counter went up and the vehicle was left as it was. A violation is printed with the input (hex)
and counted as a crash.

Usage::

    python benchmarks/fuzz.py --seconds 300                 # the long run (docs/reliability.md)
    python benchmarks/fuzz.py --seconds 10 --seed 3 --json
    python benchmarks/fuzz.py --seconds 300 --engine atheris

It prints executions, executions/s, the lines of ``firmware_sim/vehicle/mavlink/`` and
``link/codec.py`` reached (of their executable lines), the corpus size, the rejections by
reason and the crashes found. Exit code 1 if any invariant was violated.
"""

from __future__ import annotations

import argparse
import json
import math
import random
import sys
import time
from collections import Counter
from dataclasses import dataclass, field
from typing import Any

from fuzzing.inputs import Case, Gen, mutate, raw_case
from fuzzing.target import FULL_TRACE_EVERY, Target
from fuzzing.tracing import REPORTED, TRACED, arc_tracer, executable_lines


# ---- the fuzz loop -------------------------------------------------------------------------
@dataclass
class Report:
    executions: int = 0
    seconds: float = 0.0
    by_source: Counter[str] = field(default_factory=Counter)
    crashes: list[dict[str, str]] = field(default_factory=list)
    corpus: int = 0
    arcs: int = 0
    coverage: dict[str, tuple[int, int]] = field(default_factory=dict)
    rejections: dict[str, int] = field(default_factory=dict)
    rebuilds: int = 0
    dropped: int = 0
    engine: str = "builtin"

    def as_dict(self) -> dict[str, Any]:
        return {
            "engine": self.engine,
            "executions": self.executions,
            "seconds": round(self.seconds, 2),
            "executions_per_s": round(self.executions / self.seconds, 1) if self.seconds else 0,
            "inputs_by_source": dict(self.by_source),
            "corpus": self.corpus,
            "arcs": self.arcs,
            "coverage": {
                k: {"lines": a, "of": b, "percent": round(100.0 * a / b, 1)}
                for k, (a, b) in self.coverage.items()
            },
            "rejections": dict(sorted(self.rejections.items(), key=lambda kv: -kv[1])),
            "crashes": len(self.crashes),
            "distinct_crashes": len({_signature(c["problems"]) for c in self.crashes}),
            "crash_examples": self.crashes[:10],
            "vehicle_rebuilds": self.rebuilds,
            "dropped_by_poll_budget": self.dropped,
        }


def _signature(problems: str) -> str:
    """A violation without its numbers, to count distinct ones."""
    import re

    return re.sub(r"(?<![A-Za-z_])[-+]?\d[\d.e+-]*|'[^']*'", "#", problems)[:200]


def fuzz(
    seconds: float | None = None,
    max_execs: int | None = None,
    seed: int = 0,
    target: Target | None = None,
    coverage: bool = True,
) -> Report:
    """Run the built-in coverage-guided loop for ``seconds`` of wall time or ``max_execs``
    inputs, whichever ends first. Returns the :class:`Report` (crashes: invariant violations,
    each with the input in hex)."""
    rng = random.Random(seed)
    own = target is None
    tg = target or Target()
    gen = Gen(rng, [s.name for s in tg.veh.params.specs])
    tracer = arc_tracer(TRACED) if coverage else None
    rep = Report()
    corpus: list[bytes] = []
    t0 = time.perf_counter()
    t_end = t0 + seconds if seconds is not None else math.inf
    n_max = max_execs if max_execs is not None else 2**62
    try:
        while rep.executions < n_max and time.perf_counter() < t_end:
            c = rng.random()
            if not corpus or c < 0.35:
                case = gen.case()
            elif c < 0.5:
                case = raw_case(rng, gen)
            else:
                case = Case(mutate(rng, rng.choice(corpus), corpus), "mutation")
            if tracer is not None:
                tracer.reset()
            problems = tg.run(case, tracer, full=rep.executions % FULL_TRACE_EVERY == 0)
            new = tracer.new if tracer is not None else 0
            rep.executions += 1
            rep.by_source[case.source] += 1
            if new and len(corpus) < 20000:
                corpus.append(case.data)
            if problems:
                rep.crashes.append({"input_hex": case.data.hex(), "problems": "; ".join(problems)})
                if len(rep.crashes) <= 5:
                    print(f"VIOLATION {problems} input {case.data.hex()}", file=sys.stderr)
                tg.build()  # a fresh vehicle: the next input must not inherit the bad state
            if rep.executions % 2000 == 0:  # let flights, missions and failsafes play out
                problems = tg.fly(500, tracer)
                if problems:
                    rep.crashes.append(
                        {"input_hex": "(after 500 ticks)", "problems": str(problems)}
                    )
    finally:
        rep.seconds = time.perf_counter() - t0
        rep.corpus = len(corpus)
        rep.rejections = dict(tg.rejection_totals())
        rep.rebuilds = tg.rebuilds
        rep.dropped = tg.dropped
        if tracer is not None:
            rep.arcs = len(tracer.arcs)
            for name, (files, cls) in REPORTED.items():
                hit = total = 0
                for f in files:
                    ex = executable_lines(f, cls)
                    hit, total = hit + len(tracer.lines[str(f)] & ex), total + len(ex)
                rep.coverage[name] = (hit, total)
        if own:
            tg.close()
    return rep


def fuzz_atheris(seconds: float, seed: int) -> int:
    """The same target under atheris (libFuzzer); prints its own figures, then ours."""
    import atheris

    tg = Target()
    gen = Gen(random.Random(seed), [s.name for s in tg.veh.params.specs])
    crashes: list[str] = []

    def one(data: bytes) -> None:
        # first byte: 0-63 a structured case seeded by the rest, else the bytes as they are
        if data and data[0] < 64:
            gen.rng.seed(data[1:])
            case = gen.case()
        else:
            case = Case(data[1:], "atheris")
        problems = tg.run(case)
        if problems:
            crashes.append(case.data.hex())
            raise RuntimeError(f"invariant violated: {problems}")

    atheris.instrument_all()
    atheris.Setup(
        [sys.argv[0], f"-max_total_time={int(seconds)}", f"-seed={seed}", "-print_final_stats=1"],
        one,
    )
    try:
        atheris.Fuzz()
    finally:
        print(json.dumps({"rejections": dict(tg.rejection_totals()), "crashes": len(crashes)}))
    return 0


def _print(rep: Report) -> None:
    d = rep.as_dict()
    print(f"engine          {d['engine']}")
    print(f"executions      {d['executions']} in {d['seconds']} s ({d['executions_per_s']}/s)")
    print(f"inputs          {d['inputs_by_source']}")
    print(f"corpus          {d['corpus']} inputs kept, {d['arcs']} arcs")
    for k, v in d["coverage"].items():
        print(f"coverage        {k}: {v['lines']} of {v['of']} lines ({v['percent']} %)")
    print(f"vehicle rebuilt {d['vehicle_rebuilds']} times")
    print(f"dropped         {d['dropped_by_poll_budget']} inputs unparsed (receive backlog full)")
    print("rejections:")
    for k, v in d["rejections"].items():
        print(f"  {k:28} {v}")
    print(f"crashes         {d['crashes']} ({d['distinct_crashes']} distinct)")
    for c in d["crash_examples"]:
        print(f"  {c['problems']}\n    input {c['input_hex'][:200]}")


def main(argv: list[str] | None = None) -> int:
    ap = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    ap.add_argument("--seconds", type=float, default=60.0, help="wall time to fuzz [s]")
    ap.add_argument("--max-execs", type=int, default=None, help="stop after this many inputs")
    ap.add_argument("--seed", type=int, default=0)
    ap.add_argument("--engine", choices=("builtin", "atheris"), default="builtin")
    ap.add_argument("--no-coverage", action="store_true", help="builtin: no tracer (faster)")
    ap.add_argument("--json", action="store_true")
    a = ap.parse_args(argv)
    if a.engine == "atheris":
        return fuzz_atheris(a.seconds, a.seed)
    rep = fuzz(a.seconds, a.max_execs, a.seed, coverage=not a.no_coverage)
    if a.json:
        print(json.dumps(rep.as_dict(), indent=2))
    else:
        _print(rep)
    return 1 if rep.crashes else 0


if __name__ == "__main__":
    raise SystemExit(main())

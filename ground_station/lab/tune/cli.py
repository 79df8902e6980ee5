"""``quadftc tune FILE``: tune a controller's gains by CMA-ES on the batch engine (docs/tune.md)."""

from __future__ import annotations

import argparse
import dataclasses
import json
import shlex
import sys
import time
from pathlib import Path
from typing import Any

from firmware_sim.config.errors import ConfigError
from ground_station.lab.tune.flights import FlightsLost, open_flights
from ground_station.lab.tune.optimiser import evaluate, run_generations, start
from ground_station.lab.tune.outputs import write_outputs
from ground_station.lab.tune.report import write_report
from ground_station.lab.tune.spec import TuneSpec, load_tune

EXIT_OK, EXIT_FAILED, EXIT_BAD_INPUT = 0, 1, 2


def configure_tune_parser(tp: argparse.ArgumentParser) -> None:
    """The options of ``quadftc tune``."""
    tp.add_argument("file", help="tune TOML file")
    tp.add_argument("--out", help="output folder (default: tune-<name>)")
    tp.add_argument("--generations", type=int, help="override optimiser.generations")
    tp.add_argument("--seed", type=int, help="override optimiser.seed")
    where = tp.add_mutually_exclusive_group()
    where.add_argument(
        "--workers",
        type=int,
        default=1,
        help="local worker processes, each flying a slice of the population "
        "(default 1: in this process, the batch kernel on every core)",
    )
    where.add_argument("--scheduler", default=None, help="Dask scheduler address, tcp://HOST:8786")
    tp.add_argument(
        "--resume", action="store_true", help="go on from the last finished generation in --out"
    )
    tp.add_argument("--json", action="store_true", help="print the summary as one JSON object")


def _overridden(spec: TuneSpec, args: argparse.Namespace) -> TuneSpec:
    changes: dict[str, int] = {}
    if args.generations is not None:
        if args.generations < 1:
            raise ConfigError("--generations", "generations", f"got {args.generations}", ">= 1")
        changes["generations"] = args.generations
    if args.seed is not None:
        if args.seed < 0:
            raise ConfigError("--seed", "seed", f"got {args.seed}", "an integer >= 0")
        changes["seed"] = args.seed
    return dataclasses.replace(spec, **changes)


def summary_of(spec: TuneSpec, state: Any, ev: dict[str, Any], wall_s: float) -> dict[str, Any]:
    """The run's figures for ``summary.json`` and ``--json``."""
    return {
        "name": spec.name,
        "controller": spec.controller,
        "generations": state.generation,
        "population": spec.population,
        "seed": spec.seed,
        "train_seeds": list(spec.train_seeds),
        "held_out_seeds": list(spec.held_out_seeds),
        "scenarios": [s.id for s in spec.scenarios],
        "objective_start": state.baseline_score,
        "objective_tuned": state.best_score,
        "start": {g.gain.name: spec.start[g.gain.name] for g in spec.gains},
        "tuned": {g.gain.name: state.best_values[g.gain.name] for g in spec.gains},
        "s_per_generation": (
            sum(h["wall_s"] for h in state.history) / len(state.history) if state.history else None
        ),
        "wall_s": wall_s,
        "evaluation": ev,
    }


def run_tune_command(args: argparse.Namespace) -> int:
    """Run (or resume) a tune; write its outputs; print where they are (or the JSON summary)."""
    t0 = time.perf_counter()
    spec = _overridden(load_tune(args.file), args)
    out = Path(args.out or f"tune-{spec.name}")
    flights = open_flights(getattr(args, "workers", 1), getattr(args, "scheduler", None))
    try:
        state = start(spec, out, args.resume, flights)
        if args.resume:
            print(f"resuming after generation {state.generation}", file=sys.stderr)
        state = run_generations(
            spec, state, out, progress=lambda m: print(m, file=sys.stderr), flights=flights
        )
        ev = evaluate(spec, state, flights)
    except FlightsLost as e:
        print(
            f"quadftc tune: {e}; the last finished generation is saved in {out}: "
            "run the same command with --resume to go on",
            file=sys.stderr,
        )
        return EXIT_FAILED
    finally:
        flights.close()
    summary = summary_of(spec, state, ev, time.perf_counter() - t0)
    command = "quadftc tune " + " ".join(shlex.quote(a) for a in sys.argv[2:])
    note = (
        f"quadftc tune {spec.name}: {spec.controller}, {state.generation} generations of "
        f"{spec.population}, seed {spec.seed}\nobjective {state.baseline_score:.4g} -> "
        f"{state.best_score:.4g} (start -> tuned)"
    )
    write_outputs(out, spec.plugin, spec.controller, state.best_values, note, summary)
    report = write_report(spec, state, ev, out, command)
    if args.json:
        print(json.dumps(summary))
    else:
        print(f"objective {state.baseline_score:.4g} -> {state.best_score:.4g}")
        for sid, e in ev["scenarios"].items():
            for part in ("train", "held_out"):
                b, a = e["before"][part], e["after"][part]
                pos = [
                    f"{q} {_f(b['rmse_mean'][q])} -> {_f(a['rmse_mean'][q])}"
                    for q in ("x", "y", "z")
                ]
                print(
                    f"  {sid} {part}: " + ", ".join(pos)
                    + f" m; diverged {b['n_diverged']} -> {a['n_diverged']}"
                )  # fmt: skip
        print(f"gains: {out / 'gains.toml'}  report: {report}")
    return EXIT_OK


def _f(v: float | None) -> str:
    return "diverged" if v is None else f"{v:.3g}"

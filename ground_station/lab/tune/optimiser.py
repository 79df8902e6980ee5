"""CMA-ES over a tune file's gains (the ``cma`` package, ask and tell, in normalised coordinates
bounded to [0, 1]): one generation flies the whole population on every training seed in one
batched :class:`Simulation` per training scenario, or in slices on workers
(:mod:`ground_station.lab.tune.flights`). The state is saved after each finished
generation, so an interrupted run resumes from there and ends as an uninterrupted one would."""

from __future__ import annotations

import contextlib
import dataclasses
import os
import pickle
import signal
import threading
import time
from collections.abc import Callable, Iterator
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any

import numpy as np

from firmware_sim.config.errors import ConfigError
from ground_station.lab.tune.flights import Flights, InlineFlights
from ground_station.lab.tune.objective import Flight, normalisers, score, summarise
from ground_station.lab.tune.spec import TuneSpec

STATE_FILE = "state.pkl"
#: the state file's layout version (a resume refuses another)
STATE_VERSION = 1


@dataclass
class TuneState:
    """Everything a run needs to go on after its last finished generation: the CMA-ES object,
    numpy's global random state (``cma`` samples from it), the normalisers and the history
    (one dict per generation: the candidates' scores and gains, the best so far, the mean)."""

    digest: str
    seed: int
    population: int
    es: Any
    np_random: Any
    norms: dict[str, dict[str, float]]
    baseline_score: float
    history: list[dict[str, Any]] = field(default_factory=list)
    best_score: float = float("inf")
    best_values: dict[str, float] = field(default_factory=dict)
    version: int = STATE_VERSION

    @property
    def generation(self) -> int:
        """The number of finished generations."""
        return len(self.history)


def _save(state: TuneState, out: Path) -> None:
    """Write the state atomically (a Ctrl-C while writing leaves the previous one)."""
    state.np_random = np.random.get_state()  # noqa: NPY002 (cma samples from the global one)
    tmp = out / (STATE_FILE + ".tmp")
    tmp.write_bytes(pickle.dumps(state))
    os.replace(tmp, out / STATE_FILE)


def _load(spec: TuneSpec, out: Path) -> TuneState:
    path = out / STATE_FILE
    if not path.is_file():
        raise ConfigError("--resume", str(path), "no saved state", "a folder `quadftc tune` wrote")
    state = pickle.loads(path.read_bytes())
    if not isinstance(state, TuneState) or state.version != STATE_VERSION:
        raise ConfigError("--resume", str(path), "not a tune state of this version", "a fresh run")
    for what, mine, theirs in (
        ("the tune file changed", spec.digest, state.digest),
        ("--seed differs", spec.seed, state.seed),
        ("the population differs", spec.population, state.population),
    ):
        if mine != theirs:
            raise ConfigError(
                "--resume", str(path), f"{what} since it was written",
                "the same tune file, --seed and population (or a new --out)",
            )  # fmt: skip
    np.random.set_state(state.np_random)  # noqa: NPY002 (cma samples from the global one)
    return state


def _new_es(spec: TuneSpec) -> Any:
    import cma  # optional dependency (the "tune" extra): only `quadftc tune` needs it

    opts = {
        "bounds": [0.0, 1.0],
        "popsize": spec.population,
        "seed": spec.seed + 1,  # cma reads 0 as "seed from the clock"
        "verbose": -9,
        "CMA_diagonal": False,
    }
    with _ctrl_c_after():
        return cma.CMAEvolutionStrategy(spec.x0(), spec.sigma0, opts)


@contextlib.contextmanager
def _ctrl_c_after() -> Iterator[None]:
    """Hold a Ctrl-C (SIGINT) until the block ends, then raise it as KeyboardInterrupt. For the
    calls into ``cma``, whose bare ``except:`` clauses would swallow a KeyboardInterrupt raised
    inside them and let the run go on. (Only the main thread can set a handler; elsewhere,
    as in a test's thread, or where SIGINT is ignored, the block runs as it is.)"""
    if (
        threading.current_thread() is not threading.main_thread()
        or signal.getsignal(signal.SIGINT) is signal.SIG_IGN  # e.g. started with nohup ... &
    ):
        yield
        return
    held: list[int] = []
    previous = signal.signal(signal.SIGINT, lambda signum, _frame: held.append(signum))
    try:
        yield
    finally:
        signal.signal(signal.SIGINT, signal.SIG_DFL if previous is None else previous)
    if held:
        raise KeyboardInterrupt


def fly_generation(
    spec: TuneSpec,
    candidates: list[dict[str, float]],
    seeds: tuple[int, ...],
    flights: Flights | None = None,
) -> tuple[dict[str, list[list[Flight]]], float]:
    """Every candidate on every seed of every training scenario, where ``flights`` flies them
    (:func:`~ground_station.lab.tune.flights.open_flights`; None: in this process, one batch
    per scenario). Returns ``{scenario id: flights per candidate}`` and the wall time [s]."""
    return (flights or InlineFlights()).fly(spec, candidates, seeds)


def start(spec: TuneSpec, out: Path, resume: bool, flights: Flights | None = None) -> TuneState:
    """The state to go on from: the saved one (``resume``), or a fresh one after flying the
    starting gains on the training seeds (the baseline the objective is normalised by) where
    ``flights`` flies (:func:`fly_generation`)."""
    out.mkdir(parents=True, exist_ok=True)
    if resume:
        return _load(spec, out)
    if (out / STATE_FILE).exists():
        raise ConfigError(
            "--out", str(out), f"holds a tune run ({STATE_FILE})", "--resume, or another folder"
        )
    flown, _wall = fly_generation(spec, [spec.start], spec.train_seeds, flights)
    norms = {ts.id: normalisers(spec.objective, ts, flown[ts.id][0]) for ts in spec.scenarios}
    base = score(spec, {k: v[0] for k, v in flown.items()}, norms)
    state = TuneState(
        digest=spec.digest,
        seed=spec.seed,
        population=spec.population,
        es=_new_es(spec),
        np_random=None,
        norms=norms,
        baseline_score=base,
        best_score=base,
        best_values=dict(spec.start),
    )
    _save(state, out)
    return state


def run_generations(
    spec: TuneSpec,
    state: TuneState,
    out: Path,
    progress: Callable[[str], None] = lambda _m: None,
    on_generation: Callable[[TuneState], None] = lambda _s: None,
    flights: Flights | None = None,
) -> TuneState:
    """Run generations until ``spec.generations`` are finished, saving the state after each;
    ``progress`` gets one line per generation (scores, wall time, ETA) and ``on_generation`` the
    state once it is saved (a KeyboardInterrupt from it, as from Ctrl-C, leaves a resumable
    state). ``flights``: where they fly (:func:`fly_generation`)."""
    es = state.es
    walls: list[float] = []
    while state.generation < spec.generations:
        t0 = time.perf_counter()
        with _ctrl_c_after():
            X = es.ask()
        candidates = [spec.values(x) for x in X]
        flown, _sim_wall = fly_generation(spec, candidates, spec.train_seeds, flights)
        scores = [
            score(spec, {sid: f[c] for sid, f in flown.items()}, state.norms)
            for c in range(len(candidates))
        ]
        with _ctrl_c_after():
            es.tell(X, scores)
            favourite = es.result.xfavorite
        best = int(np.argmin(scores))
        if scores[best] < state.best_score:
            state.best_score = float(scores[best])
            state.best_values = dict(candidates[best])
        mean_values = spec.values(favourite)
        diverged = sum(
            f.diverged_at_s is not None for fl in flown.values() for row in fl for f in row
        )
        walls.append(time.perf_counter() - t0)
        state.history.append(
            {
                "generation": state.generation + 1,
                "scores": [float(s) for s in scores],
                "best": float(scores[best]),
                "best_so_far": state.best_score,
                "mean_gains": {g.gain.name: mean_values[g.gain.name] for g in spec.gains},
                "best_gains": {g.gain.name: candidates[best][g.gain.name] for g in spec.gains},
                "sigma": float(es.sigma),
                "diverged": diverged,
                "diverged_by_scenario": {
                    sid: sum(f.diverged_at_s is not None for row in fl for f in row)
                    for sid, fl in flown.items()
                },
                "vehicles": len(candidates) * len(spec.train_seeds) * len(spec.scenarios),
                "wall_s": walls[-1],
            }
        )
        _save(state, out)
        left = spec.generations - state.generation
        eta = float(np.mean(walls)) * left
        progress(
            f"generation {state.generation}/{spec.generations}: best {scores[best]:.4g} "
            f"(so far {state.best_score:.4g}, start {state.baseline_score:.4g}), "
            f"{diverged} of {state.history[-1]['vehicles']} flights diverged, "
            f"{walls[-1]:.1f} s, ETA {_hms(eta)}"
        )
        on_generation(state)
    return state


def _hms(s: float) -> str:
    s = round(s)
    if s >= 3600:
        return f"{s // 3600}h{s % 3600 // 60:02d}m{s % 60:02d}s"
    return f"{s // 60}m{s % 60:02d}s"


def evaluate(spec: TuneSpec, state: TuneState, flights: Flights | None = None) -> dict[str, Any]:
    """The starting and the tuned gains on the training and the held-out seeds (one batch per
    scenario, or where ``flights`` flies: :func:`fly_generation`): per scenario and seed set,
    the mean RMSE, divergences, saturation and effort."""
    seeds = spec.train_seeds + spec.held_out_seeds
    flown, wall = fly_generation(spec, [spec.start, state.best_values], seeds, flights)
    n_train = len(spec.train_seeds)
    out: dict[str, Any] = {"wall_s": wall, "scenarios": {}}
    for ts in spec.scenarios:
        rows = {}
        for label, c in (("before", 0), ("after", 1)):
            fl = flown[ts.id][c]
            rows[label] = {
                "train": summarise(fl[:n_train]),
                "held_out": summarise(fl[n_train:]),
                "held_out_score": score(_only(spec, ts.id), {ts.id: fl[n_train:]}, state.norms),
            }
        out["scenarios"][ts.id] = {"paper_n": ts.paper_n, **rows}
    return out


def _only(spec: TuneSpec, sid: str) -> TuneSpec:
    """The spec with only one scenario (to score it alone)."""
    return dataclasses.replace(spec, scenarios=tuple(s for s in spec.scenarios if s.id == sid))

"""Flying candidates and scoring them: one batched :class:`Simulation` per training scenario holds
every (candidate, seed) pair, each vehicle with its own gains; the score is the objective of
docs/tune.md ("The objective")."""

from __future__ import annotations

import math
from collections.abc import Mapping, Sequence
from dataclasses import dataclass

import numpy as np

from firmware_sim.config.scenario import Scenario
from firmware_sim.fcs.plugin import ControllerPlugin
from firmware_sim.sim.kernel import M_COUNT, M_TRACK, TRACK_NAMES
from firmware_sim.sim.simulation import Simulation
from ground_station.lab.tables import PAPER_TABLE3
from ground_station.lab.tune.spec import Objective, TrainScenario, TuneSpec


@dataclass(frozen=True)
class Flight:
    """What one vehicle of a batch flew: tracking RMSE per Table 3 quantity [rad, m], when it
    diverged [s] (None: it flew to the end), the fraction of its ticks flown, the fraction of the
    logged ticks a rotor saturated and the effort (the standard deviation over time of the rotor
    speeds over Omega_max, mean over the rotors; both None without a log), and whether the gains
    broke the plug-in's own rule between gains (then it flew the starting gains and scores the
    divergence penalty)."""

    rmse: dict[str, float]
    diverged_at_s: float | None
    flown: float
    saturated: float | None
    effort: float | None
    invalid: bool = False


def fly(
    spec: TuneSpec,
    ts: TrainScenario,
    candidates: Sequence[Mapping[str, float]],
    seeds: Sequence[int],
) -> tuple[list[list[Flight]], float]:
    """Fly every candidate (gain values) on every seed of one scenario in ONE batched
    :class:`Simulation` (candidate-major: vehicle ``c * len(seeds) + j`` is candidate c, seed j).
    Returns the flights per candidate and the wall time of the batch [s]."""
    return fly_scenario(
        spec.plugin, spec.controller, spec.start, spec.objective, ts.scenario, candidates, seeds
    )


def fly_scenario(
    plugin: ControllerPlugin,
    controller: str,
    start: Mapping[str, float],
    obj: Objective,
    scenario: Scenario,
    candidates: Sequence[Mapping[str, float]],
    seeds: Sequence[int],
) -> tuple[list[list[Flight]], float]:
    """:func:`fly` from its parts: the controller ``plugin`` named ``controller``, the gains a
    candidate that breaks the plug-in's rule flies instead (``start``), the objective (whether
    the batch keeps a log) and the scenario (what a worker process is sent)."""
    n_seeds = len(seeds)
    sim = Simulation(
        scenario,
        seeds=[s for _ in candidates for s in seeds],
        controller=controller,
        log_every=obj.log_every if obj.needs_log else 0,
    )
    invalid = []
    for c, values in enumerate(candidates):
        bad = plugin.check is not None and plugin.check(values) is not None
        invalid.append(bad)
        p = plugin.params(start if bad else values)
        sim.ctrl_p[c * n_seeds : (c + 1) * n_seeds] = p
    res = sim.run()
    n_steps = scenario.n_steps
    omega_max = scenario.truth.omega_max
    out: list[list[Flight]] = []
    for c in range(len(candidates)):
        row = []
        for j in range(n_seeds):
            i = c * n_seeds + j
            m = res.metrics[i]
            n = max(m[M_COUNT], 1.0)
            rmse = {q: math.sqrt(m[M_TRACK + k] / n) for k, q in enumerate(TRACK_NAMES)}
            sat = eff = None
            if obj.needs_log:
                s = res.field("sat")[i]
                s = s[np.isfinite(s)]
                sat = float(s.mean()) if s.size else 1.0
                om = res.field("omega")[i]
                om = om[np.isfinite(om).all(axis=1)]
                eff = float((om / omega_max).std(axis=0).mean()) if len(om) > 1 else 1.0
            row.append(
                Flight(rmse, res.diverged_at_s[i], float(m[M_COUNT]) / n_steps, sat, eff,
                       invalid[c])
            )  # fmt: skip
        out.append(row)
    return out, res.wall_s


def normalisers(obj: Objective, ts: TrainScenario, baseline: Sequence[Flight]) -> dict[str, float]:
    """The scale of each quantity in the objective: the paper's Table 3 value, or the starting
    gains' mean RMSE over the training seeds (its flights that did not diverge; 1 when none)."""
    if obj.normalise == "paper" and ts.paper_n is not None:
        return dict(PAPER_TABLE3[ts.paper_n])
    ok = [f for f in baseline if f.diverged_at_s is None] or list(baseline)
    out = {}
    for q in TRACK_NAMES:
        v = float(np.mean([f.rmse[q] for f in ok])) if ok else 1.0
        out[q] = v if v > 0 and math.isfinite(v) else 1.0
    return out


def flight_cost(obj: Objective, f: Flight, norm: Mapping[str, float]) -> float:
    """One flight's cost: the weighted normalised RMSEs (summed, or their largest with
    ``combine = "max"``), plus ``divergence * (1 + the fraction of
    the run lost)`` when it diverged (or its gains broke the plug-in's rule), plus ``saturation``
    times the fraction of time saturated and ``effort`` times the effort."""
    terms = [w * f.rmse[q] / norm[q] for q, w in obj.weights.items() if w]
    cost = float(np.max(terms)) if obj.combine == "max" else sum(terms)  # NaN propagates
    if f.invalid:
        return cost + 2.0 * obj.divergence
    if f.diverged_at_s is not None:
        cost += obj.divergence * (1.0 + (1.0 - f.flown))
    if obj.saturation and f.saturated is not None:
        cost += obj.saturation * f.saturated
    if obj.effort and f.effort is not None:
        cost += obj.effort * f.effort
    return float(cost) if math.isfinite(cost) else 1e12


def aggregate(obj: Objective, costs: Sequence[float]) -> float:
    """The robust aggregate over the seeds: mean + k std (population std), or the q-quantile."""
    a = np.asarray(costs, dtype=float)
    if obj.aggregate == "quantile":
        return float(np.quantile(a, obj.q))
    return float(a.mean() + obj.k * a.std())


def score(
    spec: TuneSpec,
    flights: Mapping[str, Sequence[Flight]],
    norms: Mapping[str, Mapping[str, float]],
) -> float:
    """A candidate's objective over the training scenarios: the weighted mean over scenarios of
    the aggregate over seeds of the flight costs; with ``combine = "max"``, the largest of the
    weighted aggregates (the worst scenario, as a flight's cost is its worst cell)."""
    total = wsum = 0.0
    worst = -math.inf
    for ts in spec.scenarios:
        if ts.weight <= 0:
            continue
        costs = [flight_cost(spec.objective, f, norms[ts.id]) for f in flights[ts.id]]
        agg = ts.weight * aggregate(spec.objective, costs)
        total += agg
        wsum += ts.weight
        worst = max(worst, agg)
    return worst if spec.objective.combine == "max" else total / wsum


def summarise(flights: Sequence[Flight]) -> dict:
    """Mean RMSE per quantity over the flights that did not diverge (None where all did), the
    divergence times, and the mean saturation and effort (when logged): for reports."""
    ok = [f for f in flights if f.diverged_at_s is None]
    mean = {q: (float(np.mean([f.rmse[q] for f in ok])) if ok else None) for q in TRACK_NAMES}
    sats = [f.saturated for f in flights if f.saturated is not None]
    effs = [f.effort for f in flights if f.effort is not None]
    return {
        "rmse_mean": mean,
        "diverged_at_s": [f.diverged_at_s for f in flights],
        "n_diverged": len(flights) - len(ok),
        "saturated": float(np.mean(sats)) if sats else None,
        "effort": float(np.mean(effs)) if effs else None,
    }

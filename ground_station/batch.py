"""The batch commands of ``quadftc``: ``scenario check`` (validate a scenario, print its fault
timeline and wind), ``run`` (fly one scenario in batch mode, print its Table 3-style row) and
``reproduce`` (the paper's scenarios with every controller). ``ground_station/cli.py`` names them;
this room is imported only when one of them runs.
"""

from __future__ import annotations

import argparse
import json
import math
import sys
import tempfile
import time
from pathlib import Path

from firmware_sim.config.controller import ControllerSpec, load_gains_file, with_gains
from firmware_sim.config.errors import ConfigError
from firmware_sim.config.scenario import load_scenario, paper_scenario_path
from firmware_sim.config.seeds import parse_seeds
from firmware_sim.sim.kernel import DIVERGE_ANGLE, DIVERGE_POS, LOG_FIELDS
from firmware_sim.sim.plugin_calls import compiled_step
from firmware_sim.sim.results import run_meta, save_run
from firmware_sim.sim.simulation import Simulation, open_loop_disturbance_rms
from ground_station.data.rerun_view import WEB_PORT, RerunView
from ground_station.lab.kernels import compile_if_needed, first_tick
from ground_station.lab.metrics import FE_CHANNEL_INFO
from ground_station.lab.plots import write_run_figures
from ground_station.lab.reproduce import load_rows, reproduce
from ground_station.lab.tables import PAPER_TABLE3, match_summary, table3_markdown

EXIT_OK, EXIT_DIVERGED, EXIT_BAD_INPUT = 0, 1, 2


def _fmt(v: float) -> str:
    return f"{v:.3g}" if v != 0 and (abs(v) < 1e-2 or abs(v) >= 1e4) else f"{v:.4f}"


# ---- scenario check ----------------------------------------------------------------------------
def cmd_scenario_check(args: argparse.Namespace) -> int:

    sc = load_scenario(args.file)
    # what a plug-in can get wrong before a run: its pack, a numba step that does not compile
    sc.controller.params()
    for plugin in (sc.controller.plugin, sc.observer.plugin):
        if plugin.jit:
            compiled_step(plugin)
    out = sys.stdout
    print(f"{sc.source}: valid", file=out)
    print(f"  name        {sc.name}", file=out)
    if sc.description:
        print(f"  description {sc.description}", file=out)
    print(
        f"  duration    {sc.duration_s:g} s at dt {sc.dt_s:g} s ({sc.n_steps} ticks), "
        f"seed {sc.seed}",
        file=out,
    )
    over = {k: v for k, v in sc.airframe.to_dict().items() if v != getattr(type(sc.airframe)(), k)}
    print(
        f"  airframe    Draganfly IV{', overrides ' + str(over) if over else ''} "
        f"(omega_max {sc.airframe.omega_max:g} rad/s)",
        file=out,
    )
    if sc.uncertainty:
        u = ", ".join(f"{k} {v:+.0%}" for k, v in sc.uncertainty.items())
        print(f"  uncertainty truth = nominal x (1 + fraction): {u}", file=out)
    print(f"  reference   {sc.reference.describe()}", file=out)
    print(f"  controller  {sc.controller.name}, observer {sc.observer.name}", file=out)
    print("  wind        " + sc.wind.describe(), file=out)
    if sc.wind.active:
        rms = open_loop_disturbance_rms(sc)
        print("  disturbance RMS at hover, level, over the run (d0 of eq. 6):", file=out)
        print(
            "    " + "  ".join(f"{k} {_fmt(v)}" for k, v in rms.items()) + "   [rad/s^2, m/s^2]",
            file=out,
        )
    if any(sc.sensor_noise_std):
        print(f"  sensor noise std {list(sc.sensor_noise_std)}", file=out)
    print(f"  faults      {len(sc.faults)} segment(s)", file=out)
    for f in sorted(sc.faults, key=lambda f: (f.channel, f.start_s)):
        end = "end" if math.isinf(f.end_s) else f"{f.end_s:7.3f}"
        print(f"    {f.channel}  {f.start_s:7.3f} - {end} s  {f.describe()}", file=out)
    return EXIT_OK


# ---- run ---------------------------------------------------------------------------------------
def _run_summary(res, controller: str, observer: str, startup_s: float = 0.0) -> dict:
    sc = res.scenario
    div = res.diverged_at_s[0]
    sim_s = res.ticks * res.dt
    flight_s = max(res.wall_s - startup_s, 0.0)
    return {
        "scenario": sc.name,
        "controller": controller,
        "observer": observer,
        "seed": res.seeds[0],
        "duration_s": sim_s,
        "scenario_duration_s": sc.duration_s,
        "diverged": div is not None,
        "diverged_at_s": div,
        "rmse": res.rmse(0),
        "fe_rmse": res.fe_rmse(0),
        "fe_rmse_lumped": res.fe_rmse(0, lumped=True),
        "disturbance_rms": res.disturbance_rms(0) if res.log.shape[1] else None,
        "wall_s": flight_s,
        "startup_s": startup_s,
        "rtf": sim_s / flight_s if flight_s > 0 else None,
    }


def divergence_criterion(sim: Simulation, i: int = 0) -> str | None:
    """Which divergence criterion stopped vehicle ``i`` of a flown ``sim``, in words with the
    value that tripped it (None when it did not diverge). The kernel stops a vehicle on the tick
    whose state trips a criterion and keeps that state, so it is read back here: a non-finite
    state, |phi| or |theta| above ``DIVERGE_ANGLE`` [rad], the position error against the
    reference of that tick above ``DIVERGE_POS`` [m]."""
    k = int(sim.div_k[i])
    if k < 0:
        return None
    x = sim.x[i]
    if not all(math.isfinite(v) for v in x):
        return "the state is no longer finite"
    why = []
    for j, name in ((0, "phi"), (2, "theta")):
        if abs(x[j]) > DIVERGE_ANGLE:
            why.append(f"|{name}| = {abs(x[j]):.3f} rad > {DIVERGE_ANGLE:g} rad")
    ref = sim.scenario.reference.evaluate_packed([(k - 1) * sim.dt])[0]
    err = math.sqrt((x[6] - ref[0]) ** 2 + (x[8] - ref[1]) ** 2 + (x[10] - ref[2]) ** 2)
    if err > DIVERGE_POS:
        why.append(f"position error {err:.2f} m > {DIVERGE_POS:g} m")
    return " and ".join(why) or None


def _paper_scenario(path: str) -> int | None:
    """The paper scenario (1-3) whose shipped file ``path`` is (or is a copy of), else None."""
    try:
        text = Path(path).read_bytes()
    except OSError:
        return None
    for n in PAPER_TABLE3:
        shipped = paper_scenario_path(n)
        if shipped.is_file() and shipped.read_bytes() == text:
            return n
    return None


def check_out_folder(out: Path, flag: str = "--out") -> None:
    """Raise :class:`ConfigError` unless ``out`` is (or can be made) a writable folder, so that
    a run that could not save its results fails before it flies rather than after."""
    if out.exists() and not out.is_dir():
        raise ConfigError(flag, "out", f"{out} exists and is not a folder", "a folder to write in")
    try:
        out.mkdir(parents=True, exist_ok=True)
        with tempfile.TemporaryFile(dir=out):
            pass
    except OSError as e:
        raise ConfigError(
            flag, "out", f"{out} cannot be written ({e.strerror or e})", "a writable folder"
        ) from None


def cmd_run(args: argparse.Namespace) -> int:

    sc = load_scenario(args.scenario)
    if args.seed is not None:
        if args.seed < 0:
            raise ConfigError("--seed", "seed", f"got {args.seed}", "an integer >= 0")
        sc.seed = args.seed
    if args.gains:  # the gains file's controller, or --controller of its family
        gains = load_gains_file(args.gains)
        named = ControllerSpec(args.controller) if args.controller else gains
        sc.controller = with_gains(named, gains, args.gains)
        args.controller = None
    if args.out:
        check_out_folder(Path(args.out))
    controller = args.controller or sc.controller.name
    sim = Simulation(sc, controller=controller, observer=args.observer)
    startup_s = first_tick(sim)
    res = sim.run()
    summary = _run_summary(res, controller, sim.observer, startup_s)
    # the kernel's reason (a plug-in's non-finite output among them); a diverging state is
    # told by the criterion it tripped
    why = sim.stopped_because(0)
    if why == "diverging state":
        why = divergence_criterion(sim) or why
    summary["stopped_because"] = why
    summary["paper_scenario"] = _paper_scenario(args.scenario)
    if args.out:
        out = save_run(res, Path(args.out), summary)
        write_run_figures(res, out, title=f"{sc.name}, {controller}, seed {sc.seed}")
        note = f"wrote run.npz, summary.json and the figures to {out}/"
        print(note, file=sys.stderr if args.json else sys.stdout)
    if args.rerun is not None or args.rerun_web:
        _run_to_rerun(res, controller, args)
    if args.json:
        print(json.dumps(summary))
    else:
        print_summary(summary)
    return EXIT_DIVERGED if summary["diverged"] else EXIT_OK


def _run_to_rerun(res, controller: str, args: argparse.Namespace) -> None:
    """``run --rerun [FILE.rrd]`` / ``--rerun-web``: the flown run in Rerun (docs/data.md)."""
    sc = res.scenario
    rrd = args.rerun or None
    view = RerunView(
        f"{sc.name}, {controller}, seed {sc.seed}",
        rrd,
        web=args.rerun_web,
        web_port=args.rerun_web_port,
        spawn=rrd is None,
    )
    fields = {name: res.field(name)[0] for name, _ in LOG_FIELDS}
    view.log_fields(fields, controller)
    meta = run_meta(res, controller)
    events = [(f["start_s"], f"fault {f['channel']}: {f['describe']}") for f in meta["faults"]]
    view.log_events(events, fields)
    if args.rerun_web:
        print(f"Rerun web viewer: {view.web_url}", flush=True)
        print("serving until Ctrl-C", file=sys.stderr)
        try:
            while True:
                time.sleep(1.0)
        except KeyboardInterrupt:
            pass
    view.close()
    if rrd:
        print(f"rerun: {rrd}", file=sys.stderr)


def _unit_groups() -> str:
    """The FE channels' units, consecutive channels of one unit grouped: ``fa1-fa3 rad/s^2``."""
    groups: list[list[str]] = []
    for ch, (_, unit) in FE_CHANNEL_INFO.items():
        if groups and FE_CHANNEL_INFO[groups[-1][-1]][1] == unit:
            groups[-1].append(ch)
        else:
            groups.append([ch])
    return ", ".join(
        f"{g[0]}{'-' + g[-1] if len(g) > 1 else ''} {FE_CHANNEL_INFO[g[0]][1]}" for g in groups
    )


def print_summary(s: dict, file=None) -> None:
    out = file or sys.stdout
    print(
        f"{s['scenario']}  controller {s['controller']}  observer {s['observer']}  "
        f"seed {s['seed']}",
        file=out,
    )
    if s["diverged"]:
        why = (
            s.get("stopped_because") or "angle > 1.5 rad, position error > 10 m or non-finite state"
        )
        print(
            f"  DIVERGED at t = {s['diverged_at_s']:.3f} s of {s['scenario_duration_s']:g} s "
            f"({why}); the figures below cover the run up to then",
            file=out,
        )
    r = s["rmse"]
    print("  RMSE      phi [rad]   theta [rad] psi [rad]   x [m]       y [m]       z [m]", file=out)
    print(
        "  ours      " + "  ".join(f"{r[k]:10.3e}" for k in ("phi", "theta", "psi", "x", "y", "z")),
        file=out,
    )
    paper = PAPER_TABLE3.get(s.get("paper_scenario") or 0)
    if paper:
        print(
            "  Table 3   "
            + "  ".join(f"{paper[k]:10.3e}" for k in ("phi", "theta", "psi", "x", "y", "z"))
            + f"   the paper's, scenario {s['paper_scenario']}",
            file=out,
        )
    fe = s["fe_rmse"]
    fl = s["fe_rmse_lumped"]
    print(
        "  FE RMSE   "
        + "  ".join(f"{k} {v:.3g}" for k, v in fe.items())
        + "   against the injected fault",
        file=out,
    )
    print(
        "  (lumped)  "
        + "  ".join(f"{k} {v:.3g}" for k, v in fl.items())
        + "   against fault + disturbance in the channel",
        file=out,
    )
    print(f"  FE units  {_unit_groups()}", file=out)
    if s.get("disturbance_rms"):
        print(
            "  d0 RMS    "
            + "  ".join(f"{k} {_fmt(v)}" for k, v in s["disturbance_rms"].items())
            + "   [rad/s^2, m/s^2]",
            file=out,
        )
    rtf = s["rtf"]
    print(
        f"  {s['duration_s']:g} s simulated in {s['wall_s']:.2f} s wall"
        + (f" (real-time factor {rtf:.0f})" if rtf else "")
        + (
            f", after {s['startup_s']:.1f} s loading or compiling the kernels"
            if s.get("startup_s")
            else ""
        ),
        file=out,
    )


def cmd_reproduce(args: argparse.Namespace) -> int:

    seeds = parse_seeds(args.seeds)
    out = Path(args.out)
    compile_if_needed(load_scenario(paper_scenario_path(1)), len(seeds))
    html = reproduce(out, seeds=seeds, progress=lambda m: print(m, file=sys.stderr))
    rows = load_rows(out)
    print(table3_markdown(rows))
    for line in match_summary(rows):
        print("  " + line)
    print(f"report: {html}")
    return EXIT_OK  # a baseline that diverges is a result, not a failure


# ---- parsers -----------------------------------------------------------------------------------
def configure_scenario_parser(p: argparse.ArgumentParser) -> None:
    """``quadftc scenario ACTION``: its one action, ``check``."""
    ssub = p.add_subparsers(dest="scmd", required=True, metavar="ACTION")
    chk = ssub.add_parser(
        "check",
        help="validate a scenario file and print its timeline",
        description="Validate a scenario file (every key and value) and print its fault "
        "timeline, wind and disturbance RMS. See docs/scenarios.md.",
        epilog="examples:\n  quadftc scenario check scenarios/paper/s3_actuator_sensor.toml",
    )
    chk.add_argument("file", help="scenario TOML file")
    chk.set_defaults(func=cmd_scenario_check)


def configure_run_parser(rp: argparse.ArgumentParser) -> None:
    """The options of ``quadftc run``."""
    rp.add_argument("scenario", help="scenario TOML file")
    rp.add_argument(
        "--controller",
        metavar="NAME",
        help="override the scenario's controller: a built-in, an installed plug-in or "
        "module:attribute (quadftc plugins lists them)",
    )
    rp.add_argument(
        "--observer",
        metavar="NAME",
        help="override the scenario's observer (as --controller)",
    )
    rp.add_argument("--seed", type=int, help="override the scenario's seed")
    rp.add_argument(
        "--gains",
        metavar="FILE",
        help="fly the controller and gains of a gains file (what `quadftc tune` writes as "
        "gains.toml) instead of the scenario's",
    )
    rp.add_argument("--out", help="write the run's arrays (npz), summary (json) and figures here")
    rp.add_argument("--json", action="store_true", help="print one JSON object")
    rp.add_argument(
        "--rerun", nargs="?", const="", metavar="FILE.rrd",
        help="show the run in Rerun's viewer, or write it to FILE.rrd (pip install "
        "'quadftc[rerun]')",
    )  # fmt: skip
    rp.add_argument("--rerun-web", action="store_true", help="serve Rerun's web viewer locally")
    rp.add_argument("--rerun-web-port", type=int, help=f"its port (default {WEB_PORT})")


def configure_reproduce_parser(rep: argparse.ArgumentParser) -> None:
    """The options of ``quadftc reproduce``."""
    rep.add_argument("--out", default="report", help="output folder (default: report)")
    rep.add_argument("--seeds", default="0", help='seeds: "0", "0-9" or "0,3,5-7" (default 0)')

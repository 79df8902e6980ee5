"""The ``quadftc`` command line: the parser, the command table and the dispatch.

Subcommands:
  scenario check FILE     validate a scenario; print its fault timeline and wind settings
  run SCENARIO            fly a scenario in batch mode; print a Table 3-style row
  observer design         solve, verify and report the NUIO's LMI design
  plugins [NAME]          the controllers and observers that can be flown, and their gains
  campaign FILE           Monte Carlo fault-injection campaigns, local pool or Dask
  report DIR              the HTML report of a campaign
  tune FILE               tune a controller's gains by CMA-ES on the batch engine
  router                  a Zenoh router for vehicles and ground stations on several machines
  reproduce               the paper's three scenarios with every controller: report + figures
  vehicle                 the real-time vehicle process, speaking MAVLink 2 (like PX4 SITL)
  gcs ACTION              the ground station: status, watch, arm, takeoff, fly, inject, ...
  demo                    the main demo: vehicle + ground station fly scenario 3 over MAVLink
  log export|columns PATH a run's log as ULog, CSV or Parquet; its columns and units
  plot PATH               the report's figures of any log: batch run, vehicle log, tlog, ulg

Exit codes: 0 success, 1 a run that diverged, 2 bad input (the message names file, key and what
was expected).

Each command's room is named in :data:`COMMANDS` and imported only when that command is parsed
or run (:class:`~ground_station.lazy.Lazy`), so ``quadftc --help`` and ``quadftc gcs ...`` start
without numba, scipy's signal tools, cvxpy or the lab (docs/architecture.md, "Start-up").
"""

from __future__ import annotations

import sys
from collections.abc import Sequence
from dataclasses import dataclass

from firmware_sim import __version__
from firmware_sim.config.errors import ConfigError
from firmware_sim.fcs.plugin_errors import PluginError
from ground_station.help_format import Parser
from ground_station.lazy import Lazy

EXIT_OK, EXIT_DIVERGED, EXIT_BAD_INPUT = 0, 1, 2
#: what ``quadftc --help`` says first (plain text: argparse shows it as written)
DESCRIPTION = (
    "quadftc: a flight-stack emulator for fault-tolerant quadrotor control (the paper's "
    "Draganfly IV, NUIO fault estimator and ABSMC controller): batch runs, campaigns, the "
    "paper's reproduction, a real-time MAVLink vehicle and a ground station. Exit codes: 0 "
    "success, 1 a run that diverged, 2 bad input."
)


@dataclass(frozen=True)
class Command:
    """One ``quadftc`` command: its one-line help, the function that adds its options to its
    parser, the handler set as ``func`` (None when its actions set their own) and examples."""

    name: str
    help: str
    configure: Lazy
    run: Lazy | None
    examples: tuple[str, ...]


COMMANDS: tuple[Command, ...] = (
    Command(
        "scenario",
        "scenario files: check one and print its fault timeline",
        Lazy("ground_station.batch", "configure_scenario_parser"),
        None,
        ("quadftc scenario check scenarios/paper/s3_actuator_sensor.toml",),
    ),
    Command(
        "compile",
        "compile every built-in kernel into the cache now (CI, images), not on a first run",
        Lazy("ground_station.lab.kernels", "configure_compile_parser"),
        Lazy("ground_station.lab.kernels", "cmd_compile"),
        ("quadftc compile",),
    ),
    Command(
        "run",
        "fly a scenario in batch mode and print its RMSE row beside the paper's Table 3",
        Lazy("ground_station.batch", "configure_run_parser"),
        Lazy("ground_station.batch", "cmd_run"),
        (
            "quadftc run scenarios/paper/s3_actuator_sensor.toml",
            "quadftc run scenarios/paper/s1_wind.toml --controller pid --seed 4 --json",
            "quadftc run scenarios/paper/s2_actuator.toml --out out/s2   # arrays and figures",
        ),
    ),
    Command(
        "reproduce",
        "fly the paper's three scenarios with every controller; write Table 3, the "
        "fault-estimation table and figures 3-11 as Markdown and self-contained HTML",
        Lazy("ground_station.batch", "configure_reproduce_parser"),
        Lazy("ground_station.batch", "cmd_reproduce"),
        ("quadftc reproduce --out report", "quadftc reproduce --out report --seeds 0-9"),
    ),
    Command(
        "observer",
        "the NUIO fault estimator: solve and verify its LMI design",
        Lazy("ground_station.observer_design", "configure_observer_parser"),
        None,
        ("quadftc observer design", "quadftc observer design --paper"),
    ),
    Command(
        "plugins",
        "list the controllers and observers that can be flown, or show one's gains "
        "(docs/plugins.md)",
        Lazy("ground_station.plugins_cli", "configure_plugins_parser"),
        Lazy("ground_station.plugins_cli", "run_plugins_command"),
        ("quadftc plugins", "quadftc plugins absmc", "quadftc plugins mypkg.lqr:LQR --json"),
    ),
    Command(
        "campaign",
        "fault-injection campaigns: scenarios x controllers x seeds x sweeps (docs/campaigns.md)",
        Lazy("ground_station.lab.campaign.cli", "configure_campaign_parser"),
        Lazy("ground_station.lab.campaign.cli", "run_campaign_command"),
        (
            "quadftc campaign scenarios/campaigns/paper.toml",
            "quadftc campaign scenarios/campaigns/paper.toml --resume     # after Ctrl-C",
            "quadftc campaign FILE --workers 2 --batch-size 50",
            "quadftc campaign FILE --live spawn          # every run over MAVLink",
        ),
    ),
    Command(
        "report",
        "HTML report of a campaign output folder",
        Lazy("ground_station.lab.campaign.cli", "configure_report_parser"),
        Lazy("ground_station.lab.campaign.cli", "run_report_command"),
        ("quadftc report campaign-results/paper", "quadftc report DIR --worst 0 --out DIR/r"),
    ),
    Command(
        "tune",
        "tune a controller's gains by CMA-ES on the batch engine: gains.toml, parameter files "
        "for QGroundControl and MAVProxy, a report (docs/tune.md)",
        Lazy("ground_station.lab.tune.cli", "configure_tune_parser"),
        Lazy("ground_station.lab.tune.cli", "run_tune_command"),
        (
            "quadftc tune scenarios/tune/absmc.toml --out tune-absmc",
            "quadftc tune scenarios/tune/pid.toml --out tune-pid --resume   # after Ctrl-C",
            "quadftc tune scenarios/tune/indi.toml --scheduler tcp://127.0.0.1:8786   # on Dask",
            "quadftc run scenarios/paper/s1_wind.toml --gains tune-absmc/gains.toml",
        ),
    ),
    Command(
        "router",
        "run a Zenoh router for setups that span machines (docs/zenoh.md)",
        Lazy("link.router", "configure_router_parser"),
        Lazy("link.router", "run_router_command"),
        (
            "quadftc router                                # listens on the default endpoint",
            "quadftc router --listen tcp/0.0.0.0:7447      # every interface",
        ),
    ),
    Command(
        "vehicle",
        "run the real-time MAVLink vehicle (PX4 SITL's ports)",
        Lazy("firmware_sim.vehicle.app", "configure_parser"),
        Lazy("firmware_sim.vehicle.app", "run"),
        (
            "quadftc vehicle",
            "quadftc vehicle --scenario scenarios/paper/s1_wind.toml --speed 2",
            "quadftc vehicle --scenario scenarios/paper/s3_actuator_sensor.toml --scripted "
            "--speed max --log out/v",
        ),
    ),
    Command(
        "swarm",
        "run N real-time vehicles in one process on the batch kernel, each on PX4 SITL "
        "instance i's ports (docs/swarm.md)",
        Lazy("firmware_sim.vehicle.swarm_app", "configure_swarm_parser"),
        Lazy("firmware_sim.vehicle.swarm_app", "run_swarm"),
        (
            "quadftc swarm --count 10",
            "quadftc swarm --count 100 --scenario scenarios/paper/s1_wind.toml --seeds 0-99",
            "quadftc swarm --count 50 --scenarios scenarios/paper --low-rate",
        ),
    ),
    Command(
        "gcs",
        "ground station: watch, fly, inject faults, params, record, replay",
        Lazy("ground_station.gcs.cli", "configure_gcs"),
        None,
        (),  # configure_gcs writes the examples of gcs and of each action
    ),
    Command(
        "demo",
        "the main demo: a vehicle process and a ground station over UDP loopback fly the "
        "paper's scenario 3, with its faults injected over the link; report and figures",
        Lazy("ground_station.demo", "configure_demo_parser"),
        Lazy("ground_station.demo", "run_demo"),
        ("quadftc demo", "quadftc demo --speed 5 --no-display --out out/demo"),
    ),
    Command(
        "log",
        "export a run's log as ULog, CSV or Parquet; list its columns (docs/data.md)",
        Lazy("ground_station.data.cli", "configure_log_parser"),
        None,
        (
            "quadftc log export out/s3 --format ulog      # a batch run (quadftc run --out)",
            "quadftc log export out/v --format parquet    # a vehicle log folder",
            "quadftc log columns out/s3",
        ),
    ),
    Command(
        "plot",
        "the report's figures of any run: batch run, vehicle log, .tlog or .ulg (docs/data.md)",
        Lazy("ground_station.data.cli", "configure_plot_parser"),
        Lazy("ground_station.data.cli", "cmd_plot"),
        (
            "quadftc plot out/s3",
            "quadftc plot out/v/state.ulg --what estimates --out est.png",
        ),
    ),
)
COMMAND_NAMES = tuple(c.name for c in COMMANDS)


def _examples(lines: Sequence[str]) -> str | None:
    return "examples:\n" + "\n".join(f"  {line}" for line in lines) if lines else None


def _chosen_command(argv: Sequence[str]) -> str | None:
    """The command word of ``argv`` (its first argument that is not an option), if any."""
    return next((a for a in argv if not a.startswith("-")), None)


def build_parser(argv: Sequence[str] | None = None, *, everything: bool = False) -> Parser:
    """The ``quadftc`` parser. Every command is listed with its help; only the one that ``argv``
    names (every one with ``everything``, for the tests) gets its options, which imports its
    room."""
    p = Parser(
        prog="quadftc",
        description=DESCRIPTION,
        epilog=_examples(
            (
                "quadftc run scenarios/paper/s3_actuator_sensor.toml",
                "quadftc demo",
                "quadftc COMMAND --help        # a command's options and examples",
            )
        ),
    )
    p.add_argument("--version", action="version", version=f"quadftc {__version__}")
    sub = p.add_subparsers(dest="cmd", required=True, metavar="COMMAND")
    chosen = _chosen_command(argv if argv is not None else sys.argv[1:])
    for c in COMMANDS:
        cp = sub.add_parser(c.name, help=c.help, description=c.help, epilog=_examples(c.examples))
        if everything or c.name == chosen:
            c.configure(cp)
            if c.run is not None:
                cp.set_defaults(func=c.run)
    return p


def main(argv: Sequence[str] | None = None) -> int:
    argv = list(sys.argv[1:] if argv is None else argv)
    parser = build_parser(argv)
    args = parser.parse_args(argv)
    try:
        return args.func(args)
    except (ConfigError, PluginError) as e:
        print(f"error: {e}", file=sys.stderr)
        return EXIT_BAD_INPUT
    except KeyboardInterrupt:
        print("interrupted", file=sys.stderr)
        return 130
    except BrokenPipeError:  # e.g. piped into `head`
        sys.stdout = None  # type: ignore[assignment]
        return EXIT_OK


if __name__ == "__main__":
    sys.exit(main())

"""The ``quav`` command: one dispatcher for every process and tool of the stack (docs/design.md §9).

Each subcommand lives in its own module, imported only when that subcommand runs (so ``quav --help``
and ``quav router`` never import torch). A module that implements a subcommand exposes
``add_arguments(parser)`` and ``run(args) -> int``.

Exit codes: 0 success (also after Ctrl-C / SIGTERM), 1 a runtime failure, 2 bad arguments or a bad
config file.
"""

from __future__ import annotations

import argparse
import importlib
import logging
import os
import sys
from collections.abc import Sequence
from dataclasses import dataclass
from types import ModuleType
from typing import Literal

from quav_sitl import __version__
from quav_sitl.contracts.config import ConfigError
from quav_sitl.tools.options import DurationKind, add_common_arguments, document_options


@dataclass(frozen=True)
class Subcommand:
    name: str
    summary: str
    description: str
    module: str  # the implementing module
    # which common options apply (`add_common_arguments`): --instance; what --duration means (sim time of
    # the scenario it flies, sim time it records, wall time for a process without sim time) or none
    instance: bool = True
    duration: DurationKind | Literal[False] = "scenario"
    zenoh: bool | Literal["listen", "client"] = True
    # the module's config dataclass (what `run` builds with `build_config`): every option's help ends with
    # its default and config key from it (`document_options`); None: the help is the module's alone
    config: str | None = None


SUBCOMMANDS: tuple[Subcommand, ...] = (
    Subcommand(
        "up",
        "run the whole stack: router, plants, controllers, predictor",
        "Start `quav router`, a plant and a controller per vehicle and one predictor as processes, wait "
        "until each is ready, print the ground-station URLs, and stop them all on Ctrl-C.",
        "quav_sitl.tools.up",
        zenoh="client",
        config="UpConfig",
    ),
    Subcommand(
        "router",
        "a local zenoh router (tcp/127.0.0.1:7447)",
        "Run a zenoh router that the stack's processes connect to as clients. Listens on "
        "tcp/127.0.0.1:7447 unless --zenoh-listen says otherwise. Ctrl-C stops it (exit 0).",
        "quav_sitl.tools.router",
        instance=False,
        duration="wall",
        zenoh="listen",
        config="RouterOptions",
    ),
    Subcommand(
        "plant",
        "the physics plant: PX4's simulator protocol on TCP 4560+i",
        "Simulate one vehicle and serve it as PX4's simulator_mavlink expects: a TCP server on 4560+i "
        "sending HIL_SENSOR, HIL_GPS and HIL_STATE_QUATERNION, stepping in lockstep on "
        "HIL_ACTUATOR_CONTROLS. Truth is published on quav/{v}/truth.",
        "quav_sitl.lockstep.server",
        config="PlantConfig",
    ),
    Subcommand(
        "controller",
        "the flight firmware: estimator, SMC, plant and ground-station links",
        "Connect to the plant on 4560+i as PX4 does, estimate the state, run the controller on every "
        "HIL_SENSOR, talk MAVLink to ground stations on UDP 14550 and 14540+i, publish telemetry.",
        "firmware_bridge.controller",
        config="ControllerConfig",
    ),
    Subcommand(
        "predictor",
        "the online PSO-LSTM forecast and alert service",
        "Subscribe to quav/*/telemetry, forecast every vehicle's tracking error and publish "
        "quav/{v}/forecast and quav/{v}/alerts.",
        "predictor_service.service",
        instance=False,
        duration="wall",
        config="PredictorConfig",
    ),
    Subcommand(
        "simulate",
        "plant + controller in one process, as fast as possible",
        "Fly a scenario in process (no sockets) and write the run as .npz or .csv. Paper mode hands the "
        "exact state to the controller at 4 kHz; realistic mode passes every message through the same "
        "MAVLink encoding as SITL.",
        "firmware_bridge.harness.simulate",
        zenoh=False,
        config="SimulateConfig",
    ),
    Subcommand(
        "paper",
        "reproduce the paper's figures and metric tables",
        "Fly the paper's scenarios with SMC, PID and SE(3); write Figs. 7-16, the metric tables and "
        "claims.md; run the prediction study on the paper-time-varying SMC flight (Figs. 17-21).",
        "quav_sitl.tools.paper",
        zenoh=False,
        config="PaperConfig",
    ),
    Subcommand(
        "dataset",
        "recordings for training from in-process flights",
        "Fly scenarios (with randomised variants) in process and write 50 Hz recordings for training.",
        "firmware_bridge.harness.dataset",
        zenoh=False,
        config="DatasetConfig",
    ),
    Subcommand(
        "montecarlo",
        "many randomised paper-mode flights at once (compiled, batched)",
        "Fly N randomised variants of a paper-mode scenario at once with the compiled closed loop (plant "
        "and a batched SMC, PID or SE(3)) and write per-run metrics, summary statistics, error "
        "percentile bands (.npz) and a plot (.png).",
        "firmware_bridge.harness.montecarlo",
        instance=False,
        zenoh=False,
        config="MonteCarloConfig",
    ),
    Subcommand(
        "record",
        "record live zenoh telemetry and truth to CSV",
        "Subscribe to quav/*/telemetry and quav/*/truth and write one CSV recording per vehicle and run, "
        "flushed as it goes (readable after a crash up to the last flush).",
        "quav_sitl.tools.recorder",
        instance=False,
        duration="sim",
        config="RecordConfig",
    ),
    Subcommand(
        "train",
        "train the PSO-LSTM predictor and write its report",
        "Search LSTM hyper-parameters with PSO on a recording, train the best, score it against the "
        "baselines, and write the artifact and report.",
        "predictor_service.train",
        instance=False,
        duration=False,
        zenoh=False,
        config="TrainConfig",
    ),
    Subcommand(
        "alerts",
        "print prediction alerts (and forecasts) as JSON lines",
        "Subscribe to quav/*/alerts (optionally quav/*/forecast) and print one JSON object per line.",
        "quav_sitl.tools.alerts",
        instance=False,
        duration="wall",
        config="AlertsConfig",
    ),
)


def _top_parser() -> argparse.ArgumentParser:
    parser = argparse.ArgumentParser(
        prog="quav",
        description="A MAVLink SITL stack for quadrotor research: a dual-loop adaptive sliding-mode "
        "controller, a PX4-protocol physics plant, and a PSO-LSTM tracking-error predictor.",
        epilog="Run 'quav COMMAND --help' for a command's options.",
    )
    parser.add_argument("--version", action="version", version=f"quav {__version__}")
    sub = parser.add_subparsers(dest="command", metavar="COMMAND", title="commands")
    for command in SUBCOMMANDS:
        sub.add_parser(command.name, help=command.summary, add_help=False)
    return parser


def _sub_parser(command: Subcommand) -> argparse.ArgumentParser:
    parser = argparse.ArgumentParser(
        prog=f"quav {command.name}",
        description=command.description,
        formatter_class=argparse.RawDescriptionHelpFormatter,
    )
    add_common_arguments(parser, instance=command.instance, duration=command.duration, zenoh=command.zenoh)
    return parser


def _full_parser(command: Subcommand) -> tuple[argparse.ArgumentParser, ModuleType]:
    """``quav NAME``'s parser (common options and its own, documented from its config) and its module."""
    parser = _sub_parser(command)
    module = importlib.import_module(command.module)
    module.add_arguments(parser)
    if command.config is not None:
        document_options(parser, getattr(module, command.config))
    return parser, module


def subcommand_parser(name: str) -> argparse.ArgumentParser:
    """The full parser of ``quav NAME`` (common options and the subcommand's own), as `main` uses it."""
    command = next(c for c in SUBCOMMANDS if c.name == name)
    return _full_parser(command)[0]


def config_class(name: str) -> type | None:
    """The config dataclass ``quav NAME`` builds (None for a subcommand that names none)."""
    command = next(c for c in SUBCOMMANDS if c.name == name)
    if command.config is None:
        return None
    return getattr(importlib.import_module(command.module), command.config)  # type: ignore[no-any-return]


_ZENOH_OPTIONS = ("--zenoh-mode", "--zenoh-connect", "--zenoh-listen", "--zenoh-config")


def common_options_table() -> str:
    """The README's table of which subcommand takes which of the common options that only some take
    (``--instance``, ``--duration`` and in what time, the zenoh options), from the parsers themselves."""
    lines = [
        "| command | `--instance i` | `--duration SECONDS` | zenoh options |",
        "|---|---|---|---|",
    ]
    for command in SUBCOMMANDS:
        parser = subcommand_parser(command.name)
        actions = {s: a for a in parser._actions for s in a.option_strings}  # no public list in argparse
        instance = "yes" if "--instance" in actions else "—"
        duration = actions.get("--duration")
        if duration is None:
            time = "—"
        else:
            time = "wall time (`max_runtime_s`)" if duration.dest == "max_runtime_s" else "sim time"
        zenoh = []
        for flag in _ZENOH_OPTIONS:
            if flag in actions:
                mesh = flag == "--zenoh-connect" and actions[flag].dest != "zenoh_connect"
                zenoh.append(f"`{flag}`" + (" (routers to mesh with)" if mesh else ""))
        lines.append(f"| `quav {command.name}` | {instance} | {time} | {', '.join(zenoh) or '—'} |")
    return "\n".join(lines) + "\n"


def main(argv: Sequence[str] | None = None, *, process: bool | None = None) -> int:
    """Entry point of the ``quav`` console script (``process``: this is the whole process, as when
    ``argv`` is None; see `_exit_if_zenoh_stuck`)."""
    code = _main(argv)
    if process if process is not None else argv is None:
        _exit_if_zenoh_stuck(code)
    return code


def _exit_if_zenoh_stuck(code: int) -> None:
    """A zenoh session whose close was left running could hold the interpreter's shutdown for many
    seconds (past the 2 s a process has to stop, docs/design.md §9): flush and leave at once instead."""
    zenoh_io = sys.modules.get("quav_sitl.tools.zenoh_io")  # never imported: no session was ever opened
    if zenoh_io is not None and zenoh_io.close_abandoned():
        logging.shutdown()
        sys.stdout.flush()
        sys.stderr.flush()
        os._exit(code)


def _main(argv: Sequence[str] | None) -> int:
    argv = list(sys.argv[1:] if argv is None else argv)
    top = _top_parser()
    if not argv:
        top.print_help(sys.stderr)
        return 2
    if argv[0].startswith("-"):
        top.parse_args(argv)  # --help / --version exit here; anything else is an error
        top.print_help(sys.stderr)
        return 2
    by_name = {c.name: c for c in SUBCOMMANDS}
    command = by_name.get(argv[0])
    if command is None:
        top.parse_args(argv[:1])  # prints "invalid choice" and exits 2
        return 2
    parser, module = _full_parser(command)
    args = parser.parse_args(argv[1:])
    try:
        return int(module.run(args))
    except ConfigError as exc:
        print(f"quav {command.name}: error: {exc}", file=sys.stderr)
        return 2
    except KeyboardInterrupt:
        return 0


if __name__ == "__main__":
    sys.exit(main())

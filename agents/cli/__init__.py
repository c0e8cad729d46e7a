"""The ``hamrl`` command: one entry point that dispatches to thin sub-command modules.

Sub-command modules are imported only when used, so ``hamrl --help`` and the bus processes stay
fast (no torch import unless the command trains). Each module exposes ``main(argv) -> int`` and
builds its own parser with the shared flags below.
"""

from __future__ import annotations

import argparse
import importlib
import logging
import os
import sys
from collections.abc import Sequence

from configs.errors import HamrlError
from configs.run import RunConfig, load_config

# name -> (module, one-line help)
COMMANDS: dict[str, tuple[str, str]] = {
    "run": ("agents.cli.run", "the main job on the built-in default (what `make run` runs)"),
    "sim": ("agents.cli.sim", "simulator: evaluate and compare reference policies"),
    "train": ("agents.cli.train", "train HAMRL, MAAC, HAMA or MAPPO on the batch simulator"),
    "eval": ("agents.cli.eval", "evaluate a trained checkpoint like `hamrl sim eval`"),
    "bus": ("agents.cli.bus", "Zenoh bus tools: host a router, watch liveliness and stats"),
    "record": ("agents.cli.record", "record a run's traffic to MCAP"),
    "replay": ("agents.cli.replay", "inspect, play, recover, export, verify, train on MCAP logs"),
    "launch": ("agents.cli.launch", "launch a process swarm over Zenoh"),
    "view": ("agents.cli.view", "watch a live run or a recording in Foxglove (WebSocket server)"),
    "experiment": ("agents.cli.experiment", "reproduce the paper's experiments"),
    "proc": ("agents.cli.proc", "one swarm process (world, uav, learner), as `launch` starts them"),
    "config": ("agents.cli.config", "print the resolved configuration and every field's meaning"),
}
RETIRED = {  # a command that is gone -> the one-line error that names its replacement
    "ablate": "hamrl ablate bandwidth is now hamrl experiment bandwidth (--mode swarm --actor"
    " models/NAME through the process swarm; --full trains at the config's train.env_steps)",
}


def add_config_args(parser: argparse.ArgumentParser, default: str | None = None) -> None:
    """``--config FILE`` and repeated ``--set section.field=value`` overrides."""
    parser.add_argument(
        "--config",
        default=default,
        metavar="FILE",
        help="TOML config (configs/demo.toml, configs/paper.toml, ...); default: built-in defaults"
        if default is None
        else f"TOML config (default: {default})",
    )
    parser.add_argument(
        "--set",
        dest="overrides",
        action="append",
        default=[],
        metavar="SECTION.FIELD=VALUE",
        help="override one config field, e.g. --set env.n_tasks=500 (repeatable)",
    )


def add_bus_args(parser: argparse.ArgumentParser) -> None:
    """The connection flags every bus-touching sub-command shares."""
    group = parser.add_argument_group("bus connection")
    group.add_argument(
        "--connect",
        action="append",
        default=[],
        metavar="ENDPOINT",
        help="Zenoh endpoint to connect to, e.g. tcp/127.0.0.1:7447 (repeatable)",
    )
    group.add_argument(
        "--listen",
        action="append",
        default=[],
        metavar="ENDPOINT",
        help="Zenoh endpoint to listen on (repeatable)",
    )
    group.add_argument(
        "--mode",
        choices=["peer", "client", "router"],
        default=None,
        help="Zenoh mode of this process (default: bus.mode of the config)",
    )
    group.add_argument(
        "--run",
        default=None,
        metavar="RUN",
        help="run id (key prefix hamrl/v1/<run>/); default: bus.run",
    )


def config_from_args(args: argparse.Namespace) -> RunConfig:
    """Load the config named by ``--config`` with ``--set`` and bus flags applied."""
    overrides = list(getattr(args, "overrides", []) or [])
    if getattr(args, "connect", None):
        overrides.append("bus.connect=[" + ", ".join(f'"{e}"' for e in args.connect) + "]")
    if getattr(args, "listen", None):
        overrides.append("bus.listen=[" + ", ".join(f'"{e}"' for e in args.listen) + "]")
    if getattr(args, "mode", None):
        overrides.append(f'bus.mode="{args.mode}"')
    if getattr(args, "run", None):
        overrides.append(f'bus.run="{args.run}"')
    return load_config(getattr(args, "config", None), overrides)


def _usage() -> str:
    width = max(len(n) for n in COMMANDS)
    lines = [
        "usage: hamrl COMMAND [options]   (hamrl COMMAND --help for each)",
        "",
        "Risk-aware task migration among multiplex UAV groups (HAMRL) on a Zenoh process swarm.",
        "",
        "commands:",
    ]
    lines += [f"  {name:<{width}}  {helptext}" for name, (_, helptext) in COMMANDS.items()]
    return "\n".join(lines)


def main(argv: Sequence[str] | None = None) -> int:
    """Dispatch ``hamrl COMMAND ...``; errors in input are one line and exit status 2."""
    try:
        return _dispatch(argv)
    except BrokenPipeError:  # output piped into `head` and the like: not an error
        sys.stderr = open(os.devnull, "w")  # noqa: SIM115 - silence the interpreter's flush
        return 0


def _dispatch(argv: Sequence[str] | None) -> int:
    args = list(sys.argv[1:] if argv is None else argv)
    logging.basicConfig(level=logging.INFO, format="%(levelname)s %(name)s: %(message)s")
    if not args or args[0] in ("-h", "--help"):
        print(_usage())
        return 0
    name = args[0]
    if name in RETIRED:
        print(f"hamrl: error: {RETIRED[name]}", file=sys.stderr)
        return 2
    if name not in COMMANDS:
        print(
            f"hamrl: error: unknown command {name!r}; allowed: {', '.join(COMMANDS)}",
            file=sys.stderr,
        )
        return 2
    module = importlib.import_module(COMMANDS[name][0])
    try:
        return int(module.main(args[1:]) or 0)
    except HamrlError as exc:
        print(f"hamrl {name}: error: {exc}", file=sys.stderr)
        return 2
    except KeyboardInterrupt:
        print(f"hamrl {name}: interrupted", file=sys.stderr)
        return 130

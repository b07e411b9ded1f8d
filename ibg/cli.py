"""The ``ibg`` command: subcommands are registered by the modules in :mod:`ibg.commands`.

Each command module exposes ``register(subparsers)`` which adds its parser and sets
``func`` (taking the parsed namespace, returning an exit code).
"""
from __future__ import annotations

import argparse
import os
import sys

os.environ.setdefault("MUJOCO_GL", "egl")  # off-screen rendering on head-less machines

from recordings.errors import DataError

from .commands import data as data_cmd
from .commands import train as train_cmd
from .commands import yumi as yumi_cmd
from .commands import play as play_cmd
from .commands import evaluate as evaluate_cmd
from .commands import interact as interact_cmd
from .commands import demo as demo_cmd
from .commands import sweep as sweep_cmd
from .commands import ppc as ppc_cmd
from .commands import calibrate as calibrate_cmd

COMMANDS = (demo_cmd, data_cmd, train_cmd, evaluate_cmd, ppc_cmd, calibrate_cmd, interact_cmd, sweep_cmd, yumi_cmd, play_cmd)


def build_parser() -> argparse.ArgumentParser:
    parser = argparse.ArgumentParser(
        prog="ibg",
        description="Imitating by generating: deep generative models (Pyro) for learning "
                    "human-robot interaction by imitation.")
    sub = parser.add_subparsers(dest="command", metavar="COMMAND", required=True)
    for mod in COMMANDS:
        mod.register(sub)
    return parser


def main(argv: list[str] | None = None) -> int:
    parser = build_parser()
    args = parser.parse_args(argv)
    try:
        return int(args.func(args) or 0)
    except (DataError, FileNotFoundError) as exc:
        print(f"ibg {args.command}: error: {exc}", file=sys.stderr)
        return 2
    except KeyboardInterrupt:
        print(f"ibg {args.command}: interrupted", file=sys.stderr)
        return 130


if __name__ == "__main__":
    raise SystemExit(main())

"""`seqrank`: the one entry point of seqrank-ur5.

Each subcommand is a module ``seqrank_cli/<name>.py`` exposing ``HELP`` (one line),
``add_arguments(parser)`` and ``run(args) -> int``; heavy imports (torch, rclpy, mujoco) happen
inside ``run`` so that ``seqrank --help`` answers at once.
"""

from __future__ import annotations

import argparse
import importlib
import sys
from types import ModuleType

# Subcommands in the order `seqrank --help` lists them: (name, module).
SUBCOMMANDS: list[tuple[str, str]] = [
    ("demo", "seqrank_cli.demo"),
    ("train", "seqrank_cli.train"),
    ("eval", "seqrank_cli.eval"),
    ("efficiency", "seqrank_cli.efficiency"),
    ("up", "seqrank_cli.up"),
    ("console", "seqrank_cli.console"),
    ("bag", "seqrank_cli.bag"),
    ("train-reward", "seqrank_cli.train_reward"),
    ("bench", "seqrank_cli.bench"),
    ("test", "seqrank_cli.test"),
    ("doctor", "seqrank_cli.doctor"),
]


def _available() -> list[tuple[str, ModuleType]]:
    """Subcommand modules that exist in this checkout (later features add theirs)."""
    found = []
    for name, module_name in SUBCOMMANDS:
        try:
            module = importlib.import_module(module_name)
        except ModuleNotFoundError as exc:
            if exc.name == module_name:
                continue  # not part of this checkout
            raise
        found.append((name, module))
    return found


def build_parser() -> argparse.ArgumentParser:
    parser = argparse.ArgumentParser(
        prog="seqrank",
        description="SeqRank preference learning for a UR-5 push task: training, the ROS 2 node "
        "suite, the operator console, bags and benchmarks.",
        epilog="Run `seqrank COMMAND --help` for the options of a command.",
    )
    sub = parser.add_subparsers(dest="command", metavar="COMMAND")
    sub.required = True
    for name, module in _available():
        child = sub.add_parser(name, help=module.HELP, description=getattr(module, "DESCRIPTION", module.HELP))
        module.add_arguments(child)
        child.set_defaults(_run=module.run)
    return parser


def main(argv: list[str] | None = None) -> int:
    parser = build_parser()
    args = parser.parse_args(argv)
    try:
        return int(args._run(args) or 0)
    except KeyboardInterrupt:
        print("interrupted", file=sys.stderr)
        return 130


if __name__ == "__main__":
    sys.exit(main())

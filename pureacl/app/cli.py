"""The ``pureacl`` console script: a thin dispatcher over importable functions.

Each subcommand lives in its own module, which defines ``configure(parser)`` and
``run(args) -> int``. A subcommand's module is imported (by its loader below, a plain import)
only when that subcommand is named, so ``pureacl --help`` imports nothing but argparse, and
``pureacl smooth --help`` nothing the smoother needs (its module imports the smoother in ``run``).
"""

from __future__ import annotations

import argparse
import re
import sys
from collections.abc import Callable
from types import ModuleType


def _info() -> ModuleType:
    from pureacl import info
    return info


def _sim() -> ModuleType:
    from pureacl.sim import cli
    return cli


def _train() -> ModuleType:
    from pureacl.train import cli_train
    return cli_train


def _eval() -> ModuleType:
    from pureacl.train import cli_eval
    return cli_eval


def _localize() -> ModuleType:
    from pureacl.model import cli
    return cli


def _drift() -> ModuleType:
    from . import drift
    return drift


def _smooth() -> ModuleType:
    from . import smooth
    return smooth


def _serve() -> ModuleType:
    from . import serve
    return serve


def _replay() -> ModuleType:
    from service import cli_replay
    return cli_replay


def _echo() -> ModuleType:
    from service import cli_echo
    return cli_echo


def _demo() -> ModuleType:
    from . import demo
    return demo


# name -> (one-line help, loader of the module with configure / run)
COMMANDS: dict[str, tuple[str, Callable[[], ModuleType]]] = {
    "info": ("versions, torch device and search paths", _info),
    "sim": ("generate a procedural cross-view world and drives", _sim),
    "train": ("train PureACL on a dataset", _train),
    "eval": ("evaluate PureACL with the paper's metrics", _eval),
    "localize": ("localize one frame of a dataset and plot it", _localize),
    "drift": ("drift-reduction experiment on one drive", _drift),
    "smooth": ("offline batch smoothing of a measurement log", _smooth),
    "serve": ("run the zenoh localization service", _serve),
    "replay": ("publish a recorded or simulated drive over zenoh", _replay),
    "echo": ("subscribe to fused poses, print or record them", _echo),
    "demo": ("the whole system end to end on a small unseen town", _demo),
}


# commands that run no per-frame tensor work: the allocator is left alone (pureacl.runtime.tune_malloc)
LIGHT_COMMANDS = frozenset({"info", "smooth", "replay", "echo"})

# a ``key=value`` config override: dotted key, then "="
OVERRIDE = re.compile(r"^[A-Za-z_][\w\-]*(\.[\w\-]+)*=")


def build_parser(command: str | None = None) -> argparse.ArgumentParser:
    """Top-level parser; only ``command``'s module is imported and configured (``parser.command_parser``)."""
    parser = argparse.ArgumentParser(prog="pureacl", description=__doc__.splitlines()[0])
    sub = parser.add_subparsers(dest="command", metavar="COMMAND")
    parser.command_parser = None
    for name, (help_, load) in COMMANDS.items():
        p = sub.add_parser(name, help=help_, description=help_)
        if name == command:
            load().configure(p)
            parser.command_parser = p
    return parser


def pull_overrides(command_parser: argparse.ArgumentParser | None, argv: list[str]) -> tuple[list[str], list[str]]:
    """Split ``key=value`` overrides out of ``argv`` wherever they stand (argparse alone accepts them only
    before the options), for a subcommand with an ``overrides`` positional. A token that is the value
    of an option (``--out a=b``) stays with its option. Returns (remaining argv, overrides in order)."""
    if command_parser is None or not any(a.dest == "overrides" for a in command_parser._actions):
        return argv, []
    takes_value = {s for a in command_parser._actions for s in a.option_strings if a.nargs != 0}
    rest, pulled = [], []
    for i, tok in enumerate(argv):
        if "--" in argv[:i]:
            rest.append(tok)
        elif OVERRIDE.match(tok) and not (i > 0 and argv[i - 1] in takes_value):
            pulled.append(tok)
        else:
            rest.append(tok)
    return rest, pulled


def main(argv: list[str] | None = None) -> int:
    argv = sys.argv[1:] if argv is None else argv
    command = next((a for a in argv if not a.startswith("-")), None)
    if command is not None and command not in COMMANDS:
        print(f"pureacl: unknown command {command!r}; choose from {', '.join(COMMANDS)}", file=sys.stderr)
        return 2
    parser = build_parser(command)
    argv, overrides = pull_overrides(parser.command_parser, argv)
    args = parser.parse_args(argv)
    if overrides:
        args.overrides = list(getattr(args, "overrides", None) or []) + overrides
    if args.command is None:
        parser.print_help()
        return 0
    if args.command not in LIGHT_COMMANDS:
        from pureacl.runtime import tune_malloc

        tune_malloc()
    return int(COMMANDS[args.command][1]().run(args) or 0)


if __name__ == "__main__":
    sys.exit(main())

"""The ``pureacl`` console script: a thin dispatcher over importable functions.

Each subcommand lives in its own module, which defines ``configure(parser)`` and
``run(args) -> int``. Modules are imported only when their subcommand runs, so
``pureacl --help`` stays fast and light.
"""

from __future__ import annotations

import argparse
import importlib
import re
import sys

# name -> (module, one-line help)
COMMANDS: dict[str, tuple[str, str]] = {
    "info": ("pureacl.info", "versions, torch device and search paths"),
    "sim": ("pureacl.sim.cli", "generate a procedural cross-view world and drives"),
    "train": ("pureacl.train.cli_train", "train PureACL on a dataset"),
    "eval": ("pureacl.train.cli_eval", "evaluate PureACL with the paper's metrics"),
    "localize": ("pureacl.model.cli", "localize one frame of a dataset and plot it"),
    "drift": ("fusion.cli_drift", "drift-reduction experiment on one drive"),
    "smooth": ("fusion.cli_smooth", "offline batch smoothing of a measurement log"),
    "serve": ("pureacl.app.serve", "run the zenoh localization service"),
    "replay": ("service.cli_replay", "publish a recorded or simulated drive over zenoh"),
    "echo": ("service.cli_echo", "subscribe to fused poses, print or record them"),
    "demo": ("pureacl.demo", "the whole system end to end on a small unseen town"),
}


# a ``key=value`` config override: dotted key, then "="
OVERRIDE = re.compile(r"^[A-Za-z_][\w\-]*(\.[\w\-]+)*=")


def build_parser(command: str | None = None) -> argparse.ArgumentParser:
    """Top-level parser; only ``command``'s module is imported and configured (``parser.command_parser``)."""
    parser = argparse.ArgumentParser(prog="pureacl", description=__doc__.splitlines()[0])
    sub = parser.add_subparsers(dest="command", metavar="COMMAND")
    parser.command_parser = None
    for name, (module, help_) in COMMANDS.items():
        p = sub.add_parser(name, help=help_, description=help_)
        if name == command:
            importlib.import_module(module).configure(p)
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
    module = importlib.import_module(COMMANDS[args.command][0])
    return int(module.run(args) or 0)


if __name__ == "__main__":
    sys.exit(main())

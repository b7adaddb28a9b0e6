"""``python -m pureacl.cli`` (torchrun, subprocesses): the console script lives in :mod:`pureacl.app.cli`."""

from __future__ import annotations

import sys

from pureacl.app.cli import COMMANDS, build_parser, main, pull_overrides

__all__ = ["COMMANDS", "build_parser", "main", "pull_overrides"]

if __name__ == "__main__":
    sys.exit(main())

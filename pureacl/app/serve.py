"""``pureacl serve``: the service's command line (:mod:`service.cli_serve`) with the localizers of this
application injected: PureACL (``localizer.kind: model``) and the oracle double of :mod:`pureacl.app.doubles`
(``localizer.kind: oracle``, plumbing tests and benchmarks only)."""

from __future__ import annotations

import argparse

from service import cli_serve

from .doubles import localizer_factory

__all__ = ["configure", "run"]

configure = cli_serve.configure


def run(args: argparse.Namespace) -> int:
    return cli_serve.run(args, localizer_factory=localizer_factory)

"""Every ``pureacl`` command and flag named in the README's shell blocks exists."""

from __future__ import annotations

import argparse
import re
import shlex
from pathlib import Path

import pytest

from pureacl.cli import COMMANDS, build_parser

ROOT = Path(__file__).resolve().parents[2]
README = ROOT / "README.md"


def shell_lines() -> list[str]:
    """Command lines of the README's ```bash / ```sh blocks (continuations joined)."""
    text = README.read_text()
    lines: list[str] = []
    for block in re.findall(r"```(?:bash|sh|shell)\n(.*?)```", text, flags=re.S):
        joined = block.replace("\\\n", " ")
        for line in joined.splitlines():
            line = line.split(" #", 1)[0].strip()
            if line and not line.startswith("#"):
                lines.append(line)
    return lines


def pureacl_invocations() -> list[list[str]]:
    out = []
    for line in shell_lines():
        for part in re.split(r"&&|\|\||;|\|", line):
            tokens = shlex.split(part.strip())
            while tokens and "=" in tokens[0] and not tokens[0].startswith("-"):
                tokens = tokens[1:]  # leading VAR=value
            if tokens and tokens[0] in ("pureacl", ".venv/bin/pureacl"):
                out.append(tokens[1:])
    return out


def subparser(command: str) -> argparse.ArgumentParser:
    parser = build_parser(command)
    action = next(a for a in parser._actions if isinstance(a, argparse._SubParsersAction))
    return action.choices[command]


def test_readme_has_the_two_commands_first():
    blocks = re.findall(r"```(?:bash|sh|shell)\n(.*?)```", README.read_text(), flags=re.S)
    assert blocks, "README has no shell block"
    assert "make demo" in blocks[0] and "make test" in blocks[0]


def test_make_targets_exist():
    makefile = (ROOT / "Makefile").read_text()
    for line in shell_lines():
        m = re.match(r"make\s+([\w-]+)", line)
        if m:
            assert re.search(rf"^{m.group(1)}:", makefile, flags=re.M), f"make target {m.group(1)} missing"


@pytest.mark.parametrize("argv", pureacl_invocations(), ids=lambda a: " ".join(a)[:60])
def test_pureacl_command_and_flags_exist(argv):
    assert argv, "bare pureacl invocation"
    command = argv[0]
    assert command in COMMANDS, f"README names unknown command {command!r}"
    p = subparser(command)
    known = {s for a in p._actions for s in a.option_strings}
    for tok in argv[1:]:
        if tok.startswith("--"):
            flag = tok.split("=", 1)[0]
            assert flag in known, f"README uses unknown flag {flag} for 'pureacl {command}'"


def test_readme_names_pureacl_commands():
    assert len(pureacl_invocations()) >= 5

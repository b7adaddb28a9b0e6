"""pureacl.runtime: the allocator setting of the pureacl commands."""

import subprocess
import sys
import types

import pytest

from pureacl import runtime

PROBE = ("from pureacl import runtime; ok = runtime.tune_malloc(); "
         "print(ok, runtime.malloc_settings())")


def _run(env_extra: dict) -> str:
    import os

    env = {**os.environ, **env_extra}
    return subprocess.run([sys.executable, "-c", PROBE], capture_output=True, text=True, env=env, check=True
                          ).stdout.strip()


@pytest.mark.skipif(not sys.platform.startswith("linux"), reason="glibc mallopt")
def test_tune_malloc_applies_once_and_reports_its_settings():
    out = _run({"PUREACL_MALLOC_TUNE": "1"})
    assert out == "True {'mmap_mb': 64, 'trim_mb': 256}"


def test_tune_malloc_can_be_switched_off():
    assert _run({"PUREACL_MALLOC_TUNE": "0"}) == "False {}"


def test_importing_the_package_changes_nothing():
    out = subprocess.run([sys.executable, "-c", "import pureacl, pureacl.model, pureacl.runtime as r; "
                          "print(r.malloc_settings())"], capture_output=True, text=True, check=True).stdout
    assert out.strip() == "{}"


def test_the_commands_tune_it_and_light_ones_do_not(monkeypatch):
    from pureacl.app import cli

    calls = []
    monkeypatch.setattr(runtime, "tune_malloc", lambda *a, **k: calls.append(1) or True)
    assert cli.main(["info"]) == 0
    assert calls == []
    fake = types.SimpleNamespace(configure=lambda p: None, run=lambda args: 0)
    monkeypatch.setitem(cli.COMMANDS, "eval", ("stand-in for a tensor command", lambda: fake))
    assert cli.main(["eval"]) == 0
    assert calls == [1]

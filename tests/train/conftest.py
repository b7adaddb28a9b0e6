"""Fixtures of the train tests: fake model/data hooks loaded from ``fakes.py`` by path."""

import importlib.util
from pathlib import Path

import pytest

FAKES_PATH = Path(__file__).with_name("fakes.py")


def load_fakes():
    spec = importlib.util.spec_from_file_location("train_fakes", FAKES_PATH)
    mod = importlib.util.module_from_spec(spec)
    spec.loader.exec_module(mod)
    return mod


@pytest.fixture
def fakes():
    return load_fakes()

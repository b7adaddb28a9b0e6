"""Shared fixtures: a zenoh router session on a fresh loopback port, small drive logs, service configs."""

from __future__ import annotations

import threading
import time

import pytest
import zenoh

from pureacl.app.doubles import localizer_factory, write_test_drive
from service.protocol import decode_json
from service.server import Service
from service.settings import load_service_config
from service.zconf import client_conf, free_port, make_zenoh_config


@pytest.fixture
def endpoint():
    """A zenoh-python session in router mode on a fresh port (multicast scouting off)."""
    ep = f"tcp/127.0.0.1:{free_port()}"
    router = zenoh.open(make_zenoh_config(client_conf(listen=[ep], mode="router", multicast_scouting=False)))
    try:
        yield ep
    finally:
        router.close()


@pytest.fixture
def client(endpoint):
    """A client session connected to the router."""
    s = zenoh.open(make_zenoh_config(client_conf([endpoint], mode="client", multicast_scouting=False)))
    try:
        yield s
    finally:
        s.close()


@pytest.fixture(scope="session")
def drive1(tmp_path_factory):
    return write_test_drive(tmp_path_factory.mktemp("drive1"), n_frames=60)


@pytest.fixture(scope="session")
def drive4(tmp_path_factory):
    return write_test_drive(tmp_path_factory.mktemp("drive4"), n_frames=30, cameras=("FL", "RR", "SL", "SR"))


def _make_conf(endpoint: str, drive, journal=":memory:", vehicles=("car1",), **update) -> dict:
    base = {"zenoh": client_conf([endpoint], mode="peer", multicast_scouting=False),
            "vehicles": {v: {"calibration": str(drive / "meta.json")} for v in vehicles},
            "localizer": {"kind": "oracle"}, "journal": {"path": str(journal)},
            "sync": {"odom_wait_s": 0.0}}
    for k, v in update.items():
        base[k] = {**base.get(k, {}), **v} if isinstance(v, dict) else v
    return load_service_config(update=base)


@pytest.fixture
def running():
    """Start a :class:`Service` (closed at teardown): ``svc = running(conf, localizer_factory=...)``."""
    started: list[Service] = []

    def start(conf, **kw) -> Service:
        kw.setdefault("localizer_factory", localizer_factory)  # the oracle of localizer.kind: oracle
        svc = Service(conf, **kw).start()
        started.append(svc)
        return svc

    try:
        yield start
    finally:
        for s in started:
            s.close()


def _wait_until(predicate, timeout: float = 10.0) -> bool:
    """Re-check ``predicate`` (e.g. a status query round trip) until true or timeout."""
    ev = threading.Event()
    deadline = time.monotonic() + timeout
    while time.monotonic() < deadline:
        if predicate():
            return True
        ev.wait(0.01)
    return False


@pytest.fixture
def make_conf():
    return _make_conf


@pytest.fixture
def wait_until():
    return _wait_until


class ErrorCollector:
    """Subscribes to ``<prefix>/*/errors``; :meth:`wait_code` blocks until a code arrives."""

    def __init__(self, session, prefix: str = "pureacl/v1"):
        self.errors: list[dict] = []
        self._cond = threading.Condition()
        self._sub = session.declare_subscriber(f"{prefix}/*/errors", self._on)

    def _on(self, sample) -> None:
        with self._cond:
            self.errors.append(decode_json(sample.payload.to_bytes(), "error"))
            self._cond.notify_all()

    def wait_code(self, code: str, timeout: float = 10.0) -> dict | None:
        with self._cond:
            ok = self._cond.wait_for(lambda: any(e["code"] == code for e in self.errors), timeout)
            return next((e for e in self.errors if e["code"] == code), None) if ok else None

    def close(self) -> None:
        self._sub.undeclare()


@pytest.fixture
def errors(client):
    col = ErrorCollector(client)
    try:
        yield col
    finally:
        col.close()

"""The service's zenoh security on loopback: TLS with a private CA, usrpwd, a per-vehicle ACL, and the
defaults (loopback-only listener, warnings, no silent TLS downgrade). Certificates are made per test
with the openssl CLI; every session uses a fresh port and multicast scouting off."""

from __future__ import annotations

import json
import logging
import shutil
import subprocess
import threading
from pathlib import Path

import numpy as np
import pytest
import zenoh

from pureacl.config import ConfigError
from service import protocol as P
from service.echo import query_json
from service.zconf import endpoints, free_port, make_zenoh_config, security_warnings

pytestmark = pytest.mark.skipif(shutil.which("openssl") is None, reason="the openssl CLI makes the test certificates")
KEYS = {v: P.Keys("pureacl/v1", v) for v in ("car1", "car2")}
SECURE = Path(__file__).resolve().parents[2] / "docs" / "secure"  # the shipped worked configuration


def _openssl(*args: str, cwd: Path) -> None:
    subprocess.run(["openssl", *args], cwd=cwd, check=True, capture_output=True)


def _ca(d: Path, name: str) -> None:
    _openssl("req", "-x509", "-newkey", "ec", "-pkeyopt", "ec_paramgen_curve:prime256v1", "-nodes", "-days", "2",
             "-keyout", f"{name}.key", "-out", f"{name}.pem", "-subj", f"/CN={name}", cwd=d)


@pytest.fixture(scope="module")
def certs(tmp_path_factory) -> Path:
    """ca.pem (private CA), service.key/service.pem (for 127.0.0.1, signed by it), other.pem (an unknown
    CA) and the shipped users.txt, all in one folder (the CERTS/ of docs/secure/)."""
    d = tmp_path_factory.mktemp("certs")
    _ca(d, "ca")
    _ca(d, "other")
    _openssl("req", "-newkey", "ec", "-pkeyopt", "ec_paramgen_curve:prime256v1", "-nodes", "-keyout",
             "service.key", "-out", "service.csr", "-subj", "/CN=localhost", cwd=d)
    (d / "san.ext").write_text("subjectAltName=IP:127.0.0.1,DNS:localhost\n")
    _openssl("x509", "-req", "-in", "service.csr", "-CA", "ca.pem", "-CAkey", "ca.key", "-CAcreateserial", "-days",
             "2", "-out", "service.pem", "-extfile", "san.ext", cwd=d)
    shutil.copy(SECURE / "users.txt", d / "users.txt")
    return d


def _write(path: Path, doc: dict) -> str:
    path.write_text(json.dumps(doc))
    return str(path)


def _client(connect: str, timeout_ms: int = 5000, **extra) -> zenoh.Session:
    doc = {"mode": "client", "connect": {"endpoints": [connect], "timeout_ms": timeout_ms},
           "scouting": {"multicast": {"enabled": False}}, **extra}
    c = zenoh.Config.from_json5(json.dumps(doc))
    return zenoh.open(c)


def _service_conf(make_conf, drive, zenoh_file: str, vehicles=("car1",)) -> dict:
    conf = make_conf("tcp/127.0.0.1:1", drive, vehicles=vehicles)  # the endpoint is replaced below
    conf["zenoh"] = {"mode": "peer", "connect": [], "listen": [], "config_file": zenoh_file,
                     "multicast_scouting": False}
    return conf


def test_plain_listen_never_replaces_the_files_tls_endpoint(tmp_path, certs):
    f = _write(tmp_path / "z.json5", {"listen": {"endpoints": ["tls/127.0.0.1:7999"]}})
    section = {"mode": "peer", "connect": [], "config_file": f, "multicast_scouting": False}
    with pytest.raises(ConfigError, match="TLS"):
        make_zenoh_config({**section, "listen": ["tcp/127.0.0.1:7998"]})
    conf = make_zenoh_config({**section, "listen": ["tls/127.0.0.1:7997"]})  # TLS for TLS is fine
    assert endpoints(conf, "listen", "peer") == ["tls/127.0.0.1:7997"]
    assert endpoints(make_zenoh_config({**section, "listen": []}), "listen", "peer") == ["tls/127.0.0.1:7999"]


def test_defaults_listen_on_loopback_and_exposure_is_warned(tmp_path, caplog, drive1, make_conf, running):
    default = {"mode": "peer", "connect": [], "listen": [], "config_file": None, "multicast_scouting": None}
    conf = make_zenoh_config(default)
    assert endpoints(conf, "listen", "peer") == ["tcp/127.0.0.1:0"] and security_warnings(conf, "peer") == []
    assert endpoints(make_zenoh_config({**default, "mode": "router"}), "listen", "router") == ["tcp/127.0.0.1:7447"]
    open_conf = make_zenoh_config({**default, "listen": ["tcp/0.0.0.0:7446"]})
    warnings = security_warnings(open_conf, "peer")
    assert any("WITHOUT AUTHENTICATION" in w for w in warnings)
    f = _write(tmp_path / "auth.json5", {"transport": {"auth": {"usrpwd": {"user": "svc", "password": "x",
                                                                            "dictionary_file": "users.txt"}}},
                                          "access_control": {"enabled": True, "default_permission": "deny",
                                                             "rules": [], "subjects": [], "policies": []}})
    assert security_warnings(make_zenoh_config({**default, "listen": ["tcp/0.0.0.0:7446"], "config_file": f}),
                             "peer") == []
    # multicast_scouting: true in the YAML wins over a file that says false; null keeps the file's
    g = _write(tmp_path / "ms.json5", {"scouting": {"multicast": {"enabled": False}}})
    assert json.loads(make_zenoh_config({**default, "config_file": g, "multicast_scouting": True})
                      .get_json("scouting/multicast/enabled")) is True
    assert json.loads(make_zenoh_config({**default, "config_file": g})
                      .get_json("scouting/multicast/enabled")) is False
    # the start-up log names the live endpoints and shouts about an exposed, unauthenticated listener
    port = free_port()
    svc_conf = make_conf("tcp/127.0.0.1:1", drive1)
    svc_conf["zenoh"] = {**default, "listen": [f"tcp/0.0.0.0:{port}"], "multicast_scouting": False}
    with caplog.at_level(logging.INFO, logger="service.server"):
        running(svc_conf)
    text = caplog.text
    assert f"tcp/0.0.0.0:{port}" in text and "SECURITY" in text and "WITHOUT AUTHENTICATION" in text


def _shipped(name: str, certs: Path, port: int, out: Path, **replace: str) -> Path:
    """A docs/secure/ file with its placeholders filled in: CERTS/, the endpoints (loopback, this port)."""
    text = (SECURE / name).read_text().replace("CERTS/", f"{certs}/")
    text = text.replace("tls/0.0.0.0:7447", f"tls/127.0.0.1:{port}").replace("tls/service.example:7447",
                                                                            f"tls/127.0.0.1:{port}")
    for a, b in replace.items():
        assert a in text, f"{a!r} not in {name}"
        text = text.replace(a, b)
    out.write_text(text)
    return out


def _open(path: Path, timeout_ms: int = 5000) -> zenoh.Session:
    conf = zenoh.Config.from_file(str(path))
    conf.insert_json5("connect/timeout_ms", str(timeout_ms))
    return zenoh.open(conf)


def test_the_shipped_secure_configuration(tmp_path, certs, drive1, make_conf, running, wait_until):
    """docs/secure/ as shipped (TLS with a private CA, usrpwd, per-vehicle ACL): the right clients get in and
    see only what they may; wrong passwords, no credentials, plain TCP, an unknown CA, another vehicle's keys
    and forged poses are kept out."""
    port = free_port()
    svc = _shipped("service.json5", certs, port, tmp_path / "service.json5")
    running(_service_conf(make_conf, drive1, str(svc), vehicles=("car1", "car2")))
    car1 = _shipped("vehicle_car1.json5", certs, port, tmp_path / "car1.json5")
    mon = _shipped("monitor.json5", certs, port, tmp_path / "monitor.json5")
    bad = {"wrong password": _shipped("vehicle_car1.json5", certs, port, tmp_path / "b1.json5",
                                      **{"CHANGE-ME-car1": "guess"}),
           "no credentials": _shipped("vehicle_car1.json5", certs, port, tmp_path / "b2.json5",
                                      **{'auth: { usrpwd: { user: "car1", password: "CHANGE-ME-car1" } },': ""}),
           "plain TCP": _shipped("vehicle_car1.json5", certs, port, tmp_path / "b3.json5",
                                 **{f"tls/127.0.0.1:{port}": f"tcp/127.0.0.1:{port}"}),
           "unknown CA": _shipped("vehicle_car1.json5", certs, port, tmp_path / "b4.json5",
                                  **{"ca.pem": "other.pem"})}
    for what, path in bad.items():
        with pytest.raises(zenoh.ZError):
            _open(path, 1000)
            pytest.fail(f"{what} got a session")
    with _open(mon) as monitor, _open(car1) as vehicle:
        forged = threading.Event()
        sub = monitor.declare_subscriber(KEYS["car1"].pose_fused, lambda s: forged.set())

        def counters(v: str) -> dict:
            st = query_json(monitor, KEYS[v].status, "status", timeout=5.0)
            return st["vehicles"][v]["counters"] if st else {}

        assert wait_until(lambda: bool(query_json(monitor, KEYS["car1"].status, "status", timeout=2.0)), 20), \
            "the monitor's status query (needs egress declare_queryable)"
        own = vehicle.declare_publisher(KEYS["car1"].gps)
        assert wait_until(lambda: own.matching_status.matching, 20), "the service's exact subscription reaches car1"
        vehicle.put(KEYS["car2"].gps, P.encode_gps(1.0, 48.1, 11.5, 0.0, np.eye(2)))  # another vehicle's key
        vehicle.put(KEYS["car1"].pose_fused, P.pack({"type": "pose_fused", "stamp": 1.0}))  # a forged pose
        own.put(P.encode_gps(1.0, 48.1, 11.5, 0.0, np.eye(2)))
        assert wait_until(lambda: counters("car1").get("gps") == 1, 20)
        assert counters("car2").get("gps", 0) == 0, "car1 published as car2"
        assert not forged.is_set(), "a forged pose reached a subscriber"
        own.undeclare()
        sub.undeclare()

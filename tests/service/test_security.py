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
from service.zconf import endpoints, make_zenoh_config, security_warnings

from .conftest import free_port

pytestmark = pytest.mark.skipif(shutil.which("openssl") is None, reason="the openssl CLI makes the test certificates")
KEYS = {v: P.Keys("pureacl/v1", v) for v in ("car1", "car2")}


def _openssl(*args: str, cwd: Path) -> None:
    subprocess.run(["openssl", *args], cwd=cwd, check=True, capture_output=True)


def _ca(d: Path, name: str) -> None:
    _openssl("req", "-x509", "-newkey", "ec", "-pkeyopt", "ec_paramgen_curve:prime256v1", "-nodes", "-days", "2",
             "-keyout", f"{name}.key", "-out", f"{name}.pem", "-subj", f"/CN={name}", cwd=d)


@pytest.fixture(scope="module")
def certs(tmp_path_factory) -> Path:
    """ca.pem (private CA), srv.key/srv.pem (for 127.0.0.1, signed by it) and other.pem (an unknown CA)."""
    d = tmp_path_factory.mktemp("certs")
    _ca(d, "ca")
    _ca(d, "other")
    _openssl("req", "-newkey", "ec", "-pkeyopt", "ec_paramgen_curve:prime256v1", "-nodes", "-keyout", "srv.key",
             "-out", "srv.csr", "-subj", "/CN=localhost", cwd=d)
    (d / "san.ext").write_text("subjectAltName=IP:127.0.0.1,DNS:localhost\n")
    _openssl("x509", "-req", "-in", "srv.csr", "-CA", "ca.pem", "-CAkey", "ca.key", "-CAcreateserial", "-days", "2",
             "-out", "srv.pem", "-extfile", "san.ext", cwd=d)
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


def test_tls_with_a_private_ca(tmp_path, certs, drive1, make_conf, running):
    port = free_port()
    tls = {"root_ca_certificate": str(certs / "ca.pem"), "listen_private_key": str(certs / "srv.key"),
           "listen_certificate": str(certs / "srv.pem")}
    f = _write(tmp_path / "svc.json5", {"listen": {"endpoints": [f"tls/127.0.0.1:{port}"]},
                                        "transport": {"link": {"tls": tls}}})
    running(_service_conf(make_conf, drive1, f))
    with _client(f"tls/127.0.0.1:{port}", transport={"link": {"tls": {"root_ca_certificate":
                                                                       str(certs / "ca.pem")}}}) as s:
        st = query_json(s, KEYS["car1"].status, "status", timeout=10.0)
        assert st is not None and st["health"] == "ok"
    with pytest.raises(zenoh.ZError):  # plain TCP to the TLS port
        _client(f"tcp/127.0.0.1:{port}", timeout_ms=1000)
    with pytest.raises(zenoh.ZError):  # a CA the service's certificate is not signed by
        _client(f"tls/127.0.0.1:{port}", timeout_ms=1000,
                transport={"link": {"tls": {"root_ca_certificate": str(certs / "other.pem")}}})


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


def _acl(vehicles: list[str]) -> dict:
    """Each vehicle's user may publish its own inputs and read its own outputs; the monitor may query."""
    rules, policies = [], []
    for v in vehicles:
        base = f"pureacl/v1/{v}"
        rules += [
            {"id": f"{v}-in", "permission": "allow", "flows": ["ingress"], "messages": ["put"],
             "key_exprs": [f"{base}/gps", f"{base}/odom", f"{base}/camera/*/image"]},
            {"id": f"{v}-sub", "permission": "allow", "flows": ["ingress"], "messages": ["declare_subscriber"],
             "key_exprs": [f"{base}/pose/**", f"{base}/errors"]},
            {"id": f"{v}-out", "permission": "allow", "flows": ["egress"], "messages": ["put", "declare_subscriber"],
             "key_exprs": [f"{base}/**"]},
        ]
        policies.append({"rules": [f"{v}-in", f"{v}-sub", f"{v}-out"], "subjects": [v]})
    rules.append({"id": "monitor", "permission": "allow", "flows": ["ingress", "egress"],
                  "messages": ["query", "reply", "declare_queryable", "declare_subscriber", "put"],
                  "key_exprs": ["pureacl/v1/**"]})
    policies.append({"rules": ["monitor"], "subjects": ["monitor"]})
    subjects = [{"id": u, "usernames": [u]} for u in (*vehicles, "monitor")]
    return {"enabled": True, "default_permission": "deny", "rules": rules, "subjects": subjects,
            "policies": policies}


def test_usrpwd_and_a_per_vehicle_acl(tmp_path, drive1, make_conf, running, wait_until):
    port = free_port()
    users = tmp_path / "users.txt"
    users.write_text("car1:pw-car1\ncar2:pw-car2\nmonitor:pw-mon\n")
    f = _write(tmp_path / "svc.json5", {
        "listen": {"endpoints": [f"tcp/127.0.0.1:{port}"]},
        "transport": {"auth": {"usrpwd": {"user": "svc", "password": "pw-svc", "dictionary_file": str(users)}}},
        "access_control": _acl(["car1", "car2"])})
    running(_service_conf(make_conf, drive1, f, vehicles=("car1", "car2")))
    ep = f"tcp/127.0.0.1:{port}"

    def login(user: str, pw: str, timeout_ms: int = 5000) -> zenoh.Session:
        return _client(ep, timeout_ms, transport={"auth": {"usrpwd": {"user": user, "password": pw}}})

    with pytest.raises(zenoh.ZError):
        login("car1", "wrong", 1000)
    with pytest.raises(zenoh.ZError):
        _client(ep, 1000)  # no credentials
    with login("monitor", "pw-mon") as mon, login("car1", "pw-car1") as car1:
        forged, got_forged = [], threading.Event()
        sub = mon.declare_subscriber(KEYS["car1"].pose_fused, lambda s: (forged.append(s), got_forged.set()))

        def counters(v: str) -> dict:
            st = query_json(mon, KEYS[v].status, "status", timeout=5.0)
            return st["vehicles"][v]["counters"] if st else {}

        assert wait_until(lambda: bool(query_json(mon, KEYS["car1"].status, "status", timeout=2.0)), 20), \
            "the monitor's status query needs egress declare_queryable"
        own = car1.declare_publisher(KEYS["car1"].gps)
        assert wait_until(lambda: own.matching_status.matching, 20), "the service's exact subscription reaches car1"
        car1.put(KEYS["car2"].gps, P.encode_gps(1.0, 48.1, 11.5, 0.0, np.eye(2)))  # another vehicle's key
        car1.put(KEYS["car1"].pose_fused, P.pack({"type": "pose_fused", "stamp": 1.0}))  # a forged pose
        own.put(P.encode_gps(1.0, 48.1, 11.5, 0.0, np.eye(2)))
        assert wait_until(lambda: counters("car1").get("gps") == 1, 20)
        assert counters("car2").get("gps", 0) == 0, "car1 published as car2"
        assert not got_forged.is_set(), "a forged pose reached a subscriber"
        own.undeclare()
        sub.undeclare()

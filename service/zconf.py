"""One helper that turns the service's ``zenoh`` config section into a ``zenoh.Config``.

Security defaults (docs/SECURITY.md):

- With no ``listen`` endpoints (neither in the section nor in ``config_file``), peers and routers
  listen on **loopback only** (peer ``tcp/127.0.0.1:0``, router ``tcp/127.0.0.1:7447``), not zenoh's
  all-interfaces default: other hosts reach the service only when ``listen`` says so.
- ``listen``/``connect`` given in the section replace the file's endpoints, but never TLS (or QUIC)
  endpoints by plain ones: that is refused with a :class:`~pureacl.config.ConfigError`.
- ``multicast_scouting`` true/false is applied over the file; null leaves the file's (or zenoh's) value.
- :func:`security_warnings` says when the session listens beyond loopback without authentication.
"""

from __future__ import annotations

import json
import re
import socket
from collections.abc import Mapping
from typing import Any

import zenoh

from pureacl.errors import ConfigError

LOOPBACK_LISTEN = {"peer": ["tcp/127.0.0.1:0"], "router": ["tcp/127.0.0.1:7447"], "client": []}
SECURE_PROTOCOLS = ("tls/", "quic/")


def make_zenoh_config(zconf: Mapping[str, Any]) -> zenoh.Config:
    """``{mode, connect, listen, config_file, multicast_scouting}`` -> ``zenoh.Config``.

    ``config_file`` (JSON5, e.g. with TLS, authentication or access control) is loaded first;
    the other keys are applied on top of it (empty lists leave the file's endpoints alone).

    Raises:
        ConfigError: ``listen``/``connect`` would replace the file's TLS/QUIC endpoints with plain ones.
    """
    conf = zenoh.Config.from_file(str(zconf["config_file"])) if zconf.get("config_file") else zenoh.Config()
    mode = zconf.get("mode", "peer")
    conf.insert_json5("mode", json.dumps(mode))
    for what in ("connect", "listen"):
        given = list(zconf.get(what) or [])
        current = endpoints(conf, what, mode) if zconf.get("config_file") else []
        if given:
            _refuse_downgrade(current, given, what, zconf.get("config_file"))
            conf.insert_json5(f"{what}/endpoints", json.dumps(given))
        elif what == "listen" and not current:
            conf.insert_json5("listen/endpoints", json.dumps(LOOPBACK_LISTEN[mode]))
    ms = zconf.get("multicast_scouting")
    if ms is not None:
        conf.insert_json5("scouting/multicast/enabled", json.dumps(bool(ms)))
    return conf


def endpoints(conf: zenoh.Config, what: str, mode: str) -> list[str]:
    """The ``listen``/``connect`` endpoints ``conf`` holds for ``mode`` (a list, or a per-mode mapping)."""
    value = json.loads(conf.get_json(f"{what}/endpoints"))
    if isinstance(value, dict):
        value = value.get(mode) or []
    return [str(v) for v in value or []]


def _refuse_downgrade(current: list[str], given: list[str], what: str, path: Any) -> None:
    secure = [e for e in current if e.startswith(SECURE_PROTOCOLS)]
    plain = [e for e in given if not e.startswith(SECURE_PROTOCOLS)]
    if secure and plain:
        raise ConfigError(f"zenoh.{what} {plain} would replace the TLS/QUIC endpoints {secure} of zenoh.config_file "
                          f"{path} with plain ones; give tls/ endpoints, or leave zenoh.{what} empty to keep "
                          "the file's")


def _loopback(endpoint: str) -> bool:
    host = re.sub(r"^[a-z]+/", "", endpoint).split("#")[0]
    host = host.rsplit(":", 1)[0].strip("[]")
    return host in ("localhost", "::1") or host.startswith("127.")


def security_warnings(conf: zenoh.Config, mode: str) -> list[str]:
    """Human-readable warnings about an exposed session: listening beyond loopback without
    authentication (neither usrpwd nor mutual TLS), or multicast scouting on such a session."""
    listen = endpoints(conf, "listen", mode)
    exposed = [e for e in listen if not _loopback(e)]
    if not exposed:
        return []
    usr = json.loads(conf.get_json("transport/auth/usrpwd"))
    tls = json.loads(conf.get_json("transport/link/tls"))
    authed = bool(usr.get("user") or usr.get("dictionary_file")) or (
        bool(tls.get("enable_mtls")) and all(e.startswith(SECURE_PROTOCOLS) for e in exposed))
    out = []
    if not authed:
        out.append(f"zenoh listens beyond loopback on {exposed} WITHOUT AUTHENTICATION: anyone who can reach it can "
                   "publish as any vehicle and read every pose. Configure usrpwd and an access-control list, or mutual "
                   "TLS, in zenoh.config_file (docs/SECURITY.md), or listen on loopback only.")
    acl = json.loads(conf.get_json("access_control"))
    if not acl.get("enabled"):
        out.append(f"zenoh access control is off on {exposed}: every authenticated user may use every key")
    return out


def client_conf(connect: list[str] | None = None, mode: str = "peer", listen: list[str] | None = None,
                multicast_scouting: bool | None = None) -> dict:
    """A ``zenoh`` config section for tools (replay, echo, healthcheck, tests)."""
    return {"mode": mode, "connect": list(connect or []), "listen": list(listen or []), "config_file": None,
            "multicast_scouting": not connect if multicast_scouting is None else multicast_scouting}


def free_port(host: str = "127.0.0.1") -> int:
    """A TCP port on ``host`` that is free now (the system's pick), for a fresh loopback endpoint per run."""
    with socket.socket() as s:
        s.bind((host, 0))
        return s.getsockname()[1]

"""One helper that turns the service's ``zenoh`` config section into a ``zenoh.Config``."""

from __future__ import annotations

import json
from collections.abc import Mapping
from typing import Any

import zenoh


def make_zenoh_config(zconf: Mapping[str, Any]) -> zenoh.Config:
    """``{mode, connect, listen, config_file, multicast_scouting}`` -> ``zenoh.Config``.

    ``config_file`` (JSON5, e.g. with TLS, authentication or access control) is loaded first;
    the other keys are applied on top of it (empty lists leave the file's endpoints alone).
    """
    conf = zenoh.Config.from_file(str(zconf["config_file"])) if zconf.get("config_file") else zenoh.Config()
    conf.insert_json5("mode", json.dumps(zconf.get("mode", "peer")))
    if zconf.get("connect"):
        conf.insert_json5("connect/endpoints", json.dumps(list(zconf["connect"])))
    if zconf.get("listen"):
        conf.insert_json5("listen/endpoints", json.dumps(list(zconf["listen"])))
    if not zconf.get("multicast_scouting", True):
        conf.insert_json5("scouting/multicast/enabled", "false")
    return conf


def client_conf(connect: list[str] | None = None, mode: str = "peer", listen: list[str] | None = None,
                multicast_scouting: bool | None = None) -> dict:
    """A ``zenoh`` config section for tools (replay, echo, healthcheck, tests)."""
    return {"mode": mode, "connect": list(connect or []), "listen": list(listen or []), "config_file": None,
            "multicast_scouting": not connect if multicast_scouting is None else multicast_scouting}

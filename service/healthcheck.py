"""Container health check: exit 0 when the service's status queryable answers ``health: ok``.

``python -m service.healthcheck [--connect tcp/127.0.0.1:7447] [--prefix P] [--instance I]``
"""

from __future__ import annotations

import argparse
import sys

import zenoh

from .echo import query_json
from .zconf import client_conf, make_zenoh_config


def check(connect: list[str], prefix: str, instance: str, timeout: float) -> tuple[bool, str]:
    with zenoh.open(make_zenoh_config(client_conf(connect, mode="client" if connect else "peer"))) as s:
        st = query_json(s, f"{prefix}/_service/{instance}/status", "status", timeout)
    if st is None:
        return False, "no reply from the status queryable"
    return st.get("health") == "ok", f"health={st.get('health')} vehicles={sorted(st.get('vehicles', {}))}"


def main(argv: list[str] | None = None) -> int:
    p = argparse.ArgumentParser(prog="python -m service.healthcheck", description=__doc__.splitlines()[0])
    p.add_argument("--connect", action="append", default=None, help="zenoh endpoint (repeatable)")
    p.add_argument("--prefix", default="pureacl/v1")
    p.add_argument("--instance", default="svc-0")
    p.add_argument("--timeout", type=float, default=5.0)
    a = p.parse_args(argv)
    ok, msg = check(a.connect or ["tcp/127.0.0.1:7447"], a.prefix, a.instance, a.timeout)
    print(msg)
    return 0 if ok else 1


if __name__ == "__main__":
    sys.exit(main())

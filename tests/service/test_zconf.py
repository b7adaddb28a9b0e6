"""The pass-through zenoh config file: its settings apply, the service's keys override them."""

from __future__ import annotations

import json
import threading

import zenoh

from service.zconf import client_conf, free_port, make_zenoh_config


def test_config_file_is_passed_through(tmp_path, wait_until):
    free = free_port()
    f = tmp_path / "zenoh.json5"
    f.write_text(json.dumps({"mode": "client", "listen": {"endpoints": [f"tcp/127.0.0.1:{free}"]},
                             "scouting": {"multicast": {"enabled": False}}}))
    conf = make_zenoh_config({"mode": "peer", "connect": [], "listen": [], "config_file": str(f),
                              "multicast_scouting": False})
    assert json.loads(conf.get_json("mode")) == "peer"  # our key wins over the file's
    assert json.loads(conf.get_json("listen/endpoints")) == [f"tcp/127.0.0.1:{free}"]  # the file's key stays
    got = threading.Event()
    with zenoh.open(conf) as server, \
            zenoh.open(make_zenoh_config(client_conf([f"tcp/127.0.0.1:{free}"], mode="client"))) as cl:
        sub = server.declare_subscriber("t/x", lambda s: got.set())
        pub = cl.declare_publisher("t/x")
        assert wait_until(lambda: pub.matching_status.matching, 10)
        pub.put(b"1")
        assert got.wait(10)
        sub.undeclare()

"""`pureacl replay` and `pureacl echo --tum` against a running service."""

from __future__ import annotations

import subprocess
import sys

import numpy as np
import zenoh

from pureacl.cli import main
from service.zconf import client_conf, make_zenoh_config


def test_replay_and_echo_commands(tmp_path, endpoint, drive1, make_conf, running, wait_until):
    running(make_conf(endpoint, drive1))
    tum = tmp_path / "out.tum"
    echo = subprocess.Popen([sys.executable, "-m", "pureacl.cli", "echo", "--mode", "client", "--connect", endpoint,
                             "--vehicle", "car1", "--count", "20", "--timeout", "90", "--tum", str(tum), "--quiet"],
                            stdout=subprocess.PIPE, stderr=subprocess.PIPE, text=True)
    try:
        with zenoh.open(make_zenoh_config(client_conf([endpoint], mode="client", multicast_scouting=False))) as s:
            probe = s.declare_publisher("pureacl/v1/car1/pose/fused")  # matches once echo has subscribed
            assert wait_until(lambda: probe.matching_status.matching, 60), "echo never subscribed"
            probe.undeclare()
        rc = main(["replay", str(drive1), "--rate", "0", "--lockstep", "--mode", "client", "--connect", endpoint])
        assert rc == 0
        out, err = echo.communicate(timeout=90)
    finally:
        if echo.poll() is None:
            echo.kill()
    assert echo.returncode == 0, err[-2000:]
    rows = np.loadtxt(tum)
    assert rows.shape[1] == 8 and len(rows) >= 1 and np.all(np.diff(rows[:, 0]) > 0)
    assert np.allclose(rows[:, 4:6], 0) and np.allclose(np.linalg.norm(rows[:, 6:8], axis=1), 1, atol=1e-6)

"""kill -9 of a service process, restart on the same journal: same trajectory, nothing lost, no duplicates."""

from __future__ import annotations

import os
import signal
import subprocess
import sys
import threading

import numpy as np
import yaml
import zenoh

from pureacl.app.doubles import localizer_factory
from service.echo import PoseCollector, query_json
from service.offline import process_drive
from service.replay import replay_drive
from service.settings import load_service_config
from service.zconf import client_conf

ALIVE = "pureacl/v1/car1/alive"


class Liveliness:
    """Events for the appearance/disappearance of the service's liveliness token."""

    def __init__(self, session):
        self.up, self.down = threading.Event(), threading.Event()
        self._sub = session.liveliness().declare_subscriber(ALIVE, self._on, history=True)

    def _on(self, sample) -> None:
        (self.down if sample.kind == zenoh.SampleKind.DELETE else self.up).set()

    def reset(self) -> None:
        self.up.clear()
        self.down.clear()

    def close(self) -> None:
        self._sub.undeclare()


def _spawn(config_path) -> subprocess.Popen:
    env = {**os.environ, "OMP_NUM_THREADS": "1"}
    return subprocess.Popen([sys.executable, "-m", "pureacl.cli", "serve", "--config", str(config_path),
                             "--log-level", "ERROR"], env=env, stdout=subprocess.DEVNULL, stderr=subprocess.PIPE)


def test_kill9_and_resume(tmp_path, endpoint, client, drive1):
    conf_dict = {"zenoh": client_conf([endpoint], mode="peer", multicast_scouting=False),
                 "vehicles": {"car1": {"calibration": str(drive1 / "meta.json")}},
                 "localizer": {"kind": "oracle"}, "journal": {"path": str(tmp_path / "journal.sqlite")},
                 # the default wait for odometry: with 0 a frame could be fused before an odometry message sent
                 # ahead of it whose callback ran later (zenoh runs each subscriber's callbacks on its own thread),
                 # which made the resumed run differ from the offline reference under load (1 failure in ~10 runs)
                 "sync": {"odom_wait_s": 0.25}}
    cfg = tmp_path / "service.yaml"
    cfg.write_text(yaml.safe_dump(conf_dict))
    reference = process_drive(drive1, load_service_config(cfg), localizer_factory=localizer_factory)
    live = Liveliness(client)
    procs = []
    try:
        with PoseCollector(client, vehicle="car1") as fused:
            procs.append(_spawn(cfg))
            assert live.up.wait(60), procs[0].stderr.read().decode()[-2000:] if procs[0].poll() else "no token"
            replay_drive(drive1, rate=0, session=client, max_frames=30, lockstep=True, lockstep_timeout=30)
            n_first = len(fused.poses)
            live.reset()
            os.kill(procs[0].pid, signal.SIGKILL)
            procs[0].wait(timeout=30)
            assert live.down.wait(30), "liveliness token must vanish when the process dies"

            procs.append(_spawn(cfg))
            assert live.up.wait(60), "restarted service never came up"
            replay_drive(drive1, rate=0, session=client, start_frame=30, lockstep=True, lockstep_timeout=30)
            ref_stamps = [p["stamp"] for p in reference["fused"]]
            assert fused.wait_for(lambda ps: {p["stamp"] for p in ps} >= set(ref_stamps), timeout=20), \
                "some fused poses were lost across the restart"
            traj = query_json(client, "pureacl/v1/car1/trajectory", "trajectory")
        stamps = [p["stamp"] for p in fused.poses]
        assert 0 < n_first < len(stamps)
        assert len(stamps) == len(set(stamps)), "duplicate output stamps after the restart"
        online = {p["stamp"]: (p["x"], p["y"], p["yaw"]) for p in fused.poses}
        offline = {p["stamp"]: (p["x"], p["y"], p["yaw"]) for p in reference["fused"]}
        assert online.keys() == offline.keys()
        np.testing.assert_allclose([online[s] for s in offline], [offline[s] for s in offline], atol=1e-6)
        t = np.asarray(traj["poses"])
        np.testing.assert_allclose(t[:, 0], reference["stamps"])
        np.testing.assert_allclose(t[:, 1:], reference["poses"], atol=1e-6)
    finally:
        live.close()
        for p in procs:
            if p.poll() is None:
                p.send_signal(signal.SIGTERM)
                try:
                    p.wait(timeout=20)
                except subprocess.TimeoutExpired:
                    p.kill()

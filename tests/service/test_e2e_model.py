"""End to end: a simulator drive replayed over zenoh into the service with the real PureACL model
and the real iSAM2 fusion; fused poses on the output key match the offline run's accuracy."""

from __future__ import annotations

from pathlib import Path

import numpy as np
import pytest

from fusion.drive import find_drive
from pureacl.paths import data_dir
from service.drive_events import ground_truth
from service.echo import PoseCollector, query_json
from service.offline import process_drive
from service.replay import replay_drive

EVERY_N = 15  # PureACL on every 15th frame: the CPU budget of this test (all frames are fused)


def _sim_drive(tmp_path_factory) -> Path:
    """A finished simulator drive: the generated dataset if present, else a tiny one generated here."""
    for name in ("sim_front", "sim"):
        logs = data_dir() / name / "logs"
        done = sorted(p.parent for p in logs.glob("*/DONE")) if logs.exists() else []
        if done:
            return done[0]
    from pureacl.config import merge_strict
    from pureacl.sim.defaults import DEFAULT_CONF
    from pureacl.sim.generate import generate

    conf = merge_strict(DEFAULT_CONF, {"splits": {"train_towns": 1, "test_towns": 0, "drives_per_town": 1,
                                                  "frames_per_drive": 150, "val_frames": 0, "same_area_frames": 0},
                                       "write": {"kitti": False}})
    root = generate(conf, tmp_path_factory.mktemp("sim"), progress=False)
    return find_drive(root)


def _ate(stamps: np.ndarray, poses: np.ndarray, gt_stamps: np.ndarray, gt: np.ndarray) -> float:
    idx = np.searchsorted(gt_stamps, stamps)
    assert np.allclose(gt_stamps[idx], stamps)
    return float(np.sqrt(np.mean(np.sum((poses[:, :2] - gt[idx, :2]) ** 2, axis=1))))


@pytest.mark.slow
def test_replayed_sim_drive_matches_offline(tmp_path, tmp_path_factory, endpoint, client, make_conf, running,
                                           shipped_front):
    drive = _sim_drive(tmp_path_factory)
    n_frames = sum(1 for _ in open(drive / "frames.csv")) - 1
    conf = make_conf(endpoint, drive, localizer={"kind": "model", "checkpoint": str(shipped_front),
                                                 "every_n": EVERY_N, "threads": 2})
    offline = process_drive(drive, conf)
    running(conf)
    with PoseCollector(client, vehicle="car1") as fused, \
            PoseCollector(client, vehicle="car1", stream="pose/visual") as visual:
        stats = replay_drive(drive, rate=0, session=client, lockstep=True, lockstep_timeout=120)
        assert fused.wait(len(offline["fused"]), timeout=30)
        traj = query_json(client, "pureacl/v1/car1/trajectory", "trajectory")
    assert stats.frames == n_frames >= 100
    assert len(visual.poses) == len(offline["visual"]) > 0  # PureACL ran on the same frames online and offline
    gs, gp = ground_truth(drive)
    on = np.array([[p["stamp"], p["x"], p["y"], p["yaw"]] for p in fused.poses])
    off = np.array([[p["stamp"], p["x"], p["y"], p["yaw"]] for p in offline["fused"]])
    assert len(on) == len(off) > 0.5 * n_frames
    ate_on, ate_off = _ate(on[:, 0], on[:, 1:], gs, gp), _ate(off[:, 0], off[:, 1:], gs, gp)
    assert ate_on <= 1.1 * ate_off + 1e-3, (ate_on, ate_off)
    t = np.asarray(traj["poses"])
    ate_traj_on = _ate(t[:, 0], t[:, 1:], gs, gp)
    ate_traj_off = _ate(offline["stamps"], offline["poses"], gs, gp)
    assert ate_traj_on <= 1.1 * ate_traj_off + 1e-3, (ate_traj_on, ate_traj_off)
    print(f"fused ATE online {ate_on:.3f} m offline {ate_off:.3f} m; smoothed trajectory online {ate_traj_on:.3f} m "
          f"offline {ate_traj_off:.3f} m; {len(on)} fused poses, {len(visual.poses)} PureACL runs")

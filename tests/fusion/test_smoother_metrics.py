"""Measurement log, offline smoothing, trajectory formats, metrics and the two CLIs."""

import json

import numpy as np
import pytest

from fusion.drift import _events, _feed, drift_conf, simulate_visual
from fusion.drive import read_drive
from fusion.engine import FusionEngine
from fusion.metrics import ate, nees, rpe
from fusion.smoother import read_kitti, read_log, read_tum, smooth_log, write_kitti, write_tum
from fusion.synthetic import write_synthetic_drive
from pureacl.app import drift as cli_drift
from pureacl.app import smooth as cli_smooth
from pureacl.app.cli import build_parser


@pytest.fixture(scope="module")
def drive(tmp_path_factory):
    root = tmp_path_factory.mktemp("drive")
    return read_drive(write_synthetic_drive(root, conf={"duration_s": 20.0, "seed": 7}))


def _engine(drive, outliers=0.0):
    vis = simulate_visual(drive, {**drift_conf["visual"], "outlier_share": outliers})
    eng = FusionEngine({"mode": "full", "record": True}, drive.origin)
    for e in _events(drive, vis, 0.3):
        _feed(eng, e[3], e[4])
    return eng


def test_log_round_trip_and_smooth_matches_engine(drive, tmp_path):
    eng = _engine(drive)
    path = tmp_path / "m.jsonl"
    eng.write_log(path)
    header, records = read_log(path)
    assert header["origin"] == drive.origin.to_dict() and header["version"] == 1
    kinds = {r["type"] for r in records}
    assert kinds == {"frame", "odom", "gps", "visual"}
    assert all("stamp" in r for r in records)
    stamps, poses, info = smooth_log(records, drive.origin)
    ref = eng.smooth()
    assert len(stamps) == len(ref) == len(drive.gt_stamp)
    assert np.abs(poses - np.array([ref[k] for k in sorted(ref)])).max() < 1e-6
    assert info["readmitted"] == 0


def test_tum_kitti_round_trip(tmp_path):
    stamps = np.array([0.0, 0.1, 0.25])
    poses = np.array([[1.0, 2.0, 0.3], [-4.0, 0.5, -2.9], [100.25, -3.5, 3.1]])
    write_tum(tmp_path / "a.tum", stamps, poses)
    write_kitti(tmp_path / "a.kitti", poses)
    t, p = read_tum(tmp_path / "a.tum")
    k = read_kitti(tmp_path / "a.kitti")
    wrap = lambda a: (a + np.pi) % (2 * np.pi) - np.pi  # noqa: E731
    for q in (p, k):
        assert np.allclose(q[:, :2], poses[:, :2], atol=1e-6) and np.allclose(wrap(q[:, 2] - poses[:, 2]), 0, atol=1e-8)
    assert np.allclose(t, stamps)
    row = np.loadtxt(tmp_path / "a.tum")[0]
    assert len(row) == 8 and row[3] == 0.0 and np.hypot(row[6], row[7]) == pytest.approx(1.0)
    assert np.loadtxt(tmp_path / "a.kitti").shape == (3, 12)


def test_metrics_known_values():
    s = np.linspace(0, 300, 301)
    gt = np.stack([s, np.zeros_like(s), np.zeros_like(s)], 1)
    est = gt + np.array([3.0, 4.0, 0.0])            # constant 5 m offset: ATE 5, RPE 0
    a = ate(gt, est)
    assert a["rmse"] == pytest.approx(5.0) and a["max"] == pytest.approx(5.0)
    r = rpe(gt, est, 100.0)
    assert r["rmse"] == pytest.approx(0.0, abs=1e-9) and r["count"] == 201
    scaled = gt * np.array([1.01, 1.0, 1.0])        # 1% scale drift: 1 m per 100 m
    assert rpe(gt, scaled, 100.0)["rmse"] == pytest.approx(1.0, rel=1e-6)
    rng = np.random.default_rng(0)
    cov = np.broadcast_to(np.diag([0.04, 0.09, 1e-4]), (len(s), 3, 3))
    noisy = gt + rng.normal(0, 1, (len(s), 3)) * np.sqrt([0.04, 0.09, 1e-4])
    n = nees(gt, noisy, cov)
    assert n["mean_lo"] < n["mean"] < n["mean_hi"] and n["share_inside"] > 0.9


def test_cli_smooth_and_drift(drive, tmp_path):
    eng = _engine(drive)
    log = tmp_path / "m.jsonl"
    eng.write_log(log)
    args = build_parser("smooth").parse_args(["smooth", str(log), "--out", str(tmp_path / "t.tum"),
                                              "--kitti", str(tmp_path / "t.kitti")])
    assert cli_smooth.run(args) == 0
    assert np.loadtxt(tmp_path / "t.tum").shape == (len(drive.gt_stamp), 8)
    out = tmp_path / "drift.json"
    args = build_parser("drift").parse_args(["drift", "--dataset", str(drive.path.parents[1]), "--json", str(out),
                                             "--outlier-share", "0.1"])
    assert cli_drift.run(args) == 0
    res = json.loads(out.read_text())
    assert set(res) == {"odometry", "gps_odometry", "visual", "fused_online", "fused_offline"}
    assert all({"ate_rmse", "rpe_100m", "max"} <= set(v) for v in res.values())
    assert res["fused_online"]["ate_rmse"] < res["gps_odometry"]["ate_rmse"]
    assert res["fused_offline"]["ate_rmse"] <= res["fused_online"]["ate_rmse"] * 1.05
    assert (tmp_path / "synth_0000_trajectories.png").stat().st_size > 1000
    assert (tmp_path / "synth_0000_errors.png").stat().st_size > 1000

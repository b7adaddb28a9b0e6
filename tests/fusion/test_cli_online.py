"""``pureacl smooth --online / --cov-out``: the online replay as first published, batch marginals."""

import json

import numpy as np
import pytest

from fusion.drift import _events, _feed, drift_conf, simulate_visual
from fusion.drive import read_drive
from fusion.engine import FusionEngine
from fusion.smoother import read_log, read_tum, replay_online
from fusion.synthetic import write_synthetic_drive
from pureacl.app.cli import main


@pytest.fixture(scope="module")
def logged(tmp_path_factory):
    """A 20 s drive's measurement log (PureACL results 0.15 s late, i.e. before the next frames)."""
    root = tmp_path_factory.mktemp("drive")
    drive = read_drive(write_synthetic_drive(root, conf={"duration_s": 20.0, "seed": 5}))
    vis = simulate_visual(drive, {**drift_conf["visual"], "every": 2})
    eng = FusionEngine({"record": True}, drive.origin)
    for e in _events(drive, vis, 0.15):
        _feed(eng, e[3], e[4])
    path = root / "m.jsonl"
    eng.write_log(path)
    return drive, path


def _cov_lines(path):
    return [json.loads(line) for line in open(path)]


def test_online_replay_as_first_published(logged, tmp_path):
    drive, log = logged
    out, cov = tmp_path / "on.tum", tmp_path / "on_cov.jsonl"
    # overrides after the options, as users type them
    assert main(["smooth", str(log), "--online", "--out", str(out), "--cov-out", str(cov),
                 "odometry.max_hold_s=0.4", "visual.k=3.0"]) == 0
    stamps, poses = read_tum(out)
    lines = _cov_lines(cov)
    assert len(lines) == len(stamps) > 0.9 * len(drive.gt_stamp)
    assert np.allclose([r["stamp"] for r in lines], stamps, atol=1e-6) and np.all(np.diff(stamps) > 0)
    C = np.array([r["cov"] for r in lines])
    assert C.shape[1:] == (3, 3) and np.all(np.linalg.eigvalsh(C) > 0)
    # what was published for a frame never depends on later data: cut the log before frame 120's line
    header, records = read_log(log)
    cut = next(i for i, r in enumerate(records) if r["type"] == "frame" and r["key"] == 120)
    conf = header["conf"]
    s_cut, p_cut, c_cut, _ = replay_online(records[:cut], drive.origin, conf)
    s_all, p_all, c_all, eng = replay_online(records, drive.origin, conf)
    assert s_cut[-1] == s_all[len(s_cut) - 1] == drive.gt_stamp[119]
    assert np.allclose(p_cut, p_all[:len(s_cut)]) and np.allclose(c_cut, c_all[:len(s_cut)])
    # ... and frame 119's own (late) PureACL result is in: it was published after it, not before
    assert any(r["type"] == "visual" and r["key"] == 118 for r in records[:cut])
    _, final = eng.trajectory()
    assert np.abs(final[-len(s_all):] - p_all).max() > 1e-4          # later data moved the estimates
    err = np.hypot(*(p_all[:, :2] - drive.gt_pose[-len(s_all):, :2]).T)
    assert np.sqrt(np.mean(err**2)) < 0.6


def test_offline_cov_out_are_batch_marginals(logged, tmp_path):
    drive, log = logged
    out, cov = tmp_path / "off.tum", tmp_path / "off_cov.jsonl"
    assert main(["smooth", str(log), "--out", str(out), "--cov-out", str(cov)]) == 0
    stamps, poses = read_tum(out)
    C = np.array([r["cov"] for r in _cov_lines(cov)])
    assert len(C) == len(stamps) == len(drive.gt_stamp) and np.all(np.linalg.eigvalsh(C) > 0)
    on_cov = tmp_path / "on_cov.jsonl"
    assert main(["smooth", str(log), "--online", "--out", str(tmp_path / "on.tum"), "--cov-out", str(on_cov)]) == 0
    C_on = np.array([r["cov"] for r in _cov_lines(on_cov)])
    assert np.median(np.trace(C[-len(C_on):, :2, :2], axis1=1, axis2=2)) < np.median(
        np.trace(C_on[:, :2, :2], axis1=1, axis2=2))                  # the batch sees the future too
    # the marginals describe the actual errors (map axes, yaw wrapped): a plausible NEES
    e = np.concatenate([poses[:, :2] - drive.gt_pose[:, :2],
                        ((poses[:, 2] - drive.gt_pose[:, 2] + np.pi) % (2 * np.pi) - np.pi)[:, None]], 1)
    q = np.einsum("ki,kij,kj->k", e, np.linalg.inv(C), e)
    assert 1.0 < q.mean() < 6.0

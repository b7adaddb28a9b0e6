"""Offline smoothing of a log with re-initialisations returns every frame, accurate on both sides.

Regression: ``smooth_log`` (and ``FusionEngine.smooth``) smoothed only the last segment, so a drive with one
re-initialisation (kidnap handling) lost every pose before it.
"""

import gtsam
import numpy as np
import pytest

from fusion.drift import _events, _feed, drift_conf, simulate_visual
from fusion.drive import read_drive
from fusion.engine import FusionEngine
from fusion.smoother import smooth_log
from fusion.synthetic import write_synthetic_drive


@pytest.fixture(scope="module")
def drive(tmp_path_factory):
    root = tmp_path_factory.mktemp("drive")
    return read_drive(write_synthetic_drive(root, conf={"duration_s": 30.0, "seed": 4}))


def _run(drive, visual=None, gps_shift=None, t_jump=np.inf):
    """Full-mode engine fed the drive; GPS fixes from ``t_jump`` on moved by ``gps_shift`` (east, north)."""
    eng = FusionEngine({"mode": "full", "record": True}, drive.origin)
    for e in _events(drive, visual, 0.0):
        kind, p = e[3], e[4]
        if kind == "gps" and gps_shift is not None and p[0] >= t_jump:
            enu = drive.origin.to_enu(p[1:2], p[2:3])[0, :2] + np.asarray(gps_shift, float)
            lat, lon, _ = drive.origin.from_enu(enu[:1], enu[1:2], np.zeros(1))
            p = p.copy()
            p[1], p[2] = lat[0], lon[0]
        _feed(eng, kind, p)
    return eng


def _err(poses, gt, shift=(0.0, 0.0)):
    return np.linalg.norm(poses[:, :2] - (gt[:, :2] + np.asarray(shift)), axis=1)


def test_gps_jump_reinit_smooths_every_frame(drive):
    """GPS-only drive whose fixes jump 60 m at frame 100 (a true discontinuity for odometry): one
    re-initialisation online; offline every frame comes back, before the jump on the true track,
    after it on the (shifted) one the fixes describe."""
    jump = 100
    shift = np.array([60.0, 0.0])
    eng = _run(drive, gps_shift=shift, t_jump=drive.gt_stamp[jump])
    assert eng.stats()["reinit"] >= 1 and eng.seg_start >= jump
    stamps, poses, info = smooth_log(eng.to_log(), drive.origin)
    K = len(drive.gt_stamp)
    assert len(stamps) == K == info["frames"] and np.allclose(stamps, drive.gt_stamp)
    assert np.isfinite(poses).all()
    # GPS-limited (sigma 3 m) on both sides, far from the 60 m a wrong link would give
    assert np.median(_err(poses[:jump - 5], drive.gt_pose[:jump - 5])) < 5.0
    after = slice(eng.seg_start + 5, K)
    assert np.median(_err(poses[after], drive.gt_pose[after], shift)) < 5.0
    ref = eng.smooth()
    assert sorted(ref) == list(range(K))
    assert np.abs(np.array([ref[k] for k in range(K)]) - poses).max() < 1e-3


def _is_odometry_link(factor) -> bool:
    """Odometry between two consecutive frames (built-in between, or with the odometry-error state)."""
    frames = sorted(gtsam.Symbol(k).index() for k in factor.keys() if chr(gtsam.Symbol(k).chr()) == "x")
    return len(frames) == 2 and frames[1] == frames[0] + 1


def test_spurious_reinits_are_linked_into_one_graph(drive):
    """A too-strict online gate (gate_prob 0.6, 3 rejections re-initialise) splits a PureACL-only drive into
    many segments whose odometry links are consistent: offline they form one graph, every frame comes back,
    and the whole trajectory is more accurate than the online one, segment starts included."""
    vis = simulate_visual(drive, {**drift_conf["visual"], "every": 1})
    conf = {"mode": "full", "record": True, "visual": {"gate_prob": 0.6},
            "kidnap": {"consecutive": 3, "min_time_s": 0.0}}
    eng = FusionEngine(conf, drive.origin)
    for e in _events(drive, vis, 0.0):
        if e[3] != "gps":
            _feed(eng, e[3], e[4])
    assert eng.stats()["reinit"] >= 5
    graph, _, keys = eng.batch_problem()
    K = len(drive.gt_stamp)
    links = sum(_is_odometry_link(graph.at(i)) for i in range(graph.size()))
    assert keys == list(range(K)) and links >= K - 3      # odometry between (nearly) every consecutive pair
    stamps, poses, info = smooth_log(eng.to_log(), drive.origin, conf)
    assert len(stamps) == K and np.isfinite(poses).all()
    _, online = eng.trajectory()
    err, err_online = _err(poses, drive.gt_pose), _err(online, drive.gt_pose)
    assert err.max() < 1.0 and err.mean() < 0.8 * err_online.mean()

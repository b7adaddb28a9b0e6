"""Odometry in pose form (``add_odometry_pose`` / ``odom_pose`` log lines): relative motion only."""

import gtsam
import numpy as np
import pytest

from fusion import factors as F
from fusion.drift import _events, _feed
from fusion.drive import read_drive
from fusion.engine import FusionEngine, default_conf
from fusion.smoother import replay
from fusion.synthetic import _truth, synth_conf, write_synthetic_drive

CONF = {**synth_conf, "duration_s": 30.0, "seed": 3}


@pytest.fixture(scope="module")
def drive(tmp_path_factory):
    return read_drive(write_synthetic_drive(tmp_path_factory.mktemp("drive"), conf=CONF))


def _odom_poses(T_o2w: gtsam.Pose2, every: int = 5, offset: int = 2):
    """Exact truth at 50 Hz, every ``every``-th sample (between the frames), in a frame ``T_o2w`` away."""
    t, _, _, pose = _truth(CONF)
    out = []
    for i in range(offset, len(t), every):
        p = T_o2w.compose(gtsam.Pose2(*pose[i]))
        out.append((CONF["epoch"] + t[i], np.array([p.x(), p.y(), p.theta()])))
    return out


def _run(drive, odom_poses, cov=None, conf=None):
    """GPS + pose-form odometry; each frame is delivered once the odometry pose after it is in."""
    eng = FusionEngine({"mode": "full", "record": True, **(conf or {})}, drive.origin)
    ev = [(e[0] + 0.05 if e[3] == "frame" else e[0], *e[1:]) for e in _events(drive, None, 0.0) if e[3] != "odom"]
    ev += [(t, 0, i, "odom_pose", p) for i, (t, p) in enumerate(odom_poses)]
    for e in sorted(ev, key=lambda e: (e[0], e[1], e[2])):
        if e[3] == "odom_pose":
            eng.add_odometry_pose(e[0], e[4], cov)
        else:
            _feed(eng, e[3], e[4])
    return eng


def test_between_frames_interpolated_to_frame_stamps(drive):
    """Odometry poses between the frames: the frame-to-frame motion equals the true one."""
    eng = _run(drive, _odom_poses(gtsam.Pose2(100.0, -50.0, 2.0)))
    gt = [gtsam.Pose2(*p) for p in drive.gt_pose]
    for k in range(2, len(gt) - 1):          # the last frame has no odometry pose after it (held)
        delta, cov = eng._between[k]
        err = gtsam.Pose2.Logmap(gt[k - 1].between(gt[k]).between(delta))
        assert np.abs(err).max() < 2e-4
        assert np.all(np.linalg.eigvalsh(cov) > 0)


def test_odometry_frame_is_never_a_fix(drive):
    """The same motion expressed in two unrelated odometry frames gives the same fused trajectory."""
    a = _run(drive, _odom_poses(gtsam.Pose2(0.0, 0.0, 0.0)))
    b = _run(drive, _odom_poses(gtsam.Pose2(-3000.0, 1200.0, -2.5)))
    sa, sb = a.smooth(), b.smooth()
    assert set(sa) == set(sb) and len(sa) == len(drive.gt_pose)
    assert max(np.abs(sa[k] - sb[k]).max() for k in sa) < 1e-6
    err = np.array([np.hypot(*(sa[k][:2] - drive.gt_pose[k, :2])) for k in sa])
    assert np.sqrt(np.mean(err**2)) < 3.0        # GPS-limited, odometry exact


def test_given_covariance_is_the_factor_noise(drive):
    """A given per-increment covariance replaces the configured one (frames at the odometry stamps)."""
    t = drive.gt_stamp
    T = [gtsam.Pose2(*p) for p in drive.gt_pose]
    poses = [(s, np.array([p.x(), p.y(), p.theta()])) for s, p in zip(t, T)]
    C = np.diag([0.01, 0.004, 1e-4])
    eng = _run(drive, poses, cov=C)
    for k in range(2, 10):
        delta, cov = eng._between[k]
        assert np.allclose(cov, C, atol=1e-12)
        assert np.abs(gtsam.Pose2.Logmap(T[k - 1].between(T[k]).between(delta))).max() < 1e-9
    eng2 = _run(drive, poses)
    xi = gtsam.Pose2.Logmap(T[4].between(T[5]))
    assert np.allclose(eng2._between[5][1], F.pose_increment_cov(xi, default_conf["odometry"]), atol=1e-12)


def test_log_round_trip(drive):
    """odom_pose lines (with and without cov) replay to the same estimate."""
    poses = _odom_poses(gtsam.Pose2(5.0, 5.0, 1.0))
    eng = _run(drive, poses, cov=np.diag([0.02, 0.02, 1e-4]))
    log = eng.to_log()
    lines = [r for r in log if r["type"] == "odom_pose"]
    assert len(lines) == len(poses) and "cov" in lines[0] and len(lines[0]["pose"]) == 3
    again = replay(log, drive.origin, {"mode": "full", "record": False})
    s1, s2 = eng.smooth(), again.smooth()
    assert max(np.abs(s1[k] - s2[k]).max() for k in s1) < 1e-9


def test_first_line_only_anchors_and_hold_then_gap(drive):
    """One odometry pose gives no motion; beyond the last one the motion is held, then the gap model
    takes over and the covariance grows with the gap."""
    conf = default_conf["odometry"]
    one = [F.PoseOdomSample(0.0, (1.0, 2.0, 0.5))]
    d, P, _ = F.integrate_odometry([], 0.0, 1.0, conf, one)
    assert np.allclose(gtsam.Pose2.Logmap(d), 0.0)
    two = one + [F.PoseOdomSample(0.1, (1.0 + 0.1 * 10 * np.cos(0.5), 2.0 + 0.1 * 10 * np.sin(0.5), 0.52))]
    d_hold, P_hold, _ = F.integrate_odometry([], 0.1, 0.1 + conf["max_hold_s"], conf, two)
    xi = gtsam.Pose2.Logmap(gtsam.Pose2(*two[0].pose).between(gtsam.Pose2(*two[1].pose)))
    expected = gtsam.Pose2.Expmap(xi * conf["max_hold_s"] / 0.1)      # the last increment's rate, continued
    assert np.allclose(gtsam.Pose2.Logmap(expected.between(d_hold)), 0.0, atol=1e-9)
    _, P_gap1, _ = F.integrate_odometry([], 0.1, 2.1, conf, two)
    _, P_gap2, _ = F.integrate_odometry([], 0.1, 4.1, conf, two)
    assert np.trace(P_gap1) > 50 * np.trace(P_hold) and np.trace(P_gap2) > 4 * np.trace(P_gap1)

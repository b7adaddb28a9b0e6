"""Gaps in the data during a turn: bounded odometry hold, a motion model whose covariance grows with the
gap, and recovery once the data return (all sensors, or one of them)."""

import numpy as np
import pytest

from fusion.drift import _events, _feed, drift_conf, simulate_visual
from fusion.drive import read_drive
from fusion.engine import FusionEngine
from fusion.synthetic import write_synthetic_drive


@pytest.fixture(scope="module")
def drive(tmp_path_factory):
    """25 s, turning hard (yaw rate up to ~0.3 rad/s)."""
    root = tmp_path_factory.mktemp("drive")
    return read_drive(write_synthetic_drive(root, conf={"duration_s": 25.0, "seed": 7, "turn_amp": 0.25,
                                                        "turn_period_s": 12.0}))


def _turn_gap(drive, span=3.0):
    yaw = np.unwrap(drive.gt_pose[:, 2])
    t = drive.gt_stamp
    i0 = np.searchsorted(t, t[0] + 8.0)
    best = max(range(i0, np.searchsorted(t, t[-1] - 10.0)), key=lambda i: abs(yaw[i + 30] - yaw[i]))
    return t[best], t[best] + span, np.degrees(abs(yaw[best + 30] - yaw[best]))


def _run(drive, what, t0, t1, visual=True):
    """Online run with ``what`` (all | gps | visual | odom) missing in [t0, t1); 'all' drops frames too.
    Returns ({frame index: (pose [3], map cov [3, 3])} once its own PureACL result is in, the same as the
    frame arrived (before that result), the engine)."""
    vis = simulate_visual(drive, drift_conf["visual"]) if visual else None
    eng = FusionEngine(None, drive.origin)
    out, first, keys = {}, {}, []
    for e in _events(drive, vis, 0.0):
        kind, p = e[3], e[4]
        stamp = e[0] if kind != "visual" else drive.gt_stamp[p["key"]]
        if t0 <= stamp < t1 and (what == "all" or what == kind):
            continue
        if kind == "visual":
            if p["key"] not in keys:
                continue
            p = {**p, "key": keys.index(p["key"])}
        _feed(eng, kind, p)
        if kind == "frame":
            keys.append(int(e[2]))
        if kind in ("frame", "visual") and eng.initialized:
            est = eng.estimate(len(eng.stamps) - 1)
            if est is not None:
                out[keys[-1]] = (est[0], est[1])
                first.setdefault(keys[-1], out[keys[-1]])
    return out, first, eng


def _err(drive, est, k):
    return float(np.hypot(*(est[k][0][:2] - drive.gt_pose[k, :2])))


def test_gap_in_all_data_during_a_turn(drive):
    t0, t1, turned = _turn_gap(drive)
    assert turned > 25.0
    est, first, eng = _run(drive, "all", t0, t1)
    k1 = int(np.searchsorted(drive.gt_stamp, t1))             # first frame after the gap, before its fix
    pose, cov = first[k1]
    # the motion model's covariance covers the unknown motion across the gap (3 sigma, yaw and position)
    e = pose - drive.gt_pose[k1]
    e[2] = (e[2] + np.pi) % (2 * np.pi) - np.pi
    assert e @ np.linalg.solve(cov, e) < 14.2                 # chi2(3) 0.997
    assert np.sqrt(cov[2, 2]) > np.radians(5.0)               # no longer the held reading's tiny sigma
    # recovery: back within 2 m of the truth within 5 s of the data returning, and it stays there
    after = [k for k in est if drive.gt_stamp[k] >= t1 + 5.0]
    assert after and max(_err(drive, est, k) for k in after) < 2.0
    assert eng.stats()["frames"] == len(drive.gt_stamp) - 30


@pytest.mark.parametrize("what", ["gps", "visual", "odom"])
def test_gap_in_one_sensor(drive, what):
    t0, t1, _ = _turn_gap(drive)
    est, first, eng = _run(drive, what, t0, t1)
    inside = [k for k in est if t0 <= drive.gt_stamp[k] < t1]
    after = [k for k in est if drive.gt_stamp[k] >= t1 + 5.0]
    assert len(inside) >= 29 and max(_err(drive, est, k) for k in after) < 2.0
    if what == "odom":   # frames with no odometry: the motion model carries them, its covariance grows
        sig = [np.sqrt(first[k][1][2, 2]) for k in inside]
        assert sig[-1] > 2 * sig[0] or max(_err(drive, est, k) for k in inside) < 1.0


def test_gps_and_odometry_recover_after_a_gap(drive):
    """No PureACL: after a 3 s gap in all data in a turn, every GPS fix is gated against a widened
    covariance (none rejected for the gap), and the error comes back to its level before the gap."""
    t0, t1, _ = _turn_gap(drive)
    est, _, eng = _run(drive, "all", t0, t1, visual=False)
    before = [_err(drive, est, k) for k in est if t0 - 5.0 <= drive.gt_stamp[k] < t0]
    after = [_err(drive, est, k) for k in est if t1 + 5.0 <= drive.gt_stamp[k] < t1 + 10.0]
    assert eng.stats()["gps_rejected"] <= 2
    assert np.mean(after) < max(2.0, 1.5 * np.mean(before))

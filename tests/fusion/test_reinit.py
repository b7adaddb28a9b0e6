"""Re-initialisation (kidnapped vehicle, late start-up) keeps the engine estimating in both modes.

Regression: a segment whose start-up comes more than ``lag_s`` after its first frame (start-up after a
long GPS outage, a re-initialisation that has to wait for enough fixes) had its oldest frames
marginalised by its very first update; the next frame then asked the fixed-lag smoother for one of
them (``IndexError: ... not in this VectorValues``) and every later frame failed the same way.
"""

import dataclasses

import numpy as np
import pytest

from fusion.drift import _events, _feed, drift_conf, simulate_visual
from fusion.drive import read_drive
from fusion.engine import FusionEngine
from fusion.synthetic import write_synthetic_drive


@pytest.fixture(scope="module")
def drive(tmp_path_factory):
    """40 s drive with camera stamps jittered by up to 20 ms, as real ones are (frames off the 0.1 s grid
    make a frame's age differ from the lag by more than rounding, which is when the bug showed)."""
    root = tmp_path_factory.mktemp("drive")
    d = read_drive(write_synthetic_drive(root, conf={"duration_s": 40.0, "seed": 4}))
    jitter = np.random.default_rng(0).uniform(-0.02, 0.02, len(d.gt_stamp))
    return dataclasses.replace(d, gt_stamp=d.gt_stamp + jitter)


def _shifted_gps(drive, t_jump: float, shift_en) -> np.ndarray:
    """GPS rows with every fix from ``t_jump`` on moved by ``shift_en`` metres (east, north)."""
    gps = drive.gps.copy()
    enu = drive.origin.to_enu(gps[:, 1], gps[:, 2])[:, :2]
    moved = gps[:, 0] >= t_jump
    lat, lon, _ = drive.origin.from_enu(*(enu + np.asarray(shift_en, float) * moved[:, None]).T)
    gps[:, 1], gps[:, 2] = lat, lon
    return gps


def _replay_checked(drive, conf, gps=None, drop_gps=lambda t: False, visual=None):
    """Feed the drive; after every frame once initialised: a finite estimate of that frame and a prediction."""
    eng = FusionEngine(conf, drive.origin)
    checked = 0
    for e in _events(drive, visual, 0.0):
        kind, p = e[3], e[4]
        if kind == "gps":
            if drop_gps(p[0]):
                continue
            p = gps[e[2]] if gps is not None else p
        _feed(eng, kind, p)
        if kind == "frame" and eng.initialized:
            k = len(eng.stamps) - 1
            pose, cov = eng.estimate(k)
            assert np.isfinite(pose).all() and np.isfinite(cov).all() and np.trace(cov) > 0
            pred = eng.predict(p + 0.05)
            assert pred is not None and np.isfinite(pred[0]).all() and np.isfinite(pred[1]).all()
            checked += 1
    return eng, checked


@pytest.mark.parametrize("mode", ["fixed_lag", "full"])
def test_startup_after_long_gps_outage(drive, mode):
    """No fix for the first 15 s (longer than the 10 s lag): the start-up segment spans more than the lag."""
    t_gps = drive.gt_stamp[0] + 15.0
    eng, checked = _replay_checked(drive, {"mode": mode}, drop_gps=lambda t: t < t_gps)
    assert eng.stats()["initializations"] == 1 and checked > 200
    stamps, traj = eng.trajectory()
    assert len(stamps) == len(drive.gt_stamp) and np.isfinite(traj).all()
    k, _, pose, _ = eng.latest()
    assert np.linalg.norm(pose[:2] - drive.gt_pose[k, :2]) < 8.0


@pytest.mark.parametrize("mode", ["fixed_lag", "full"])
def test_gps_jump_reinit_keeps_estimating(drive, mode):
    """GPS-only vehicle teleported by 60 m: the kidnap streak spans the whole lag, so the re-initialised segment
    starts at a frame the new solver's first update already marginalises."""
    t_jump = drive.gt_stamp[100]
    gps = _shifted_gps(drive, t_jump, [60.0, 0.0])
    eng, checked = _replay_checked(drive, {"mode": mode}, gps=gps)
    st = eng.stats()
    assert st["reinit"] >= 1 and st["initializations"] == 2 and checked > 150
    k, _, pose, _ = eng.latest()
    assert np.linalg.norm(pose[:2] - (drive.gt_pose[k, :2] + [60.0, 0.0])) < 8.0
    stamps, traj = eng.trajectory()
    assert np.isfinite(traj).all() and len(stamps) >= len(drive.gt_stamp) - 1


@pytest.mark.parametrize("mode", ["fixed_lag", "full"])
def test_long_gps_outage_then_jump(drive, mode):
    """12 s without GPS (odometry only), then the fixes come back 150 m away: re-initialise and keep going.
    (GPS-only, the position sigma after such an outage is 10-20 m with the odometry-error states: a jump of
    60 m can pass the widened gate and is then followed as motion, not as a re-initialisation.)"""
    t0, t1 = drive.gt_stamp[50], drive.gt_stamp[170]
    gps = _shifted_gps(drive, t1, [150.0, 0.0])
    eng, checked = _replay_checked(drive, {"mode": mode}, gps=gps, drop_gps=lambda t: t0 <= t < t1)
    st = eng.stats()
    assert st["reinit"] >= 1 and checked > 300
    k, _, pose, _ = eng.latest()
    assert np.linalg.norm(pose[:2] - (drive.gt_pose[k, :2] + [150.0, 0.0])) < 8.0


@pytest.mark.parametrize("mode", ["fixed_lag", "full"])
@pytest.mark.parametrize("every", [5, 0])
def test_looped_drive_with_shifted_stamps(drive, mode, every):
    """The drive fed twice, the second copy's stamps shifted by the first's duration (GPS and, every
    ``every``-th frame, PureACL results): the position jumps back to the start while time goes on."""
    vis = simulate_visual(drive, {**drift_conf["visual"], "every": every}) if every else None
    ev = _events(drive, vis, 0.0)
    off, K = drive.gt_stamp[-1] - drive.gt_stamp[0] + 0.1, len(drive.gt_stamp)
    eng = FusionEngine({"mode": mode}, drive.origin)
    checked = 0
    for loop in range(2):
        for e in ev:
            kind, p = e[3], e[4]
            if loop and kind in ("odom", "gps"):
                p = p.copy()
                p[0] += off
            elif loop and kind == "frame":
                p = p + off
            elif loop:
                p = {**p, "key": p["key"] + K}
            _feed(eng, kind, p)
            if kind == "frame" and eng.initialized:
                pose, cov = eng.estimate(len(eng.stamps) - 1)
                assert np.isfinite(pose).all() and np.isfinite(cov).all()
                assert eng.predict(p + 0.05) is not None
                checked += 1
    assert eng.stats()["reinit"] >= 1 and checked > 1.5 * K
    k, _, pose, _ = eng.latest()
    assert np.linalg.norm(pose[:2] - drive.gt_pose[k - K, :2]) < (3.0 if every else 8.0)
    stamps, traj = eng.trajectory()
    assert np.isfinite(traj).all() and len(stamps) >= 2 * K - 1

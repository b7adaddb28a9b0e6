"""FusionEngine behaviour on small synthetic drives (contract-format logs written to tmp)."""

import gtsam
import numpy as np
import pytest

from fusion.drift import _events, _feed, drift_conf, simulate_visual
from fusion.drive import read_drive
from fusion.engine import FusionEngine
from fusion.synthetic import write_synthetic_drive


@pytest.fixture(scope="module")
def drive(tmp_path_factory):
    root = tmp_path_factory.mktemp("drive")
    return read_drive(write_synthetic_drive(root, conf={"duration_s": 30.0, "seed": 3}))


def _visual(drive, **kw):
    return simulate_visual(drive, {**drift_conf["visual"], **kw})


def _run(drive, visual, conf=None, delay=0.0, events=None):
    eng = FusionEngine(conf or {"mode": "full"}, drive.origin)
    for ev in events if events is not None else _events(drive, visual, delay):
        _feed(eng, ev[3], ev[4])
    return eng


def test_delayed_and_out_of_order_equal_in_order(drive):
    vis = _visual(drive)
    in_order = _run(drive, vis, delay=0.0)
    delayed = _run(drive, vis, delay=0.45)
    # scrambled: odometry and frames in time order, every fix and PureACL result late and shuffled
    ev = _events(drive, vis, 0.0)
    base = [e for e in ev if e[3] in ("odom", "frame")]
    late = [e for e in ev if e[3] in ("gps", "visual")]
    rng = np.random.default_rng(0)
    out, j = [], 0
    late = [late[i] for i in np.argsort(np.arange(len(late)) + rng.uniform(0, 40, len(late)))]
    for e in base:
        out.append(e)
        if e[3] == "frame" and e[2] > 10:
            take = [x for x in late[j:j + 3] if x[3] == "gps" or x[4]["key"] <= e[2]]
            out += take
            late = [x for x in late if x not in take]
    out += late
    scrambled = _run(drive, vis, events=out)
    ref = in_order.smooth()
    for eng in (delayed, scrambled):
        assert eng.stats()["visual_accepted"] == in_order.stats()["visual_accepted"]
        assert eng.stats()["gps_accepted"] == in_order.stats()["gps_accepted"]
        got = eng.smooth()
        assert set(got) == set(ref)
        err = max(np.abs(got[k] - ref[k]).max() for k in ref)
        assert err < 1e-6
    # online (incremental) estimates agree closely too (iSAM2 relinearises only past 0.01, robust weights
    # are taken at the linearisation point), the exact agreement is the batch solve above
    _, traj_a = in_order.trajectory()
    _, traj_b = scrambled.trajectory()
    assert np.abs(traj_a - traj_b).max() < 5e-2


def test_gating_rejects_planted_outliers_keeps_inliers(drive):
    vis = _visual(drive, outlier_share=0.15, seed=5)
    eng = FusionEngine(None, drive.origin)
    results = {}
    for ev in _events(drive, vis, 0.3):
        _feed(eng, ev[3], ev[4])
        for r in eng.decisions():
            if r.kind == "visual":
                results[r.key] = r
    planted = {m["key"] for m in vis if m["outlier"]}
    assert len(planted) > 20 and len(results) == len(vis)     # every result decided, none dropped
    rejected = {k for k, r in results.items() if not r.accepted}
    assert planted <= rejected
    assert all(results[k].reason == "gate" and results[k].mahalanobis > results[k].threshold for k in planted)
    inliers = set(results) - planted
    assert len(inliers - rejected) >= 0.98 * len(inliers)
    st = eng.stats()
    assert st["visual_rejected"] == len(rejected) and st["visual_accepted"] == len(results) - len(rejected)
    assert len(eng.rejected()) >= len(planted)


@pytest.mark.parametrize("policy", ["reject", "inflate"])
def test_nonconverged_policy(drive, policy):
    eng = FusionEngine({"visual": {"nonconverged": policy}}, drive.origin)
    vis = _visual(drive)
    for ev in _events(drive, vis[:100], 0.0):
        _feed(eng, ev[3], ev[4])
    k = len(eng.stamps) - 5
    m = vis[k]
    r = eng.add_visual(k, m["pose"], m["cov_map"], converged=False)
    assert r.reason == ("not_converged" if policy == "reject" else "inflated")
    assert r.accepted == (policy == "inflate")


def test_predict_between_frames_and_covariance_growth(drive):
    vis = _visual(drive)
    eng = FusionEngine(None, drive.origin)
    ev = [e for e in _events(drive, vis, 0.0) if e[0] <= drive.gt_stamp[150] + 1e-9]
    for e in ev:
        _feed(eng, e[3], e[4])
    k, t_k, pose_k, cov_k = eng.latest()
    assert k == 150
    p0, c0 = eng.predict(t_k)
    assert np.allclose(p0, pose_k) and np.allclose(c0, cov_k)
    # future odometry is not known to the engine: add it, then predict 0.25 s ahead
    later = [r for r in drive.odom if t_k < r[0] <= t_k + 0.25]
    for r in later:
        eng.add_odometry(*r)
    p1, c1 = eng.predict(t_k + 0.25)
    i = np.searchsorted(drive.odom[:, 0], t_k + 0.25)
    gt_next = np.array([np.interp(t_k + 0.25, drive.gt_stamp, drive.gt_pose[:, j]) for j in range(2)])
    err = p1[:2] - gt_next           # the truth at the predicted stamp (between two frames)
    assert np.linalg.norm(err[:2]) < 0.1 + 3 * np.sqrt(np.trace(c1[:2, :2]))
    assert np.trace(c1[:2, :2]) > np.trace(c0[:2, :2]) and i > 0
    # far horizon with no new odometry: still a pose, covariance larger
    _, c2 = eng.predict(t_k + 2.0)
    assert np.trace(c2) > np.trace(c1)


def test_startup_gps_only_initialises_yaw(drive):
    eng = FusionEngine(None, drive.origin)
    assert eng.predict(drive.gt_stamp[0]) is None
    for e in _events(drive, None, 0.0):
        _feed(eng, e[3], e[4])
    assert eng.stats()["initializations"] == 1
    k, _, pose, cov = eng.latest()
    gt = drive.gt_pose[k]
    dyaw = (pose[2] - gt[2] + np.pi) % (2 * np.pi) - np.pi
    assert abs(dyaw) < 0.1 and np.linalg.norm(pose[:2] - gt[:2]) < 8.0


def test_gps_outage_then_reacquire(drive):
    vis = _visual(drive)
    t0, t1 = drive.gt_stamp[60], drive.gt_stamp[200]
    keep = [m for m in vis if not t0 < drive.gt_stamp[m["key"]] < t1]
    ev = [e for e in _events(drive, keep, 0.0) if not (e[3] == "gps" and t0 < e[0] < t1)]
    eng = FusionEngine(None, drive.origin)
    sig = {}
    for e in ev:
        _feed(eng, e[3], e[4])
        if e[3] == "frame" and eng.initialized:
            sig[len(eng.stamps) - 1] = np.sqrt(np.trace(eng.latest()[3][:2, :2]))
    assert sig[199] > 3 * sig[59]           # odometry-only stretch: uncertainty grows
    st = eng.stats()
    assert st["visual_rejected"] == 0 and st["gps_rejected"] <= 2 and st["gps_accepted"] >= 75


def test_kidnapped_vehicle_reinitialises(drive):
    vis = _visual(drive)
    shift = np.array([40.0, -30.0, 0.0])
    jump = 150
    moved = [{**m, "pose": m["pose"] + (shift if m["key"] >= jump else 0)} for m in vis]
    ev = [e for e in _events(drive, moved, 0.0) if e[3] != "gps"]
    eng = FusionEngine(None, drive.origin)
    for e in ev:
        _feed(eng, e[3], e[4])
    st = eng.stats()
    assert st["reinit"] >= 1
    k, _, pose, _ = eng.latest()
    assert np.linalg.norm(pose[:2] - (drive.gt_pose[k, :2] + shift[:2])) < 1.0
    stamps, traj = eng.trajectory()
    assert len(stamps) == len(drive.gt_stamp)


def test_fixed_lag_bounded_and_too_late(drive):
    vis = _visual(drive)
    eng = FusionEngine({"mode": "fixed_lag", "lag_s": 2.0, "record": False}, drive.origin)
    for e in _events(drive, vis[:-30], 0.0):
        _feed(eng, e[3], e[4])
    n_live = len(eng.backend.live_indices())                   # frames in the window
    assert n_live <= 2.0 * drive.meta["rate_hz"] + 3
    assert eng.backend.all_estimates().size() <= 3 * n_live      # + each frame's two error states
    old = vis[10]
    r = eng.add_visual(old["key"], old["pose"], old["cov_map"], True)
    assert not r.accepted and r.reason == "too_late"
    stamps, traj = eng.trajectory()
    assert len(stamps) == len(drive.gt_stamp)
    assert np.sqrt(np.mean(np.sum((traj[:, :2] - drive.gt_pose[:, :2]) ** 2, 1))) < 0.5
    with pytest.raises(RuntimeError):
        eng.smooth()


def test_frame_stamps_must_increase(drive):
    eng = FusionEngine(None, drive.origin)
    eng.add_frame(1.0)
    with pytest.raises(ValueError):
        eng.add_frame(1.0)
    r = eng.add_visual(5, np.zeros(3), np.eye(3), True)
    assert r.reason == "unknown_frame" and not r.accepted


@pytest.mark.parametrize("mode", ["full", "fixed_lag"])
def test_qr_rebuild_keeps_the_estimate(drive, mode):
    """The Cholesky -> QR fallback rebuilds the solver from its own factors without changing the answer."""
    vis = _visual(drive)
    eng = FusionEngine({"mode": mode, "lag_s": 3.0}, drive.origin)
    for e in _events(drive, vis[:120], 0.0):
        _feed(eng, e[3], e[4])
    k = eng.latest()[0]
    before = eng.estimate(k)
    eng.backend._rebuild_qr(gtsam.NonlinearFactorGraph(), gtsam.Values(), {})
    after = eng.estimate(k)
    assert eng.backend.factorization == "QR" and eng.stats()["qr_fallbacks"] == 1
    assert np.abs(after[0] - before[0]).max() < 1e-3
    assert np.allclose(after[1], before[1], rtol=0.05, atol=1e-6)
    m = vis[k]
    assert eng.add_visual(k, m["pose"], m["cov_map"], True).accepted


def test_gps_jump_needs_a_long_streak_then_reinitialises(drive):
    """A GPS-only vehicle teleported by 60 m: short GPS disagreement is rejected, a 10 s streak re-initialises."""
    gps = drive.gps.copy()
    jump = drive.gt_stamp[120]
    lat, lon, _ = drive.origin.from_enu(*drive.origin.to_enu(gps[:, 1], gps[:, 2])[:, :2].T + np.array([[60.0], [0.0]]))
    moved = gps[:, 0] >= jump
    gps[moved, 1], gps[moved, 2] = lat[moved], lon[moved]
    eng = FusionEngine(None, drive.origin)
    streak_reinit = None
    for e in _events(drive, None, 0.0):
        p = e[4]
        if e[3] == "gps":
            p = gps[e[2]]
        _feed(eng, e[3], p)
        if streak_reinit is None and eng.stats()["reinit"]:
            streak_reinit = e[0] - jump
    assert streak_reinit is not None and streak_reinit >= 10.0
    k, _, pose, _ = eng.latest()
    assert np.linalg.norm(pose[:2] - (drive.gt_pose[k, :2] + [60.0, 0.0])) < 8.0


def test_visual_by_image_stamp_attaches_to_its_frame(drive):
    vis = _visual(drive)
    eng = FusionEngine(None, drive.origin)
    for e in _events(drive, vis[:50], 0.0):
        if e[0] <= drive.gt_stamp[80] + 1e-9:
            _feed(eng, e[3], e[4])
    m = vis[60]
    r = eng.add_visual(float(drive.gt_stamp[60]) + 0.001, m["pose"], m["cov_map"], True)
    assert r.accepted and r.key == 60          # a late result lands on its own frame, not the newest (80)
    r = eng.add_visual(float(drive.gt_stamp[60]) + 0.05, m["pose"], m["cov_map"], True)
    assert not r.accepted and r.reason == "unknown_frame"

"""The map-offset state: its factor against numerical derivatives, and the engine estimating a known
misregistration of the map from GPS over time (fixes are in the map's frame, GPS in the world's)."""

import gtsam
import numpy as np
import pytest

from fusion import factors as F
from fusion.adapter import frame_key
from fusion.drift import _events, _feed, drift_conf, simulate_visual
from fusion.drive import read_drive
from fusion.engine import FusionEngine
from fusion.synthetic import write_synthetic_drive
from tests.fusion.test_state_factors import _analytic, _numerical, _values


@pytest.mark.parametrize("yaw", [0.3, 2.9, -1.7])
def test_visual_offset_factor_jacobians_and_residual(yaw):
    z = gtsam.Pose2(4.0, -2.0, yaw + 0.05)
    f = F.visual_offset_factor(0, z, np.eye(3), None, 0.0)
    entries = [(frame_key(0), gtsam.Pose2(3.2, -1.1, yaw)), (F.map_offset_key(0), np.array([0.6, -0.4]))]
    assert np.allclose(_analytic(f, entries), _numerical(f, entries), atol=1e-7)
    # the built-in prior evaluated at the shifted pose: same residual
    prior = F.visual_factor(0, z, np.eye(3), None, 0.0)
    shifted = _values([(frame_key(0), gtsam.Pose2(3.8, -1.5, yaw))])
    assert np.allclose(f.unwhitenedError(_values(entries)), prior.unwhitenedError(shifted), atol=1e-12)
    # zero offset: exactly the built-in factor, Jacobian included
    zero = [entries[0], (F.map_offset_key(0), np.zeros(2))]
    A_b, _ = prior.linearize(_values(entries[:1])).jacobian()
    assert np.allclose(_analytic(f, zero)[:, :3], A_b, atol=1e-9)


@pytest.fixture(scope="module")
def drive(tmp_path_factory):
    # white-ish GPS (a small bias) so that a minute of fixes pins a 1.3-m misregistration down
    root = tmp_path_factory.mktemp("mo")
    return read_drive(write_synthetic_drive(root, conf={"duration_s": 60.0, "seed": 5, "gps_bias_sigma": 0.3,
                                                        "gps_sigma": 2.0}))


def _run(drive, shift, engine_conf):
    eng = FusionEngine({"mode": "full", "states": {"gps_bias_sigma": 0.3}, **engine_conf}, drive.origin)
    vis = simulate_visual(drive, {**drift_conf["visual"], "map_offset_m": shift, "every": 3})
    for ev in _events(drive, vis, 0.0):
        _feed(eng, ev[3], ev[4])
    return eng


def _ate(drive, eng):
    _, traj = eng.trajectory()
    online = np.sqrt(np.mean(np.sum((traj[:, :2] - drive.gt_pose[: len(traj), :2]) ** 2, 1)))
    sm = eng.smooth()
    offline = np.sqrt(np.mean([np.sum((sm[k][:2] - drive.gt_pose[k, :2]) ** 2) for k in sm]))
    return online, offline


def test_engine_estimates_a_known_map_offset_and_removes_it(drive):
    shift = np.array([1.0, -0.8])
    off = _run(drive, shift, {})
    on = _run(drive, shift, {"map_offset": {"enabled": True}})
    m, P = on.map_offset()
    d = m - shift
    assert np.hypot(*d) < 0.6 and d @ np.linalg.solve(P, d) < 16.0     # under half the 1.3-m shift, within 4 sigma
    ate_off, ate_on = _ate(drive, off), _ate(drive, on)
    assert ate_off[0] > 1.0 and ate_off[1] > 1.0        # without the state the trajectory follows the map
    assert ate_on[0] < 0.6 * ate_off[0] and ate_on[1] < 0.6 * ate_off[1]


def test_prediction_in_the_map_frame_adds_the_offset_and_its_uncertainty(drive):
    shift = np.array([1.0, -0.8])
    on = _run(drive, shift, {"map_offset": {"enabled": True}})
    t = float(on.stamps[-1]) + 0.05
    (pose, cov), (pose_map, cov_map) = on.predict(t), on.predict_in_map(t)
    m, P = on.map_offset()
    assert np.allclose(pose_map[:2], pose[:2] + m) and pose_map[2] == pytest.approx(pose[2])
    assert np.allclose(cov_map, cov)     # the fixes' calibration already covers the misregistration
    assert P.shape == (2, 2)
    plain = _run(drive, shift, {})                  # without the state, the map frame is the world's
    assert all(np.allclose(a, b) for a, b in zip(plain.predict(t), plain.predict_in_map(t)))


def test_map_areas_take_their_own_prior_and_report_per_area(drive):
    eng = _run(drive, [0.5, 0.5], {"mode": "fixed_lag", "map_offset": {
        "enabled": True, "area_m": 100.0, "prior": [{"area": "0_0", "offset": [0.5, 0.5], "sigma": [0.01, 0.01]}]}})
    got = eng.map_offsets()
    assert len(got) >= 2                                        # the drive crosses several 100-m cells
    assert np.allclose(got["0_0"]["offset"], [0.5, 0.5], atol=0.05)   # a tight prior holds
    assert all(np.asarray(v["cov"]).shape == (2, 2) for v in got.values() if v["cov"] is not None)
    m, P = eng.map_offset()
    assert m.shape == (2,) and P.shape == (2, 2)


def test_disabled_by_default_and_no_offset_keys(drive):
    eng = FusionEngine({"mode": "full"}, drive.origin)
    assert eng.map_offsets() == {} and eng.map_offset() is None

"""The sensor-error-state factors (CustomFactor) against numerical derivatives, and the error-state model."""

import gtsam
import numpy as np
import pytest

from fusion import factors as F
from fusion.adapter import frame_key
from fusion.engine import default_conf


def _values(entries):
    v = gtsam.Values()
    for k, x in entries:
        v.insert(k, x)
    return v


def _retract(x, d):
    return x.retract(d) if isinstance(x, gtsam.Pose2) else x + d


def _numerical(f, entries, eps=1e-6):
    """Blocks of d unwhitenedError / d (tangent of each variable), central differences."""
    blocks = []
    for i, (_k, x) in enumerate(entries):
        n = 3 if isinstance(x, gtsam.Pose2) else 2
        cols = []
        for j in range(n):
            d = np.zeros(n)
            d[j] = eps
            plus = [(kk, _retract(xx, d) if ii == i else xx) for ii, (kk, xx) in enumerate(entries)]
            minus = [(kk, _retract(xx, -d) if ii == i else xx) for ii, (kk, xx) in enumerate(entries)]
            cols.append((f.unwhitenedError(_values(plus)) - f.unwhitenedError(_values(minus))) / (2 * eps))
        blocks.append(np.stack(cols, 1))
    return np.hstack(blocks)


def _analytic(f, entries):
    """Unwhitened Jacobian from the factor's own linearisation (its noise here is unit)."""
    A, _ = f.linearize(_values(entries)).jacobian()
    return A


def test_odometry_state_factor_jacobians():
    J = np.array([[-8.0, 0.0], [0.1, -0.4], [0.0, -0.1]])
    f = F.odom_state_factor(0, 1, gtsam.Pose2(1.0, 0.05, 0.1), J, np.eye(3))
    entries = [(frame_key(0), gtsam.Pose2(1.0, 2.0, 0.3)), (frame_key(1), gtsam.Pose2(2.1, 2.5, 0.45)),
               (F.odom_state_key(0), np.array([0.02, -0.01]))]
    assert np.allclose(_analytic(f, entries), _numerical(f, entries), atol=1e-6)


def _gm_chain(step: str, sigma: float, tau: float, dt: float, n: int) -> gtsam.Marginals:
    g, v = gtsam.NonlinearFactorGraph(), gtsam.Values()
    s0 = F.gauss_markov_start_sigma(sigma, step)
    g.add(F.point_prior(F.gps_bias_key(0), [s0, s0]))
    v.insert(F.gps_bias_key(0), np.zeros(2))
    for i in range(1, n):
        for f in F.gauss_markov_factors(F.gps_bias_key(i - 1), F.gps_bias_key(i), dt, sigma, tau, step):
            g.add(f)
        v.insert(F.gps_bias_key(i), np.zeros(2))
    return gtsam.Marginals(g, v)


def test_gauss_markov_chain_has_the_process_statistics():
    """A chain of Gauss-Markov steps (3000 of 0.1 s, tau 20 s) as a prior has the process's variance sigma² and
    correlation exp(-|t| / tau) at its first and interior biases, for both steps; the exact step's newest bias
    too, the built-in's newest 2 sigma² (no boundary term). (The pull of rounds 1-6 gave the interior
    sigma² / 2 and correlation exp(-2 |t| / tau): this test fails on it.)"""
    sigma, tau, dt, n = 1.5, 20.0, 0.1, 3000
    for step, newest in (("exact", 1.0), ("builtin", 2.0)):
        m = _gm_chain(step, sigma, tau, dt, n)
        for k in (0, n // 2):
            assert np.allclose(m.marginalCovariance(F.gps_bias_key(k)), sigma**2 * np.eye(2), rtol=0.03), (step, k)
        assert np.allclose(m.marginalCovariance(F.gps_bias_key(n - 1)), newest * sigma**2 * np.eye(2), rtol=0.03)
        i, j = F.gps_bias_key(n // 2), F.gps_bias_key(n // 2 + int(tau / dt))
        keys = gtsam.KeyVector()
        keys.append(i)
        keys.append(j)
        joint = m.jointMarginalCovariance(keys)
        corr = joint.at(i, j)[0, 0] / sigma**2
        assert abs(corr - np.exp(-1.0)) < 0.02, (step, corr)
    with pytest.raises(ValueError, match="Gauss-Markov step"):
        F.gauss_markov_factors(F.gps_bias_key(0), F.gps_bias_key(1), dt, sigma, tau, "euler")


def test_unknown_gauss_markov_step_is_refused_at_construction():
    from fusion.engine import FusionEngine
    from pureacl.config import merge_strict
    from pureacl.geometry import GeoOrigin

    conf = merge_strict(default_conf, {"states": {"gps_bias_step": "euler"}})
    with pytest.raises(ValueError, match="gps_bias_step"):
        FusionEngine(conf, GeoOrigin(48.0, 11.0, 0.0))
    FusionEngine(merge_strict(default_conf, {"states": {"gps_bias_step": "exact"}}), GeoOrigin(48.0, 11.0, 0.0))


def test_gps_bias_factor_jacobians():
    g = F.gps_bias_factor(0, 0, np.array([2.0, 0.5]), np.eye(2), None, 0.0)
    entries = [(frame_key(0), gtsam.Pose2(3.0, -1.0, 0.8)), (F.gps_bias_key(0), np.array([0.4, -0.2]))]
    assert np.allclose(_analytic(g, entries), _numerical(g, entries), atol=1e-7)
    assert np.allclose(g.unwhitenedError(_values(entries)), [3.0 + 0.4 - 2.0, -1.0 - 0.2 - 0.5])
    # same position Jacobian as the built-in PoseTranslationPrior2D
    builtin = F.gps_factor(0, np.array([2.0, 0.5]), np.eye(2), None, 0.0)
    A_b, _ = builtin.linearize(_values(entries[:1])).jacobian()
    assert np.allclose(_analytic(g, entries)[:, :3], A_b, atol=1e-9)


def test_state_jacobian_predicts_corrected_odometry():
    """delta0 ∘ Exp(J c) matches re-integrating the readings corrected by c, to first order."""
    conf = {**default_conf["odometry"], "rel_sigma_v": 0.0, "sigma_w_bias": 0.0}
    samples = [F.OdomSample(0.02 * i, 9.0 + 0.2 * i, 0.15 - 0.02 * i, 0.01, 1e-4) for i in range(10)]
    delta0, _, _ = F.integrate_odometry(samples, 0.0, 0.2, conf)
    J = F.state_jacobian(samples, 0.0, 0.2, conf, delta0)
    c = np.array([0.02, 0.008])
    def err(c):
        exact, _, _ = F.integrate_odometry(F.corrected(samples, c), 0.0, 0.2, conf)
        return np.abs(gtsam.Pose2.Logmap(exact.between(delta0.compose(gtsam.Pose2.Expmap(J @ c))))).max()

    assert err(c) < 2e-3 and err(c / 2) < 0.3 * err(c)            # second order: v / (1 + s) vs v (1 - s)
    assert J[0, 0] == pytest.approx(-sum(s.v for s in samples) * 0.02, rel=0.02)     # d(distance)/ds
    assert J[2, 1] == pytest.approx(-0.2, rel=1e-3)                                  # d(yaw)/db = -dt


def test_engine_estimates_the_injected_sensor_errors(tmp_path):
    """Odometry 3 % too fast with a 0.004 rad/s gyro bias, GPS with a slowly varying bias: with PureACL
    fixes the states recover all three (the GPS bias against the mean GPS error of the last 10 s)."""
    from fusion.drift import _events, _feed, drift_conf, simulate_visual
    from fusion.drive import read_drive
    from fusion.engine import FusionEngine
    from fusion.synthetic import write_synthetic_drive

    drive = read_drive(write_synthetic_drive(tmp_path, conf={"duration_s": 30.0, "seed": 9, "odom_scale": 0.03,
                                                             "gyro_bias": 0.004, "gps_bias_sigma": 2.0}))
    eng = FusionEngine(None, drive.origin)
    for e in _events(drive, simulate_visual(drive, drift_conf["visual"]), 0.0):
        _feed(eng, e[3], e[4])
    k = eng.latest()[0]
    s, b = eng.backend.estimate_point(F.odom_state_key(k))
    assert s == pytest.approx(0.03, abs=0.006) and b == pytest.approx(0.004, abs=0.0015)
    recent = drive.gps[drive.gps[:, 0] > drive.gt_stamp[-1] - 10.0]
    enu = drive.origin.to_enu(recent[:, 1], recent[:, 2])[:, :2]
    truth = np.stack([np.interp(recent[:, 0], drive.gt_stamp, drive.gt_pose[:, j]) for j in range(2)], 1)
    mean_err = (enu - truth).mean(0)
    assert np.linalg.norm(mean_err) > 0.5                                   # there is a bias to find
    assert np.linalg.norm(eng.backend.estimate_point(F.gps_bias_key(k)) - mean_err) < 1.0

"""The GPS multipath state (issue #15): a second, fast Gauss-Markov process in each receiver's error."""

from types import SimpleNamespace

import gtsam
import numpy as np
import pytest

from fusion import factors as F
from fusion.engine import FusionEngine, default_conf
from pureacl.config import merge_strict
from pureacl.geometry import GeoOrigin

from .test_state_factors import _analytic, _numerical, _values


def test_four_key_linear_step_jacobians():
    """The step of the slow bias, (E_j - p_j) - a (E_i - p_i), is a CustomFactor (four keys): its Jacobians
    against central differences, and its residual."""
    slow, fast = (2.0, 60.0), (1.2, 2.0)
    step, _ = F.two_gauss_markov_factors(F.gps_bias_key(0), F.gps_multipath_key(0), F.gps_bias_key(1),
                                         F.gps_multipath_key(1), 0.1, slow, fast)
    x = [np.array([0.3, -0.1]), np.array([0.2, 0.4]), np.array([-1.0, 0.5]), np.array([0.7, 0.05])]
    keys = [F.gps_bias_key(0), F.gps_multipath_key(0), F.gps_bias_key(1), F.gps_multipath_key(1)]
    entries = list(zip(keys, x))
    a = np.exp(-0.1 / 60.0)
    assert np.allclose(step.unwhitenedError(_values(entries)), (x[2] - x[3]) - a * (x[0] - x[1]))
    sigma = 2.0 * np.sqrt(1 - a * a)
    ordered = [(k, dict(entries)[k]) for k in step.keys()]        # the factor's own key order
    assert np.allclose(_analytic(step, ordered) * sigma, _numerical(step, ordered), atol=1e-7)


def _chain(n: int, dt: float, slow, fast) -> tuple[gtsam.Marginals, list[int]]:
    g, v = gtsam.NonlinearFactorGraph(), gtsam.Values()
    for f in F.two_gauss_markov_priors(F.gps_bias_key(0), F.gps_multipath_key(0), slow[0], fast[0]):
        g.add(f)
    for i in range(n):
        v.insert(F.gps_bias_key(i), np.zeros(2))
        v.insert(F.gps_multipath_key(i), np.zeros(2))
        if i:
            for f in F.two_gauss_markov_factors(F.gps_bias_key(i - 1), F.gps_multipath_key(i - 1), F.gps_bias_key(i),
                                                F.gps_multipath_key(i), dt, slow, fast):
                g.add(f)
    return gtsam.Marginals(g, v), [F.gps_bias_key(i) for i in range(n)]


def test_receiver_error_has_the_sum_of_both_processes_statistics():
    """A chain of the two-process steps as a prior: the receiver error E has variance sb² + sp² at its first, an
    interior and its newest frame, and the covariance sb² exp(-t / tb) + sp² exp(-t / tp) over a lag t."""
    slow, fast, dt, n = (2.0, 20.0), (1.2, 2.0), 0.1, 400
    m, keys = _chain(n, dt, slow, fast)
    var = slow[0] ** 2 + fast[0] ** 2
    for k in (0, n // 2, n - 1):
        assert np.allclose(m.marginalCovariance(keys[k]), var * np.eye(2), rtol=1e-6)
    for lag in (10, 30, 100):
        kv = gtsam.KeyVector()
        kv.append(keys[100])
        kv.append(keys[100 + lag])
        c = m.jointMarginalCovariance(kv).at(keys[100], keys[100 + lag])[0, 0]
        t = lag * dt
        assert c == pytest.approx(slow[0] ** 2 * np.exp(-t / slow[1]) + fast[0] ** 2 * np.exp(-t / fast[1]), rel=1e-6)


def test_shot_noise_model_matches_simulated_multipath():
    """The Gauss-Markov model of multipath jumps has the variance and the integrated autocovariance of the
    simulator's jump process (pureacl.sim.motion.multipath_jumps), measured on a long draw."""
    from pureacl.sim.motion import multipath_jumps

    rate, sigma, dur = 0.02, 5.0, (2.0, 6.0)
    sd, tau = F.shot_noise_gauss_markov(rate, sigma, dur)
    assert sd == pytest.approx(np.sqrt(rate * sigma**2 * 4.0)) and tau == pytest.approx((216 - 8) / 12 / 8)
    dt = 1.0
    t = np.arange(0.0, 200000.0, dt)
    x = multipath_jumps(np.random.default_rng(3), t, rate, sigma, dur)[:, 0]
    assert x.var() == pytest.approx(sd**2, rel=0.1)
    lags = np.arange(0, int(8.0 / dt) + 1)
    acov = np.array([np.mean(x[: len(x) - k] * x[k:]) for k in lags])
    integral = dt * (2 * acov.sum() - acov[0])                      # two-sided (trapezoid; zero beyond 6 s)
    assert integral == pytest.approx(2 * sd**2 * tau, rel=0.15)
    assert F.shot_noise_gauss_markov(0.0, 6.0, (2.0, 6.0))[0] == 0.0


def test_drives_bring_their_multipath_model():
    """A drive that states multipath jumps (pureacl sim's meta.json noise.gps) gets the multipath state; none
    without jumps, at a zero rate, with the built-in bias step, or where the caller configured it."""
    from fusion.drift import _sensor_spec

    gps = {"bias_sigma_m": 2.0, "bias_tau_s": 60.0, "jump_rate_hz": 0.01, "jump_sigma_m": 6.0,
           "jump_duration_s": [2.0, 6.0]}
    st = _sensor_spec(SimpleNamespace(meta={"noise": {"gps": gps}}), {})["states"]
    assert st["gps_multipath_sigma"] == pytest.approx(1.2) and st["gps_multipath_tau_s"] == pytest.approx(2.1667, 1e-3)
    off = _sensor_spec(SimpleNamespace(meta={"noise": {"gps": {**gps, "jump_rate_hz": 0.0}}}), {})["states"]
    assert "gps_multipath_sigma" not in off
    builtin = _sensor_spec(SimpleNamespace(meta={"noise": {"gps": gps}}), {"states": {"gps_bias_step": "builtin"}})
    assert "gps_multipath_sigma" not in builtin["states"]
    mine = _sensor_spec(SimpleNamespace(meta={"noise": {"gps": gps}}), {"states": {"gps_multipath_sigma": 0.0}})
    assert mine["states"]["gps_multipath_sigma"] == 0.0


def test_multipath_needs_the_exact_step_and_a_time_constant():
    origin = GeoOrigin(48.0, 11.0, 0.0)
    with pytest.raises(ValueError, match="exact"):
        FusionEngine(merge_strict(default_conf, {"states": {"gps_multipath_sigma": 1.0, "gps_bias_step": "builtin"}}),
                     origin)
    with pytest.raises(ValueError, match="tau"):
        FusionEngine(merge_strict(default_conf, {"states": {"gps_multipath_sigma": 1.0, "gps_multipath_tau_s": 0.0}}),
                     origin)


def _drive_engine(mode: str, multipath: float) -> FusionEngine:
    """A 20-s straight drive at 10 m/s, 10-Hz frames and GPS (no noise), odometry at 50 Hz."""
    origin = GeoOrigin(48.0, 11.0, 0.0)
    conf = merge_strict(default_conf, {"mode": mode, "states": {"gps_multipath_sigma": multipath}})
    eng = FusionEngine(conf, origin)
    for i in range(1000):
        t = 100.0 + 0.02 * i
        eng.add_odometry(t, 10.0, 0.0, 0.01, 1e-4)
        if i % 5 == 0:
            eng.add_frame(t)
            lat, lon = origin.from_enu(10.0 * (t - 100.0), 0.0, 0.0)[:2]
            eng.add_gps(t, float(lat), float(lon), np.eye(2) * 0.8**2)
    return eng


@pytest.mark.parametrize("mode", ["full", "fixed_lag"])
def test_engine_with_multipath_is_less_certain_about_correlated_fixes(mode):
    """With the multipath state, consecutive GPS fixes share an error of 2-s correlation, so 20 s of them pin
    the pose less than as white noise: the position marginal is larger; the estimate is as good (noise-free
    fixes) and the multipath states exist per frame."""
    with_mp, without = _drive_engine(mode, 1.2), _drive_engine(mode, 0.0)
    k = with_mp.latest()[0]
    assert with_mp.backend.has(F.gps_multipath_key(k)) and not without.backend.has(F.gps_multipath_key(k))
    P_with, P_without = with_mp.backend.marginal(k)[:2, :2], without.backend.marginal(k)[:2, :2]
    assert np.trace(P_with) > 1.2 * np.trace(P_without)
    truth = 10.0 * 0.02 * 995
    assert abs(with_mp.backend.estimate(k).x() - truth) < 0.2

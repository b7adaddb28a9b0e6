"""The provisional heading before start-up with the GPS receiver's error model (service.provisional.ReceiverNoise)."""

import math

import numpy as np
import pytest

from service.factories import receiver_noise
from service.provisional import ProvisionalPose, ReceiverNoise


def gauss_markov(n: int, dt: float, sigma: float, tau: float, rng: np.random.Generator) -> np.ndarray:
    """``[n, 2]`` samples of a stationary first-order Gauss-Markov process (per axis)."""
    a = math.exp(-dt / tau)
    x = np.empty((n, 2))
    x[0] = rng.normal(0, sigma, 2)
    for i in range(1, n):
        x[i] = a * x[i - 1] + rng.normal(0, sigma * math.sqrt(1 - a * a), 2)
    return x


def fitted_headings(receiver: ReceiverNoise | None, trials: int, n_fixes: int, rng: np.random.Generator,
                    white: float, slow: tuple[tuple[float, float], ...], reported: float
                    ) -> tuple[np.ndarray, np.ndarray]:
    """Heading errors and reported sigmas of the provisional pose of a car driving straight at 9 m/s towards
    30 deg, GPS at 5 Hz with white noise plus the ``slow`` processes, after ``n_fixes`` fixes."""
    dt, v, heading = 0.2, 9.0, math.radians(30.0)
    errs, sigmas = [], []
    for _ in range(trials):
        prov = ProvisionalPose(receiver=receiver)
        e = rng.normal(0, white, (n_fixes, 2))
        for sigma, tau in slow:
            e += gauss_markov(n_fixes, dt, sigma, tau, rng)
        for k in range(n_fixes):
            t = k * dt
            for j in range(10):                              # 50-Hz odometry, exact
                prov.on_odom(t + j * dt / 10, v, 0.0, 1e-6, 1e-8)
            truth = v * t * np.array([math.cos(heading), math.sin(heading)])
            prov.on_gps(t, truth + e[k], np.eye(2) * reported ** 2)
        pose, cov = prov.pose((n_fixes - 1) * dt)
        if cov[2, 2] < 1.0:                                  # the heading is known
            errs.append(math.remainder(pose[2] - heading, 2 * math.pi))
            sigmas.append(math.sqrt(cov[2, 2]))
    return np.array(errs), np.array(sigmas)


def test_heading_variance_of_the_receiver_model():
    white_only = ReceiverNoise(0.8)
    assert white_only.heading_var(16.0, 1.0, 8.0) == pytest.approx(0.64 / 16.0)
    # a bias far slower than the span barely turns the fit; one far faster counts as white over the length
    slow = ReceiverNoise(0.8, ((2.0, 1e6),))
    assert slow.heading_var(16.0, 1.0, 8.0) == pytest.approx(0.64 / 16.0, rel=1e-4)
    fast = ReceiverNoise(0.8, ((2.0, 1e-3),))
    assert fast.heading_var(16.0, 1.0, 8.0) == pytest.approx(0.04 + 2 * 4.0 / 64.0)


def test_receiver_model_is_honest_where_reported_sigmas_are_conservative():
    """Slow errors (bias, multipath) are common to the fixes of a short fit and do not turn it: the heading
    sigma from the receiver's model matches the actual error; the reported sigma, taken as independent noise,
    overstates it several times."""
    rng = np.random.default_rng(3)
    white, slow, reported = 0.8, ((2.0, 60.0), (1.2, 2.2)), 2.5
    model = ReceiverNoise(white, slow)
    err_m, sig_m = fitted_headings(model, 300, 6, rng, white, slow, reported)
    err_r, sig_r = fitted_headings(None, 300, 6, rng, white, slow, reported)
    assert len(err_m) == 300            # with the model the heading is known after 6 fixes (1 s, 9 m)
    z = np.abs(err_m) / sig_m
    assert 0.5 < np.median(z) < 0.85    # Gaussian: 0.674
    assert 0.92 < np.mean(z < 2) < 0.99
    assert np.median(sig_m) < 0.5 * np.median(sig_r)          # a sharper heading, earlier
    if len(err_r):                                            # reported sigmas: far wider than the errors
        assert np.median(np.abs(err_r) / sig_r) < 0.4


def test_receiver_noise_from_the_fusion_states():
    assert receiver_noise(None, {"gps_bias": True, "gps_bias_sigma": 2.0, "gps_bias_tau_s": 60.0}) is None
    r = receiver_noise(0.8, {"gps_bias": True, "gps_bias_sigma": 2.0, "gps_bias_tau_s": 60.0,
                             "gps_multipath_sigma": 1.2, "gps_multipath_tau_s": 2.17})
    assert r == ReceiverNoise(0.8, ((2.0, 60.0), (1.2, 2.17)))
    assert receiver_noise(0.5, {"gps_bias": False, "gps_multipath_sigma": 0.0}) == ReceiverNoise(0.5, ())

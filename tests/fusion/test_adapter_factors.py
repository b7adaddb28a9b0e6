"""Adapter conventions, covariance frames and factor Jacobians (float64, central differences)."""

import gtsam
import numpy as np
import pytest

from fusion import factors as F
from fusion.adapter import enu_from_geodetic, frame_key, from_gtsam, geodetic_from_enu, pose_vector, to_gtsam
from fusion.engine import default_conf
from pureacl.geometry import GeoOrigin, Pose2
from pureacl.geometry.covariance import cov_body_to_map, cov_map_to_body

ODOM = {**default_conf["odometry"], "var_scale": 1.0, "rel_sigma_v": 0.02, "sigma_w_bias": 0.002, "corr_time": 1.0,
        "lateral_sigma": 0.02, "yaw_sigma_per_m": 0.0005, "min_var": 1e-10, "no_odom_sigma": [2.0, 0.3]}


def test_pose_round_trip_and_key():
    g = to_gtsam(np.array([3.0, -2.0, 2.5]))
    assert (g.x(), g.y(), g.theta()) == pytest.approx((3.0, -2.0, 2.5))
    assert isinstance(from_gtsam(g), np.ndarray) and np.allclose(from_gtsam(g), [3.0, -2.0, 2.5])
    # our torch Pose2 is taken too (duck-typed: fusion itself imports no torch)
    p = Pose2.from_xyyaw(3.0, -2.0, 2.5)
    assert np.allclose(pose_vector(p), [3.0, -2.0, 2.5])
    assert np.allclose(pose_vector(p.data.clone().requires_grad_()), [3.0, -2.0, 2.5])
    assert gtsam.Symbol(frame_key(7)).index() == 7 and chr(gtsam.Symbol(frame_key(7)).chr()) == "x"
    # same composition convention: ours (T_a @ T_b) == gtsam compose
    a, b = Pose2.from_xyyaw(1.0, 2.0, 0.4), Pose2.from_xyyaw(-0.5, 0.3, -1.1)
    assert np.allclose((a @ b).data, from_gtsam(to_gtsam(a).compose(to_gtsam(b))), atol=1e-12)


def test_geodetic_round_trip():
    o = GeoOrigin(48.137, 11.575, 520.0)
    for e, n in [(0.0, 0.0), (1234.5, -987.6), (-4000.0, 3500.0)]:
        lat, lon = geodetic_from_enu(o, e, n)
        assert np.allclose(enu_from_geodetic(o, lat, lon), [e, n], atol=1e-6)


def test_covariance_frame_hand_checked_90deg():
    # heading north (yaw = 90°): body forward = map north, body left = map west.
    cov_map = np.diag([1.0, 0.01, 0.0004])           # sigma_east = 1 m, sigma_north = 0.1 m
    cov_body = cov_map_to_body(cov_map, np.pi / 2)
    assert np.allclose(cov_body, np.diag([0.01, 1.0, 0.0004]), atol=1e-12)   # forward 0.1 m, left 1 m
    assert np.allclose(cov_body_to_map(cov_body, np.pi / 2), cov_map, atol=1e-12)
    # the factor must then penalise 1 m east by 1 sigma and 1 m north by 10 sigma
    z = gtsam.Pose2(10.0, 20.0, np.pi / 2)
    f = F.visual_factor(0, z, cov_map, None, 0.0)
    for dx, dy, sigmas in [(1.0, 0.0, 1.0), (0.0, 1.0, 10.0)]:
        v = gtsam.Values()
        v.insert(frame_key(0), gtsam.Pose2(10.0 + dx, 20.0 + dy, np.pi / 2))
        assert f.error(v) == pytest.approx(0.5 * sigmas**2, rel=1e-9)


def test_covariance_frame_hand_checked_45deg_and_marginal():
    a, b = 4.0, 1.0
    cov_map = np.array([[a, 0.0, 0.0], [0.0, b, 0.0], [0.0, 0.0, 0.01]])
    cov_body = cov_map_to_body(cov_map, np.pi / 4)
    hand = 0.5 * np.array([[a + b, b - a], [b - a, a + b]])          # R(45°)^T diag(a, b) R(45°)
    assert np.allclose(cov_body[:2, :2], hand, atol=1e-12) and cov_body[2, 2] == pytest.approx(0.01)
    # a lone prior: GTSAM's marginal is in the body frame and maps back to the map covariance
    g = gtsam.NonlinearFactorGraph()
    z = gtsam.Pose2(1.0, 2.0, np.pi / 4)
    g.add(F.visual_factor(0, z, cov_map, None, 0.0))
    v = gtsam.Values()
    v.insert(frame_key(0), z)
    P = gtsam.Marginals(g, v).marginalCovariance(frame_key(0))
    assert np.allclose(P, cov_body, atol=1e-10)
    assert np.allclose(cov_body_to_map(P, z.theta()), cov_map, atol=1e-10)


def _numerical_J(factor_fn, x: gtsam.Pose2, eps=1e-6) -> np.ndarray:
    cols = []
    for i in range(3):
        d = np.zeros(3)
        d[i] = eps
        cols.append((factor_fn(x.retract(d)) - factor_fn(x.retract(-d))) / (2 * eps))
    return np.stack(cols, 1)


def _unwhitened(f, key):
    def fn(x):
        v = gtsam.Values()
        v.insert(key, x)
        return f.unwhitenedError(v)
    return fn


@pytest.mark.parametrize("kind", ["visual", "gps"])
def test_unary_factor_jacobians(kind):
    x = gtsam.Pose2(3.0, -1.0, 0.8)
    cov3 = np.array([[0.2, 0.05, 0.01], [0.05, 0.3, 0.0], [0.01, 0.0, 0.02]])
    if kind == "visual":
        f = F.visual_factor(0, gtsam.Pose2(3.4, -0.7, 0.9), cov3, "huber", 3.0)
    else:
        f = F.gps_factor(0, np.array([2.0, 0.5]), cov3[:2, :2], "cauchy", 3.0)
    v = gtsam.Values()
    v.insert(frame_key(0), x)
    # whitened Jacobian of the plain Gaussian part: A = L^-T J; compare J via the unit-noise twin
    unit = F.visual_factor(0, gtsam.Pose2(3.4, -0.7, 0.9), np.eye(3), None, 0) if kind == "visual" \
        else F.gps_factor(0, np.array([2.0, 0.5]), np.eye(2), None, 0)
    A, _ = unit.linearize(v).jacobian()
    J_num = _numerical_J(_unwhitened(f, frame_key(0)), x)
    assert np.allclose(A, J_num, atol=1e-7)


def test_between_factor_jacobians():
    xi, xj = gtsam.Pose2(1.0, 2.0, 0.3), gtsam.Pose2(2.5, 2.4, 0.6)
    f = F.between_factor(0, 1, gtsam.Pose2(1.4, 0.1, 0.25), np.eye(3))
    v = gtsam.Values()
    v.insert(frame_key(0), xi)
    v.insert(frame_key(1), xj)
    A, _ = f.linearize(v).jacobian()

    def err(a, b):
        w = gtsam.Values()
        w.insert(frame_key(0), a)
        w.insert(frame_key(1), b)
        return f.unwhitenedError(w)

    Ji = _numerical_J(lambda a: err(a, xj), xi)
    Jj = _numerical_J(lambda b: err(xi, b), xj)
    assert np.allclose(A, np.hstack([Ji, Jj]), atol=1e-7)


def test_odometry_covariance_matches_numerical_propagation():
    """P from integrate_odometry == sum_k J_k Q_k J_k^T with J_k numerical d Log(delta0^-1 delta)/d xi_k."""
    samples = [F.OdomSample(0.02 * i, 8.0 + 0.3 * i, 0.2 - 0.05 * i, 0.01, 1e-4) for i in range(6)]
    delta, P, dist = F.integrate_odometry(samples, 0.0, 0.11, ODOM)
    pieces = [(s, p.dt) for p in F._velocity_pieces(samples, 0.0, 0.11, ODOM)[0]
              for s in samples if np.allclose(p.rate, [s.v, 0.0, s.w])]
    assert len(pieces) == 6
    xis = [np.array([s.v * dt, 0.0, s.w * dt]) for s, dt in pieces]

    def compose(xs):
        d = gtsam.Pose2()
        for x in xs:
            d = d.compose(gtsam.Pose2.Expmap(x))
        return d

    assert np.allclose(gtsam.Pose2.Logmap(compose(xis)), gtsam.Pose2.Logmap(delta), atol=1e-12)
    P_num = np.zeros((3, 3))
    for k, (s, dt) in enumerate(pieces):
        J = np.zeros((3, 3))
        for i in range(3):
            for sign in (1, -1):
                xs = [x.copy() for x in xis]
                xs[k][i] += sign * 1e-6
                J[:, i] += sign * gtsam.Pose2.Logmap(delta.between(compose(xs))) / 2e-6
        tau = ODOM["corr_time"]
        Q = np.diag([s.var_v * dt**2 + (ODOM["rel_sigma_v"] * s.v) ** 2 * tau * dt + ODOM["min_var"],
                     ODOM["lateral_sigma"] ** 2 * s.v * dt + ODOM["min_var"],
                     s.var_w * dt**2 + ODOM["sigma_w_bias"] ** 2 * tau * dt + ODOM["yaw_sigma_per_m"] ** 2 * s.v * dt
                     + ODOM["min_var"]])
        P_num += J @ Q @ J.T
    assert np.allclose(P, P_num, rtol=1e-5, atol=1e-12)
    assert dist == pytest.approx(sum(s.v * dt for s, dt in pieces))


def test_visual_innovation_jacobians():
    """S uses J_e_n = Jr^-1(e) and J_e_delta = -Jr^-1(e) Ad(d^-1); check both numerically."""
    x = gtsam.Pose2(1.0, 1.0, 0.2)
    z0 = gtsam.Pose2(1.5, 0.6, 0.5)
    P = np.diag([0.3, 0.2, 0.05])
    R = np.diag([0.1, 0.4, 0.02])
    e0, S = F.visual_innovation(x, P, z0, cov_body_to_map(R, z0.theta()))
    J_n = _numerical_J(lambda z: gtsam.Pose2.Logmap(x.between(z)), z0)
    J_d = _numerical_J(lambda xx: gtsam.Pose2.Logmap(xx.between(z0)), x)
    assert np.allclose(e0, gtsam.Pose2.Logmap(x.between(z0)))
    assert np.allclose(S, J_d @ P @ J_d.T + J_n @ R @ J_n.T, atol=1e-8)


def test_gps_innovation_in_world_axes():
    x = gtsam.Pose2(0.0, 0.0, np.pi / 2)
    P = np.diag([0.01, 4.0, 0.1])                     # body: forward 0.1 m, left 2 m -> map: east 2 m, north 0.1 m
    e, S = F.gps_innovation(x, P, np.array([1.0, 2.0]), np.zeros((2, 2)))
    assert np.allclose(e, [1.0, 2.0]) and np.allclose(S, np.diag([4.0, 0.01]), atol=1e-12)

"""The one covariance-frame helper: hand-checked, batched, inverse, non-finite pass-through, and the
same rotation as the model's torch twin and the ROS codec."""

import numpy as np
import torch

from pureacl.geometry.covariance import G_body2map, cov_body_to_map, cov_map_to_body
from pureacl.model.optimizer import cov_map_to_body as cov_map_to_body_torch


def _spd(rng, n):
    A = rng.normal(size=(n, 3, 3))
    return A @ np.swapaxes(A, -1, -2) + 0.1 * np.eye(3)


def test_heading_north_swaps_forward_and_east():
    cov_map = np.diag([1.0, 0.01, 0.0004])             # 1 m east, 0.1 m north
    assert np.allclose(cov_map_to_body(cov_map, np.pi / 2), np.diag([0.01, 1.0, 0.0004]), atol=1e-12)
    assert np.allclose(G_body2map(np.pi / 2) @ [1.0, 0.0, 0.0], [0.0, 1.0, 0.0], atol=1e-12)   # forward = north


def test_batched_inverse_and_symmetric():
    rng = np.random.default_rng(0)
    cov, yaw = _spd(rng, 5), rng.uniform(-np.pi, np.pi, 5)
    body = cov_map_to_body(cov, yaw)
    assert body.shape == (5, 3, 3) and np.allclose(body, np.swapaxes(body, -1, -2))
    assert np.allclose(cov_body_to_map(body, yaw), cov, atol=1e-12)
    for i in range(5):                                  # batch == one at a time
        assert np.allclose(body[i], cov_map_to_body(cov[i], yaw[i]))


def test_non_finite_covariance_passes_through():
    bad = np.diag([np.inf, np.inf, np.inf])
    assert np.array_equal(cov_map_to_body(bad, 0.3), bad)
    both = cov_map_to_body(np.stack([bad, np.eye(3)]), np.array([0.3, 0.3]))
    assert np.array_equal(both[0], bad) and np.allclose(both[1], np.eye(3))


def test_matches_the_models_torch_rotation():
    rng = np.random.default_rng(1)
    cov, yaw = _spd(rng, 4), rng.uniform(-np.pi, np.pi, 4)
    ref = cov_map_to_body_torch(torch.as_tensor(cov), torch.as_tensor(yaw)).numpy()
    assert np.allclose(cov_map_to_body(cov, yaw), ref, atol=1e-12)

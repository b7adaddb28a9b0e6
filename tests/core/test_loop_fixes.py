"""benchmarks/loop_fixes.py: its per-fix and per-drive arithmetic (the closed loop itself runs in benchmarks)."""

import numpy as np
import pytest

from benchmarks.loop_fixes import _nees, aggregate, summarise


def test_aggregate_means_and_the_map_shifts_against_their_prior():
    drives = [{"frames": 1000, "map_shift_m": [0.3, 0.0],
               "fused": {"fused_online": {"nees_mean": 2.0, "ate_rmse": 0.4},
                         "fused_offline": {"nees_mean": 3.0, "ate_rmse": 0.3}}},
              {"frames": 3000, "map_shift_m": [0.0, 0.6],
               "fused": {"fused_online": {"nees_mean": 4.0, "ate_rmse": 0.8},
                         "fused_offline": {"nees_mean": 5.0, "ate_rmse": 0.7}}}]
    a = aggregate(drives, shift_sigma_m=0.3)
    assert a["fused_online_nees_mean"] == pytest.approx(3.0)
    assert a["fused_online_nees_mean_frame_weighted"] == pytest.approx(3.5)
    assert a["fused_offline_ate_rmse"] == pytest.approx(0.5)
    assert a["shift_chi2"] == pytest.approx(1.0 + 4.0) and a["shift_dof"] == 4


def test_nees_wraps_the_yaw_and_summarise_splits_by_model():
    cov = np.diag([0.04, 0.04, 0.01])[None]
    assert _nees(np.array([[0.2, 0.0, 2 * np.pi + 0.1]]), cov) == pytest.approx(1.0 + 1.0)
    row = {"tracking": 1.0, "inlier_prob": 0.9, "accepted": True, "converged": True,
           "err_world": [0.5, 0.0, 0.0], "err_map": [0.2, 0.0, 0.0], "cov": cov[0].tolist()}
    s = summarise([row, {**row, "tracking": 0.0, "err_map": [1.5, 0.0, 0.0]}])
    assert s["tracking"]["map"]["nees_mean"] == pytest.approx(1.0) and s["tracking"]["world"]["nees_mean"] == 6.25
    assert s["wide"]["map"]["share_over_1m"] == 1.0 and s["tracking"]["fixes"] == 1

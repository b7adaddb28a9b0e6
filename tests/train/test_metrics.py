import math

import numpy as np
import pytest
import torch

from pureacl.geometry import Pose2
from pureacl.train.metrics import format_table, frame_errors, summarize_errors


def test_summary_hand_computed():
    # |lateral| = 0.1, 0.3, 0.6, 1.5, 3.0 -> mean 1.1, median 0.6
    errors = {"lateral": np.array([0.1, -0.3, 0.6, -1.5, 3.0]),
              "longitudinal": np.array([0.25, 0.5, 1.0, 2.0]),
              "yaw": np.array([-0.5, 1.5, 3.0, 10.0])}
    s = summarize_errors(errors)
    assert s["lateral"]["mean"] == pytest.approx(1.1)
    assert s["lateral"]["median"] == pytest.approx(0.6)
    assert s["lateral"]["r0.25"] == pytest.approx(1 / 5)
    assert s["lateral"]["r0.5"] == pytest.approx(2 / 5)
    assert s["lateral"]["r1"] == pytest.approx(3 / 5)
    assert s["lateral"]["r2"] == pytest.approx(4 / 5)
    # thresholds are inclusive: 0.25 <= 0.25
    assert s["longitudinal"]["r0.25"] == pytest.approx(0.25)
    assert s["longitudinal"]["r2"] == pytest.approx(1.0)
    assert s["longitudinal"]["median"] == pytest.approx(0.75)
    assert s["yaw"]["mean"] == pytest.approx(15 / 4)
    assert s["yaw"]["median"] == pytest.approx(2.25)
    assert (s["yaw"]["r1"], s["yaw"]["r2"], s["yaw"]["r4"]) == pytest.approx((0.25, 0.5, 0.75))
    assert set(s["yaw"]) == {"mean", "median", "r1", "r2", "r4"}


def test_frame_errors_in_gt_vehicle_frame():
    # gt faces north (yaw 90°); estimate 1 m further north (forward) and 2 m west (left), +3° yaw
    T_gt = Pose2(torch.tensor([[10.0, 20.0, math.pi / 2]], dtype=torch.float64))
    T_est = Pose2(torch.tensor([[8.0, 21.0, math.pi / 2 + math.radians(3)]], dtype=torch.float64))
    e = frame_errors(T_est, T_gt)
    assert e["longitudinal"][0] == pytest.approx(1.0)
    assert e["lateral"][0] == pytest.approx(-2.0)  # left of the vehicle = negative lateral (body y right)
    assert e["yaw"][0] == pytest.approx(3.0)


def test_empty_and_table():
    s = summarize_errors({"lateral": np.array([]), "longitudinal": np.array([]), "yaw": np.array([])})
    assert math.isnan(s["lateral"]["median"])
    t = format_table({"a": summarize_errors({"lateral": [1.0], "longitudinal": [0.2], "yaw": [3.0]})})
    assert "| a | 1.00 | 1.00 | 0.0 | 0.0 | 100.0 | 100.0 | 0.20 |" in t

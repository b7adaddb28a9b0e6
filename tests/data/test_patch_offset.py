"""``patch_offset_m``: the KITTI reader cuts the satellite patch around a point that far from the prior
(the evaluation of a reused patch), with the same resampler and an honest OrthoCamera."""

import math

import numpy as np
import pytest
import torch

from pureacl.data.kitti import KittiCrossView, KittiLayoutWriter, write_split
from pureacl.geometry import camera_extrinsics


@pytest.fixture(scope="module")
def root(tmp_path_factory, one_frame_kitti):
    root = tmp_path_factory.mktemp("kitti")
    one_frame_kitti(root, 320, 96, seed=0)
    return root


def test_offset_patch_is_centred_that_far_from_the_prior(root):
    a = KittiCrossView(root, "test", {"seed": 0})[0]
    b = KittiCrossView(root, "test", {"seed": 0, "patch_offset_m": 2.0})[0]
    assert a["sat_camera"].data[-2:].abs().max() < 1e-6                 # default: around the prior (origin)
    e0, n0 = (float(v) for v in b["sat_camera"].data[-2:])
    assert math.hypot(e0, n0) == pytest.approx(2.0, abs=1e-4)
    # the same map point lands on pixels 2 m apart, with the same colour
    p = a["T_gt"].t[None].double()
    ua, ub = a["sat_camera"].to(torch.float64).world2image(p)[0], b["sat_camera"].to(torch.float64).world2image(p)[0]
    assert float((ua - ub).norm()) * 0.32 == pytest.approx(2.0, abs=1e-3)
    ia, ib = [int(round(float(x))) for x in ua], [int(round(float(x))) for x in ub]
    assert np.allclose(a["sat_image"][:, ia[1], ia[0]].numpy(), b["sat_image"][:, ib[1], ib[0]].numpy(), atol=0.2)
    assert KittiCrossView(root, "test", {"seed": 0, "patch_offset_m": 2.0})[0]["sat_camera"].data.tolist() == \
        b["sat_camera"].data.tolist()                                       # reproducible per index


def test_an_offset_the_tile_cannot_hold_is_a_coverage_error(root):
    from pureacl.data.sample import SatelliteCoverageError

    with pytest.raises(SatelliteCoverageError, match="does not cover"):
        KittiCrossView(root, "test", {"seed": 0, "patch_offset_m": 6.0})[0]

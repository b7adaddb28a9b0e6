"""A prior-free satellite branch (``embedding.sat_reference: none``): one patch's features serve nearby priors."""

import numpy as np
import pytest
import torch

from pureacl.geometry import OrthoCamera
from pureacl.model import CameraRig, FrameLocalizer, PureACL
from pureacl.model.frame import FixedPatch

W, H, S = 160, 48, 128


class _Patches:
    """A random map cut north-up around any (e, n); counts its cuts."""

    def __init__(self):
        self.big = np.random.default_rng(0).integers(0, 255, (4 * S, 4 * S, 3), dtype=np.uint8)
        self.cuts = 0

    def patch(self, e, n):
        self.cuts += 1
        i, j = int(round(2 * S - n / 0.32)) - S // 2, int(round(2 * S + e / 0.32)) - S // 2
        return self.big[i:i + S, j:j + S], OrthoCamera.centred(S, S, 0.32, e, n)


def _rig() -> CameraRig:
    K = np.array([[80.0, 0, 79.5], [0, 80.0, 23.5], [0, 0, 1]])
    T = np.array([[0, 0, 1, 0], [-1, 0, 0, 0], [0, -1, 0, -1.65], [0, 0, 0, 1]], float)   # OpenCV -> body
    return CameraRig(["front"], {"front": K}, {"front": (W, H)}, {"front": T})


def _model(reference: str) -> PureACL:
    torch.manual_seed(0)
    return PureACL({"backbone": {"encoder_channels": [8, 8, 16, 16]}, "optimizer": {"iterations": 2},
                    "embedding": {"sat_reference": reference}}).eval()


def _image():
    return {"front": np.random.default_rng(1).integers(0, 255, (H, W, 3), dtype=np.uint8)}


def test_reused_features_equal_a_fresh_pass_on_the_same_patch():
    model, patches = _model("none"), _Patches()
    assert model.prior_free_satellite
    loc = FrameLocalizer(model, _rig(), patches, sat_reuse_m=3.0)
    loc.localize(_image(), np.array([0.0, 0.0, 0.1]))
    second = loc.localize(_image(), np.array([1.5, -1.0, 0.15]))     # within 3 m: the first patch, reused
    assert loc.sat_passes == 1 and patches.cuts == 1
    sat, cam = _Patches().patch(0.0, 0.0)
    ref = FrameLocalizer(model, _rig(), FixedPatch(torch.from_numpy(sat).permute(2, 0, 1).float() / 255, cam))
    expect = ref.localize(_image(), np.array([1.5, -1.0, 0.15]))     # the same patch, features recomputed
    assert np.allclose(second.pose, expect.pose, atol=1e-5) and np.allclose(second.cov_map, expect.cov_map,
                                                                            rtol=1e-4, atol=1e-9)
    loc.localize(_image(), np.array([4.0, 0.0, 0.1]))                 # beyond 3 m: a new patch
    assert loc.sat_passes == 2 and patches.cuts == 2


def test_a_prior_dependent_branch_never_reuses():
    model, patches = _model("init"), _Patches()
    assert not model.prior_free_satellite
    loc = FrameLocalizer(model, _rig(), patches, sat_reuse_m=3.0)
    for x in (0.0, 0.5, 1.0):
        loc.localize(_image(), np.array([x, 0.0, 0.1]))
    assert loc.sat_passes == 3 and loc.sat_reuse_m == 0.0
    levels = _model("none").satellite_levels(torch.rand(1, 3, S, S),
                                             OrthoCamera(OrthoCamera.centred(S, S, 0.32, 0, 0).data[None]), None)
    with pytest.raises(ValueError, match="prior-free"):     # earlier features into a prior-dependent branch
        loc.model({"sat_levels": levels, **_batch(loc)})


def _batch(loc: FrameLocalizer) -> dict:
    from pureacl.geometry import Pose2

    ims, cams = loc.image_tensor(_image())
    sat, cam = _Patches().patch(0.0, 0.0)
    return {"images": ims[None], "cameras": type(cams)(cams.data[None]),
            "T_cam2body": type(loc.T_cam2body)(loc.T_cam2body.R[None], loc.T_cam2body.t[None]),
            "sat_image": torch.from_numpy(np.ascontiguousarray(sat)).permute(2, 0, 1).float()[None] / 255,
            "sat_camera": OrthoCamera(cam.data[None]), "T_init": Pose2(torch.zeros(1, 3))}


def test_shipped_prior_free_weights_and_the_service_setting():
    from pureacl.config import ConfigError
    from pureacl.model import load_model
    from pureacl.paths import WEIGHTS_DIR
    from service.settings import load_service_config

    model = load_model(WEIGHTS_DIR / "pureacl_front_satfree.pt")
    assert model.prior_free_satellite and model.conf["optimizer"]["basin"]["enabled"]
    assert model.conf["uncertainty"]["inlier_coef"]                         # calibrated like the default weights
    assert not load_model(None, rig="front").prior_free_satellite           # the default front weights are not
    assert load_service_config(overrides=["localizer.sat_reuse_m=4"])["localizer"]["sat_reuse_m"] == 4.0
    with pytest.raises(ConfigError, match="sat_reuse_m"):
        load_service_config(overrides=["localizer.sat_reuse_m=-1"])


def test_a_fix_times_its_patch_cut_apart_from_the_model():
    import time

    class _SlowPatches(_Patches):
        def patch(self, e, n):
            time.sleep(0.05)
            return super().patch(e, n)

    loc = FrameLocalizer(_model("none"), _rig(), _SlowPatches(), sat_reuse_m=3.0)
    first = loc.localize(_image(), np.array([0.0, 0.0, 0.1]))
    assert first.timing_ms["patch"] >= 50.0 and 0.0 < first.timing_ms["model"]
    reused = loc.localize(_image(), np.array([1.0, 0.0, 0.1]))       # no cut: the patch is reused
    assert reused.timing_ms["patch"] < 50.0 and reused.timing_ms["model"] > 0.0

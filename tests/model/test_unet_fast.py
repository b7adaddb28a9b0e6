"""The U-Net's fused inference path (csrc/unet_kernels.cpp) against the module path it replaces.

The kernels are built with the LM kernels on first use; the tests skip where they cannot be built.
"""

import pytest
import torch
import torch.nn.functional as F

from pureacl.geometry import Pose3
from pureacl.model import PureACL
from pureacl.model.backbone import UNet, unit_channels
from pureacl.model.keypoints import candidate_mask


def channels_last(*shape, seed: int, dtype=torch.float64) -> torch.Tensor:
    g = torch.Generator().manual_seed(seed)
    return torch.randn(*shape, generator=g, dtype=dtype).contiguous(memory_format=torch.channels_last)


@pytest.mark.parametrize("shape, groups", [((1, 16, 37, 53), 4), ((3, 64, 8, 12), 8), ((2, 8, 5, 3), 1)])
def test_group_norm_relu_equals_torch(kernels, shape, groups):
    x = channels_last(*shape, seed=1) * 3 + 1.5   # a mean far from 0: the variance must not cancel
    w, b = torch.randn(shape[1], dtype=x.dtype), torch.randn(shape[1], dtype=x.dtype)
    ref = F.relu(F.group_norm(x, groups, w, b, 1e-5))
    out = kernels.group_norm_relu_(x, groups, w, b, 1e-5)
    assert out.data_ptr() == x.data_ptr()         # in place
    assert torch.allclose(out, ref, atol=1e-12)
    assert (out == 0).any() and (out > 0).any()


@pytest.mark.parametrize("small, big", [((4, 4), (8, 8)), ((3, 5), (6, 10)), ((5, 7), (9, 13)), ((6, 20), (12, 40))])
def test_upsample_cat_equals_interpolate_then_cat(kernels, small, big):
    y, skip = channels_last(2, 24, *small, seed=2), channels_last(2, 8, *big, seed=3)
    ref = torch.cat([F.interpolate(y, size=big, mode="bilinear", align_corners=False), skip], 1)
    out = kernels.upsample_cat(y, skip)
    assert out.is_contiguous(memory_format=torch.channels_last) and out.shape == ref.shape
    assert torch.allclose(out, ref, atol=1e-12)


def test_unit_channels_nchw_equals_unit_channels(kernels):
    f = channels_last(2, 16, 9, 31, seed=4)
    f[0, :, 3, 4] = 0.0                            # a zero feature stays zero (the norm is clamped)
    out = kernels.unit_channels_nchw(f)
    assert out.is_contiguous()
    assert torch.allclose(out, unit_channels(f), atol=1e-12)
    assert torch.all(out[0, :, 3, 4] == 0)


def test_the_kernels_refuse_tensors_that_are_not_channels_last(kernels):
    with pytest.raises(RuntimeError, match="channels-last"):
        kernels.unit_channels_nchw(torch.randn(1, 16, 9, 31, dtype=torch.float64))


def random_unet(dtype=torch.float64) -> UNet:
    net = UNet(6, [16, 32, 64, 64], 2, [8, 4, 2], [16, 16, 16], 2, "group").to(dtype).eval()
    g = torch.Generator().manual_seed(5)
    with torch.no_grad():
        for p in net.parameters():   # non-trivial GroupNorm affines and confidence heads
            p.copy_(torch.randn(p.shape, generator=g, dtype=dtype) * (0.3 if p.dim() > 1 else 1.0))
    return net


@pytest.mark.parametrize("shape", [(1, 6, 96, 320), (2, 6, 75, 131), (4, 6, 128, 192)])
def test_fused_unet_equals_the_module_path(kernels, monkeypatch, shape):
    net = random_unet()
    x = torch.rand(shape, generator=torch.Generator().manual_seed(6), dtype=torch.float64)
    with torch.no_grad():
        fused = net(x)
        monkeypatch.setenv("PUREACL_LM_BACKEND", "torch")   # the switch that turns the kernels off
        ref = net(x)
    assert len(fused) == len(ref) == 3
    for a, b in zip(fused, ref):
        assert a.feat.shape == b.feat.shape and a.feat.is_contiguous()
        for name in ("feat", "V", "O"):
            assert torch.allclose(getattr(a, name), getattr(b, name), atol=1e-10), name
        assert b.V.std() > 1e-3          # the confidences vary: the comparison is not of constants


def test_fused_unet_is_not_used_when_gradients_are_recorded(kernels, monkeypatch):
    net = random_unet(torch.float32).train()
    calls = []
    monkeypatch.setattr(UNet, "_forward_fused", lambda *a: calls.append(1))
    out = net(torch.rand(1, 6, 64, 96))
    out[-1].feat.sum().backward()
    assert not calls and net.encoder[0][0][0].weight.grad is not None
    with torch.no_grad():
        net(torch.rand(1, 6, 64, 96))
    assert calls == [1]


def test_candidate_mask_is_kept_per_calibration(build):
    model = PureACL({"backbone": {"encoder_channels": [8, 8, 16, 16]}, "keypoints": {"num_per_camera": 64}}).eval()
    cams, Tc = build.rig(1, 2, 192, 128)
    grd = model.backbone(torch.rand(2, 6, 128, 192))
    with torch.inference_mode():
        _, kp_a = model.keypoints(grd, cams, Tc, (128, 192))
        n = len(model._ground_emb_cache)
        _, kp_b = model.keypoints(grd, cams, Tc, (128, 192))
        assert len(model._ground_emb_cache) == n          # the same calibration: the kept mask
        assert torch.equal(kp_a.p2D, kp_b.p2D)
        high = Pose3(Tc.R, Tc.t + torch.tensor([0.0, 0.0, -0.5]))
        _, kp_c = model.keypoints(grd, cams, high, (128, 192))
        assert len(model._ground_emb_cache) == n + 1      # a new calibration: a new mask
    key = next(k for k in reversed(model._ground_emb_cache) if k[0] == "candidates")
    flat_cams = type(cams)(cams.data.flatten(0, 1))
    ref = candidate_mask(flat_cams, Pose3(high.R.flatten(0, 1), high.t.flatten(0, 1)), (128, 192),
                         tuple(grd[-1].V.shape[-2:]), model.conf["keypoints"]["max_distance"])
    assert torch.equal(model._ground_emb_cache[key], ref)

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


def test_cat_channels_last_equals_cat(kernels):
    parts = [torch.rand(2, 3, 9, 31, dtype=torch.float64), torch.rand(2, 3, 9, 31, dtype=torch.float64)[:, :2]]
    out = kernels.cat_channels_last(parts)       # a non-contiguous part is read as it is laid out
    assert out.is_contiguous(memory_format=torch.channels_last) and torch.equal(out, torch.cat(parts, 1))


@pytest.mark.parametrize("C, D, K, size", [(16, 16, 2, (37, 53)), (64, 16, 2, (6, 20)), (12, 8, 1, (5, 3)),
                                             (32, 16, 2, (1, 1))])
@pytest.mark.parametrize("dtype", [torch.float64, torch.float32])
def test_level_heads_equal_the_two_convolutions(kernels, C, D, K, size, dtype):
    x = channels_last(2, C, *size, seed=7, dtype=dtype)
    g = torch.Generator().manual_seed(8)
    Wf, bf = torch.randn(D, C, 1, 1, generator=g, dtype=dtype), torch.randn(D, generator=g, dtype=dtype)
    Wc, bc = torch.randn(K, C, 3, 3, generator=g, dtype=dtype) * 0.3, torch.randn(K, generator=g, dtype=dtype)
    feat, conf = kernels.level_heads(x, Wf, bf, Wc, bc)
    ref_feat = unit_channels(F.conv2d(x, Wf, bf))
    ref_conf = torch.sigmoid(-F.conv2d(x, Wc, bc, padding=1))
    assert feat.is_contiguous(memory_format=torch.channels_last) and feat.shape == (2, D, *size)
    assert conf.is_contiguous() and conf.shape == (2, K, *size)
    tol = 1e-12 if dtype == torch.float64 else 2e-6
    assert torch.allclose(feat, ref_feat, atol=tol) and torch.allclose(conf, ref_conf, atol=tol)
    assert conf.std() > 1e-2                       # the border taps and the bias are all exercised


def test_fused_unet_follows_weight_updates(kernels):
    """The kept copies of the convolution weights (channels-last) and of the GroupNorm affines (float64) are
    refreshed when a weight changes in place."""
    net = random_unet()
    x = torch.rand(1, 6, 64, 96, generator=torch.Generator().manual_seed(9), dtype=torch.float64)
    conv, norm = net.encoder[0][0][0], net.encoder[0][0][1]
    with torch.no_grad():
        before = net(x)[-1].feat
        for p in (conv.weight, norm.bias):
            p.mul_(-1.5)                          # in place, as an optimizer step does
            after = net(x)[-1].feat
            p.div_(-1.5)
            assert not torch.allclose(before, after, atol=1e-3)
            assert torch.allclose(before, net(x)[-1].feat, atol=1e-12)


def test_the_kernels_refuse_tensors_that_are_not_channels_last(kernels):
    w = torch.randn(16, 16, 1, 1, dtype=torch.float64)
    with pytest.raises(RuntimeError, match="channels-last"):
        kernels.level_heads(torch.randn(1, 16, 9, 31, dtype=torch.float64), w, w[:, 0, 0, 0], w[:2].expand(2, 16, 3, 3),
                            w[:2, 0, 0, 0])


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
        assert a.feat.shape == b.feat.shape and a.feat.is_contiguous(memory_format=torch.channels_last)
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


def test_fused_unet_takes_weights_made_in_inference_mode(kernels):
    """Weights that are inference tensors (a model built under torch.inference_mode) have no version
    counter; the fused path still runs and equals the module path."""
    with torch.inference_mode():
        net = random_unet()
        x = torch.rand(1, 6, 32, 48, dtype=torch.float64)
        fused = net(x)[-1].feat
    with torch.inference_mode(), pytest.MonkeyPatch.context() as mp:
        mp.setenv("PUREACL_LM_BACKEND", "torch")
        ref = net(x)[-1].feat
    assert net.encoder[0][0][0].weight.is_inference()
    assert torch.allclose(fused, ref, atol=1e-10)


@pytest.mark.parametrize("dtype, tol", [(torch.float64, 1e-12), (torch.float32, 1e-5)])
def test_satellite_input_equals_the_image_and_its_embedding(kernels, dtype, tol):
    from pureacl.geometry import OrthoCamera, Pose2
    from pureacl.model.embedding import satellite_embedding, satellite_input

    cam = OrthoCamera(torch.stack([OrthoCamera.centred(96, 64, 0.32, 3.0, -7.0).data,
                                   OrthoCamera.centred(96, 64, 0.2, -40.0, 12.5).data]).to(dtype))
    T = Pose2(torch.tensor([[1.0, -2.0, 0.7], [-38.0, 10.0, -2.9]], dtype=dtype))
    image = torch.rand(2, 3, 64, 96, generator=torch.Generator().manual_seed(10), dtype=dtype)
    with torch.no_grad():
        out = satellite_input(image, cam, T, 150.0, -1.0)
    ref = torch.cat([image, satellite_embedding(cam, T, (64, 96), 150.0, -1.0)], 1)
    assert out.is_contiguous(memory_format=torch.channels_last) and out.shape == ref.shape
    assert torch.allclose(out, ref, atol=tol, rtol=0)
    assert ref[:, 3].std() > 0.1 and ref[:, 4].std() > 0.01     # heading and distance vary over the patch

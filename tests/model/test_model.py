"""SAFCE, VOKD, fusion, gradients, batching, checkpoints and the ablation switches."""

import math

import pytest
import torch

from pureacl.geometry import Camera, OrthoCamera, Pose2, Pose3, camera_extrinsics, lift_to_ground
from pureacl.model import PureACL, load_model, localize, native_patch, save_checkpoint
from pureacl.model.backbone import LevelOutput
from pureacl.model.camera_fusion import fuse_levels
from pureacl.model.embedding import ground_embedding, satellite_embedding
from pureacl.model.keypoints import Keypoints, candidate_mask, detect_keypoints, merged_confidence

SMALL = {"backbone": {"encoder_channels": [8, 8, 16, 16]}, "keypoints": {"num_per_camera": 64}}


def test_confidences_start_at_one_half(build):
    model = PureACL(SMALL).eval()
    b = build.make_batch()
    pred = model(b)
    for lv in pred["ground_levels"] + pred["sat_levels"]:
        assert torch.allclose(lv.V, torch.full_like(lv.V, 0.5)) and torch.allclose(lv.O, torch.full_like(lv.O, 0.5))
        assert torch.allclose(lv.feat.norm(dim=1), torch.ones(()), atol=1e-5)
    assert [lv.feat.shape[-1] for lv in pred["sat_levels"]] == [32, 64, 128]
    assert [lv.feat.shape[-2:] for lv in pred["ground_levels"]] == [(12, 40), (24, 80), (48, 160)]


def test_ground_embedding_channels(build):
    cams, Tc = build.rig(1, 4, 192, 128)
    emb = ground_embedding(cams, Tc, 128, 192)  # [1, 4, 3, H, W]
    centre_heading = emb[0, :, 0, 127, 96]  # a pixel below the centre: front, right, rear, left
    assert torch.allclose(centre_heading, torch.tensor([1.0, 0.0, -1.0, 0.0]), atol=0.02)
    assert (emb[0, :, 1, :63] == 0).all()  # above the horizon: no ground
    p, ok = lift_to_ground(cams[0, 0], Pose3(Tc.R[0, 0], Tc.t[0, 0]), torch.tensor([[96.0, 127.0]]))
    assert ok.all() and torch.isclose(emb[0, 0, 1, 127, 96], p[0, :2].norm() / 200, atol=1e-5)
    assert (emb[0, :, 2, 100:] > 0).all() and (emb[0, :, 2, :20] < 0).all()


def test_satellite_embedding_is_relative_to_the_initial_pose(build):
    b = build.make_batch()
    T_init = Pose2(torch.tensor([[3.2, -1.6, math.pi / 2]]))  # facing north
    emb = satellite_embedding(b["sat_camera"], T_init, (256, 256))
    u0, v0 = 127.5 + 10, 127.5 + 5  # pixel of (3.2, -1.6)
    assert emb[0, 1, int(v0), int(u0)] < 0.01
    assert torch.isclose(emb[0, 0, 100, int(u0)], torch.tensor(1.0), atol=1e-3)  # north of it: ahead
    assert torch.isclose(emb[0, 0, 200, int(u0)], torch.tensor(-1.0), atol=1e-3)
    assert (emb[0, 2] == -1).all()


def test_keypoints_below_horizon_one_per_patch(build):
    cams, Tc = build.rig(2, 1)
    cams, Tc = Camera(cams.data[:, 0]), Pose3(Tc.R[:, 0], Tc.t[:, 0])
    C = torch.rand(2, 48, 160, generator=torch.Generator().manual_seed(0))
    mask = candidate_mask(cams, Tc, (96, 320), (48, 160), 100.0)
    for mode in ("vokd", "uniform", "random"):
        kp = detect_keypoints(C, mask, cams, Tc, (96, 320), 100, 8, mode)
        assert kp.valid.sum(1).min() == 100
        uv = kp.p2D[kp.valid]
        assert (uv[:, 1] > cams.c[0, 1]).all()
        patches = (uv // 8).long()
        ids = patches[:, 0] * 1000 + patches[:, 1]
        for i in range(2):
            ids_i = (kp.p2D[i][kp.valid[i]] // 8).long()
            ids_i = ids_i[:, 0] * 1000 + ids_i[:, 1]
            assert ids_i.unique().numel() == ids_i.numel()
        assert torch.allclose(kp.p3D_body[kp.valid][:, 2], torch.zeros(()))
        assert ids.numel() == 200
    kp = detect_keypoints(C, mask, cams, Tc, (96, 320), 1000, 8)  # more than the patches below the horizon
    assert kp.valid.sum(1).max() == 40 * 6  # 40 x 12 patches, half below the horizon
    top = detect_keypoints(C, mask, cams, Tc, (96, 320), 10, 8)
    for i in range(2):  # the top 10 are the 10 best patches
        assert top.score[i, -1] >= kp.score[i, 10:][kp.valid[i, 10:]].max()


def test_merged_confidence_min_max_per_level():
    V = [torch.rand(1, 6, 20), torch.rand(1, 24, 80)]
    O = [torch.ones(1, 6, 20), torch.ones(1, 24, 80)]
    C = merged_confidence(V, O)
    assert C.shape == (1, 24, 80) and C.min() >= 0 and C.max() <= 2 + 1e-5 and C.max() > 1.0


def test_max_fusion_picks_the_camera_with_higher_weight(build):
    """Two forward cameras 0.5 m apart see the same ground; camera 1 is more confident."""
    B, H, W = 1, 96, 320
    cams, _ = build.rig(B, 2, W, H)
    Ts = [camera_extrinsics(0.0, 1.65, y=-0.25), camera_extrinsics(0.0, 1.65, y=0.25)]
    Tc = Pose3(torch.stack([t.R for t in Ts])[None], torch.stack([t.t for t in Ts])[None])
    feats = torch.nn.functional.normalize(torch.randn(2, 8, 48, 160), dim=1)
    V = torch.stack([torch.full((48, 160), 0.2), torch.full((48, 160), 0.9)])
    O = torch.full((2, 48, 160), 0.5)
    levels = [LevelOutput(feats, V, O)]
    p2D = torch.tensor([[[150.0, 70.0], [200.0, 80.0]], [[160.0, 75.0], [100.0, 90.0]]])
    p3D, ok = lift_to_ground(Camera(cams.data[0]), Pose3(Tc.R[0], Tc.t[0]), p2D)
    kp = Keypoints(p2D, p3D, ok, torch.ones(2, 2))
    pts, valid, fused = fuse_levels(levels, kp, cams, Tc, (H, W), "max")
    assert torch.equal(fused[0].camera, torch.ones(1, 4, dtype=torch.long))
    assert torch.allclose(fused[0].V, torch.full((1, 4), 0.9))
    _, _, mean = fuse_levels(levels, kp, cams, Tc, (H, W), "mean")
    assert torch.allclose(mean[0].V, torch.full((1, 4), 0.55))
    # a point outside camera 1's view keeps camera 0's values
    V2 = torch.stack([torch.full((48, 160), 0.2), torch.full((48, 160), 0.9)])
    p_far = torch.tensor([[[2.0, 60.0]], [[160.0, 75.0]]])  # left edge of camera 0
    p3D, ok = lift_to_ground(Camera(cams.data[0]), Pose3(Tc.R[0], Tc.t[0]), p_far)
    _, _, fused = fuse_levels([LevelOutput(feats, V2, O)], Keypoints(p_far, p3D, ok, torch.ones(2, 1)),
                              cams, Tc, (H, W), "max")
    assert fused[0].camera[0, 0] == 0


def test_gradients_reach_V_and_ground_O_not_satellite_O(build, device):
    model = PureACL(SMALL).train().to(device)
    b = build.to_device(build.make_batch(seed=2), device)
    pred = model(b)
    tensors = [lv.V for lv in pred["ground_levels"] + pred["sat_levels"]] + \
              [lv.O for lv in pred["ground_levels"] + pred["sat_levels"]]
    for t in tensors:
        t.retain_grad()
    model.loss(pred, b)["total"].sum().backward()
    L = len(pred["sat_levels"])
    grd_V, sat_V = pred["ground_levels"], pred["sat_levels"]
    for i in range(L):
        assert grd_V[i].V.grad is not None and grd_V[i].V.grad.abs().sum() > 0
        assert grd_V[i].O.grad is not None and grd_V[i].O.grad.abs().sum() > 0
        assert sat_V[i].V.grad is not None and sat_V[i].V.grad.abs().sum() > 0
        assert sat_V[i].O.grad is None or sat_V[i].O.grad.abs().sum() == 0
    assert model.backbone.conf_heads[0].weight.grad.abs().sum() > 0
    assert model.log_damping.grad is not None
    assert torch.isfinite(model.log_damping.grad).all() and model.log_damping.grad.abs().sum() > 0


def test_loss_and_metrics_are_per_sample(build):
    model = PureACL(SMALL).train()
    b = build.make_batch(B=2, seed=4)
    pred = model(b)
    losses = model.loss(pred, b)
    assert {"total", "reproj", "pab", "reproj/0", "pab/2"} <= set(losses)
    assert all(v.shape == (2,) and torch.isfinite(v).all() for v in losses.values())
    m = model.metrics(pred, b)
    assert torch.allclose(m["init_t_m"], b["T_gt"].t.norm(dim=-1))
    # at the truth, the re-projection loss vanishes
    pred["T_levels"] = [b["T_gt"]] * 3
    assert torch.allclose(model.loss(pred, b)["reproj"], torch.zeros(2), atol=1e-6)


def test_yaw_lever_loss(build):
    b = build.make_batch(B=2, seed=4)
    plain = PureACL(SMALL).train()
    lever = PureACL({**SMALL, "loss": {"yaw_lever_m": 25.0}}).train()
    lever.load_state_dict(plain.state_dict())
    torch.manual_seed(0)
    pred = lever(b)
    d_yaw = torch.tensor([0.01, -0.03])
    T_gt = b["T_gt"].data
    pred["T_levels"] = [Pose2(T_gt + torch.stack([torch.zeros(2), torch.zeros(2), k * d_yaw], -1)) for k in (1, 2, 3)]
    with_lever, without = lever.loss(pred, b), plain.loss(pred, b)
    assert "yaw" not in without
    assert torch.allclose(with_lever["yaw/1"], 25.0 * 2 * d_yaw.abs(), atol=1e-6)
    assert torch.allclose(with_lever["total"], without["total"] + with_lever["yaw"], atol=1e-5)
    y = torch.tensor(0.02, requires_grad=True)
    pred["T_levels"] = [Pose2(T_gt + torch.stack([torch.zeros(()), torch.zeros(()), y]))] * 3
    lever.loss(pred, b)["yaw"].sum().backward()
    assert y.grad is not None and float(y.grad) > 0


def test_batch_equals_single_calls(build, device):
    model = PureACL({**SMALL, "fusion": {"mode": "max"}}).double().eval().to(device)
    b = build.to_device(build.make_batch(B=3, N=2, W=192, H=128, seed=5, dtype=torch.float64), device)
    res = localize(model, b["images"], b["cameras"], b["T_cam2body"], b["sat_image"], b["sat_camera"], b["T_init"])
    for i in range(3):
        one = localize(model, b["images"][i], b["cameras"][i], Pose3(b["T_cam2body"].R[i], b["T_cam2body"].t[i]),
                       b["sat_image"][i], b["sat_camera"][i], b["T_init"][i])
        assert torch.allclose(one.pose.data[0], res.pose.data[i], atol=1e-6)
        assert torch.allclose(one.cov_map[0], res.cov_map[i], rtol=1e-5, atol=1e-10)
        assert one.quality["iterations"][0] == res.quality["iterations"][i]


@pytest.mark.parametrize("override", [
    {"confidence": {"mode": "single"}}, {"fusion": {"mode": "mean"}}, {"keypoints": {"mode": "uniform"}},
    {"keypoints": {"mode": "random"}}, {"embedding": {"enabled": False}},
    {"optimizer": {"grad_mode": "bilinear", "robust": "huber", "learn_damping": False}},
])
def test_ablation_switches_run(build, override, device):
    conf = {**SMALL, **override} if "keypoints" not in override else \
        {**SMALL, "keypoints": {**SMALL["keypoints"], **override["keypoints"]}}
    model = PureACL(conf).train().to(device)
    b = build.to_device(build.make_batch(N=2, W=192, H=128, seed=6), device)
    pred = model(b)
    loss = model.loss(pred, b)["total"]
    assert torch.isfinite(loss).all()
    loss.sum().backward()


def test_strict_config_rejects_typos():
    with pytest.raises(ValueError):
        PureACL({"optimiser": {}})
    with pytest.raises(ValueError):
        PureACL({"confidence": {"mode": "triple"}})


def test_checkpoint_roundtrip_and_missing_weights(build, tmp_path, monkeypatch):
    model = PureACL(SMALL).eval()
    model.cov_scale.fill_(2.5)
    path = save_checkpoint(tmp_path / "m.pt", model, extra={"step": 7})
    loaded = load_model(path)
    strip = lambda conf: {k: v for k, v in conf.items() if k != "input"}  # noqa: E731
    assert strip(loaded.conf) == strip(model.conf) and float(loaded.cov_scale) == 2.5
    # never trained: no image size recorded, the satellite patch falls back to 256 px x 0.32 m/px
    assert loaded.conf["input"] == {"image_size": None, "sat_size": 256, "sat_mpp": 0.32}
    b = build.make_batch(seed=8)
    args = (b["images"], b["cameras"], b["T_cam2body"], b["sat_image"], b["sat_camera"], b["T_init"])
    r1, r2 = localize(model, *args, diagnostics=True), localize(loaded, *args)
    assert torch.allclose(r1.pose.data, r2.pose.data) and torch.allclose(r1.cov_map, r2.cov_map)
    assert r1.diagnostics["C"].shape == (1, 1, 48, 160) and r1.diagnostics["keypoints_px"].shape[:2] == (1, 1)
    monkeypatch.setenv("PUREACL_WEIGHTS", str(tmp_path / "none"))
    with pytest.raises(FileNotFoundError, match="pureacl_surround.pt"):
        load_model(rig="surround")
    monkeypatch.setenv("PUREACL_WEIGHTS", str(tmp_path))
    (tmp_path / "pureacl_front.pt").write_bytes(path.read_bytes())
    assert strip(load_model().conf) == strip(model.conf)


def test_native_patch_follows_the_training_data(tmp_path, monkeypatch):
    model = PureACL(SMALL)
    fine = save_checkpoint(tmp_path / "fine.pt", model,
                           extra={"train_conf": {"data": {"conf": {"sat_size": 512, "sat_mpp": 0.16}}}})
    assert native_patch(fine) == (512, 0.16)
    assert native_patch(save_checkpoint(tmp_path / "old.pt", model)) == (256, 0.32)  # checkpoints that do not say
    monkeypatch.setenv("PUREACL_WEIGHTS", str(tmp_path))
    (tmp_path / "pureacl_surround.pt").write_bytes(fine.read_bytes())
    assert native_patch(rig="surround") == (512, 0.16)
    with pytest.raises(ValueError, match="unknown rig"):
        native_patch(rig="sideways")


def test_patch_for_warns_when_the_patch_is_not_the_trained_one(tmp_path, caplog):
    from pureacl.model.api import patch_for

    fine = save_checkpoint(tmp_path / "fine.pt", PureACL(SMALL),
                           extra={"train_conf": {"data": {"conf": {"sat_size": 256, "sat_mpp": 0.32}}}})
    with caplog.at_level("WARNING", logger="pureacl.model.api"):
        assert patch_for(fine) == (256, 0.32) and patch_for(fine, sat_size=250) == (250, 0.32)
        assert not caplog.records                          # the trained patch, or within 10 %
        assert patch_for(fine, sat_size=128) == (128, 0.32)  # half the span: the demo's old tiny patch
    assert len(caplog.records) == 1 and "41 m" in caplog.text and "82 m" in caplog.text
    with pytest.raises(ValueError, match=">= 16 px"):
        patch_for(fine, sat_size=8)


@pytest.mark.parametrize("name", ["model_cpu", "model_gpu"])
def test_shipped_configs_build_and_run(build, name):
    from pureacl.config import load_config
    from pureacl.model.backbone import num_parameters

    model = PureACL(load_config(PureACL.default_conf, name)).eval()
    n = num_parameters(model)
    assert (n < 1_000_000) if name == "model_cpu" else (n > 10_000_000)
    b = build.make_batch(W=64, H=32, S=64, seed=9)
    res = localize(model, b["images"], b["cameras"], b["T_cam2body"], b["sat_image"], b["sat_camera"], b["T_init"])
    assert torch.isfinite(res.pose.data).all()


def test_backbone_has_no_train_eval_drift(build):
    """Shared weights see two domains: the default norm must not keep running statistics."""
    model = PureACL(SMALL)
    b = build.make_batch(seed=10)
    x = torch.cat([b["sat_image"], torch.zeros_like(b["sat_image"])], 1)
    model.train()
    model.backbone(torch.rand(2, 6, 64, 64))  # a training pass on other data
    out_train = model.backbone(x)
    model.eval()
    out_eval = model.backbone(x)
    for a, c in zip(out_train, out_eval):
        assert torch.allclose(a.feat, c.feat, atol=1e-6)


def test_unit_channels_equals_f_normalize_values_and_gradients():
    import torch.nn.functional as F

    from pureacl.model.backbone import unit_channels

    x = torch.randn(2, 16, 5, 7, dtype=torch.float64, requires_grad=True)
    x0 = x.detach().clone()
    x0[0, :, 0, 0] = 0.0                       # a zero vector stays zero, as with F.normalize
    assert torch.allclose(unit_channels(x0), F.normalize(x0, dim=1), atol=1e-12)
    w = torch.randn_like(x)
    g1, = torch.autograd.grad((unit_channels(x) * w).sum(), x)
    g2, = torch.autograd.grad((F.normalize(x, dim=1) * w).sum(), x)
    assert torch.allclose(g1, g2, atol=1e-10)


def test_unet_inference_channels_last_equals_the_training_layout():
    from pureacl.model.backbone import UNet

    torch.manual_seed(0)
    net = UNet(6, [8, 16, 16, 16], 2, [8, 4, 2], [8, 8, 8], 2, "group").eval()
    x = torch.randn(1, 6, 64, 96)
    with torch.enable_grad():
        ref = net(x)                      # gradient recording on: the contiguous (training) layout
    with torch.no_grad():
        fast = net(x)                     # inference: channels-last convolutions
    for a, b in zip(ref, fast):
        dense = b.feat.is_contiguous() or b.feat.is_contiguous(memory_format=torch.channels_last)
        assert dense and b.V.shape == a.V.shape
        assert torch.allclose(a.feat, b.feat, atol=1e-5) and torch.allclose(a.V, b.V, atol=1e-5)
        assert torch.allclose(a.O, b.O, atol=1e-5)


def test_satellite_embedding_equals_the_per_pixel_formula():
    """The outer-sum form against T_init^-1 applied to every pixel's map point (float64)."""
    cam = OrthoCamera(torch.stack([OrthoCamera.centred(96, 64, 0.32, 3.0, -7.0).data,
                                   OrthoCamera.centred(96, 64, 0.2, -40.0, 12.5).data]).double())
    T = Pose2(torch.tensor([[1.0, -2.0, 0.7], [-38.0, 10.0, -2.9]], dtype=torch.float64))
    emb = satellite_embedding(cam, T, (64, 96), 150.0, -1.0)
    v, u = torch.meshgrid(torch.arange(64.0), torch.arange(96.0), indexing="ij")
    p2D = torch.stack([u.reshape(-1), v.reshape(-1)], -1).double().expand(2, -1, -1)
    d = T.inv().transform(cam.image2world(p2D))
    dist = d.norm(dim=-1)
    ref = torch.stack([d[..., 0] / dist.clamp(min=1e-6), dist / 150.0, torch.full_like(dist, -1.0)], -2)
    assert emb.shape == (2, 3, 64, 96)
    assert torch.allclose(emb, ref.reshape(2, 3, 64, 96), atol=1e-12)


def test_ground_embedding_is_reused_only_for_the_same_calibration(build):
    model = PureACL(SMALL).eval()
    cams, Tc = build.rig(1, 2, 192, 128)
    with torch.inference_mode():
        a = model._ground_embedding(cams, Tc, 128, 192)
        assert model._ground_embedding(cams, Tc, 128, 192) is a  # same calibration: the kept one
        moved = Pose3(Tc.R, Tc.t + torch.tensor([0.0, 0.0, -0.3]))   # camera 0.3 m higher
        b = model._ground_embedding(cams, moved, 128, 192)
        assert b is not a and torch.equal(b, ground_embedding(cams, moved, 128, 192))
        assert not torch.equal(a, b)
        for i in range(6):  # bounded: a few calibrations kept
            model._ground_embedding(Camera(cams.data * (1 + 0.01 * (i + 1))), Tc, 128, 192)
        assert len(model._ground_emb_cache) <= 8
    with torch.enable_grad():  # training: computed every time, never a kept tensor
        assert model._ground_embedding(cams, Tc, 128, 192) is not a


def test_tracking_uncertainty_model_scales_the_covariance_only_when_asked():
    import numpy as np

    m = PureACL({"uncertainty_tracking": {"enabled": True, "cov_scale": 0.25}}).eval()
    m.cov_scale.fill_(2.0)
    cov_lm = torch.eye(3)[None].repeat(2, 1, 1)       # no basin search: the LM covariance times the scale
    q_wide, q_track = {}, {}
    wide = m.calibrated(cov_lm, None, q_wide)
    track = m.calibrated(cov_lm, None, q_track, tracking=True)
    assert torch.allclose(wide, 2.0 * cov_lm) and torch.allclose(track, 0.25 * cov_lm)
    assert q_wide["tracking_uncertainty"].tolist() == [0.0, 0.0]
    assert q_track["tracking_uncertainty"].tolist() == [1.0, 1.0]
    off = PureACL().eval()          # no tracking model: asking for it changes nothing
    assert torch.allclose(off.calibrated(cov_lm, None, {}, tracking=True), off.cov_scale * cov_lm)
    assert not off.tracking_applies(np.eye(3) * 1e-4) and m.tracking_applies(np.eye(3) * 1e-4)


def test_tracking_model_reports_its_inlier_component(build, shipped_front):
    """The shipped tracking model is a mixture: quality["cov_inlier"] is its inlier component, and cov_map adds
    exactly outlier_weight (1 - p) diag(outlier_cov) to it (the moment-matched covariance fusion's max-mixture
    splits again)."""
    model = load_model(shipped_front).eval()
    u = model.conf["uncertainty_tracking"]
    assert u["enabled"] and u["outlier_weight"] > 0
    b = build.make_batch(W=320, H=96, S=256, seed=5)
    res = localize(model, b["images"], b["cameras"], b["T_cam2body"], b["sat_image"], b["sat_camera"], b["T_init"],
                   tracking=True)
    c_in, p = res.quality["cov_inlier"], res.quality["inlier_prob"]
    out = torch.diag(torch.tensor(u["outlier_cov"], dtype=c_in.dtype))
    expected = c_in + u["outlier_weight"] * (1 - p)[:, None, None] * out
    torch.testing.assert_close(res.cov_map.double(), expected.double())
    assert torch.linalg.eigvalsh(c_in).min() > 0


def test_tracking_yaw_variance_scale():
    """uncertainty_tracking.yaw_var_scale multiplies the tracking model's yaw variance (its cross terms by the
    square root) and leaves the wide model alone."""
    m = PureACL({"uncertainty_tracking": {"enabled": True, "cov_scale": 1.0, "yaw_var_scale": 0.25}}).eval()
    m.cov_scale.fill_(1.0)
    cov_lm = torch.tensor([[[1.0, 0.2, 0.1], [0.2, 2.0, 0.3], [0.1, 0.3, 0.04]]])
    track = m.calibrated(cov_lm, None, {}, tracking=True)
    d = torch.tensor([1.0, 1.0, 0.5])
    torch.testing.assert_close(track, cov_lm * d[:, None] * d[None, :])
    torch.testing.assert_close(m.calibrated(cov_lm, None, {}), cov_lm)

"""The PureACL model: SAFCE features and confidences, VOKD keypoints, multi-camera fusion, RPRB.

Batch keys follow docs/CONTRACTS.md ("A cross-view sample", batched): ``images [B, N, 3, H, W]``,
``cameras`` Camera [B, N], ``T_cam2body`` Pose3 [B, N], ``sat_image [B, 3, S, S]``,
``sat_camera`` OrthoCamera [B], ``T_init`` Pose2 [B] and, for ``loss``/``metrics`` only, ``T_gt``.
"""

from __future__ import annotations

import copy
import math
from collections.abc import Mapping
from typing import Any

import numpy as np
import torch
import torch.nn.functional as F
from torch import nn

from ..config import merge_strict
from ..data.sample import resize_images
from ..geometry import Camera, OrthoCamera, Pose2, Pose3, body_to_plane, pose_errors
from ..geometry.conventions import wrap_angle
from .backbone import UNet, cat_inputs
from .camera_fusion import fuse_levels
from .conf import default_model_conf
from .embedding import ground_embedding, satellite_embedding, satellite_input
from .keypoints import candidate_mask, detect_keypoints, merged_confidence, sample_maps
from .optimizer import (
    BasinResult,
    LevelProblem,
    LMSettings,
    basin_search,
    cov_map_to_body,
    covariance,
    evaluate_cost,
    make_sat_level,
    optimize_level,
    wrap_pose,
)

REQUIRED_KEYS = ("images", "cameras", "T_cam2body", "sat_image", "sat_camera", "T_init")


class PureACL(nn.Module):
    """PureACL with a strict config; see :attr:`default_conf` and docs/CONTRACTS.md "Model API"."""

    # every key with its type and default: pureacl/model/conf.py (ModelConf)
    default_conf: dict[str, Any] = default_model_conf()

    def __init__(self, conf: Mapping[str, Any] | None = None):
        super().__init__()
        self.conf = merge_strict(self.default_conf, conf or {})
        bb, c = self.conf["backbone"], self.conf
        self.num_levels = len(bb["output_strides"])
        self._ground_emb_cache: dict[tuple, torch.Tensor] = {}   # inference only (_calibration_cached)
        heads = c["embedding"]["enabled"] and c["embedding"]["sat_reference"] == "heads"
        self.backbone = UNet(6 if c["embedding"]["enabled"] else 3, bb["encoder_channels"], bb["first_stride"],
                             bb["output_strides"], bb["feature_dims"],
                             2 if c["confidence"]["mode"] == "dual" else 1, bb["norm"], 3 if heads else 0)
        log_lam = torch.full((self.num_levels,), math.log(c["optimizer"]["damping"]))
        if c["optimizer"]["learn_damping"]:
            self.log_damping = nn.Parameter(log_lam)
        else:
            self.register_buffer("log_damping", log_lam)
        # calibration factor of the covariance, fitted on held-out data by pureacl.train
        self.register_buffer("cov_scale", torch.tensor(float(c["cov_scale"])))

    # ------------------------------------------------------------------------------------
    def lm_settings(self) -> LMSettings:
        o = self.conf["optimizer"]
        return LMSettings(o["robust"], o["robust_scale"], o["min_points"], o["early_stop"] and not self.training,
                          o["tol_translation"], o["tol_yaw"], o["backend"])

    def _inputs(self, batch: Mapping[str, Any]):
        missing = [k for k in REQUIRED_KEYS if k not in batch]
        if missing:
            raise KeyError(f"PureACL batch lacks {missing}")
        images = batch["images"]
        if images.dim() != 5:
            raise ValueError(f"images must be [B, N, 3, H, W], got {tuple(images.shape)}")
        dt, dev = images.dtype, images.device
        Tc = batch["T_cam2body"]
        images, cameras = self.fit_images(images, Camera(batch["cameras"].data.to(dev, dt)))
        sat_image, sat_camera = batch["sat_image"].to(dev, dt), OrthoCamera(batch["sat_camera"].data.to(dev, dt))
        if self.training:
            self._record_input(images, sat_image, sat_camera)
        return (images, cameras, Pose3(Tc.R.to(dev, dt), Tc.t.to(dev, dt)), sat_image, sat_camera,
                Pose2(batch["T_init"].data.to(dev, dt)))

    @property
    def image_size(self) -> tuple[int, int] | None:
        """(W, H) of the ground images the model was trained at; None if never recorded."""
        size = self.conf["input"]["image_size"]
        return None if size is None else (int(size[0]), int(size[1]))

    def fit_images(self, images: torch.Tensor, cameras: Camera) -> tuple[torch.Tensor, Camera]:
        """Ground images ``[B, N, 3, H, W]`` of any size resized to :attr:`image_size`, with their
        cameras scaled the same way (pixel-centre convention); unchanged when the sizes agree."""
        size = self.image_size
        H, W = images.shape[-2:]
        if size is None or (W, H) == size:
            return images, cameras
        B, N = images.shape[:2]
        return (resize_images(images.flatten(0, 1), size).reshape(B, N, 3, size[1], size[0]),
                cameras.resize(*size))

    def _record_input(self, images: torch.Tensor, sat_image: torch.Tensor, sat_camera: OrthoCamera) -> None:
        rec = self.conf["input"]
        if rec["image_size"] is None:
            rec["image_size"] = [int(images.shape[-1]), int(images.shape[-2])]
        if rec["sat_size"] is None:
            rec["sat_size"] = int(sat_image.shape[-1])
            # rounded: a float32 camera would record 0.3199999928 for 0.32
            rec["sat_mpp"] = round(float(sat_camera.mpp.reshape(-1)[0]), 6)

    @property
    def prior_free_satellite(self) -> bool:
        """Whether the satellite features depend on the patch alone (no embedding, or ``sat_reference: none``):
        then one patch's :meth:`satellite_levels` serve every prior inside it (``batch["sat_levels"]``)."""
        e = self.conf["embedding"]
        return not e["enabled"] or e["sat_reference"] == "none"

    def extract(self, images, cameras: Camera, T_cam2body: Pose3, sat_image, sat_camera: OrthoCamera,
                T_init: Pose2):
        """SAFCE on the ground images (as ``[B*N, ...]``) and the satellite patch."""
        return self.ground_levels(images, cameras, T_cam2body), self.satellite_levels(sat_image, sat_camera, T_init)

    def ground_levels(self, images, cameras: Camera, T_cam2body: Pose3):
        """SAFCE on the ground images ``[B, N, 3, H, W]`` (as ``[B*N, ...]``), with their embedding."""
        B, N, _, H, W = images.shape
        e = self.conf["embedding"]
        grd_in = images.flatten(0, 1)
        if e["enabled"]:
            grd_in = cat_inputs([grd_in, self._ground_embedding(cameras, T_cam2body, H, W).flatten(0, 1)])
        return self.backbone(grd_in)

    def _ground_embedding(self, cameras: Camera, T_cam2body: Pose3, H: int, W: int) -> torch.Tensor:
        """``[B, N, 3, H, W]`` :func:`ground_embedding`, kept per calibration (:meth:`_calibration_cached`:
        ~3.5 ms per front frame)."""
        e = self.conf["embedding"]
        return self._calibration_cached(("embedding", H, W, e["max_distance"], e["no_ground_value"]), cameras,
                                        T_cam2body, lambda: ground_embedding(cameras, T_cam2body, H, W,
                                                                             e["max_distance"], e["no_ground_value"]))

    def _calibration_cached(self, what: tuple, cameras: Camera, T_cam2body: Pose3, compute) -> torch.Tensor:
        """``compute()``, a tensor that depends on the calibration alone (and on ``what``): without gradients
        the last few are kept, keyed by ``what`` and the exact calibration values (a rig's frames reuse one);
        with gradients it is computed every time."""
        if torch.is_grad_enabled():
            return compute()
        key = (*what, str(cameras.data.device), cameras.data.dtype, torch.is_inference_mode_enabled(),
               *(t.detach().cpu().numpy().tobytes() for t in (cameras.data, T_cam2body.R, T_cam2body.t)))
        cache = self._ground_emb_cache
        if key not in cache:
            if len(cache) >= 8:
                cache.pop(next(iter(cache)))
            cache[key] = compute()
        return cache[key]

    def satellite_levels(self, sat_image, sat_camera: OrthoCamera, T_init: Pose2):
        """SAFCE on the satellite patch ``[B, 3, S, S]``, with its embedding relative to ``T_init``
        (``embedding.sat_reference``; zeros under ``none``)."""
        e = self.conf["embedding"]
        if not e["enabled"]:
            return self.backbone(sat_image)
        if e["sat_reference"] == "none":    # prior-independent satellite branch (same input width)
            emb_s = sat_image.new_zeros(sat_image.shape[0], 3, *sat_image.shape[-2:])
        elif e["sat_reference"] == "heads":  # a prior-free trunk; the prior's embedding at each level's heads
            return self.backbone(torch.cat([sat_image, sat_image.new_zeros(sat_image.shape[0], 3,
                                                                           *sat_image.shape[-2:])], 1),
                                 self._head_embeddings(sat_image, sat_camera, T_init))
        else:
            T_emb = T_init
            if e["sat_reference"] == "area":
                off = torch.as_tensor(e["sat_reference_offset_m"], dtype=T_init.data.dtype, device=T_init.data.device)
                T_emb = Pose2(torch.cat([T_init.data[:, :2] + off, torch.zeros_like(T_init.data[:, 2:])], -1))
            return self.backbone(satellite_input(sat_image, sat_camera, T_emb, e["max_distance"], e["sat_height"]))
        return self.backbone(cat_inputs([sat_image, emb_s]))

    def _head_embeddings(self, sat_image, sat_camera: OrthoCamera, T_init: Pose2) -> list[torch.Tensor]:
        """``[B, 3, h, w]`` satellite embedding relative to ``T_init`` at each output level's resolution."""
        e, S = self.conf["embedding"], sat_image.shape[-1]
        out = []
        for stride in self.backbone.output_strides:
            h, w = -(-sat_image.shape[-2] // stride), -(-S // stride)
            out.append(satellite_embedding(sat_camera.scale(w / S), T_init, (h, w), e["max_distance"],
                                           e["sat_height"]))
        return out

    def _load_from_state_dict(self, state_dict, prefix, local_metadata, strict, missing_keys, unexpected_keys,
                              error_msgs):
        """Weights of a model without the heads' extra input channels load with those channels zero (so the
        model starts as that one with its satellite trunk made prior-free: ``sat_reference: heads``)."""
        extra = self.backbone.head_extra
        for name in ("feat_heads", "conf_heads"):
            for i, conv in enumerate(getattr(self.backbone, name)):
                key = f"{prefix}backbone.{name}.{i}.weight"
                w = state_dict.get(key)
                if extra and w is not None and w.shape[1] == conv.in_channels - extra:
                    state_dict[key] = torch.cat([w, w.new_zeros(w.shape[0], extra, *w.shape[2:])], 1)
        super()._load_from_state_dict(state_dict, prefix, local_metadata, strict, missing_keys, unexpected_keys,
                                      error_msgs)

    def keypoints(self, grd, cameras: Camera, T_cam2body: Pose3, in_size: tuple[int, int]):
        """VOKD on the ``[B*N]`` ground levels -> (merged confidence C, Keypoints)."""
        k = self.conf["keypoints"]
        cams = Camera(cameras.data.flatten(0, 1))
        Tc = Pose3(T_cam2body.R.flatten(0, 1), T_cam2body.t.flatten(0, 1))
        C = merged_confidence([lv.V for lv in grd], [lv.O for lv in grd])
        with torch.no_grad():
            size = tuple(C.shape[-2:])
            mask = self._calibration_cached(("candidates", *in_size, *size, k["max_distance"]), cams, Tc,
                                            lambda: candidate_mask(cams, Tc, in_size, size, k["max_distance"]))
            kp = detect_keypoints(C.detach(), mask, cams, Tc, in_size, k["num_per_camera"], k["patch_size"],
                                  k["mode"])
        return C, kp

    def forward(self, batch: Mapping[str, Any]) -> dict[str, Any]:
        """Localize a batch.

        Returns a dict with ``pose`` Pose2 [B], ``T_levels`` (Pose2 [B] after each level),
        ``T_init``, ``cov_map``/``cov_body`` [B, 3, 3], ``quality`` (dict of [B]), ``keypoints``
        (Keypoints [B*N, K]), ``points_body [B, P, 3]``/``points_valid [B, P]`` (fused), ``C``
        [B*N, h, w], ``ground_levels``/``sat_levels`` (LevelOutput lists) and ``problems``.
        """
        images, cams, Tc, sat_image, sat_cam, T_init = self._inputs(batch)
        B, N, _, H, W = images.shape
        sat = batch.get("sat_levels")
        if sat is None:
            grd, sat = self.extract(images, cams, Tc, sat_image, sat_cam, T_init)
        elif not self.prior_free_satellite:
            raise ValueError("sat_levels of an earlier patch need a prior-free satellite branch "
                             "(embedding.sat_reference: none)")
        else:
            grd = self.ground_levels(images, cams, Tc)
        C, kp = self.keypoints(grd, cams, Tc, (H, W))
        p3D, valid, fused = fuse_levels(grd, kp, cams, Tc, (H, W), self.conf["fusion"]["mode"])
        o = self.conf["optimizer"]
        problems = []
        for lv, g in zip(sat, fused):
            cam_l = sat_cam.scale(lv.feat.shape[-1] / sat_image.shape[-1])
            problems.append(LevelProblem(p3D, valid, g.f, g.V * g.O,
                                         make_sat_level(lv.feat, lv.V, lv.O, cam_l, o["grad_mode"], o["backend"])))
        st = self.lm_settings()
        iters = o["train_iterations"] if self.training else o["iterations"]
        T, T_levels = T_init.data, []
        its = torch.zeros(B, dtype=torch.long, device=images.device)
        basin = self.basin(problems[o["basin"]["level"]], T, st) if o["basin"]["enabled"] and not self.training \
            else None
        if basin is not None and o["basin"]["start"] == "best":
            T = basin.T_best
        for i, prob in enumerate(problems):
            if o["detach_between_levels"]:
                T = T.detach()
            T, n_it, converged = optimize_level(prob, T, iters, self.log_damping[i].exp(), st)
            its = its + n_it
            T_levels.append(Pose2(wrap_pose(T)))
        cov_lm, cost, num = covariance(problems[-1], T, st)
        pose = T_levels[-1]
        quality = {"cost": cost, "num_points": num, "iterations": its, "converged": converged,
                   "init_shift_m": (T[:, :2] - T_init.data[:, :2]).norm(dim=-1)}   # how far the LM moved
        if basin is not None:                                # how far the LM left the best basin's grid pose
            quality["basin_shift_m"] = (T[:, :2] - basin.T_best[:, :2]).norm(dim=-1)
        cov_map = self.calibrated(cov_lm, basin, quality, bool(batch.get("tracking", False)))
        return {
            "T_init": T_init, "T_levels": T_levels, "pose": pose,
            "cov_map": cov_map, "cov_body": cov_map_to_body(cov_map, pose.yaw), "basin": basin,
            "quality": quality,
            "keypoints": kp, "points_body": p3D, "points_valid": valid, "fused": fused, "C": C,
            "ground_levels": grd, "sat_levels": sat, "problems": problems,
        }

    def basin(self, problem: LevelProblem, T: torch.Tensor, st: LMSettings) -> BasinResult:
        """The coarsest level's dense search around ``T [B, 3]`` (``optimizer.basin``)."""
        b = self.conf["optimizer"]["basin"]
        return basin_search(problem, T, st, b["xy_m"], b["xy_step_m"], math.radians(b["yaw_deg"]),
                            math.radians(b["yaw_step_deg"]), b["sep_m"], math.radians(b["sep_deg"]),
                            b["temperature"], b["max_points"])

    def tracking_applies(self, prior_cov: np.ndarray | torch.Tensor | None) -> bool:
        """Whether the tracking uncertainty model (``conf.uncertainty_tracking``) applies to a prior with map-axes
        covariance ``prior_cov`` [3, 3] (x, y, yaw): it is enabled, and the prior's largest position std and its
        yaw std are within half of the ranges it was fitted for."""
        t = self.conf["uncertainty_tracking"]
        if not t["enabled"] or prior_cov is None:
            return False
        P = np.asarray(prior_cov, dtype=np.float64).reshape(3, 3)
        if not np.isfinite(P).all():
            return False
        sd_xy = math.sqrt(max(float(np.linalg.eigvalsh(0.5 * (P[:2, :2] + P[:2, :2].T)).max()), 0.0))
        sd_yaw = math.sqrt(max(float(P[2, 2]), 0.0))
        lat, lon, yaw_deg = t["prior_ranges"]
        return sd_xy <= 0.5 * min(lat, lon) and sd_yaw <= 0.5 * math.radians(yaw_deg)

    def calibrated(self, cov_lm: torch.Tensor, basin: BasinResult | None, quality: dict[str, torch.Tensor],
                   tracking: bool = False) -> torch.Tensor:
        """``cov_map [B, 3, 3]`` of :meth:`_calibrated`, the tracking model's ``yaw_var_scale`` applied."""
        cov = self._calibrated(cov_lm, basin, quality, tracking)
        s = float(self.conf["uncertainty_tracking"]["yaw_var_scale"])
        if not (quality["tracking_uncertainty"].any() and s != 1.0):
            return cov
        d = torch.tensor([1.0, 1.0, math.sqrt(s)], dtype=cov.dtype, device=cov.device)
        if "cov_inlier" in quality:
            quality["cov_inlier"] = quality["cov_inlier"] * d[:, None] * d[None, :]
        return cov * d[:, None] * d[None, :]

    def _calibrated(self, cov_lm: torch.Tensor, basin: BasinResult | None, quality: dict[str, torch.Tensor],
                    tracking: bool = False) -> torch.Tensor:
        """``cov_map [B, 3, 3]`` of the uncertainty model (``conf.uncertainty``, or with ``tracking`` and an enabled
        ``conf.uncertainty_tracking`` that one); adds the quality features of :data:`INLIER_FEATURES`, where an
        inlier model is fitted ``inlier_prob``, and ``tracking_uncertainty`` (1: the tracking model was used).
        With an outlier term, the result is the moment-matched covariance of a two-component mixture: the inlier
        component (``quality["cov_inlier"]``, weight p) and the outlier one (its covariance plus
        ``outlier_weight * outlier_cov``, weight 1 - p)."""
        tracking = bool(tracking and self.conf["uncertainty_tracking"]["enabled"])
        u = self.conf["uncertainty_tracking"] if tracking else self.conf["uncertainty"]
        scale = float(u["cov_scale"]) if tracking else self.cov_scale
        quality["tracking_uncertainty"] = torch.full((cov_lm.shape[0],), float(tracking), device=cov_lm.device)
        cov = cov_lm * scale
        quality["lm_sigma_m"] = cov_lm[:, 0, 0].add(cov_lm[:, 1, 1]).clamp(min=0).sqrt()
        quality["lm_cov"] = cov  # [B, 3, 3] cov_scale * Sigma_LM, for the calibration
        if basin is None:
            return cov
        quality["basin_margin"] = basin.margin
        quality["basin_sigma_m"] = basin.cov[:, 0, 0].add(basin.cov[:, 1, 1]).clamp(min=0).sqrt()
        quality["basin_cov"] = basin.cov.to(cov)  # [B, 3, 3]
        finite = torch.isfinite(cov).flatten(1).all(1)[:, None, None]
        if u["basin_weight"] > 0:
            cov = torch.where(finite, cov + u["basin_weight"] * basin.cov.to(cov), cov)
        x = inlier_features(quality, u["inlier_features"] or INLIER_FEATURES) \
            if u["inlier_coef"] or u["scale_coef"] else None
        if u["scale_coef"]:      # the per-frame scale of the heteroscedastic form
            coef = torch.as_tensor(u["scale_coef"], dtype=x.dtype, device=x.device)
            scale = torch.exp((x @ coef + u["scale_bias"]).clamp(-40, 40)).to(cov)
            quality["cov_inflation"] = scale
            cov = torch.where(finite, cov * scale[:, None, None], cov)
        if u["inlier_coef"]:
            coef = torch.as_tensor(u["inlier_coef"], dtype=x.dtype, device=x.device)
            p = torch.sigmoid(x @ coef + u["inlier_bias"])
            quality["inlier_prob"] = p
            if u["outlier_weight"] > 0:
                quality["cov_inlier"] = cov  # [B, 3, 3] the mixture's inlier component (fusion: max-mixture)
                out = torch.diag(torch.as_tensor(u["outlier_cov"], dtype=cov.dtype, device=cov.device))
                cov = torch.where(finite, cov + u["outlier_weight"] * (1 - p.to(cov))[:, None, None] * out, cov)
        return cov

    # ------------------------------------------------------------------------------------
    def loss(self, pred: Mapping[str, Any], batch: Mapping[str, Any]) -> dict[str, torch.Tensor]:
        """Per-sample losses ``[B]``: ``reproj/<l>``, ``pab/<l>``, ``reproj``, ``pab`` and ``total``.

        ``reproj/<l>``: mean distance in metres between the fused keypoints' map positions under
        the level-l estimate and under ``T_gt``. ``pab/<l>``: ``log(1 + exp(alpha (1 - C_init / C_gt)))``.
        With ``loss.yaw_lever_m`` > 0 also ``yaw/<l>`` = ``yaw_lever_m * |yaw_l - yaw_gt|`` (metres a
        point at that range moves) and ``yaw``, added to ``total`` with the reprojection weight.
        """
        lc = self.conf["loss"]
        T_init = pred["T_init"].data
        T_gt = batch["T_gt"].data.to(T_init.device, T_init.dtype)
        st = self.lm_settings()
        out: dict[str, torch.Tensor] = {}
        for i, (prob, T_l) in enumerate(zip(pred["problems"], pred["T_levels"])):
            out[f"reproj/{i}"] = reprojection_error(prob.p3D_body, prob.valid, T_l, Pose2(T_gt))
            c_init, _ = evaluate_cost(prob, T_init, st)
            c_gt, _ = evaluate_cost(prob, T_gt, st)
            out[f"pab/{i}"] = F.softplus(lc["pab_alpha"] * (1 - c_init / c_gt.clamp(min=1e-9)))
        L = len(pred["problems"])
        out["reproj"] = sum(out[f"reproj/{i}"] for i in range(L))
        out["pab"] = sum(out[f"pab/{i}"] for i in range(L))
        out["total"] = lc["reproj_weight"] * out["reproj"] + lc["pab_weight"] * out["pab"]
        if lc["contrast_weight"] > 0:
            T_wrong = wrong_poses(T_gt, lc["contrast_poses"], lc["contrast_min_m"], lc["contrast_max_m"],
                                  math.radians(lc["contrast_yaw_deg"]))
            for i, prob in enumerate(pred["problems"]):
                c_gt, _ = evaluate_cost(prob, T_gt, st)
                c_k = torch.stack([evaluate_cost(prob, T_k, st)[0] for T_k in T_wrong], -1)
                out[f"contrast/{i}"] = F.softplus(lc["pab_alpha"] * (1 - c_k / c_gt.clamp(min=1e-9)[:, None])).mean(-1)
            out["contrast"] = sum(out[f"contrast/{i}"] for i in range(L))
            out["total"] = out["total"] + lc["contrast_weight"] * out["contrast"]
        if lc["nce_weight"] > 0:
            for i, prob in enumerate(pred["problems"]):
                out[f"nce/{i}"] = descriptor_nce(prob, T_gt, lc["nce_points"], lc["nce_temperature"],
                                                 lc["nce_min_sep_m"])
            out["nce"] = sum(out[f"nce/{i}"] for i in range(L))
            out["total"] = out["total"] + lc["nce_weight"] * out["nce"]
        if lc["ground_weight"] > 0 and "ground_mask" in batch:
            out["ground"] = ground_loss(pred["ground_levels"], batch["ground_mask"])
            out["total"] = out["total"] + lc["ground_weight"] * out["ground"]
        if lc["yaw_lever_m"] > 0:
            for i, T_l in enumerate(pred["T_levels"]):
                out[f"yaw/{i}"] = lc["yaw_lever_m"] * wrap_angle(T_l.data[..., 2] - T_gt[..., 2]).abs()
            out["yaw"] = sum(out[f"yaw/{i}"] for i in range(L))
            out["total"] = out["total"] + lc["reproj_weight"] * out["yaw"]
        return out

    @torch.no_grad()
    def metrics(self, pred: Mapping[str, Any], batch: Mapping[str, Any]) -> dict[str, torch.Tensor]:
        """Per-sample absolute errors ``[B]``: ``lon_m``, ``lat_m``, ``t_m``, ``yaw_deg`` (final) and
        ``init_lon_m``, ``init_lat_m``, ``init_t_m``, ``init_yaw_deg``."""
        T_gt = Pose2(batch["T_gt"].data.to(pred["pose"].data))
        out = {}
        for prefix, T in (("", pred["pose"]), ("init_", pred["T_init"])):
            e = pose_errors(T, T_gt)
            out[prefix + "lon_m"] = e["longitudinal"].abs()
            out[prefix + "lat_m"] = e["lateral"].abs()
            out[prefix + "t_m"] = e["translation"]
            out[prefix + "yaw_deg"] = torch.rad2deg(e["yaw"].abs())
        return out


def reprojection_error(p3D_body: torch.Tensor, valid: torch.Tensor, T_est: Pose2, T_gt: Pose2) -> torch.Tensor:
    """Mean map-frame distance ``[B]`` of valid points ``p3D_body [B, P, 3]`` under two poses [B]."""
    p = body_to_plane(p3D_body)
    d = (T_est.transform(p) - T_gt.transform(p)).norm(dim=-1)
    m = valid.to(d.dtype)
    return (d * m).sum(-1) / m.sum(-1).clamp(min=1)


def _lg(x: torch.Tensor, floor: float) -> torch.Tensor:
    x = x.to(torch.float64)
    return torch.where(torch.isfinite(x), x, torch.full_like(x, 1e6)).clamp(min=floor).log()


# per-frame quality features an inlier model can use, by name: [B] float64 from a quality dict
INLIER_FEATURE_FNS = {
    "log_cost": lambda q: _lg(q["cost"], 1e-6),
    "log_basin_margin": lambda q: _lg(q["basin_margin"], 1e-3),
    "log_basin_sigma": lambda q: _lg(q["basin_sigma_m"], 1e-3),
    "log_lm_sigma": lambda q: _lg(q["lm_sigma_m"], 1e-4),
    "log_points": lambda q: _lg(q["num_points"].to(torch.float64), 1.0),
    "converged": lambda q: q["converged"].to(torch.float64),
    "log_init_shift": lambda q: _lg(q["init_shift_m"], 1e-2),
    "log_basin_shift": lambda q: _lg(q["basin_shift_m"], 1e-2),
    "log_yaw_sigma": lambda q: _lg(q["lm_cov"][:, 2, 2].clamp(min=0).sqrt(), 1e-5),
    "log_basin_yaw_sigma": lambda q: _lg(q["basin_cov"][:, 2, 2].clamp(min=0).sqrt(), 1e-5),
    "log_basin_aniso": lambda q: _lg(_aniso(q["basin_cov"]), 1.0),
}
# the features of a checkpoint whose conf.uncertainty.inlier_features is empty (the first inlier model)
INLIER_FEATURES = ("log_cost", "log_basin_margin", "log_basin_sigma", "log_lm_sigma", "log_points", "converged")


def _aniso(cov: torch.Tensor) -> torch.Tensor:
    """[B] ratio of the larger to the smaller position eigenvalue of ``cov [B, 3, 3]``."""
    ev = torch.linalg.eigvalsh(cov[:, :2, :2].to(torch.float64)).clamp(min=1e-12)
    return ev[:, 1] / ev[:, 0]


def inlier_features(quality: Mapping[str, torch.Tensor], names=INLIER_FEATURES) -> torch.Tensor:
    """``[B, F]`` the named features (:data:`INLIER_FEATURE_FNS`) from a quality dict (basin entries needed)."""
    unknown = [n for n in names if n not in INLIER_FEATURE_FNS]
    if unknown:
        raise ValueError(f"unknown inlier features {unknown}; known: {sorted(INLIER_FEATURE_FNS)}")
    return torch.stack([INLIER_FEATURE_FNS[n](quality) for n in names], -1)


def wrong_poses(T_gt: torch.Tensor, K: int, min_m: float, max_m: float, max_yaw: float) -> list[torch.Tensor]:
    """``K`` poses ``[B, 3]`` around ``T_gt [B, 3]``: translated min_m..max_m in a random direction,
    rotated uniformly within +-max_yaw (no gradient; a fresh draw per call)."""
    B = T_gt.shape[0]
    out = []
    for _ in range(K):
        r = min_m + (max_m - min_m) * torch.rand(B, device=T_gt.device, dtype=T_gt.dtype)
        a = 2 * math.pi * torch.rand(B, device=T_gt.device, dtype=T_gt.dtype)
        dyaw = (2 * torch.rand(B, device=T_gt.device, dtype=T_gt.dtype) - 1) * max_yaw
        out.append(T_gt.detach() + torch.stack([r * torch.cos(a), r * torch.sin(a), dyaw], -1))
    return out


def descriptor_nce(problem: LevelProblem, T_gt: torch.Tensor, num_points: int, temperature: float,
                   min_sep_m: float) -> torch.Tensor:
    """Per-sample ``[B]`` symmetric InfoNCE between the ground keypoints' features ``f_grd [B, P, D]``
    and the satellite features at their map positions under ``T_gt [B, 3]``.

    Up to ``num_points`` valid keypoints per sample (drawn at random) form the candidates; the
    positive of a keypoint is its own true position, the negatives are the other keypoints' positions
    at least ``min_sep_m`` away on the map. Samples with fewer than two such points give 0.
    """
    sat = problem.sat
    p_map = Pose2(T_gt).transform(body_to_plane(problem.p3D_body))          # [B, P, 2]
    p2D = sat.camera.world2image(p_map)
    f_sat = sample_maps(sat.maps[:, :sat.dim], p2D, padding="zeros")         # [B, P, D]
    ok = problem.valid & sat.camera.in_image(p2D)
    out = []
    for b in range(p2D.shape[0]):
        idx = ok[b].nonzero().squeeze(-1)
        if idx.numel() < 2:
            out.append(f_sat.new_zeros(()))
            continue
        idx = idx[torch.randperm(idx.numel(), device=idx.device)[:num_points]]
        g, s = problem.f_grd[b, idx], f_sat[b, idx]                           # [M, D]
        logits = g @ s.T / temperature
        near = torch.cdist(p_map[b, idx], p_map[b, idx]) < min_sep_m
        eye = torch.eye(idx.numel(), dtype=torch.bool, device=idx.device)
        logits = logits.masked_fill(near & ~eye, float("-inf"))
        target = torch.arange(idx.numel(), device=idx.device)
        out.append(0.5 * (F.cross_entropy(logits, target) + F.cross_entropy(logits.T, target)))
    return torch.stack(out)


def ground_loss(levels, ground_mask: torch.Tensor) -> torch.Tensor:
    """Per-sample ``[B]`` mean over levels of the BCE of the on-ground confidence O ``[B*N, h, w]``
    against ``ground_mask`` int8 ``[B, N, H, W]`` (1 ground, 0 not, -1 unknown: ignored)."""
    B = ground_mask.shape[0]
    m = ground_mask.flatten(0, 1).unsqueeze(1).float()
    total = 0
    for lv in levels:
        t = F.interpolate(m.to(lv.O.device), size=lv.O.shape[-2:], mode="nearest").squeeze(1)
        known = (t >= 0).to(lv.O.dtype)
        bce = F.binary_cross_entropy(lv.O.clamp(1e-4, 1 - 1e-4), t.clamp(min=0).to(lv.O.dtype), reduction="none")
        per = (bce * known).flatten(1).sum(-1) / known.flatten(1).sum(-1).clamp(min=1)
        total = total + per.view(B, -1).mean(-1)
    return total / len(levels)


def build_model(conf: Mapping[str, Any] | None = None) -> PureACL:
    """A fresh model from a (partial) config."""
    return PureACL(copy.deepcopy(dict(conf or {})))

"""Evaluation studies: the metric table with baselines, ablations, convergence range,
covariance calibration and the confidence-map figure.

Each study is an importable function of a model (or checkpoint) and a dataset description;
``pureacl eval`` is a thin shell over them.
"""

from __future__ import annotations

import copy
from collections.abc import Mapping, Sequence
from pathlib import Path
from typing import Any

import numpy as np
import torch
from matplotlib.figure import Figure
from PIL import Image

from ..config import merge_strict, structured
from ..data.sample import DEFAULT_RANGES, OffsetRanges, collate
from ..model import PureACL, localize, plot_confidence, read_checkpoint
from ..model.api import RIGS, model_from_checkpoint, training_data
from ..model.pureacl import INLIER_FEATURE_FNS, INLIER_FEATURES, inlier_features
from ..paths import weights_dir
from .baseline import baseline_fn
from .calibration import (
    auroc,
    calibration_report,
    fit_covariance_hetero,
    fit_covariance_mix,
    fit_logistic,
    fit_scale,
    map_errors,
    nees,
    outlier_covariance,
    plot_calibration,
    reliability,
)
from .components import build_dataset
from .conf import EvalConf
from .evaluate import FrameResults, frame_subset, initial_results, run_baseline, run_model, seed_everything

INLIER_RADIUS_M = 1.0  # a PureACL fix is an inlier within this position error

# keys, types and comments in pureacl.train.conf.EvalConf (its "baseline" section: BaselineConf, the
# defaults of DEFAULT_BASELINE_CONF)
DEFAULT_EVAL_CONF = structured(EvalConf)

# name -> (model conf override, dataset conf override, needs a checkpoint trained with it)
ABLATIONS: dict[str, tuple[dict, dict, bool]] = {
    "full": ({}, {}, False),
    "single_confidence": ({"confidence": {"mode": "single"}}, {}, True),
    "no_embedding": ({"embedding": {"enabled": False}}, {}, True),
    "kp_uniform": ({"keypoints": {"mode": "uniform"}}, {}, False),
    "kp_random": ({"keypoints": {"mode": "random"}}, {}, False),
    "fusion_mean": ({"fusion": {"mode": "mean"}}, {}, False),
    "cams_1": ({}, {"cameras": ["FL"]}, False),
    "cams_front_rear": ({}, {"cameras": ["FL", "RR"]}, False),
    "cams_sides": ({}, {"cameras": ["SL", "SR"]}, False),
    "cams_4": ({}, {"cameras": ["FL", "RR", "SL", "SR"]}, False),
}
CAMERA_ABLATIONS = ("cams_1", "cams_front_rear", "cams_sides", "cams_4")


# ---------------------------------------------------------------------------------------------
# model and data


def checkpoint_for(checkpoint: str | Path | None, rig: str) -> Path:
    """The given checkpoint, or the shipped weights of ``rig``."""
    if checkpoint is not None:
        return Path(checkpoint)
    path = weights_dir() / RIGS[rig]
    if not path.exists():
        raise FileNotFoundError(f"no shipped weights at {path}; pass --checkpoint")
    return path


def load_for_eval(path: str | Path, model_override: Mapping[str, Any] | None = None) -> tuple[PureACL, dict]:
    """Model (eval mode, with its input contract) and the checkpoint's ``extra``; ``model_override``
    switches inference options."""
    ckpt = read_checkpoint(path)
    return model_from_checkpoint(ckpt, model_override), dict(ckpt.get("extra") or {})


def training_data_conf(extra: Mapping[str, Any]) -> dict:
    """The dataset conf the model was trained with (image size, patch size, splits...), minus offsets and
    the frame of the labels (evaluation is against the world pose unless ``data.truth`` says otherwise)."""
    data = dict(training_data(extra).get("conf") or {})
    for k in ("offset_ranges", "seed", "truth"):
        data.pop(k, None)
    return data


def eval_dataset(root: str | Path, layout: str, split: str, extra: Mapping[str, Any], conf: Mapping[str, Any],
                 overrides: Mapping[str, Any] | None = None, max_frames: int | None = None):
    """The split, loaded as the model was trained, with frozen (or seeded) initial offsets."""
    data_conf = {**training_data_conf(extra), **dict(conf["data"]), "seed": int(conf["offset_seed"]),
                 **dict(overrides or {})}
    if layout == "kitti":
        data_conf.pop("cameras", None)
    ds = build_dataset({"layout": layout, "root": str(root), "conf": data_conf}, split)
    return frame_subset(ds, max_frames if max_frames is not None else (conf["max_frames"] or None))


# ---------------------------------------------------------------------------------------------
# the table


def evaluate_methods(model: PureACL, dataset, conf: Mapping[str, Any], desc: str = "PureACL"
                     ) -> tuple[dict[str, FrameResults], dict[str, Any]]:
    """PureACL and (optionally) the baselines on the same frames.

    Returns:
        per-method :class:`FrameResults` and the JSON-ready tables (PureACL at the top level,
        ``baselines`` beside it).
    """
    seed_everything(int(conf["seed"]))
    res = {"PureACL": run_model(model, dataset, int(conf["batch_size"]), conf["progress"], desc)}
    res["initial pose"] = initial_results(res["PureACL"])
    if conf["baselines"]:
        res["IPM + NCC"] = run_baseline(baseline_fn(conf["baseline"]), dataset, conf["progress"], "IPM+NCC")
    table = res["PureACL"].table()
    table["baselines"] = {k: v.table() for k, v in res.items() if k != "PureACL"}
    return res, table


def strip_timing(table: Mapping[str, Any]) -> dict:
    """A table without wall-time fields (the part that must repeat exactly)."""
    return {k: (strip_timing(v) if isinstance(v, Mapping) else v) for k, v in table.items()
            if k != "seconds_per_frame"}


# ---------------------------------------------------------------------------------------------
# ablations


def run_ablation(name: str, checkpoint: Path, root, layout: str, split: str, conf: Mapping[str, Any],
                 trained: Mapping[str, str] | None = None) -> dict[str, Any]:
    """The metric table of one ablation variant.

    Inference-time switches (keypoints, fusion, cameras) run on ``checkpoint``; architectural
    variants (``single_confidence``, ``no_embedding``) need their own trained checkpoint in
    ``trained[name]``.
    """
    if name not in ABLATIONS:
        raise ValueError(f"unknown ablation {name!r}; choose from {sorted(ABLATIONS)} or all")
    model_o, data_o, needs_training = ABLATIONS[name]
    if name in CAMERA_ABLATIONS and layout != "ford":
        raise ValueError(f"ablation {name} needs the multi-camera (ford) layout")
    path = Path(trained[name]) if trained and name in trained else checkpoint
    if needs_training and not (trained and name in trained):
        ckpt_conf = read_checkpoint(path)["conf"]
        if merge_strict(ckpt_conf, model_o) != ckpt_conf:
            raise ValueError(f"ablation {name} changes the architecture: train a variant with "
                             f"`pureacl train ... model.{_flat(model_o)}` and pass it with --ablation-checkpoint")
        model_o = {}
    model, extra = load_for_eval(path, {} if needs_training else model_o)
    ds = eval_dataset(root, layout, split, extra, conf, data_o)
    _, table = evaluate_methods(model, ds, {**conf, "baselines": False}, desc=name)
    table.pop("baselines", None)
    table["variant"] = {"model": model_o, "data": data_o, "checkpoint": str(path)}
    return table


def _flat(d: Mapping[str, Any], prefix: str = "") -> str:
    k, v = next(iter(d.items()))
    return _flat(v, f"{prefix}{k}.") if isinstance(v, Mapping) else f"{prefix}{k}={v}"


def ablation_names(layout: str, trained: Mapping[str, str] | None) -> list[str]:
    """Every variant that can run: camera ablations on ford, architectural ones when trained."""
    names = []
    for n, (_, _, needs) in ABLATIONS.items():
        if n in CAMERA_ABLATIONS and layout != "ford":
            continue
        if needs and not (trained and n in trained):
            continue
        names.append(n)
    return names


# ---------------------------------------------------------------------------------------------
# convergence range


def convergence_study(model: PureACL, extra, root, layout: str, split: str, conf: Mapping[str, Any],
                      path: str | Path | None = None) -> dict[str, Any]:
    """Median errors of PureACL (and the initial pose) as the initial translation / yaw noise grows.

    The satellite patch is cut at ``convergence.sat_size`` px so that it stays inside the
    per-frame tiles for the largest offset; the frozen offset fractions scale with the ranges.
    """
    c = conf["convergence"]
    runs = [("translation", float(t), float(c["fixed_yaw_deg"])) for t in c["translation_m"]]
    runs += [("yaw", float(c["fixed_translation_m"]), float(y)) for y in c["yaw_deg"]]
    out: dict[str, Any] = {"translation": [], "yaw": [], "sat_size": int(c["sat_size"])}
    for kind, t, y in runs:
        o = {"offset_ranges": {"lateral": t, "longitudinal": t, "yaw_deg": y}, "sat_size": int(c["sat_size"])}
        ds = eval_dataset(root, layout, split, extra, conf, o)
        res, table = evaluate_methods(model, ds, {**conf, "baselines": False}, desc=f"{kind} ±{t:g} m ±{y:g}°")
        init = table["baselines"]["initial pose"]
        out[kind].append({"translation_m": t, "yaw_deg": y, "pureacl": strip_timing(table | {"baselines": {}}),
                          "initial": strip_timing(init)})
    if path is not None:
        plot_convergence(out, path)
    return out


def plot_convergence(study: Mapping[str, Any], path: str | Path) -> Figure:
    fig = Figure(figsize=(10, 3.4), dpi=90)
    axes = fig.subplots(1, 3)
    for kind, ls in (("translation", "-o"), ("yaw", "--s")):
        rows = study[kind]
        x = [r["translation_m"] if kind == "translation" else r["yaw_deg"] for r in rows]
        for ax, axis in zip(axes, ("lateral", "longitudinal", "yaw")):
            ax.plot(x, [r["pureacl"][axis]["median"] for r in rows], ls, label=f"PureACL vs {kind} noise")
    for ax, axis, unit in zip(axes, ("lateral", "longitudinal", "yaw"), ("m", "m", "deg")):
        ax.set_title(f"median {axis} error ({unit})", fontsize=9)
        ax.set_xlabel("initial noise: translation (m) or yaw (deg)")
        ax.grid(alpha=0.3)
    axes[0].legend(fontsize=7)
    fig.tight_layout()
    fig.savefig(path)
    return fig


# ---------------------------------------------------------------------------------------------
# covariance calibration


def calibrate(model: PureACL, val_ds, test_ds, conf: Mapping[str, Any], path: str | Path | None = None,
              target: str = "wide") -> dict[str, Any]:
    """Fit the uncertainty on ``val_ds``, report it on ``test_ds`` (the one calibration step).

    Without the basin search: the covariance scale only (:func:`fit_scale`). With it
    (``optimizer.basin.enabled``): the inlier model (:func:`fit_logistic`, "position error <= 1 m" over
    :data:`INLIER_FEATURES`) and the covariance of ``conf.uncertainty_form``: a per-frame scale from the same
    features, the basin's spread and the outlier term by maximum likelihood (``hetero``,
    :func:`fit_covariance_hetero`), or one scale with the basin and outlier weights (``mix``,
    :func:`fit_covariance_mix`). The model is updated in place (``cov_scale`` and
    ``conf.uncertainty``); the caller decides whether to save it.

    ``target="tracking"``: the same fit, for priors as close as tracking gives them (the splits' offsets, e.g.
    ``data.offset_ranges={lateral: 1.0, longitudinal: 1.0, yaw_deg: 2.0}``), stored as
    ``conf.uncertainty_tracking`` (enabled, with its ``cov_scale`` and those ``prior_ranges``) and reported on
    ``test_ds`` with it; ``cov_scale`` and ``conf.uncertainty`` are left as they were.
    """
    if target not in ("wide", "tracking"):
        raise ValueError(f"calibration target {target!r}: wide or tracking")
    saved = float(model.cov_scale), copy.deepcopy(dict(model.conf["uncertainty"]))
    current = float(model.cov_scale)
    seed_everything(int(conf["seed"]))
    val = run_model(model, val_ds, int(conf["batch_size"]), conf["progress"], "calibration (val)")
    e_val = map_errors(val.T_est, val.T_gt)
    out: dict[str, Any] = {"cov_scale_before": current}
    if "basin_cov" not in val.quality:
        nees_val = nees(e_val, val.cov_map)
        k = fit_scale(nees_val)
        model.cov_scale.fill_(current * k)
        out.update({"fitted_factor": k, "cov_scale": current * k, "val": calibration_report(nees_val / k)})
    else:
        names = list(conf["inlier_features"] or INLIER_FEATURES)
        X = inlier_features({n: torch.as_tensor(v) for n, v in val.quality.items()}, names).numpy()
        err_val = e_val[:, :2].norm(dim=-1).numpy()
        inlier = err_val <= INLIER_RADIUS_M
        coef, bias = fit_logistic(X, inlier)
        p = 1 / (1 + np.exp(-np.clip(X @ coef + bias, -30, 30)))
        out_cov = outlier_covariance(e_val[~torch.as_tensor(inlier)])
        cov_out = torch.as_tensor((1 - p)[:, None, None] * np.diag(out_cov)[None])
        lm_cov, basin_cov = torch.as_tensor(val.quality["lm_cov"]), torch.as_tensor(val.quality["basin_cov"])
        inlier_model = {"outlier_cov": [float(v) for v in out_cov], "inlier_coef": [float(v) for v in coef],
                        "inlier_bias": float(bias), "inlier_features": names}
        if conf["uncertainty_form"] == "hetero":
            fit = fit_covariance_hetero(e_val, lm_cov, basin_cov, X, cov_out)
            k, b, c = 1.0, fit["b"], fit["c"]
            scale = {"scale_coef": fit["coef"], "scale_bias": fit["bias"]}
            out.update({"form": "hetero", "scale_model": scale, "hetero_table": fit["table"]})
        else:
            k, b, c, table = fit_covariance_mix(e_val, lm_cov, basin_cov, cov_out)
            scale = {"scale_coef": [], "scale_bias": 0.0}
            out.update({"form": "mix", "mix_table": table})
        model.cov_scale.fill_(current * k)
        model.conf["uncertainty"] = {"basin_weight": float(k * b), "outlier_weight": float(k * c), **inlier_model,
                                     **scale}
        out.update({"fitted_factor": k, "cov_scale": current * k, "basin_weight": float(k * b),
                    "outlier_weight": float(k * c), "outlier_cov": [float(v) for v in out_cov],
                    "inlier_model": {"features": names, "coef": [float(v) for v in coef],
                                     "bias": float(bias), "val_inliers": float(inlier.mean()),
                                     "val_auroc_error_gt_1m": auroc(1 - p, ~inlier)}})
    test = run_model(model, test_ds, int(conf["batch_size"]), conf["progress"], "calibration (test)")
    e_test = map_errors(test.T_est, test.T_gt)
    nees_test = nees(e_test, test.cov_map)
    err_m = e_test[:, :2].norm(dim=-1).numpy()
    sigma_m = test.cov_map[:, 0, 0].add(test.cov_map[:, 1, 1]).clamp(min=0).sqrt().numpy()
    out["test"] = calibration_report(nees_test)
    if "basin_weight" not in out:  # one scale: the test split before it is the same NEES times k
        out["test_uncalibrated"] = calibration_report(nees_test * out["fitted_factor"])
    out["test"]["mean_nees_capped"] = float(np.minimum(nees_test, 1e3).mean())
    out["reliability"] = reliability(sigma_m, err_m)
    if "inlier_prob" in test.quality:
        p = np.asarray(test.quality["inlier_prob"], np.float64)
        out["test"]["auroc_error_gt_1m"] = auroc(1 - p, err_m > INLIER_RADIUS_M)
        out["test"]["frames_error_gt_1m"] = int((err_m > INLIER_RADIUS_M).sum())
    if target == "tracking":
        ranges = OffsetRanges.from_conf({"lateral": DEFAULT_RANGES.lateral, "longitudinal": DEFAULT_RANGES.longitudinal,
                                          "yaw_deg": DEFAULT_RANGES.yaw_deg,
                                          **dict(conf["data"].get("offset_ranges") or {})})
        model.conf["uncertainty_tracking"] = {**dict(model.conf["uncertainty"]), "enabled": True,
                                              "cov_scale": float(model.cov_scale),
                                              "prior_ranges": [ranges.lateral, ranges.longitudinal, ranges.yaw_deg]}
        model.cov_scale.fill_(saved[0])
        model.conf["uncertainty"] = saved[1]
        out["target"] = "tracking"
        out["tracking"] = to_jsonable(model.conf["uncertainty_tracking"])
    if conf["calibration_dump"]:
        _dump_features(conf["calibration_dump"], {"val": (val, e_val), "test": (test, e_test)})
    if path is not None:
        plot_calibration(nees_test, None, path)
        plot_reliability(out["reliability"], Path(path).with_name(Path(path).stem + "_reliability.png"))
    return out


def _dump_features(path: str | Path, splits: Mapping[str, tuple[FrameResults, torch.Tensor]]) -> None:
    """``{split}_{feature}`` [F] for every feature the quality dicts allow, ``{split}_lm_cov`` and
    ``{split}_basin_cov`` [F, 3, 3] where present, ``{split}_error`` [F, 3]."""
    arrays = {}
    for split, (res, err) in splits.items():
        q = {n: torch.as_tensor(v) for n, v in res.quality.items()}
        for name, fn in INLIER_FEATURE_FNS.items():
            try:
                arrays[f"{split}_{name}"] = fn(q).numpy()
            except KeyError:                 # e.g. no basin search: no basin features
                continue
        for name in ("lm_cov", "basin_cov"):   # [F, 3, 3], for fitting other covariance forms offline
            if name in res.quality:
                arrays[f"{split}_{name}"] = np.asarray(res.quality[name], np.float64)
        arrays[f"{split}_error"] = err.numpy()
    Path(path).parent.mkdir(parents=True, exist_ok=True)
    np.savez(path, **arrays)


def plot_reliability(rows: list[dict], path: str | Path) -> Path:
    """Actual position error per decile of the predicted sigma (should follow the diagonal)."""
    fig = Figure(figsize=(4.6, 3.6), dpi=90)
    ax = fig.subplots()
    s = [r["sigma_median_m"] for r in rows]
    ax.loglog(s, [r["error_rms_m"] for r in rows], "o-", label="RMS error")
    ax.loglog(s, [r["error_median_m"] for r in rows], "s--", label="median error")
    lo, hi = min(s) * 0.7, max(max(s), max(r["error_rms_m"] for r in rows)) * 1.4
    ax.plot([lo, hi], [lo, hi], "k:", lw=1, label="error = sigma")
    ax.set_xlabel("predicted position sigma (m), decile median")
    ax.set_ylabel("actual position error (m)")
    ax.legend(fontsize=8)
    ax.set_title("reliability of the covariance (test)", fontsize=9)
    fig.tight_layout()
    fig.savefig(path)
    return Path(path)


# ---------------------------------------------------------------------------------------------
# confidence-map figure


def confidence_figure(model: PureACL, dataset, frames: Sequence[int], path: str | Path) -> list[Path]:
    """The paper-style figure (V, O, fused C, keypoints) for a few frames; one PNG per frame."""
    paths = []
    path = Path(path)
    for i in frames:
        if i >= len(dataset):
            continue
        batch = collate([dataset[i]])
        res = localize(model, batch["images"], batch["cameras"], batch["T_cam2body"], batch["sat_image"],
                       batch["sat_camera"], batch["T_init"], diagnostics=True)
        out = path.with_name(f"{path.stem}_{i}{path.suffix}") if len(frames) > 1 else path
        fig = plot_confidence(res.diagnostics, batch["images"], batch["sat_image"], batch["sat_camera"],
                              pose=res.pose, T_gt=batch["T_gt"], camera_names=batch["camera_names"][0])
        fig.savefig(out, dpi=70)
        shrink_png(out)
        paths.append(out)
    return paths


def shrink_png(path: Path, max_bytes: int = 450_000) -> None:
    """Re-save a PNG with a 256-colour palette when it is larger than ``max_bytes``."""
    if path.stat().st_size <= max_bytes:
        return
    with Image.open(path) as im:
        small = im.convert("RGB").quantize(colors=256, method=Image.Quantize.MEDIANCUT)
    small.save(path, optimize=True)


def to_jsonable(x: Any) -> Any:
    if isinstance(x, Mapping):
        return {str(k): to_jsonable(v) for k, v in x.items()}
    if isinstance(x, list | tuple):
        return [to_jsonable(v) for v in x]
    if isinstance(x, np.generic):
        return x.item()
    if torch.is_tensor(x):
        return x.tolist()
    return x

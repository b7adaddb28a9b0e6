"""The shipped tracking uncertainty model on frames it was never fitted on, as it is (issue #14): priors of the
tracking size, every frame localized with ``tracking=True``, against the map-registered truth.

Run: ``OMP_NUM_THREADS=1 .venv/bin/python -m benchmarks.tracking_check --dataset data/photo_t2 --split test2
--json runs/tracking_check/gorinchem.json`` (``pureacl sim --config sim_photo --out data/photo_t2
"splits.only=[test2]"``: the held-out real-photo place, Gorinchem, 300 frames, about 30 s to render).

The priors are uniform offsets within the tracking model's own ``prior_ranges`` (±1 m / ±1 m / ±2° for the
shipped weights); the truth is the map-registered pose (``data.truth=map``: what an image matcher measures; the
place's map is shifted 0.96 m). It reports the mean NEES, the 95 %-ellipse coverage, the AUROC of 1 − p for
"position error > 1 m", the position error medians, and the same for the wide model on the same frames.
"""

from __future__ import annotations

import argparse
import copy
import json
from pathlib import Path

import numpy as np

from pureacl.config import merge_strict
from pureacl.paths import WEIGHTS_DIR
from pureacl.train.calibration import auroc, calibration_report, map_errors, nees
from pureacl.train.evaluate import run_model
from pureacl.train.studies import DEFAULT_EVAL_CONF, eval_dataset, load_for_eval


def check(dataset: str, split: str, weights: str | Path, max_frames: int | None = None) -> dict:
    """Figures of the tracking model (as the wide slot, so that every frame uses it) and of the wide one."""
    model, extra = load_for_eval(weights)
    t = dict(model.conf["uncertainty_tracking"])
    if not t.get("enabled"):
        raise ValueError(f"{weights} has no enabled tracking uncertainty model")
    lat, lon, yaw = t["prior_ranges"]
    conf = merge_strict(DEFAULT_EVAL_CONF, {"data": {"truth": "map", "offset_ranges": {
        "lateral": lat, "longitudinal": lon, "yaw_deg": yaw}}})
    ds = eval_dataset(dataset, "kitti", split, extra, conf, max_frames=max_frames)
    out = {"dataset": dataset, "split": split, "weights": str(weights), "prior_ranges": [lat, lon, yaw]}
    wide = copy.deepcopy(dict(model.conf["uncertainty"])), float(model.cov_scale)
    for name in ("tracking", "wide"):
        if name == "tracking":      # the calibration's own way to apply it: the tracking model in the wide slot
            model.conf["uncertainty"] = {k: v for k, v in t.items() if k in wide[0]}
            model.cov_scale.fill_(float(t["cov_scale"]))
        else:
            model.conf["uncertainty"] = wide[0]
            model.cov_scale.fill_(wide[1])
        res = run_model(model, ds, 1, True, f"{name} model")
        e = map_errors(res.T_est, res.T_gt)
        n = nees(e, res.cov_map)
        err = e[:, :2].norm(dim=-1).numpy()
        r = calibration_report(n)
        p = res.quality.get("inlier_prob")
        r.update({"pos_err_median_m": float(np.median(err)), "share_err_gt_1m": float(np.mean(err > 1.0)),
                  "sigma_xy_median_m": float(np.median(np.sqrt(res.cov_map[:, 0, 0] + res.cov_map[:, 1, 1]))),
                  "auroc_error_gt_1m": auroc(1 - np.asarray(p, float), err > 1.0) if p is not None else None})
        out[name] = r
    return out


def main(argv: list[str] | None = None) -> None:
    ap = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    ap.add_argument("--dataset", required=True)
    ap.add_argument("--split", default="test2")
    ap.add_argument("--weights", default=str(WEIGHTS_DIR / "pureacl_front.pt"))
    ap.add_argument("--max-frames", type=int, default=None)
    ap.add_argument("--json", default=None)
    a = ap.parse_args(argv)
    out = check(a.dataset, a.split, a.weights, a.max_frames)
    print(json.dumps(out, indent=1))
    if a.json:
        Path(a.json).parent.mkdir(parents=True, exist_ok=True)
        Path(a.json).write_text(json.dumps(out, indent=1))


if __name__ == "__main__":
    main()

"""``pureacl drift``: the drift-reduction experiment on one drive (table, JSON, PNGs).

Simulated PureACL fixes by default (:func:`fusion.drift.run_drift`); ``--visual model`` runs the real model
(:mod:`pureacl.app.model_visual`, torch), imported only then.
"""

from __future__ import annotations

import argparse
import json
from pathlib import Path

import numpy as np

from fusion.drift import drift_conf, run_drift
from fusion.drive import find_drive, read_drive
from fusion.smoother import write_tum
from pureacl.config import load_config

from .plots import plot_errors, plot_trajectories

METHODS = ["odometry", "gps_odometry", "visual", "fused_online", "fused_offline"]


def configure(parser: argparse.ArgumentParser) -> None:
    parser.add_argument("--dataset", required=True, help="dataset root, its logs/ folder or one drive folder")
    parser.add_argument("--drive", default=None, help="drive name under logs/ (default: the first)")
    parser.add_argument("--json", default=None, help="write {method: {ate_rmse, rpe_100m, max}} here")
    parser.add_argument("--visual", choices=["simulated", "model"], default="simulated",
                        help="simulated PureACL results, or the real model (needs pureacl.model)")
    parser.add_argument("--weights", default=None, help="--visual model: checkpoint (default: shipped weights)")
    parser.add_argument("--sat-reuse-m", type=float, default=0.0,
                        help="--visual model: reuse a satellite patch's features for priors this close "
                             "(weights with a prior-free satellite branch, embedding.sat_reference=none)")
    parser.add_argument("--init", choices=["closed_loop", "perturbed"], default="closed_loop",
                        help="--visual model: start PureACL from the engine's prediction as the service does "
                             "(default), or from the truth perturbed by +-5 m / +-10 deg (the paper's protocol)")
    parser.add_argument("--outlier-share", type=float, default=None,
                        help="share of PureACL results replaced by outliers")
    parser.add_argument("--out", default=None,
                        help="folder for the table and PNGs (default: next to --json or ./drift)")
    parser.add_argument("--config", default=None, help="YAML overriding fusion.drift.drift_conf")
    parser.add_argument("overrides", nargs="*", help="key=value config overrides, e.g. engine.mode=fixed_lag")


def _format_table(table: dict, nees: dict, stats: dict) -> str:
    lines = ["| method | ATE RMSE (m) | RPE / 100 m (m) | max (m) | coverage |", "| --- | --- | --- | --- | --- |"]
    for m in METHODS:
        r = table[m]
        lines.append(f"| {m} | {r['ate_rmse']:.3f} | {r['rpe_100m']:.3f} | {r['max']:.3f} | {r['coverage']:.3f} |")
    on = stats["online"]
    lines += ["", f"drive: {stats['distance_m']:.0f} m, {stats['frames']} frames; outliers planted: "
              f"{stats['outliers_planted']}; visual rejected online: {on.get('visual_rejected', 0)}; "
              f"gps rejected online: {on.get('gps_rejected', 0)}; "
              f"re-admitted offline: {stats['offline']['readmitted']}",
              f"NEES (fused online, 3 dof): mean {nees['mean']:.2f} (independent-sample 95% bounds "
              f"[{nees['mean_lo']:.2f}, {nees['mean_hi']:.2f}]); share of frames inside the per-frame 95% bounds "
              f"[{nees['frame_lo']:.2f}, {nees['frame_hi']:.2f}]: {nees['share_inside']:.3f}",
              "mean NEES (3 dof): " + ", ".join(f"{m} {v:.2f}" for m, v in stats["nees_mean"].items()),
              "PureACL fixes > 1 m off: {wrong} of {fixes}, accepted by fusion: {wrong_accepted}".format(
                  **stats["visual_wrong_accepted"])]
    return "\n".join(lines)


def run(args: argparse.Namespace) -> int:
    conf = load_config(drift_conf, args.config, args.overrides)
    if args.outlier_share is not None:
        conf["visual"]["outlier_share"] = args.outlier_share
    conf["visual"]["mode"] = args.visual
    drive = read_drive(find_drive(args.dataset, args.drive))
    visual, closed_loop = None, None
    if args.visual == "model":  # optional: needs pureacl.model and the drive's frames
        from .model_visual import closed_loop_localizer, model_visual

        mconf = {"weights": args.weights, "every": conf["visual"]["every"], "sat_reuse_m": args.sat_reuse_m}
        if args.init == "closed_loop":
            closed_loop = closed_loop_localizer(drive, mconf)
        else:
            visual = model_visual(drive, mconf)
    res = run_drift(drive, conf, visual, closed_loop)
    out = Path(args.out) if args.out else (Path(args.json).parent if args.json else Path("drift"))
    out.mkdir(parents=True, exist_ok=True)
    text = _format_table(res.table, res.nees, res.stats)
    print(text)
    (out / f"{drive.name}_table.md").write_text(text + "\n")
    write_tum(out / f"{drive.name}_gt.tum", res.stamps, res.gt)
    for m in METHODS:
        ok = ~np.isnan(res.traj[m][:, 0])
        write_tum(out / f"{drive.name}_{m}.tum", res.stamps[ok], res.traj[m][ok])
    sat = plot_trajectories(out / f"{drive.name}_trajectories.png", drive, res.gt, res.traj)
    plot_errors(out / f"{drive.name}_errors.png", res.stamps, res.gt, res.traj)
    print(f"wrote {out}/{drive.name}_{{table.md,trajectories.png,errors.png,<method>.tum}} (satellite map: {sat})")
    if args.json:
        payload = {m: {k: res.table[m][k] for k in ("ate_rmse", "rpe_100m", "max")} for m in METHODS}
        for m, v in res.stats["nees_mean"].items():  # 3-DoF NEES against the truth
            payload[m]["nees_mean"] = v
        Path(args.json).write_text(json.dumps(payload, indent=1))
        detail = {"table": res.table, "nees": res.nees, "stats": res.stats, "conf": conf}
        Path(args.json).with_suffix(".detail.json").write_text(json.dumps(detail, indent=1, default=str))
    return 0

"""The PureACL fixes of the closed loop (``pureacl drift --visual model``) against the truth: how honest their
covariance is where fusion uses them (issue #14).

Run: ``OMP_NUM_THREADS=1 .venv/bin/python -m benchmarks.loop_fixes --dataset data/sim_cal_loop2
--json runs/loop_fixes/cal2.json [key=value drift overrides]``; several drives and their means:
``--dataset A --dataset B --drive all``.

For each fix it keeps the pose, the covariance (map axes), the uncertainty model it came from
(``quality.tracking_uncertainty``), its inlier probability, fusion's final decision, and its error against the
truth in the world and against the **map-registered** truth (the world pose plus the drive's map shift,
meta.json ``map_shift_m``: what an image matcher measures, and what fusion's map-offset state absorbs). It
reports the NEES (3 dof) per model and the covariance scale that would make the tracking model's median NEES
that of a chi-square(3) (2.366), with the fused estimates' mean NEES of the same run.
"""

from __future__ import annotations

import argparse
import json
from pathlib import Path

import numpy as np

from fusion.drift import drift_conf, run_drift
from fusion.drive import find_drive, read_drive
from pureacl.config import merge_strict, parse_overrides

CHI2_3_MEDIAN = 2.366


def _nees(err: np.ndarray, cov: np.ndarray) -> np.ndarray:
    """[N] e^T P^-1 e of errors [N, 3] (yaw wrapped) and covariances [N, 3, 3]."""
    e = err.copy()
    e[:, 2] = (e[:, 2] + np.pi) % (2 * np.pi) - np.pi
    return np.einsum("ni,nij,nj->n", e, np.linalg.inv(cov), e)


def fixes_table(drive, res) -> list[dict]:
    """One row per fix: stamp, key, model (tracking 1 / wide 0), p, accepted, err_world [3], err_map [3], cov."""
    shift = np.asarray(drive.meta.get("map_shift_m", [0.0, 0.0]), float)
    rows = []
    for f in res.visual:
        k = int(f["key"])
        gt = res.gt[k]
        q = f.get("quality") or {}
        pose = np.asarray(f["pose"], float)
        rows.append({"key": k, "tracking": float(np.asarray(q.get("tracking_uncertainty", 0.0)).reshape(-1)[0]),
                     "inlier_prob": float(np.asarray(q.get("inlier_prob", np.nan)).reshape(-1)[0]),
                     "accepted": f.get("accepted"), "converged": bool(f.get("converged", True)),
                     "err_world": (pose - gt).tolist(),
                     "err_map": (pose - np.array([gt[0] + shift[0], gt[1] + shift[1], gt[2]])).tolist(),
                     "cov": np.asarray(f["cov_map"], float).tolist()})
    return rows


def _ate_vs_map(drive, res, method: str) -> float:
    """Position RMSE of a fused trajectory against the map-registered truth (world pose + the map shift)."""
    shift = np.asarray(drive.meta.get("map_shift_m", [0.0, 0.0]), float)
    est = res.traj[method]
    ok = np.isfinite(est[:, 0])
    d = est[ok, :2] - (res.gt[ok, :2] + shift)
    return float(np.sqrt(np.mean(np.sum(d**2, axis=1)))) if ok.any() else float("nan")


def nees_parts(drive, res, method: str = "fused_online") -> dict:
    """Mean NEES of a fused estimate (online or offline) split into position (2 dof, ideal 2) and yaw (1 dof,
    ideal 1), against the world and the map-registered truth."""
    shift = np.asarray(drive.meta.get("map_shift_m", [0.0, 0.0]), float)
    est = res.traj[method]
    cov = res.fused_online_cov if method == "fused_online" else res.fused_offline_cov
    ok = np.isfinite(est).all(1) & np.isfinite(cov.reshape(len(cov), -1)).all(1)
    out = {}
    for truth, off in (("world", np.zeros(2)), ("map", shift)):
        e = est[ok] - res.gt[ok]
        e[:, :2] -= off
        e[:, 2] = (e[:, 2] + np.pi) % (2 * np.pi) - np.pi
        P = cov[ok]
        pos = np.einsum("ni,nij,nj->n", e[:, :2], np.linalg.inv(P[:, :2, :2]), e[:, :2])
        out[truth] = {"position": float(pos.mean()), "yaw": float(np.mean(e[:, 2] ** 2 / P[:, 2, 2]))}
    return out


def summarise(rows: list[dict]) -> dict:
    """NEES statistics per uncertainty model, against the world and the map-registered truth."""
    out = {}
    for name, sel in (("tracking", [r for r in rows if r["tracking"] > 0.5]),
                      ("wide", [r for r in rows if r["tracking"] <= 0.5])):
        if not sel:
            continue
        cov = np.array([r["cov"] for r in sel])
        ok = np.isfinite(cov.reshape(len(cov), -1)).all(1)
        d = {"fixes": len(sel)}
        for truth in ("world", "map"):
            err = np.array([r[f"err_{truth}"] for r in sel])[ok]
            n = _nees(err, cov[ok])
            pos = np.linalg.norm(err[:, :2], axis=1)
            d[truth] = {"nees_mean": float(n.mean()), "nees_median": float(np.median(n)),
                        "inside_95": float(np.mean(n <= 7.815)), "pos_err_median_m": float(np.median(pos)),
                        "share_over_1m": float(np.mean(pos > 1.0)),
                        "scale_for_median": float(np.median(n) / CHI2_3_MEDIAN)}
        d["sigma_xy_median_m"] = float(np.median(np.sqrt(cov[ok][:, 0, 0] + cov[ok][:, 1, 1])))
        out[name] = d
    return out


def run_drive(dataset: str, drive_name: str | None, conf: dict, weights: str | None) -> dict:
    """The closed loop on one drive: the figures of the module docstring (``fixes``: one row per fix)."""
    from pureacl.app.model_visual import closed_loop_localizer

    drive = read_drive(find_drive(dataset, drive_name))
    res = run_drift(drive, conf, None, closed_loop_localizer(drive, {"weights": weights,
                                                                     "every": conf["visual"]["every"]}))
    rows = fixes_table(drive, res)
    return {"dataset": dataset, "drive": drive.name, "frames": int(len(res.gt)),
            "map_shift_m": [float(v) for v in drive.meta.get("map_shift_m", [0.0, 0.0])],
            "models": summarise(rows),
            "fused": {m: {"ate_rmse": res.table[m]["ate_rmse"], "nees_mean": res.stats["nees_mean"].get(m),
                          "ate_rmse_vs_map": _ate_vs_map(drive, res, m)}
                      for m in ("fused_online", "fused_offline")},
            "fused_online_nees_parts": nees_parts(drive, res),
            "fused_offline_nees_parts": nees_parts(drive, res, "fused_offline"),
            "wrong_accepted": res.stats["visual_wrong_accepted"], "fixes": rows}


def aggregate(drives: list[dict], shift_sigma_m: float = 0.3) -> dict:
    """Means over drives of the fused NEES and ATE (plain and weighted by frames), and the drives' map shifts
    against their prior: ``shift_chi2`` = sum |shift|² / sigma² (2 dof per drive, so ``shift_dof``)."""
    w = np.array([d["frames"] for d in drives], float)
    out = {"drives": len(drives), "frames": int(w.sum())}
    for m in ("fused_online", "fused_offline"):
        for key in ("nees_mean", "ate_rmse"):
            v = np.array([d["fused"][m][key] for d in drives], float)
            out[f"{m}_{key}"] = float(v.mean())
            out[f"{m}_{key}_frame_weighted"] = float((v * w).sum() / w.sum())
    out["shift_chi2"] = float(sum(np.sum(np.square(d["map_shift_m"])) for d in drives) / shift_sigma_m**2)
    out["shift_dof"] = 2 * len(drives)
    return out


def _drive_names(dataset: str, drive: str | None) -> list[str | None]:
    if drive != "all":
        return [drive]
    return sorted(p.name for p in (Path(dataset) / "logs").iterdir() if (p / "meta.json").exists())


def main(argv: list[str] | None = None) -> None:
    ap = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    ap.add_argument("--dataset", required=True, action="append",
                    help="dataset root (repeat for several; with --drive all, every drive of each)")
    ap.add_argument("--drive", default=None, help="drive name under logs/ (default: the first; all: every one)")
    ap.add_argument("--weights", default=None)
    ap.add_argument("--json", default=None)
    ap.add_argument("--yaw-var-scale", type=float, default=None,
                    help="run with the tracking model's yaw_var_scale set to this (a copy of the weights)")
    ap.add_argument("overrides", nargs="*", help="drift config overrides key=value")
    a = ap.parse_args(argv)
    weights = a.weights
    if a.yaw_var_scale is not None:        # a copy of the weights with the tracking model's yaw scale set
        import shutil
        import tempfile

        from pureacl.paths import WEIGHTS_DIR
        from pureacl.train.ship import set_tracking_yaw_var_scale

        weights = str(Path(tempfile.mkdtemp()) / "weights.pt")
        shutil.copy(a.weights or WEIGHTS_DIR / "pureacl_front.pt", weights)
        set_tracking_yaw_var_scale("front", a.yaw_var_scale, weights=weights)
    conf = merge_strict(drift_conf, parse_overrides(a.overrides))
    conf["visual"]["mode"] = "model"
    runs = [run_drive(ds, name, conf, weights) for ds in a.dataset for name in _drive_names(ds, a.drive)]
    out = runs[0] if len(runs) == 1 else {"drives": runs, "mean": aggregate(runs)}
    out = {**out, "overrides": a.overrides, "yaw_var_scale": a.yaw_var_scale}
    brief = {k: v for k, v in out.items() if k != "fixes"} if len(runs) == 1 else {
        "mean": out["mean"], "per_drive": [{k: r[k] for k in ("dataset", "drive", "frames", "map_shift_m", "fused")}
                                           for r in runs]}
    print(json.dumps(brief, indent=1))
    if a.json:
        Path(a.json).parent.mkdir(parents=True, exist_ok=True)
        Path(a.json).write_text(json.dumps(out))


if __name__ == "__main__":
    main()

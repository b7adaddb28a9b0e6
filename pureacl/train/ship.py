"""Ship trained weights: a slim checkpoint in ``pureacl/weights/`` plus a JSON sidecar.

    python -m pureacl.train.ship CHECKPOINT --rig front [--name FILE.pt] [--command "pureacl train ..."] [--note TEXT]
    python -m pureacl.train.ship CALIBRATED --rig front --add-tracking [--command "pureacl eval ... --as tracking"]
    python -m pureacl.train.ship --rig front --tracking-yaw-var-scale 0.1 [--command "..."]

The shipped file keeps the model config, weights (with the fitted ``cov_scale``) and the
training/calibration record, and drops the optimizer and RNG state. The sidecar records the
config, data, command, wall time, hardware and git state that produced it.
"""

from __future__ import annotations

import argparse
import json
import os
import platform
import subprocess
from pathlib import Path
from typing import Any

import torch

from ..model import read_checkpoint
from ..model.api import RIGS
from ..paths import WEIGHTS_DIR

MAX_BYTES = 25 * 1024 * 1024
DROP_EXTRA = ("optimizer", "scheduler", "rng")


def git_state(cwd: Path) -> dict[str, Any]:
    """Commit and dirty flag of the working tree (read-only git)."""
    def git(*args: str) -> str:
        try:
            return subprocess.run(["git", *args], cwd=cwd, capture_output=True, text=True, timeout=20).stdout.strip()
        except (OSError, subprocess.SubprocessError):
            return ""
    return {"commit": git("rev-parse", "HEAD"), "dirty_files": len(git("status", "--porcelain").splitlines())}


def hardware() -> dict[str, Any]:
    return {"machine": platform.machine(), "processor": platform.processor(), "cpus": os.cpu_count(),
            "torch": torch.__version__, "torch_threads": torch.get_num_threads(),
            "cuda": torch.cuda.get_device_name(0) if torch.cuda.is_available() else None}


def ship(checkpoint: str | Path, rig: str, out_dir: str | Path = WEIGHTS_DIR, record: dict | None = None,
         name: str | None = None) -> Path:
    """Write ``out_dir/pureacl_<rig>.pt`` (or ``out_dir/<name>``; ≤ 25 MB) and its ``.json`` sidecar; returns the
    .pt path."""
    ckpt = read_checkpoint(checkpoint)
    extra = {k: v for k, v in (ckpt.get("extra") or {}).items() if k not in DROP_EXTRA}
    out = Path(out_dir) / (name or RIGS[rig])
    out.parent.mkdir(parents=True, exist_ok=True)
    torch.save({"version": ckpt["version"], "conf": ckpt["conf"], "state_dict": ckpt["state_dict"], "extra": extra},
               out)
    if out.stat().st_size > MAX_BYTES:
        out.unlink()
        raise ValueError(f"{out} would be {out.stat().st_size} bytes, over the 25 MB limit")
    side = {"rig": rig, "source_checkpoint": str(checkpoint), "model_conf": ckpt["conf"],
            "train_conf": extra.get("train_conf"), "steps": extra.get("step"),
            "train_wall_s": extra.get("elapsed_s"), "cov_scale": float(ckpt["state_dict"]["cov_scale"]),
            "calibration": extra.get("calibration"), "calibration_tracking": extra.get("calibration_tracking"),
            "hardware": hardware(),
            "git": git_state(Path(__file__).resolve().parents[2]), **(record or {})}
    out.with_suffix(".json").write_text(json.dumps(side, indent=1, default=str))
    return out


def add_tracking(calibrated: str | Path, rig: str, out_dir: str | Path = WEIGHTS_DIR, command: str | None = None
                 ) -> Path:
    """Copy the tracking uncertainty model (``conf.uncertainty_tracking``, ``extra.calibration_tracking``) of a
    checkpoint calibrated with ``pureacl eval --study calibrate --as tracking`` into the shipped weights of
    ``rig``, whose network must be the same (equal state dicts); the rest of the shipped file and its sidecar
    stay as they are. Returns the .pt path."""
    out = Path(out_dir) / RIGS[rig]
    src, dst = read_checkpoint(calibrated), torch.load(out, map_location="cpu", weights_only=False)
    track = (src.get("conf") or {}).get("uncertainty_tracking")
    if not track or not track.get("enabled"):
        raise ValueError(f"{calibrated} has no enabled uncertainty_tracking (calibrate it with --as tracking)")
    a, b = src["state_dict"], dst["state_dict"]
    if a.keys() != b.keys() or any(not torch.equal(a[k], b[k]) for k in a):
        raise ValueError(f"{calibrated} is not the network shipped as {out}")
    dst["conf"]["uncertainty_tracking"] = track
    dst["extra"]["calibration_tracking"] = (src.get("extra") or {}).get("calibration_tracking")
    torch.save(dst, out)
    side_path = out.with_suffix(".json")
    side = json.loads(side_path.read_text()) if side_path.exists() else {"rig": rig}
    side["model_conf"] = dst["conf"]
    side["calibration_tracking"] = dst["extra"]["calibration_tracking"]
    if command:
        side["commands"] = [*side.get("commands", []), command]
    side_path.write_text(json.dumps(side, indent=1, default=str))
    return out


def set_tracking_yaw_var_scale(rig: str, scale: float, out_dir: str | Path = WEIGHTS_DIR,
                               command: str | None = None, weights: str | Path | None = None) -> Path:
    """Set ``uncertainty_tracking.yaw_var_scale`` of the shipped weights of ``rig`` (or of the checkpoint
    ``weights``, written in place) to ``scale`` (> 0; fitted in the closed loop, benchmarks/loop_fixes.py),
    recording it and ``command`` in the sidecar. The network is untouched. Returns the .pt path."""
    if not scale > 0:
        raise ValueError(f"yaw_var_scale must be > 0, got {scale}")
    out = Path(weights) if weights is not None else Path(out_dir) / RIGS[rig]
    dst = torch.load(out, map_location="cpu", weights_only=False)
    track = dst["conf"].get("uncertainty_tracking") or {}
    if not track.get("enabled"):
        raise ValueError(f"{out} has no enabled tracking uncertainty model (ship one with --add-tracking first)")
    track["yaw_var_scale"] = float(scale)
    torch.save(dst, out)
    side_path = out.with_suffix(".json")
    if weights is None or side_path.exists():
        side = json.loads(side_path.read_text()) if side_path.exists() else {"rig": rig}
        side["model_conf"] = dst["conf"]
        if command:
            side["commands"] = [*side.get("commands", []), command]
        side_path.write_text(json.dumps(side, indent=1, default=str))
    return out


def main(argv: list[str] | None = None) -> int:
    p = argparse.ArgumentParser(description="copy a trained checkpoint into the shipped weights")
    p.add_argument("checkpoint", nargs="?", help="(not with --tracking-yaw-var-scale alone)")
    p.add_argument("--rig", required=True, choices=sorted(RIGS))
    p.add_argument("--out-dir", default=str(WEIGHTS_DIR))
    p.add_argument("--command", action="append", default=[], help="command(s) that produced it")
    p.add_argument("--data", default=None, help="dataset description")
    p.add_argument("--note", default=None)
    p.add_argument("--name", default=None, help="file name (default pureacl_<rig>.pt, the rig's default weights)")
    p.add_argument("--add-tracking", action="store_true",
                   help="CHECKPOINT was calibrated with --as tracking: copy only its tracking uncertainty model into "
                        "the rig's shipped weights")
    p.add_argument("--tracking-yaw-var-scale", type=float, default=None, metavar="S",
                   help="set the rig's shipped tracking model's yaw_var_scale to S (fitted in the closed loop: "
                        "benchmarks/loop_fixes.py); CHECKPOINT, if given, is edited instead")
    a = p.parse_args(argv)
    if a.tracking_yaw_var_scale is not None:
        path = set_tracking_yaw_var_scale(a.rig, a.tracking_yaw_var_scale, a.out_dir, "; ".join(a.command) or None,
                                          a.checkpoint)
        print(f"set uncertainty_tracking.yaw_var_scale = {a.tracking_yaw_var_scale:g} in {path}")
        return 0
    if a.checkpoint is None:
        p.error("CHECKPOINT is required")
    if a.add_tracking:
        path = add_tracking(a.checkpoint, a.rig, a.out_dir, "; ".join(a.command) or None)
        print(f"added the tracking uncertainty model of {a.checkpoint} to {path}")
        return 0
    path = ship(a.checkpoint, a.rig, a.out_dir, {"commands": a.command, "data": a.data, "note": a.note}, a.name)
    print(f"shipped {path} ({path.stat().st_size / 1e6:.2f} MB)")
    return 0


if __name__ == "__main__":
    raise SystemExit(main())

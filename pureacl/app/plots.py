"""Figures of the drift experiment: trajectories over the satellite map, error versus time."""

from __future__ import annotations

from pathlib import Path

import matplotlib

matplotlib.use("Agg", force=False)
import matplotlib.pyplot as plt  # noqa: E402
import numpy as np  # noqa: E402

from fusion.drive import Drive  # noqa: E402
from pureacl.data.tiles import TileSource  # noqa: E402

__all__ = ["plot_trajectories", "plot_errors"]

STYLE = {"odometry": "tab:gray", "gps_odometry": "tab:orange", "visual": "tab:green",
         "fused_online": "tab:blue", "fused_offline": "tab:red"}


def _background(ax, drive: Drive, gt: np.ndarray) -> bool:
    """Draw the satellite patch under the drive when its tiles exist."""
    tiles = drive.meta.get("tiles") or {}
    try:
        folder = Path(tiles["folder"])
        folder = folder if folder.is_absolute() else drive.path.parents[1] / folder
        src = TileSource(folder, int(tiles["zoom"]))
    except (KeyError, TypeError, OSError):
        return False
    c = 0.5 * (gt[:, :2].min(0) + gt[:, :2].max(0))
    span = float(np.ptp(gt[:, :2], axis=0).max()) + 100.0
    lat, lon, _ = drive.origin.from_enu(c[0], c[1], 0.0)
    mpp = span / 1024
    try:
        img, cam = src.patch(float(lat), float(lon), 1024, mpp, origin=drive.origin, missing_fill=200)
    except Exception:  # noqa: BLE001  (missing tiles must not break the experiment)
        return False
    ax.imshow(img, extent=[c[0] - span / 2, c[0] + span / 2, c[1] - span / 2, c[1] + span / 2])
    return True


def plot_trajectories(path: Path, drive: Drive, gt: np.ndarray, traj: dict[str, np.ndarray]) -> bool:
    """PNG of every method's trajectory in map metres; returns whether the satellite map was drawn."""
    fig, ax = plt.subplots(figsize=(9, 9))
    sat = _background(ax, drive, gt)
    ax.plot(gt[:, 0], gt[:, 1], "k-", lw=2, label="ground truth")
    for name, est in traj.items():
        style = "." if name == "visual" else "-"
        ax.plot(est[:, 0], est[:, 1], style, color=STYLE.get(name), ms=1.5, lw=1, label=name)
    ax.set_aspect("equal")
    ax.set_xlabel("east (m)")
    ax.set_ylabel("north (m)")
    ax.set_title(f"{drive.name}: trajectories" + ("" if sat else " (no satellite tiles found)"))
    ax.legend(loc="best", fontsize=8)
    fig.tight_layout()
    fig.savefig(path, dpi=120)
    plt.close(fig)
    return sat


def plot_errors(path: Path, stamps: np.ndarray, gt: np.ndarray, traj: dict[str, np.ndarray]) -> None:
    """PNG of position error (m, log scale) versus time for every method."""
    fig, ax = plt.subplots(figsize=(10, 4))
    t = stamps - stamps[0]
    for name, est in traj.items():
        e = np.linalg.norm(est[:, :2] - gt[:, :2], axis=1)
        ax.plot(t, e, "." if name == "visual" else "-", color=STYLE.get(name), ms=1, lw=1, label=name)
    ax.set_yscale("log")
    ax.set_xlabel("time (s)")
    ax.set_ylabel("position error (m)")
    ax.grid(True, which="both", alpha=0.3)
    ax.legend(loc="best", fontsize=8)
    fig.tight_layout()
    fig.savefig(path, dpi=120)
    plt.close(fig)

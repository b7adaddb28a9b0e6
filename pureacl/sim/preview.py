"""A PNG montage of a generated dataset: satellite map with a drive and camera frustums, ground frames,
and the diagnostic masks of one re-rendered frame."""

from __future__ import annotations

import csv
import json
from pathlib import Path

import matplotlib

matplotlib.use("Agg")
import matplotlib.pyplot as plt  # noqa: E402
import numpy as np  # noqa: E402
import torch  # noqa: E402
import yaml  # noqa: E402

from ..data.sample import read_rgb_uint8  # noqa: E402
from ..data.tiles import TileSource  # noqa: E402
from ..geometry import GeoOrigin  # noqa: E402
from .generate import make_assets, plan_drives, resolve_rig  # noqa: E402
from .raycast import GroundRenderer  # noqa: E402
from .traffic import make_traffic  # noqa: E402


def _read_csv(path: Path) -> list[dict]:
    with open(path) as f:
        return list(csv.DictReader(f))


def _frustums(ax, cam_data, extrinsics, pose, sat_cam, length: float = 18.0) -> None:
    x, y, yaw = pose
    for c, T in zip(cam_data, extrinsics):
        w, fx, cx = c[0], c[2], c[4]
        T = np.array(T)
        for u in (-0.5, w / 2 - 0.5, w - 0.5):
            ray_cam = np.array([(u - cx) / fx, 0.0, 1.0])
            ray_b = T[:3, :3] @ ray_cam
            o_b = T[:3, 3]
            pts_b = np.stack([o_b, o_b + ray_b / np.linalg.norm(ray_b[:2]) * length])
            planar = np.stack([pts_b[:, 0], -pts_b[:, 1]], 1)
            R = np.array([[np.cos(yaw), -np.sin(yaw)], [np.sin(yaw), np.cos(yaw)]])
            m = planar @ R.T + [x, y]
            uv = sat_cam.world2image(torch.from_numpy(m)).numpy()
            ax.plot(uv[:, 0], uv[:, 1], "-", color="cyan" if u != w / 2 - 0.5 else "yellow", lw=0.8)


def make_preview(root: str | Path, drive: str | None = None, n_frames: int = 3) -> Path:
    """Write ``ROOT/preview.png`` for ``drive`` (default: the first finished drive); returns its path."""
    root = Path(root)
    drives = sorted(p.parent.name for p in (root / "logs").glob("*/DONE"))
    if not drives:
        raise FileNotFoundError(f"no finished drive under {root / 'logs'}")
    drive = drive or drives[0]
    d = root / "logs" / drive
    meta = json.loads((d / "meta.json").read_text())
    gt = _read_csv(d / "gt.csv")
    frames = _read_csv(d / "frames.csv")
    gps = _read_csv(d / "gps.csv")
    origin = GeoOrigin(**meta["origin"])
    xy = np.array([[float(r["x"]), float(r["y"])] for r in gt])
    yaw = np.array([float(r["yaw"]) for r in gt])
    half_town = yaml.safe_load((root / "sim_config.yaml").read_text())["town"]["size_m"] / 2
    span = min(float((xy.max(0) - xy.min(0)).max()) + 60, 2 * half_town - 2)
    centre = np.clip((xy.min(0) + xy.max(0)) / 2, -half_town + span / 2 + 1, half_town - span / 2 - 1)
    lat, lon, _ = origin.from_enu(centre[0], centre[1], 0.0)
    mpp = span / 800
    src = TileSource(root / meta["tiles"]["folder"], meta["tiles"]["zoom"])
    sat, sat_cam = src.patch(float(lat), float(lon), 800, mpp, origin=origin)
    sat_cam = sat_cam.to(torch.float64)
    names = meta["cameras"]["names"]
    picks = np.linspace(0, len(frames) - 1, n_frames).round().astype(int)
    mid = int(picks[len(picks) // 2])
    masks = _masks(root, meta, drive, mid, (xy[mid], yaw[mid]))
    n_rows = n_frames + 1
    fig = plt.figure(figsize=(16, 8))
    ax = fig.add_axes([0.0, 0.0, 0.42, 1.0])
    ax.imshow(sat)
    uv = sat_cam.world2image(torch.from_numpy(xy)).numpy()
    g = np.array([origin.to_enu(float(r["lat"]), float(r["lon"]))[:2] for r in gps])
    guv = sat_cam.world2image(torch.from_numpy(g)).numpy()
    ax.plot(guv[:, 0], guv[:, 1], ".", color="orange", ms=2, label="GPS")
    ax.plot(uv[:, 0], uv[:, 1], "-r", lw=1.5, label="ground truth")
    for k in picks:
        _frustums(ax, meta["cameras"]["intrinsics"], meta["cameras"]["extrinsics"], (*xy[k], yaw[k]), sat_cam)
    ax.set_title(f"{drive} ({meta['split']}, sat {meta['satellite_season']} / drive {meta['season']})", fontsize=9)
    ax.legend(loc="lower right", fontsize=7)
    ax.axis("off")
    for r, k in enumerate(picks):
        row = np.concatenate([read_rgb_uint8(root / frames[k][n]) for n in names], 1)
        a = fig.add_axes([0.43, 1 - (r + 1) / n_rows + 0.01, 0.56, 1 / n_rows - 0.02])
        a.imshow(row)
        a.set_title(f"frame {k}: " + " | ".join(names), fontsize=8)
        a.axis("off")
    a = fig.add_axes([0.43, 0.01, 0.56, 1 / n_rows - 0.02])
    a.imshow(masks)
    a.set_title("masks (re-rendered): ground green, off-ground red, moving yellow, sky blue", fontsize=8)
    a.axis("off")
    out = root / "preview.png"
    fig.savefig(out, dpi=110)
    plt.close(fig)
    return out


def _masks(root: Path, meta: dict, drive: str, frame: int, state) -> np.ndarray:
    """Colour-coded masks of one frame, re-rendered from the saved config."""
    conf = yaml.safe_load((root / "sim_config.yaml").read_text())
    spec = next(s for s in plan_drives(conf) if s.name == drive)
    rig = resolve_rig(conf)
    assets = make_assets(conf, spec.town)
    traj = assets.motion(spec)
    scene = assets.scene(spec.season, spec.time_seed, conf["drive"]["parking_occupancy"])
    traffic = make_traffic(assets.town, traj, spec.time_seed, conf["drive"]["moving_cars"],
                           conf["drive"]["pedestrians"], conf["drive"])
    t = frame / conf["drive"]["rate_hz"]
    out = GroundRenderer(rig.cameras, rig.T_cam2body).render(scene, traffic.at(t), (*state[0], state[1]))
    col = np.zeros(out.images.shape, np.uint8)
    col[...] = (90, 140, 230)
    col[out.ground] = (60, 180, 60)
    col[out.offground] = (220, 50, 40)
    col[out.moving] = (250, 220, 40)
    return np.concatenate(list(col), 1)

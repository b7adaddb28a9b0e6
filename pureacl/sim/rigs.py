"""Camera rigs: a KITTI-like front camera and a Ford-like 4-camera surround rig."""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np

from ..geometry import Camera, Pose3, camera_extrinsics

# KITTI P_rect_02 (2011_09_26) intrinsics at 1242 x 375
KITTI_K = np.array([[721.5377, 0.0, 609.5593], [0.0, 721.5377, 172.854], [0.0, 0.0, 1.0]])
KITTI_SIZE = (1242, 375)
KITTI_HEIGHT = 1.65
# Ford-like surround cameras at 1440 x 960, ~95 deg horizontal field of view (small overlaps)
FORD_SIZE = (1440, 960)
FORD_K = np.array([[660.0, 0.0, 719.5], [0.0, 660.0, 479.5], [0.0, 0.0, 1.0]])
# name: (mount yaw deg clockwise from forward, height m, x m, y m (right), pitch deg down)
FORD_MOUNTS = {"FL": (0.0, 1.55, 1.2, 0.0, 2.0), "RR": (180.0, 1.60, -1.3, 0.0, 3.0),
               "SL": (-90.0, 1.52, 0.2, -0.9, 4.0), "SR": (90.0, 1.52, 0.2, 0.9, 4.0)}
DEFAULT_SIZES = {"front": (320, 96), "surround": (192, 128)}


@dataclass
class Rig:
    name: str  # front | surround
    names: list[str]
    cameras: list[Camera]  # at the output size
    T_cam2body: list[Pose3]
    full_size: tuple[int, int]


def make_rig(kind: str, size: tuple[int, int] | None = None) -> Rig:
    """The rig ``kind`` with cameras resized to ``size`` (W, H); None = the CPU default."""
    size = tuple(size) if size is not None else DEFAULT_SIZES[kind]
    if kind == "front":
        cam = Camera.from_K(KITTI_K, *KITTI_SIZE).resize(*size)
        return Rig(kind, ["front"], [cam], [camera_extrinsics(0.0, KITTI_HEIGHT)], KITTI_SIZE)
    if kind == "surround":
        cams, Ts = [], []
        for yaw, h, x, y, pitch in FORD_MOUNTS.values():
            cams.append(Camera.from_K(FORD_K, *FORD_SIZE).resize(*size))
            Ts.append(camera_extrinsics(yaw, h, x=x, y=y, pitch_deg=pitch))
        return Rig(kind, list(FORD_MOUNTS), cams, Ts, FORD_SIZE)
    raise ValueError(f"unknown rig {kind!r}; choose front or surround")


def parse_size(text: str | None) -> tuple[int, int] | None:
    """``"320x96"`` -> (320, 96); None/"" -> None; "full" -> the rig's full size marker (0, 0)."""
    if not text:
        return None
    if text == "full":
        return (0, 0)
    w, h = text.lower().split("x")
    return int(w), int(h)

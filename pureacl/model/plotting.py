"""Figures of confidence maps and keypoints in the style of the PureACL paper."""

from __future__ import annotations

from pathlib import Path
from typing import Any

import numpy as np
import torch
from matplotlib.figure import Figure

from ..geometry import OrthoCamera, Pose2, project_ground_to_sat


def _img(x: torch.Tensor) -> np.ndarray:
    return x.detach().cpu().permute(1, 2, 0).clamp(0, 1).numpy()


def _map(ax, x: torch.Tensor, title: str) -> None:
    ax.imshow(x.detach().cpu().numpy(), cmap="jet", vmin=0, vmax=float(x.max().clamp(min=1e-6)))
    ax.set_title(title, fontsize=8)
    ax.axis("off")


def plot_confidence(diagnostics: dict[str, Any], images: torch.Tensor, sat_image: torch.Tensor,
                    sat_camera: OrthoCamera, pose: Pose2 | None = None, T_gt: Pose2 | None = None,
                    index: int = 0, camera_names: list[str] | None = None,
                    path: str | Path | None = None) -> Figure:
    """One row per ground camera (image + keypoints, C, V and O of the finest level) and a
    satellite row (patch with the keypoints projected under the initial, estimated and true
    poses; V, O and V*O of the finest level).

    Args:
        diagnostics: ``LocalizationResult.diagnostics`` (keys of :func:`pureacl.model.api.diagnostics_of`).
        images: [B, N, 3, H, W]; sat_image: [B, 3, S, S]; sat_camera: OrthoCamera [B];
        pose / T_gt: optional Pose2 [B]; index: which sample of the batch.
        path: write a PNG there when given.
    """
    b = index
    N = images.shape[1]
    names = camera_names or [f"camera {i}" for i in range(N)]
    fig = Figure(figsize=(12, 2.4 * (N + 1)), dpi=100)
    axes = fig.subplots(N + 1, 4, squeeze=False)
    for i in range(N):
        kp = diagnostics["keypoints_px"][b, i][diagnostics["keypoints_valid"][b, i]].cpu().numpy()
        sc = diagnostics["keypoints_score"][b, i][diagnostics["keypoints_valid"][b, i]].cpu().numpy()
        ax = axes[i, 0]
        ax.imshow(_img(images[b, i]))
        ax.scatter(kp[:, 0], kp[:, 1], c=sc, s=4, cmap="autumn")
        ax.set_title(f"{names[i]}: {len(kp)} keypoints", fontsize=8)
        ax.axis("off")
        _map(axes[i, 1], diagnostics["C"][b, i], "C (merged V*O)")
        _map(axes[i, 2], diagnostics["V"][-1][b, i], "V (view-consistent)")
        _map(axes[i, 3], diagnostics["O"][-1][b, i], "O (on-ground)")
    ax = axes[N, 0]
    ax.imshow(_img(sat_image[b]))
    p3D = diagnostics["keypoints_body"][b][diagnostics["keypoints_valid"][b]].reshape(-1, 3)
    cam = sat_camera[b]
    for T, colour, label in ((diagnostics["T_init"][b], "red", "init"), (pose[b] if pose is not None else None,
                             "lime", "estimate"), (T_gt[b] if T_gt is not None else None, "cyan", "truth")):
        if T is None:
            continue
        uv = project_ground_to_sat(Pose2(T.data.to(p3D)), p3D, OrthoCamera(cam.data.to(p3D))).cpu().numpy()
        ax.scatter(uv[:, 0], uv[:, 1], s=2, c=colour, label=label)
        c = cam.world2image(T.data[None, :2].to(cam.data)).cpu().numpy()[0]
        ax.plot(c[0], c[1], marker="*", color=colour, markersize=10)
    S = sat_image.shape[-1]
    ax.set_xlim(-0.5, S - 0.5)
    ax.set_ylim(S - 0.5, -0.5)
    ax.legend(fontsize=6, loc="lower right")
    ax.set_title("satellite: keypoints under poses", fontsize=8)
    ax.axis("off")
    V, O = diagnostics["sat_V"][-1][b], diagnostics["sat_O"][-1][b]
    _map(axes[N, 1], V, "satellite V")
    _map(axes[N, 2], O, "satellite O")
    _map(axes[N, 3], V * O, "satellite V*O")
    fig.tight_layout()
    if path is not None:
        Path(path).parent.mkdir(parents=True, exist_ok=True)
        fig.savefig(path)
    return fig

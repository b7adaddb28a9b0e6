"""The paper's localization metrics: mean, median and recalls of lateral, longitudinal and yaw errors.

Errors follow :func:`pureacl.geometry.pose_errors` (ground-truth vehicle frame). A recall is the
fraction of frames whose **absolute** error is at or below a threshold (``|e| <= thr``).
"""

from __future__ import annotations

import math
from collections.abc import Mapping, Sequence

import numpy as np
import torch

from ..geometry import Pose2, pose_errors

METRE_THRESHOLDS: tuple[float, ...] = (0.25, 0.5, 1.0, 2.0)
DEGREE_THRESHOLDS: tuple[float, ...] = (1.0, 2.0, 4.0)
AXES: tuple[str, ...] = ("lateral", "longitudinal", "yaw")


def _key(thr: float) -> str:
    """``0.25 -> 'r0.25'``, ``1.0 -> 'r1'``."""
    return f"r{thr:g}"


def axis_summary(abs_err: np.ndarray, thresholds: Sequence[float]) -> dict[str, float]:
    """Mean, median and recalls of absolute errors.

    Args:
        abs_err: [F] absolute errors (metres or degrees).
        thresholds: recall thresholds in the same unit.
    Returns:
        ``{"mean", "median", "r<thr>"...}``; recall = fraction of frames with ``err <= thr``.
    """
    abs_err = np.abs(np.asarray(abs_err, dtype=np.float64))
    if abs_err.size == 0:
        out = {"mean": math.nan, "median": math.nan}
        out.update({_key(t): math.nan for t in thresholds})
        return out
    out = {"mean": float(abs_err.mean()), "median": float(np.median(abs_err))}
    out.update({_key(t): float((abs_err <= t).mean()) for t in thresholds})
    return out


def summarize_errors(errors: Mapping[str, np.ndarray]) -> dict[str, dict[str, float]]:
    """The paper's table from per-frame errors.

    Args:
        errors: ``lateral`` [F] and ``longitudinal`` [F] in metres, ``yaw`` [F] in **degrees**
            (signed or absolute).
    Returns:
        ``{"lateral": {...}, "longitudinal": {...}, "yaw": {...}}`` (see :func:`axis_summary`).
    """
    return {
        "lateral": axis_summary(errors["lateral"], METRE_THRESHOLDS),
        "longitudinal": axis_summary(errors["longitudinal"], METRE_THRESHOLDS),
        "yaw": axis_summary(errors["yaw"], DEGREE_THRESHOLDS),
    }


def frame_errors(T_est: Pose2, T_gt: Pose2) -> dict[str, np.ndarray]:
    """Signed per-frame errors with yaw in degrees.

    Args:
        T_est, T_gt: [F] poses.
    Returns:
        ``lateral``, ``longitudinal`` (m) and ``yaw`` (deg) arrays of shape [F].
    """
    e = pose_errors(T_est, T_gt)
    return {
        "lateral": e["lateral"].detach().double().cpu().numpy(),
        "longitudinal": e["longitudinal"].detach().double().cpu().numpy(),
        "yaw": torch.rad2deg(e["yaw"].detach().double()).cpu().numpy(),
    }


def format_table(rows: Mapping[str, Mapping[str, Mapping[str, float]]], title: str = "") -> str:
    """Markdown table with one row per method, the paper's columns.

    Args:
        rows: method name -> output of :func:`summarize_errors`.
    """
    cols: list[tuple[str, str]] = []
    for axis, thr in (("lateral", METRE_THRESHOLDS), ("longitudinal", METRE_THRESHOLDS), ("yaw", DEGREE_THRESHOLDS)):
        cols += [(axis, "mean"), (axis, "median")] + [(axis, _key(t)) for t in thr]
    short = {"lateral": "lat", "longitudinal": "lon", "yaw": "yaw"}
    unit = {"lateral": "m", "longitudinal": "m", "yaw": "°"}

    def head(axis: str, k: str) -> str:
        if k in ("mean", "median"):
            return f"{short[axis]} {k} ({unit[axis]})"
        return f"{short[axis]} {k[1:]}{unit[axis]} %"

    lines = [f"**{title}**", ""] if title else []
    lines.append("| method | " + " | ".join(head(a, k) for a, k in cols) + " |")
    lines.append("| --- " * (len(cols) + 1) + "|")
    for name, table in rows.items():
        cells = []
        for a, k in cols:
            v = table[a][k]
            cells.append(f"{v:.2f}" if k in ("mean", "median") else f"{100 * v:.1f}")
        lines.append(f"| {name} | " + " | ".join(cells) + " |")
    return "\n".join(lines)

"""Evaluation with the paper's protocol: frozen initial offsets, per-frame errors, baselines beside.

:func:`run_model` localizes every frame of a dataset and keeps per-frame estimates, covariances and
timings; :func:`evaluate` adds the baselines (initial pose, IPM + NCC search) on the same frames
and returns the tables.
"""

from __future__ import annotations

import random
import time
from collections.abc import Callable, Mapping, Sequence
from dataclasses import dataclass, field
from typing import Any

import numpy as np
import torch
from torch.utils.data import DataLoader, Dataset, Subset
from tqdm import tqdm

from ..data.sample import collate
from ..geometry import Pose2
from ..model import PureACL, localize
from .metrics import frame_errors, summarize_errors


@dataclass
class FrameResults:
    """Per-frame outputs of one method on one split (F frames).

    ``T_est``, ``T_init``, ``T_gt``: Pose2 [F] (float64); ``cov_map``: [F, 3, 3] or None;
    ``quality``: dict of [F] arrays; ``seconds``: [F] wall time per frame; ``names``: frame names.
    """

    T_est: Pose2
    T_init: Pose2
    T_gt: Pose2
    seconds: np.ndarray
    names: list[str]
    cov_map: torch.Tensor | None = None
    quality: dict[str, np.ndarray] = field(default_factory=dict)

    def errors(self) -> dict[str, np.ndarray]:
        return frame_errors(self.T_est, self.T_gt)

    def table(self) -> dict[str, Any]:
        """The paper's figures plus ``frames`` and ``seconds_per_frame``."""
        out: dict[str, Any] = dict(summarize_errors(self.errors()))
        out["frames"] = len(self.names)
        out["seconds_per_frame"] = float(np.mean(self.seconds)) if len(self.seconds) else float("nan")
        return out


def seed_everything(seed: int = 0) -> None:
    """Evaluation is deterministic: the random-keypoint ablation draws from these generators."""
    random.seed(seed)
    np.random.seed(seed)
    torch.manual_seed(seed)


def frame_subset(dataset: Dataset, max_frames: int | None) -> Dataset:
    """The first ``max_frames`` frames spread evenly over the split (all when None)."""
    n = len(dataset)  # type: ignore[arg-type]
    if not max_frames or max_frames >= n:
        return dataset
    idx = np.linspace(0, n - 1, max_frames).round().astype(int)
    return Subset(dataset, sorted(set(idx.tolist())))


def loader(dataset: Dataset, batch_size: int = 1, num_workers: int = 0) -> DataLoader:
    return DataLoader(dataset, batch_size=batch_size, shuffle=False, collate_fn=collate, num_workers=num_workers)


def _cat_pose(poses: Sequence[Pose2]) -> Pose2:
    return Pose2(torch.cat([p.data.detach().double().cpu() for p in poses]))


@torch.no_grad()
def run_model(model: PureACL, dataset: Dataset, batch_size: int = 1, progress: bool = True,
              desc: str = "eval", device: torch.device | str = "cpu") -> FrameResults:
    """Localize every frame of ``dataset`` from its (frozen) initial pose."""
    model = model.to(device).eval()
    est, init, gt, covs, secs, names = [], [], [], [], [], []
    quality: dict[str, list[np.ndarray]] = {}
    for batch in tqdm(loader(dataset, batch_size), desc=desc, disable=not progress, dynamic_ncols=True):
        t0 = time.perf_counter()
        res = localize(model, batch["images"].to(device), batch["cameras"].to(device),
                       batch["T_cam2body"].to(device), batch["sat_image"].to(device),
                       batch["sat_camera"].to(device), batch["T_init"].to(device))
        B = batch["images"].shape[0]
        secs += [(time.perf_counter() - t0) / B] * B
        est.append(res.pose)
        init.append(batch["T_init"])
        gt.append(batch["T_gt"])
        covs.append(res.cov_map.detach().double().cpu())
        for k, v in res.quality.items():
            quality.setdefault(k, []).append(v.detach().double().cpu().numpy())
        names += [m["name"] for m in batch["meta"]]
    return FrameResults(_cat_pose(est), _cat_pose(init), _cat_pose(gt), np.asarray(secs), names,
                        torch.cat(covs), {k: np.concatenate(v) for k, v in quality.items()})


def run_baseline(fn: Callable[[Mapping[str, Any]], Pose2], dataset: Dataset, progress: bool = True,
                 desc: str = "baseline") -> FrameResults:
    """Run a per-batch pose estimator ``fn(batch) -> Pose2 [B]`` over ``dataset``."""
    est, init, gt, secs, names = [], [], [], [], []
    for batch in tqdm(loader(dataset), desc=desc, disable=not progress, dynamic_ncols=True):
        t0 = time.perf_counter()
        pose = fn(batch)
        B = batch["images"].shape[0]
        secs += [(time.perf_counter() - t0) / B] * B
        est.append(pose)
        init.append(batch["T_init"])
        gt.append(batch["T_gt"])
        names += [m["name"] for m in batch["meta"]]
    return FrameResults(_cat_pose(est), _cat_pose(init), _cat_pose(gt), np.asarray(secs), names)


def initial_results(res: FrameResults) -> FrameResults:
    """The "no refinement" baseline: the initial pose itself, on the same frames."""
    return FrameResults(res.T_init, res.T_init, res.T_gt, np.zeros(len(res.names)), list(res.names))

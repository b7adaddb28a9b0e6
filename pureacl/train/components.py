"""The real pieces a training uses: PureACL, the KITTI/Ford cross-view datasets, checkpoints."""

from __future__ import annotations

from collections.abc import Mapping
from pathlib import Path
from typing import Any

import torch
import yaml
from torch.utils.data import ConcatDataset, Dataset

from ..data import ford, kitti
from ..data.sample import collate
from ..model import PureACL, read_checkpoint, save_checkpoint
from .trainer import TrainHooks

LAYOUTS = ("kitti", "ford")


def build_dataset(data_conf: Mapping[str, Any], split: str, overrides: Mapping[str, Any] | None = None) -> Dataset:
    """A cross-view dataset of the configured layout.

    Args:
        data_conf: ``{"layout": kitti|ford, "root": DIR, "extra_roots": [DIR...], "conf": {...dataset conf}}``;
            the same split of every extra root is appended (``ConcatDataset``).
        split: split name (KITTI: ``ROOT/<split>_files.txt``; Ford: a key of ``conf.splits`` or a log id).
        overrides: extra dataset-conf entries (e.g. offset ranges of a study), merged over ``data_conf.conf``.
    """
    conf = {**dict(data_conf.get("conf") or {}), **dict(overrides or {})}
    roots = [data_conf["root"], *(data_conf.get("extra_roots") or [])]
    parts = [_one_dataset(data_conf["layout"], r, split, conf) for r in roots]
    return parts[0] if len(parts) == 1 else ConcatDataset(parts)


def _one_dataset(layout: str, root: str | Path, split: str, conf: Mapping[str, Any]) -> Dataset:
    if layout == "kitti":
        return kitti.KittiCrossView(root, split, dict(conf))
    if layout == "ford":
        return ford.FordCrossView(root, ford_logs(root, split), dict(conf))
    raise ValueError(f"unknown layout {layout!r}; choose from {LAYOUTS}")


def ford_logs(root: str | Path, split: str) -> str | list[str]:
    """The logs of a split listed in ``ROOT/splits.yaml`` (written by ``pureacl sim``), else ``split``
    itself (a key of the loader's ``conf.splits`` or a log id)."""
    path = Path(root) / "splits.yaml"
    if path.exists():
        with open(path) as f:
            splits = yaml.safe_load(f) or {}
        if split in splits:
            return list(splits[split])
    return split


def reseed_dataset(dataset: Dataset, seed: int) -> None:
    """Make a dataset's random initial offsets a function of ``seed`` (and the index).

    The loaders draw offsets from ``conf["seed"]`` and the index; frozen split offsets win.
    """
    for part in getattr(dataset, "datasets", ()):  # ConcatDataset
        reseed_dataset(part, seed)
    conf = getattr(dataset, "conf", None)
    if isinstance(conf, dict) and "seed" in conf:
        conf["seed"] = int(seed)


def save(path: Path, model: torch.nn.Module, conf: Mapping[str, Any], extra: Mapping[str, Any]) -> None:
    """A model checkpoint (loadable by :func:`pureacl.model.load_model`) carrying the training state."""
    save_checkpoint(path, model, conf=model.conf, extra={**dict(extra), "train_conf": dict(conf)})


def load(path: Path) -> dict:
    ckpt = read_checkpoint(path)
    return {"model": ckpt["state_dict"], "extra": ckpt["extra"], "conf": ckpt["conf"]}


def pureacl_hooks() -> TrainHooks:
    return TrainHooks(build_model=lambda conf: PureACL(dict(conf)), build_dataset=build_dataset, collate=collate,
                      save=save, load=load, reseed=reseed_dataset)

"""Tiny stand-ins for the model and dataset, with the interfaces the trainer uses."""

from __future__ import annotations

from pathlib import Path

import torch
from torch.utils.data import Dataset, default_collate

from pureacl.train.trainer import TrainHooks


class FakeDataset(Dataset):
    """x = fixed features + per-draw noise from the global torch RNG; y = w_true . x."""

    def __init__(self, n: int = 24):
        g = torch.Generator().manual_seed(1)
        self.x = torch.randn(n, 4, generator=g)
        self.w = torch.tensor([1.0, -2.0, 0.5, 3.0])

    def __len__(self) -> int:
        return len(self.x)

    def __getitem__(self, i: int) -> dict:
        x = self.x[i] + 0.1 * torch.randn(4)
        return {"x": x, "y": (x * self.w).sum()}


class FakeModel(torch.nn.Module):
    def __init__(self, conf):
        super().__init__()
        self.conf = dict(conf)
        self.lin = torch.nn.Linear(4, 8)
        self.out = torch.nn.Linear(8, 1)
        self.drop = torch.nn.Dropout(0.2)

    def forward(self, batch):
        return {"y": self.out(self.drop(torch.relu(self.lin(batch["x"])))).squeeze(-1)}

    def loss(self, pred, batch):
        return {"total": (pred["y"] - batch["y"]) ** 2}

    def metrics(self, pred, batch):
        return {"reprojection_error": (pred["y"] - batch["y"]).abs()}


def _save(path: Path, model, conf, extra) -> None:
    torch.save({"model": model.state_dict(), "conf": dict(conf), "extra": dict(extra)}, path)


def _load(path: Path) -> dict:
    return torch.load(path, weights_only=False)


def fake_hooks(n: int = 24) -> TrainHooks:
    return TrainHooks(build_model=FakeModel, build_dataset=lambda conf, split: FakeDataset(n),
                      collate=default_collate, save=_save, load=_load)

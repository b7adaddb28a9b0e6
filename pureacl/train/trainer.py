"""Training loop: resumable, distributed (torchrun + DistributedDataParallel), logged to CSV.

One call, :func:`train`, runs a whole training from a config. Everything that decides the
trajectory of a run (model, optimizer and scheduler states, RNG states, global step, data
order) is in its checkpoint, so ``train`` on an interrupted run's folder continues it with no
loss of progress: an interrupted-then-resumed run ends with the same parameters as an
uninterrupted one.
"""

from __future__ import annotations

import csv
import math
import os
import random
import time
from collections.abc import Callable, Mapping
from dataclasses import dataclass
from pathlib import Path
from typing import Any

import numpy as np
import torch
import torch.distributed as dist
from torch.nn.parallel import DistributedDataParallel
from torch.utils.data import DataLoader, Dataset
from tqdm import tqdm

from ..config import dump_config, structured
from .augment import augment_batch
from .conf import TrainConf
from .sampling import ResumableBatchSampler, SeededDataset, steps_per_epoch

# the defaults of train(): keys, types and comments in pureacl.train.conf.TrainConf
DEFAULT_TRAIN_CONF = structured(TrainConf)


@dataclass
class TrainHooks:
    """The pieces a training needs from the model and data packages (replaceable in tests).

    ``build_model(model_conf) -> nn.Module`` with ``forward(batch) -> pred``,
    ``loss(pred, batch) -> dict[str, Tensor[B]]`` (key ``total``) and
    ``metrics(pred, batch) -> dict[str, Tensor[B]]``;
    ``build_dataset(data_conf, split) -> Dataset``; ``collate(list) -> batch``;
    ``save(path, model, conf, extra)`` writes a checkpoint and ``load(path) -> dict`` reads it
    back with keys ``model`` (state dict) and ``extra``; ``reseed(dataset, seed)`` (optional) sets
    the seed of a dataset's own offset generator per epoch.
    """

    build_model: Callable[[Mapping[str, Any]], torch.nn.Module]
    build_dataset: Callable[[Mapping[str, Any], str], Dataset]
    collate: Callable[[list], Any]
    save: Callable[[Path, torch.nn.Module, Mapping[str, Any], Mapping[str, Any]], None]
    load: Callable[[Path], dict]
    reseed: Callable[[Dataset, int], None] | None = None


# ---------------------------------------------------------------------------------------------
# distributed helpers


@dataclass(frozen=True)
class DistInfo:
    rank: int = 0
    world_size: int = 1
    local_rank: int = 0

    @property
    def is_main(self) -> bool:
        return self.rank == 0


def init_distributed(device: torch.device) -> DistInfo:
    """Join the torchrun process group if the environment asks for one (gloo on CPU)."""
    world = int(os.environ.get("WORLD_SIZE", "1"))
    if world <= 1:
        return DistInfo()
    if not dist.is_initialized():
        dist.init_process_group(backend="nccl" if device.type == "cuda" else "gloo")
    return DistInfo(dist.get_rank(), dist.get_world_size(), int(os.environ.get("LOCAL_RANK", "0")))


def resolve_device(name: str, info: DistInfo | None = None) -> torch.device:
    if name == "auto":
        name = "cuda" if torch.cuda.is_available() else "cpu"
    if name == "cuda" and info is not None:
        return torch.device("cuda", info.local_rank)
    return torch.device(name)


def batch_to(batch: Any, device: torch.device) -> Any:
    """Move tensors and tensor-backed value types (``.to``) of a batch to ``device``."""
    if device.type == "cpu":
        return batch
    if isinstance(batch, Mapping):
        return {k: batch_to(v, device) for k, v in batch.items()}
    if isinstance(batch, list | tuple):
        return type(batch)(batch_to(v, device) for v in batch)
    if hasattr(batch, "to") and not isinstance(batch, str | bytes):
        return batch.to(device)
    return batch


# ---------------------------------------------------------------------------------------------
# schedule, RNG and checkpoint state


def lr_factor(step: int, conf: Mapping[str, Any], max_steps: int) -> float:
    """Learning-rate multiplier at ``step`` (a pure function, so the scheduler resumes exactly)."""
    warm = int(conf["warmup_steps"])
    if warm > 0 and step < warm:
        return (step + 1) / warm
    floor = float(conf["final_lr_factor"])
    frac = min(1.0, (step - warm) / max(1, max_steps - warm))
    if conf["schedule"] == "constant":
        return 1.0
    if conf["schedule"] == "cosine":
        return floor + (1 - floor) * 0.5 * (1 + math.cos(math.pi * frac))
    return 1.0 if frac < 0.7 else floor  # "step" (OptimConf.schedule admits nothing else)


def rng_state() -> dict[str, Any]:
    return {"python": random.getstate(), "numpy": np.random.get_state(), "torch": torch.get_rng_state(),
            "cuda": torch.cuda.get_rng_state_all() if torch.cuda.is_available() else None}


def set_rng_state(state: Mapping[str, Any]) -> None:
    random.setstate(state["python"])
    np.random.set_state(state["numpy"])
    torch.set_rng_state(state["torch"])
    if state.get("cuda") is not None and torch.cuda.is_available():
        torch.cuda.set_rng_state_all(state["cuda"])


def checkpoint_path(out_dir: Path, step: int) -> Path:
    return out_dir / f"checkpoint_{step:07d}.pt"


def latest_checkpoint(out_dir: Path) -> Path | None:
    """The newest ``checkpoint_*.pt`` of a run folder (``last.pt`` is a copy of it)."""
    found = sorted(out_dir.glob("checkpoint_*.pt"))
    return found[-1] if found else None


# ---------------------------------------------------------------------------------------------
# the loop


class CsvLog:
    """Append-only CSV log; the header is fixed by the first row written."""

    def __init__(self, path: Path):
        self.path = path
        self.fields: list[str] | None = None
        if path.exists():
            with open(path) as f:
                self.fields = next(csv.reader(f), None)

    def truncate_after(self, step: int) -> None:
        """Drop rows logged after ``step`` (by a run interrupted after its last checkpoint)."""
        if not self.path.exists():
            return
        with open(self.path) as f:
            rows = list(csv.reader(f))
        keep = rows[:1] + [r for r in rows[1:] if r and float(r[0]) <= step]
        with open(self.path, "w", newline="") as f:
            csv.writer(f).writerows(keep)

    def write(self, row: Mapping[str, Any]) -> None:
        new = self.fields is None
        if new:
            self.fields = list(row)
        with open(self.path, "a", newline="") as f:
            w = csv.DictWriter(f, fieldnames=self.fields, extrasaction="ignore")
            if new:
                w.writeheader()
            w.writerow(row)


def _make_loader(dataset: Dataset, conf: Mapping[str, Any], hooks: TrainHooks, start: int, num: int,
                 info: DistInfo) -> DataLoader:
    t = conf["train"]
    sampler = ResumableBatchSampler(len(dataset), t["batch_size"], t["seed"], start, num,  # type: ignore[arg-type]
                                    info.rank, info.world_size)
    # the loader's own generator keeps the global RNG (dropout etc.) untouched by iterator creation
    return DataLoader(SeededDataset(dataset, t["seed"], hooks.reseed), batch_sampler=sampler, collate_fn=hooks.collate,
                      num_workers=t["num_workers"], generator=torch.Generator().manual_seed(int(t["seed"])))


def _reduce_mean(values: dict[str, float], info: DistInfo) -> dict[str, float]:
    if info.world_size == 1 or not values:
        return values
    keys = sorted(values)
    t = torch.tensor([values[k] for k in keys], dtype=torch.float64)
    dist.all_reduce(t)
    return {k: float(v) / info.world_size for k, v in zip(keys, t.tolist())}


def _out_of_time(stop_after: float, t0: float, info: DistInfo) -> bool:
    """Whether the wall-time budget is spent; rank 0 decides for every process."""
    if stop_after <= 0:
        return False
    flag = torch.tensor([float(time.time() - t0 > stop_after)])
    if info.world_size > 1:
        dist.broadcast(flag, src=0)
    return bool(flag.item())


def _step(model: torch.nn.Module, core: torch.nn.Module, batch: Any, optim: torch.optim.Optimizer,
          grad_clip: float) -> dict[str, float]:
    """One optimisation step; returns the batch means of the losses and metrics."""
    pred = model(batch)
    losses = core.loss(pred, batch)
    loss = losses["total"].mean()
    optim.zero_grad(set_to_none=True)
    loss.backward()
    if grad_clip > 0:
        torch.nn.utils.clip_grad_norm_(core.parameters(), grad_clip)
    optim.step()
    out = {f"loss/{k}": float(v.detach().float().mean()) for k, v in losses.items()}
    with torch.no_grad():
        metrics = core.metrics(pred, batch)
    out.update({f"metric/{k}": float(v.detach().float().mean()) for k, v in metrics.items()
                if torch.is_tensor(v) and v.numel() > 0})
    return out


def _save(out_dir: Path, step: int, core: torch.nn.Module, optim, sched, conf, hooks: TrainHooks,
          elapsed: float) -> Path:
    path = checkpoint_path(out_dir, step)
    extra = {"step": step, "optimizer": optim.state_dict(), "scheduler": sched.state_dict(),
             "rng": rng_state(), "train_conf": dict(conf), "elapsed_s": elapsed}
    tmp = path.with_suffix(".tmp")
    hooks.save(tmp, core, conf, extra)
    os.replace(tmp, path)
    keep = int(conf["train"]["keep_checkpoints"])
    for old in sorted(out_dir.glob("checkpoint_*.pt"))[:-keep] if keep > 0 else []:
        old.unlink()
    return path


def train(conf: Mapping[str, Any], hooks: TrainHooks, resume: str | Path | None = "auto") -> Path:
    """Train (or continue training) a model.

    Args:
        conf: full config (see :data:`DEFAULT_TRAIN_CONF`).
        hooks: model/data/checkpoint functions.
        resume: ``"auto"`` continues from the newest checkpoint in ``output.dir`` if any, a path
            continues from that checkpoint, ``None`` starts afresh.
    Returns:
        path of the final checkpoint.
    """
    t = conf["train"]
    device = resolve_device(t["device"])
    info = init_distributed(device)
    device = resolve_device(t["device"], info)
    if t["threads"]:
        torch.set_num_threads(int(t["threads"]))
    out_dir = Path(conf["output"]["dir"])
    if info.is_main:
        out_dir.mkdir(parents=True, exist_ok=True)
        dump_config(conf, out_dir / "config.yaml")

    torch.manual_seed(int(t["seed"]))
    random.seed(int(t["seed"]))
    np.random.seed(int(t["seed"]))
    core = hooks.build_model(conf["model"]).to(device)
    optim = torch.optim.Adam(core.parameters(), lr=float(conf["optim"]["lr"]),
                             weight_decay=float(conf["optim"]["weight_decay"]))
    sched = torch.optim.lr_scheduler.LambdaLR(optim, lambda s: lr_factor(s, conf["optim"], t["max_steps"]))
    step, elapsed = 0, 0.0

    ckpt = latest_checkpoint(out_dir) if resume == "auto" else (Path(resume) if resume else None)
    if ckpt is not None:
        state = hooks.load(ckpt)
        core.load_state_dict(state["model"])
        extra = state["extra"]
        optim.load_state_dict(extra["optimizer"])
        sched.load_state_dict(extra["scheduler"])
        set_rng_state(extra["rng"])
        step, elapsed = int(extra["step"]), float(extra.get("elapsed_s", 0.0))
    elif conf.get("init_from"):
        core.load_state_dict(hooks.load(Path(conf["init_from"]))["model"], strict=False)

    model = core
    if info.world_size > 1:
        model = DistributedDataParallel(core, device_ids=[device.index] if device.type == "cuda" else None,
                                        find_unused_parameters=bool(t["find_unused_parameters"]))

    dataset = hooks.build_dataset(conf["data"], conf["data"]["train_split"])
    spe = steps_per_epoch(len(dataset), t["batch_size"], info.world_size)  # type: ignore[arg-type]
    remaining = max(0, int(t["max_steps"]) - step)
    loader = _make_loader(dataset, conf, hooks, step, remaining, info)
    log = CsvLog(out_dir / "log.csv") if info.is_main else None
    if log is not None:
        log.truncate_after(step)
    bar = tqdm(total=int(t["max_steps"]), initial=step, disable=not (info.is_main and t["progress"]),
               dynamic_ncols=True, desc="train")
    core.train()
    t0, last = time.time() - elapsed, step
    stop_after = float(t["max_minutes"]) * 60
    running: dict[str, float] = {}
    for batch in loader:
        ts = time.time()
        batch = augment_batch(batch_to(batch, device), t["augment"])
        values = _step(model, core, batch, optim, float(conf["optim"]["grad_clip"]))
        sched.step()
        step += 1
        running = {k: 0.9 * running.get(k, v) + 0.1 * v for k, v in values.items()}
        bar.update(1)
        bar.set_postfix(loss=f"{running.get('loss/total', math.nan):.3f}",
                        reproj=f"{running.get('loss/reproj', math.nan):.2f}",
                        err_m=f"{running.get('metric/t_m', math.nan):.2f}")
        if step % int(t["log_every"]) == 0 or step == int(t["max_steps"]):
            values = _reduce_mean(values, info)
            if log is not None:
                log.write({"step": step, "epoch": step / spe, "lr": sched.get_last_lr()[0],
                           "sec_per_step": time.time() - ts, "wall_s": time.time() - t0, **values})
        out_of_time = _out_of_time(stop_after, t0, info) or 0 < int(t["stop_at_step"]) <= step
        if step % int(t["checkpoint_every"]) == 0 or step == int(t["max_steps"]) or out_of_time:
            if info.is_main:
                _save(out_dir, step, core, optim, sched, conf, hooks, time.time() - t0)
            last = step
        if out_of_time:
            break
    bar.close()
    if info.is_main and last != step:
        _save(out_dir, step, core, optim, sched, conf, hooks, time.time() - t0)
    if info.world_size > 1:
        dist.barrier()
    return checkpoint_path(out_dir, step)

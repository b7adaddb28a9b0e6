"""Resumable, distributed data order.

The order of training samples is a pure function of ``(seed, epoch)``, and each sample's own
randomness (e.g. its random initial-pose offset) is a pure function of ``(seed, epoch, index)``.
A run resumed at global step ``s`` therefore sees exactly the batches an uninterrupted run sees,
whatever the number of loader workers.
"""

from __future__ import annotations

import random
from collections.abc import Callable, Iterator

import numpy as np
import torch
from torch.utils.data import Dataset, Sampler


def steps_per_epoch(num_samples: int, batch_size: int, world_size: int = 1) -> int:
    """Full global batches per epoch (the last incomplete one is dropped)."""
    n = num_samples // (batch_size * world_size)
    if n == 0:
        raise ValueError(f"dataset of {num_samples} samples is smaller than one global batch "
                         f"({batch_size} x {world_size} processes)")
    return n


def epoch_permutation(num_samples: int, seed: int, epoch: int) -> torch.Tensor:
    """[num_samples] permutation of the sample indices for one epoch."""
    g = torch.Generator().manual_seed(int(seed) * 100_003 + int(epoch))
    return torch.randperm(num_samples, generator=g)


class ResumableBatchSampler(Sampler[list[tuple[int, int]]]):
    """Yields this process's batches of ``(epoch, index)`` keys from global step ``start_step`` on.

    Global step ``k`` of an epoch uses permutation entries ``[k*B*W, (k+1)*B*W)``; process ``rank``
    takes the ``rank``-th block of ``B`` of them. Iteration runs for ``num_steps`` steps and
    crosses epochs as needed.
    """

    def __init__(self, num_samples: int, batch_size: int, seed: int, start_step: int, num_steps: int,
                 rank: int = 0, world_size: int = 1):
        self.n, self.bs, self.seed = num_samples, batch_size, seed
        self.start, self.num_steps = start_step, num_steps
        self.rank, self.world = rank, world_size
        self.spe = steps_per_epoch(num_samples, batch_size, world_size)

    def __len__(self) -> int:
        return self.num_steps

    def __iter__(self) -> Iterator[list[tuple[int, int]]]:
        perm, perm_epoch = None, -1
        for step in range(self.start, self.start + self.num_steps):
            epoch, k = divmod(step, self.spe)
            if epoch != perm_epoch:
                perm, perm_epoch = epoch_permutation(self.n, self.seed, epoch), epoch
            lo = (k * self.world + self.rank) * self.bs
            yield [(epoch, int(i)) for i in perm[lo:lo + self.bs]]


def sample_seed(seed: int, epoch: int, index: int) -> int:
    """The seed of one sample draw (fits 32 bits for numpy)."""
    return (int(seed) * 1_000_003 + int(epoch) * 7_919 * 1_000_033 + int(index) * 2_654_435_761) % (2**32)


class SeededDataset(Dataset):
    """Wraps a dataset so that item ``(epoch, index)`` is drawn under a fixed RNG state.

    Python's, numpy's and torch's global generators are seeded from ``(seed, epoch, index)``
    before the wrapped ``__getitem__`` runs and restored afterwards, so the sample is the same
    in any process, worker, or resumed run. ``reseed(dataset, s)``, when given, also hands the
    per-epoch seed to datasets that draw from their own generators.
    """

    def __init__(self, dataset: Dataset, seed: int, reseed: Callable[[Dataset, int], None] | None = None):
        self.dataset, self.seed, self.reseed = dataset, seed, reseed

    def __len__(self) -> int:
        return len(self.dataset)  # type: ignore[arg-type]

    def __getitem__(self, key: tuple[int, int] | int):
        epoch, index = key if isinstance(key, tuple) else (0, key)
        s = sample_seed(self.seed, epoch, index)
        states = (random.getstate(), np.random.get_state(), torch.get_rng_state())
        random.seed(s)
        np.random.seed(s)
        torch.manual_seed(s)
        if self.reseed is not None:
            self.reseed(self.dataset, sample_seed(self.seed, epoch, -1))
        try:
            return self.dataset[index]
        finally:
            random.setstate(states[0])
            np.random.set_state(states[1])
            torch.set_rng_state(states[2])

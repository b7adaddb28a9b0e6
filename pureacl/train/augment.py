"""Photometric augmentation of training batches, drawn independently for the ground views and the
satellite patch.

The rendered worlds fix one appearance per drive and place, so a few thousand frames show the
network only a few dozen colourings of each view. Drawing a fresh exposure, white balance, contrast,
saturation, gamma, blur and noise for every image at every step makes the two views' appearances
unrelated, which is what a camera and an orthophoto taken years apart look like. Geometry (and so
the poses, cameras and masks) is untouched. Configured by :class:`pureacl.train.conf.AugmentConf`
(``train.augment``); evaluation never augments.
"""

from __future__ import annotations

from collections.abc import Mapping
from typing import Any

import torch
import torch.nn.functional as F

_LUMA = (0.299, 0.587, 0.114)


def _uniform(n: int, half: float, gen: torch.Generator | None, device) -> torch.Tensor:
    return (2 * torch.rand(n, generator=gen, device=device) - 1) * half


def _blur(x: torch.Tensor, sigma: torch.Tensor) -> torch.Tensor:
    """Separable 5-tap Gaussian blur of ``x [M, 3, H, W]`` with a per-image ``sigma [M]`` (px)."""
    t = torch.arange(-2, 3, dtype=x.dtype, device=x.device)
    k = torch.exp(-0.5 * (t[None] / sigma[:, None].clamp(min=1e-3)) ** 2)
    k = k / k.sum(-1, keepdim=True)                                   # [M, 5]
    M, C, H, W = x.shape
    y = x.reshape(1, M * C, H, W)
    kc = k.repeat_interleave(C, 0)                                    # [M*C, 5]
    y = F.conv2d(F.pad(y, (2, 2, 0, 0), mode="replicate"), kc[:, None, None, :], groups=M * C)
    y = F.conv2d(F.pad(y, (0, 0, 2, 2), mode="replicate"), kc[:, None, :, None], groups=M * C)
    return y.reshape(M, C, H, W)


def photometric(x: torch.Tensor, conf: Mapping[str, Any], gen: torch.Generator | None = None) -> torch.Tensor:
    """Randomly re-colour images ``x [M, 3, H, W]`` in [0, 1] (each image its own draw) -> ``[M, 3, H, W]``.

    Per image, with probability ``prob``: exposure gain ``exp(U(-brightness, brightness))``, white
    balance (per-channel gains ``exp(U(-white_balance, white_balance))``), contrast around the image
    mean and saturation around its luma (factors ``exp(U(-c, c))``), gamma ``exp(U(-gamma, gamma))``,
    a Gaussian blur (sigma up to ``blur_sigma`` px) with probability ``blur_prob``, and Gaussian
    noise with sigma up to ``noise``; then clamped to [0, 1].
    """
    M, dev = x.shape[0], x.device
    on = (torch.rand(M, generator=gen, device=dev) < conf["prob"]).to(x.dtype)[:, None, None, None]

    def factor(half: float, n: int = M) -> torch.Tensor:
        return torch.exp(_uniform(n, half, gen, dev))

    y = x * factor(conf["brightness"])[:, None, None, None]
    y = y * factor(conf["white_balance"], 3 * M).reshape(M, 3, 1, 1)
    mean = y.mean((1, 2, 3), keepdim=True)
    y = mean + (y - mean) * factor(conf["contrast"])[:, None, None, None]
    luma = (y * y.new_tensor(_LUMA)[None, :, None, None]).sum(1, keepdim=True)
    y = luma + (y - luma) * factor(conf["saturation"])[:, None, None, None]
    y = y.clamp(0, 1) ** factor(conf["gamma"])[:, None, None, None]
    if conf["blur_prob"] > 0 and conf["blur_sigma"] > 0:
        sig = torch.rand(M, generator=gen, device=dev) * conf["blur_sigma"]
        blur = (torch.rand(M, generator=gen, device=dev) < conf["blur_prob"]).to(x.dtype)[:, None, None, None]
        y = blur * _blur(y, sig) + (1 - blur) * y
    if conf["noise"] > 0:
        sig = torch.rand(M, 1, 1, 1, generator=gen, device=dev) * conf["noise"]
        y = y + sig * torch.randn(y.shape, generator=gen, device=dev, dtype=y.dtype)
    return (on * y.clamp(0, 1) + (1 - on) * x).to(x.dtype)


def augment_batch(batch: Any, conf: Mapping[str, Any], gen: torch.Generator | None = None) -> Any:
    """A copy of a training batch whose ``images [B, N, 3, H, W]`` and ``sat_image [B, 3, S, S]`` are
    re-coloured by :func:`photometric`, each image independently (``conf.enabled`` false: the batch
    itself, whatever its type)."""
    if not conf["enabled"]:
        return batch
    out = dict(batch)
    imgs = batch["images"]
    out["images"] = photometric(imgs.flatten(0, 1), conf, gen).reshape(imgs.shape)
    if conf["satellite"] and "sat_image" in batch:
        out["sat_image"] = photometric(batch["sat_image"], conf, gen)
    return out

"""SAFCE: the shared U-Net that extracts features and two confidence maps per level.

One network serves the satellite image and every ground camera. Each output level (coarse
to fine) gives an L2-normalised feature map, a view-consistent confidence ``V`` and an
on-ground confidence ``O``. Confidences use a reverse sigmoid ``sigmoid(-x)`` whose
convolution starts at zero, so every confidence starts at exactly 0.5.
"""

from __future__ import annotations

from dataclasses import dataclass

import torch
import torch.nn.functional as F
from torch import nn


@dataclass
class LevelOutput:
    """One pyramid level. ``feat [B, D, h, w]`` (unit norm per pixel; channels-last memory from the fused
    inference path), ``V``/``O`` ``[B, h, w]``."""

    feat: torch.Tensor
    V: torch.Tensor
    O: torch.Tensor


def _norm(kind: str, channels: int) -> nn.Module:
    if kind == "batch":
        return nn.BatchNorm2d(channels)
    if kind == "group":
        return nn.GroupNorm(max(1, min(8, channels // 4)), channels)
    if kind == "none":
        return nn.Identity()
    raise ValueError(f"unknown norm {kind!r} (batch, group, none)")


def _conv(cin: int, cout: int, stride: int, norm: str) -> nn.Sequential:
    return nn.Sequential(nn.Conv2d(cin, cout, 3, stride, 1, bias=norm == "none"), _norm(norm, cout),
                         nn.ReLU(inplace=True))


class UNet(nn.Module):
    """U-Net whose encoder stage i runs at stride ``first_stride * 2**i``.

    Args:
        in_channels: 3 (RGB) or 6 (RGB + spatial embedding).
        encoder_channels: channels per encoder stage, fine to coarse.
        first_stride: 1 or 2, stride of the first stage.
        output_strides: strides of the output levels, coarse to fine (each a stage stride).
        feature_dims: feature channels per output level.
        num_confidences: 2 (V and O) or 1 (single-confidence ablation: O is constant 1).
        norm: ``group`` (default of the model), ``batch`` or ``none``. With shared weights,
            BatchNorm's running statistics average the satellite and ground passes, which differ
            from either pass's batch statistics, so eval mode drifts from training.
    """

    def __init__(self, in_channels: int, encoder_channels: list[int], first_stride: int,
                 output_strides: list[int], feature_dims: list[int], num_confidences: int, norm: str,
                 head_extra: int = 0):
        super().__init__()
        if len(output_strides) != len(feature_dims):
            raise ValueError("output_strides and feature_dims must have the same length")
        strides = [first_stride * 2**i for i in range(len(encoder_channels))]
        self.out_stages = []
        for s in output_strides:
            if s not in strides:
                raise ValueError(f"output stride {s} is not a stage stride {strides}")
            self.out_stages.append(strides.index(s))
        self.output_strides = list(output_strides)
        self.num_confidences = num_confidences
        enc, cin = [], in_channels
        for i, c in enumerate(encoder_channels):
            stride = first_stride if i == 0 else 2
            enc.append(nn.Sequential(_conv(cin, c, stride, norm), _conv(c, c, 1, norm)))
            cin = c
        self.encoder = nn.ModuleList(enc)
        self.min_stage = min(self.out_stages)
        # decoder stage i fuses the upsampled stage i+1 with the skip of encoder stage i
        self.decoder = nn.ModuleDict({
            str(i): _conv(encoder_channels[i + 1] + encoder_channels[i], encoder_channels[i], 1, norm)
            for i in range(self.min_stage, len(encoder_channels) - 1)})
        self.head_extra = head_extra   # extra head input channels (forward's head_inputs; zeros when not given)
        self.feat_heads = nn.ModuleList(nn.Conv2d(encoder_channels[k] + head_extra, d, 1)
                                        for k, d in zip(self.out_stages, feature_dims))
        self.conf_heads = nn.ModuleList(nn.Conv2d(encoder_channels[k] + head_extra, num_confidences, 3, 1, 1)
                                        for k in self.out_stages)
        for head in self.conf_heads:  # sigmoid(-0) = 0.5 everywhere at initialisation
            nn.init.zeros_(head.weight)
            nn.init.zeros_(head.bias)

    def forward(self, x: torch.Tensor, head_inputs: list[torch.Tensor] | None = None) -> list[LevelOutput]:
        """``x [B, C_in, H, W]`` -> one :class:`LevelOutput` per output stride, coarse to fine. ``head_inputs``:
        with ``head_extra`` > 0, ``[B, head_extra, h, w]`` per output level appended to the heads' input (zeros
        when None).

        Without gradient recording on a CPU the convolutions run channels-last (about 30 % faster per
        frame on one core, equal to float tolerance); there the features come in channels-last memory (the
        layout the LM's map kernel reads), the confidences contiguous."""
        if not torch.is_grad_enabled() and x.device.type == "cpu":
            kernels = _glue_kernels(x)
            if kernels is not None:
                return self._forward_fused(x, kernels, head_inputs)
            x = x.contiguous(memory_format=torch.channels_last)
        skips = []
        for stage in self.encoder:
            x = stage(x)
            skips.append(x)
        dec = {len(skips) - 1: skips[-1]}
        y = skips[-1]
        for i in range(len(skips) - 2, self.min_stage - 1, -1):
            y = F.interpolate(y, size=skips[i].shape[-2:], mode="bilinear", align_corners=False)
            y = self.decoder[str(i)](torch.cat([y, skips[i]], 1))
            dec[i] = y
        out = []
        for i, (k, fh, ch) in enumerate(zip(self.out_stages, self.feat_heads, self.conf_heads)):
            h_in = self._head_input(dec[k], head_inputs, i)
            feat = unit_channels(fh(h_in)).contiguous()
            conf = torch.sigmoid(-ch(h_in)).contiguous()
            O = conf[:, 1] if self.num_confidences == 2 else torch.ones_like(conf[:, 0])
            out.append(LevelOutput(feat, conf[:, 0], O))
        return out

    def _head_input(self, y: torch.Tensor, head_inputs: list[torch.Tensor] | None, i: int) -> torch.Tensor:
        """The heads' input of output level ``i``: ``y`` with the ``head_extra`` channels appended."""
        if not self.head_extra:
            return y
        extra = (y.new_zeros(y.shape[0], self.head_extra, *y.shape[-2:]) if head_inputs is None
                 else head_inputs[i].to(y.dtype))
        return torch.cat([y, extra], 1)


    def _forward_fused(self, x: torch.Tensor, kernels, head_inputs: list[torch.Tensor] | None = None
                       ) -> list[LevelOutput]:
        """:meth:`forward` on a CPU without gradients, channels-last, with the glue between the convolutions
        fused (``csrc/unet_kernels.cpp``: GroupNorm + ReLU in place, upsampling written into the skip
        concatenation, both heads of a level as one matrix product per pixel: the unit features written
        channels-last, the confidences channels-first). Equal to the module path to float rounding."""
        x = x.contiguous(memory_format=torch.channels_last)
        skips = []
        for stage in self.encoder:
            for block in stage:
                x = _block_fused(block, x, kernels)
            skips.append(x)
        dec = {len(skips) - 1: skips[-1]}
        y = skips[-1]
        for i in range(len(skips) - 2, self.min_stage - 1, -1):
            y = _block_fused(self.decoder[str(i)], kernels.upsample_cat(y, skips[i]), kernels)
            dec[i] = y
        out = []
        for i, (k, fh, ch) in enumerate(zip(self.out_stages, self.feat_heads, self.conf_heads)):
            h_in = self._head_input(dec[k], head_inputs, i).contiguous(memory_format=torch.channels_last)
            feat, conf = kernels.level_heads(h_in, fh.weight, fh.bias, ch.weight, ch.bias)
            O = conf[:, 1] if self.num_confidences == 2 else torch.ones_like(conf[:, 0])
            out.append(LevelOutput(feat, conf[:, 0], O))
        return out


def cat_inputs(parts: list[torch.Tensor]) -> torch.Tensor:
    """``torch.cat(parts, 1)`` of the U-Net's inputs ``[B, C_i, H, W]``; where the fused inference path will
    run (no gradients, a CPU, the kernels built) it is written channels-last, the layout that path reads."""
    kernels = _glue_kernels(parts[0])
    return torch.cat(parts, 1) if kernels is None else kernels.cat_channels_last(parts)


def _glue_kernels(x: torch.Tensor):
    """The compiled module with the U-Net's glue kernels where they apply to ``x`` (see
    :func:`pureacl.model.lm_fast.kernels_for_maps`: ``$PUREACL_LM_BACKEND=torch`` turns them off), else None."""
    from . import lm_fast

    return lm_fast.kernels_for_maps(x, "auto")


def _block_fused(block: nn.Sequential, x: torch.Tensor, kernels) -> torch.Tensor:
    """One ``conv -> norm -> ReLU`` block of :func:`_conv` on a channels-last ``x``; GroupNorm and the ReLU
    in one in-place kernel."""
    conv, norm, _ = block
    y = F.conv2d(x, _channels_last_weight(conv), conv.bias, conv.stride, conv.padding, conv.dilation, conv.groups)
    y = y.contiguous(memory_format=torch.channels_last)
    if isinstance(norm, nn.GroupNorm):
        return kernels.group_norm_relu_(y, norm.num_groups, *_group_norm_affine(norm), norm.eps)
    return F.relu(norm(y))


def _kept(module: nn.Module, slot: str, sources: tuple[torch.Tensor, ...], make):
    """``make()``, a value derived from the tensors ``sources`` of ``module``, kept on the module until one of
    them changes (its version counter or storage); computed every call for inference tensors, which have no
    version counter."""
    try:
        key = [(t._version, t.data_ptr(), t.dtype) for t in sources]
    except RuntimeError:   # an inference tensor: no version counter
        return make()
    kept = module.__dict__.get(slot)
    if kept is None or kept[0] != key:
        kept = (key, make())
        module.__dict__[slot] = kept
    return kept[1]


def _channels_last_weight(conv: nn.Conv2d) -> torch.Tensor:
    """``conv``'s weight in channels-last memory (:func:`_kept`): oneDNN otherwise reorders a contiguous weight
    on every call (~0.5 ms per front frame)."""
    w = conv.weight
    return _kept(conv, "_weight_cl", (w,), lambda: w.detach().contiguous(memory_format=torch.channels_last))


def _group_norm_affine(norm: nn.GroupNorm) -> tuple[torch.Tensor, torch.Tensor]:
    """GroupNorm's weight and bias in float64, the kernel's precision for them (:func:`_kept`)."""
    return _kept(norm, "_affine_f64", (norm.weight, norm.bias),
                 lambda: (norm.weight.detach().double().contiguous(), norm.bias.detach().double().contiguous()))


def unit_channels(x: torch.Tensor) -> torch.Tensor:
    """``x [B, C, H, W]`` scaled to unit norm over C (``F.normalize(x, dim=1)``, eps 1e-12 on the norm): one
    fused multiply by rsqrt, 4-20x faster than F.normalize on a CPU core at these sizes."""
    return x * (x * x).sum(1, keepdim=True).clamp_min(1e-24).rsqrt()


def num_parameters(module: nn.Module) -> int:
    return sum(p.numel() for p in module.parameters())

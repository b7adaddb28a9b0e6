"""Photometric training augmentation: independent draws, ranges, and no effect on geometry."""

import torch

from pureacl.config import merge_strict, structured
from pureacl.train.augment import augment_batch, photometric
from pureacl.train.conf import AugmentConf


def _conf(**kw):
    return merge_strict(structured(AugmentConf), {"enabled": True, **kw})


def test_photometric_keeps_shape_and_range_and_recolours():
    g = torch.Generator().manual_seed(0)
    x = torch.rand(6, 3, 24, 40, generator=g)
    y = photometric(x, _conf(prob=1.0), torch.Generator().manual_seed(1))
    assert y.shape == x.shape and y.dtype == x.dtype
    assert float(y.min()) >= 0.0 and float(y.max()) <= 1.0
    per_image = (y - x).abs().mean((1, 2, 3))
    assert bool((per_image > 1e-3).all())
    # each image its own draw: the per-image mean gain differs between images of the same content
    same = x[:1].expand(6, -1, -1, -1).clone()
    ys = photometric(same, _conf(prob=1.0, blur_prob=0.0, noise=0.0), torch.Generator().manual_seed(2))
    assert float(ys.mean((1, 2, 3)).std()) > 0.01


def test_photometric_off_and_reproducible():
    x = torch.rand(3, 3, 16, 16, generator=torch.Generator().manual_seed(0))
    torch.testing.assert_close(photometric(x, _conf(prob=0.0)), x)
    a = photometric(x, _conf(prob=1.0), torch.Generator().manual_seed(5))
    b = photometric(x, _conf(prob=1.0), torch.Generator().manual_seed(5))
    torch.testing.assert_close(a, b)


def test_augment_batch_touches_only_the_images():
    g = torch.Generator().manual_seed(0)
    batch = {"images": torch.rand(2, 4, 3, 16, 24, generator=g), "sat_image": torch.rand(2, 3, 32, 32, generator=g),
             "T_gt": torch.zeros(2, 3), "meta": [{}, {}]}
    out = augment_batch(batch, _conf(prob=1.0), torch.Generator().manual_seed(1))
    assert out["images"].shape == batch["images"].shape
    assert not torch.equal(out["images"], batch["images"]) and not torch.equal(out["sat_image"], batch["sat_image"])
    assert out["T_gt"] is batch["T_gt"] and out["meta"] is batch["meta"]
    kept = augment_batch(batch, _conf(prob=1.0, satellite=False), torch.Generator().manual_seed(1))
    assert kept["sat_image"] is batch["sat_image"]
    assert augment_batch(batch, merge_strict(structured(AugmentConf), {})) is batch   # disabled by default

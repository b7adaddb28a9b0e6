"""``embedding.sat_reference``: the diagnostic of a per-area satellite feature cache."""

import pytest
import torch

from pureacl.config import ConfigError
from pureacl.geometry import Pose2
from pureacl.model import PureACL


def sat_features(model: PureACL, batch: dict) -> torch.Tensor:
    images, cams, Tc, sat_image, sat_cam, T_init = model._inputs(batch)
    with torch.inference_mode():
        return model.extract(images, cams, Tc, sat_image, sat_cam, T_init)[1][0].feat


def test_area_reference_is_north_up_at_an_offset(build):
    torch.manual_seed(0)
    model = PureACL().eval()
    batch = build.make_batch(B=2, seed=1)
    base = sat_features(model, batch)
    model.conf["embedding"]["sat_reference"] = "area"
    assert torch.equal(sat_features(model, batch), base)  # T_init (0, 0, 0): north-up at the prior
    batch["T_init"].data[:, 2] = 0.3
    model.conf["embedding"]["sat_reference_offset_m"] = [0.0, 0.0]
    area = sat_features(model, batch)
    model.conf["embedding"]["sat_reference"] = "init"
    assert not torch.allclose(sat_features(model, batch), area)  # the prior's yaw enters only under init
    with pytest.raises(ConfigError, match="embedding.sat_reference"):   # a mode outside the declared choices
        PureACL({"embedding": {"sat_reference": "tile"}})


def test_heads_reference_starts_as_the_prior_free_trunk_and_learns_the_prior_at_the_heads(build):
    """``sat_reference: heads`` loaded from a model without it: the extra head channels start at zero, so the
    ground views are unchanged and the satellite branch equals ``none``; the prior then enters only through the
    heads (the trunk sees zeros), and the head weights of those channels get gradients."""
    torch.manual_seed(0)
    base = PureACL().eval()
    heads = PureACL({"embedding": {"sat_reference": "heads"}}).eval()
    assert heads.load_state_dict(base.state_dict()).missing_keys == []
    assert heads.backbone.conf_heads[0].weight.shape[1] == base.backbone.conf_heads[0].weight.shape[1] + 3
    batch = build.make_batch(B=2, seed=1)
    images, cams, Tc, sat_image, sat_cam, T_init = base._inputs(batch)
    with torch.inference_mode():
        g0, _ = base.extract(images, cams, Tc, sat_image, sat_cam, T_init)
        g1, s1 = heads.extract(images, cams, Tc, sat_image, sat_cam, T_init)
        base.conf["embedding"]["sat_reference"] = "none"
        _, s0 = base.extract(images, cams, Tc, sat_image, sat_cam, T_init)
    for a, b in zip(g0 + s0, g1 + s1):
        assert torch.allclose(a.feat, b.feat, atol=1e-6) and torch.allclose(a.V, b.V, atol=1e-6)
    with torch.no_grad():
        for conv in heads.backbone.conf_heads:
            conv.weight[:, -3:] = 0.5          # the prior's embedding now reaches the confidences
    moved = Pose2(T_init.data + torch.tensor([[2.0, 0.0, 0.3]]))
    with torch.inference_mode():
        a = heads.satellite_levels(sat_image, sat_cam, T_init)[-1]
        b = heads.satellite_levels(sat_image, sat_cam, moved)[-1]
    assert torch.equal(a.feat, b.feat) and not torch.allclose(a.V, b.V)   # features prior-free, confidences not
    heads.train()
    out = heads.satellite_levels(sat_image, sat_cam, T_init)
    (out[-1].V.sum() + out[-1].feat.sum()).backward()
    assert heads.backbone.conf_heads[-1].weight.grad[:, -3:].abs().sum() > 0

"""``embedding.sat_reference``: the diagnostic of a per-area satellite feature cache."""

import pytest
import torch

from pureacl.config import ConfigError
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

"""localizer.tracking_uncertainty: whether fusion's predicted covariance reaches PureACL."""

import numpy as np

from service.localizer import ModelLocalizer
from service.settings import default_service_conf, load_service_config


class _Frame:
    def __init__(self):
        self.seen = []

    def localize(self, images, T_init, prior_cov=None):
        self.seen.append(prior_cov)
        return "fix"


def test_model_localizer_passes_the_prior_covariance_only_when_asked():
    P = np.eye(3) * 0.01
    on, off = _Frame(), _Frame()
    assert ModelLocalizer(on).localize({}, np.zeros(3), 0.0, prior_cov=P) == "fix"
    ModelLocalizer(off, tracking_uncertainty=False).localize({}, np.zeros(3), 0.0, prior_cov=P)
    assert on.seen[0] is P and off.seen == [None]


def test_the_switch_is_a_service_setting_on_by_default():
    assert default_service_conf()["localizer"]["tracking_uncertainty"] is True
    conf = load_service_config(update={"localizer": {"tracking_uncertainty": False}})
    assert conf["localizer"]["tracking_uncertainty"] is False

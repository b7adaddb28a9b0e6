"""The max-mixture PureACL factor (issue #14): Jacobians, component choice, and its use in the engine."""

import gtsam
import numpy as np
import pytest

from fusion import factors as F
from fusion.adapter import frame_key
from fusion.engine import FusionEngine, _mixture, default_conf
from pureacl.config import merge_strict
from pureacl.geometry import GeoOrigin

from .test_state_factors import _analytic, _numerical, _values

COV_IN = np.diag([0.04, 0.09, 1e-4])
COV_OUT = COV_IN + np.diag([8.0, 18.0, 0.04])


@pytest.mark.parametrize("offset", [False, True])
@pytest.mark.parametrize("near", [True, False])
def test_mixture_factor_jacobians_and_component(offset, near):
    """Against central differences, in either component; near the fix the inlier component whitens the
    residual, far off the outlier one (|W e|² equals e^T S^-1 e of the chosen component)."""
    z = gtsam.Pose2(10.0, -4.0, 0.6)
    f = F.visual_mixture_factor(0, z, 0.3, COV_IN, COV_OUT, None, 0.0, map_offset=offset)
    x = gtsam.Pose2(10.1, -3.95, 0.605) if near else gtsam.Pose2(13.0, -1.0, 0.7)
    entries = [(frame_key(0), x)] + ([(F.map_offset_key(0), np.array([0.05, -0.02]))] if offset else [])
    assert np.allclose(_analytic(f, entries), _numerical(f, entries), atol=1e-6)
    m = entries[1][1] if offset else np.zeros(2)
    h = gtsam.Pose2(x.x() + m[0], x.y() + m[1], x.theta())
    e = gtsam.Pose2.Logmap(z.between(h))
    S = F.cov_map_to_body(COV_IN if near else COV_OUT, z.theta())
    w = f.unwhitenedError(_values(entries))
    assert float(w @ w) == pytest.approx(float(e @ np.linalg.solve(S, e)), rel=1e-9)


def test_component_choice_uses_weights_and_normalisers():
    """The inlier component wins near the fix even at a low weight (its normaliser is far smaller); a high
    outlier weight takes over at a smaller residual than a low one."""
    Wi, Wo = np.eye(3) / 0.2, np.eye(3) / 3.0
    comps = lambda p: [(Wi, 3 * np.log(0.2) - np.log(p)), (Wo, 3 * np.log(3.0) - np.log(1 - p))]  # noqa: E731
    assert F.mixture_component(np.array([0.1, 0.0, 0.0]), comps(0.05)) == 0
    assert F.mixture_component(np.array([2.0, 0.0, 0.0]), comps(0.95)) == 1
    r = np.linspace(0.0, 3.0, 301)
    switch = [r[[F.mixture_component(np.array([v, 0, 0]), comps(p)) for v in r].index(1)] for p in (0.2, 0.8)]
    assert switch[0] < switch[1]


def test_mixture_components_from_a_moment_matched_covariance():
    """cov = cov_in + (1 - p) D gives the outlier component cov_in + D; improper inputs give None."""
    D = np.diag([8.0, 18.0, 0.04])
    p, c_in, c_out = _mixture(0.25, COV_IN + 0.75 * D, COV_IN)
    assert p == 0.25 and np.allclose(c_in, COV_IN) and np.allclose(c_out, COV_IN + D)
    assert _mixture(1.0, COV_IN, COV_IN) is None and _mixture(0.5, COV_IN, COV_IN * 2) is None


def _engine(mixture: bool) -> FusionEngine:
    conf = merge_strict(default_conf, {"mode": "full", "visual": {"inlier": {"mixture": mixture}, "gate": False},
                                       "states": {"gps_bias": False}})
    return FusionEngine(conf, GeoOrigin(48.0, 11.0, 0.0))


def _drive(eng: FusionEngine, wrong: set[int], p: tuple[float, float]) -> None:
    """12 s straight east at 10 m/s; a fix on every frame, 3 m off to the north on the frames in ``wrong``,
    each with a moment-matched covariance of inlier 0.2 m and outlier term D, inlier probability p[0] (good
    fixes) or p[1] (wrong ones)."""
    D = np.diag([8.0, 18.0, 0.04])
    for i in range(600):
        t = 100.0 + 0.02 * i
        eng.add_odometry(t, 10.0, 0.0, 0.01, 1e-4)
        if i % 5 == 0:
            k = i // 5
            eng.add_frame(t)
            pk = p[1] if k in wrong else p[0]
            pose = [10.0 * (t - 100.0), 3.0 if k in wrong else 0.0, 0.0]
            eng.add_visual(k, pose, COV_IN + (1 - pk) * D, True, {"inlier_prob": pk}, COV_IN)


def test_engine_mixture_ignores_wrong_fixes_and_is_certain_with_good_ones():
    """Two thirds of the fixes good, one third 3 m off after the start (gate off), the wrong ones with a low
    inlier probability: the mixture keeps the estimate near the good fixes, closer than the moment-matched
    Gaussians, and its covariance is narrower. (Started on wrong fixes, a max-mixture can lock onto them: the
    good ones then take the wide component; see docs/CONTRACTS.md.)"""
    wrong = set(range(6, 120, 3))
    with_mix, without = _engine(True), _engine(False)
    _drive(with_mix, wrong, (0.8, 0.05))
    _drive(without, wrong, (0.8, 0.05))
    k = with_mix.latest()[0]
    err = {n: abs(e.backend.estimate(k).y()) for n, e in (("mix", with_mix), ("gauss", without))}
    assert err["mix"] < 0.1 and err["mix"] < 0.5 * err["gauss"]
    assert with_mix.backend.marginal(k)[1, 1] < without.backend.marginal(k)[1, 1]


def _visual_factor_types(eng: FusionEngine) -> set[str]:
    return {type(eng._graph.at(i)).__name__ for i, kind in enumerate(eng._graph_kinds) if kind == "visual"}


def test_mixture_needs_the_inlier_component_and_the_policy():
    """Fixes enter as max-mixtures only with their inlier component and visual.inlier.mixture; otherwise as one
    Gaussian (the built-in prior), as before."""
    eng = _engine(True)
    _drive(eng, set(), (0.8, 0.8))
    assert _visual_factor_types(eng) == {"CustomFactor"}
    for eng in (_engine(False), _engine(True)):
        for i in range(100):
            t = 100.0 + 0.02 * i
            eng.add_odometry(t, 10.0, 0.0, 0.01, 1e-4)
            if i % 5 == 0:
                eng.add_frame(t)
                eng.add_visual(i // 5, [10.0 * (t - 100.0), 0.0, 0.0], COV_OUT, True, {"inlier_prob": 0.5},
                               COV_IN if not eng.conf["visual"]["inlier"]["mixture"] else None)
        assert _visual_factor_types(eng) == {"PriorFactorPose2"}

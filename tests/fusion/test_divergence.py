"""Re-initialisation when *accepted* PureACL fixes persistently disagree with a confidently wrong estimate."""

import numpy as np
import pytest

from fusion.drift import confident_then_honest, drift_conf, position_errors_online, simulate_visual
from fusion.drive import read_drive
from fusion.engine import default_conf
from fusion.gate import Measurement
from fusion.initializer import Divergence
from fusion.stats import chi2_ppf

SWITCH_S = 15.0     # tight but wrong fixes before, honest ones after


ON = {"kidnap": {"divergence_window_s": 2.0}}    # opt-in (default off)


def _monitor(window_s=2.0, min_fixes=10):
    conf = {**default_conf["kidnap"], "divergence_window_s": window_s, "divergence_min_fixes": min_fixes}
    assert default_conf["kidnap"]["divergence_window_s"] == 0.0          # off by default
    return Divergence(conf, chi2_ppf(default_conf["kidnap"]["divergence_prob"], 3))


def _feed_monitor(mon, innovations, dt=0.1):
    S = np.diag([1.0, 1.0, 0.01])
    for i, e in enumerate(innovations):
        mon.accepted(Measurement("visual", i, i * dt, None, S), np.asarray(e, float), S)


def test_white_innovations_do_not_trip_it_a_common_offset_does():
    rng = np.random.default_rng(0)
    white = rng.multivariate_normal(np.zeros(3), np.diag([1.0, 1.0, 0.01]), 200)
    mon, trips = _monitor(), 0
    for i in range(len(white)):                  # every sliding window of consistent innovations
        mon.accepted(Measurement("visual", i, 0.1 * i, None, np.eye(3)), white[i], np.diag([1.0, 1.0, 0.01]))
        trips += mon.triggered()
    assert trips == 0
    mon = _monitor()
    _feed_monitor(mon, white[:10] + np.array([2.5, 0.0, 0.0]))   # 2.5 sigma east: each fix still passes a gate
    assert mon.statistic() > mon.threshold and mon.triggered()
    assert len(mon.measurements()) == 10


def test_enough_fixes_inside_the_window_are_required():
    offset = np.tile([3.0, 0.0, 0.0], (10, 1))
    mon = _monitor()
    _feed_monitor(mon, offset[:9])
    assert not mon.triggered()                   # 9 fixes: too few
    mon = _monitor(window_s=0.5)
    _feed_monitor(mon, offset)                   # 0.12 s apart: at most 5 inside 0.5 s
    assert len(mon.recent) <= 5 and not mon.triggered()
    mon = _monitor(window_s=0.0)                 # off
    _feed_monitor(mon, offset)
    assert not mon.enabled and not mon.triggered()


@pytest.fixture(scope="module")
def drive(tmp_path_factory):
    from fusion.synthetic import write_synthetic_drive

    return read_drive(write_synthetic_drive(tmp_path_factory.mktemp("drive"), conf={"duration_s": 40.0, "seed": 4}))


def _confident_then_honest(drive):
    """Fixes 2.5 m east with a 5-cm sigma until SWITCH_S, then unbiased ones with a 1-m sigma."""
    return confident_then_honest(drive, drift_conf["visual"], 2.5, 1.0, SWITCH_S)


def _run(drive, vis, conf):
    return position_errors_online(drive, vis, conf, 0.3)


def _error_at(drive, err, t):
    k = int(np.argmin(np.abs(drive.gt_stamp - drive.gt_stamp[0] - t)))
    return err[k]


@pytest.mark.parametrize("mode", ["fixed_lag", "full"])
def test_accepted_but_disagreeing_fixes_reinitialise(drive, mode):
    vis = _confident_then_honest(drive)
    on, err_on = _run(drive, vis, {"mode": mode, **ON})
    off, err_off = _run(drive, vis, {"mode": mode, "kidnap": {"divergence_window_s": 0.0}})
    st = on.stats()
    assert st["divergence"] >= 1 and off.stats().get("divergence", 0) == 0
    assert _error_at(drive, err_off, SWITCH_S + 3.0) > 1.5          # without it: still following slowly
    assert _error_at(drive, err_on, SWITCH_S + 3.0) < 0.8           # with it: re-initialised from the fixes
    for kind in ("visual", "gps"):       # every fix counted once, the re-decided ones included
        assert st[f"{kind}_accepted"] + st[f"{kind}_rejected"] + (st["buffered"] if kind == "visual" else 0) \
            + (st["pending_gps"] if kind == "gps" else 0) == st[f"{kind}_received"]
    stamps, traj = on.trajectory()
    assert len(stamps) == len(drive.gt_stamp) and np.isfinite(traj).all()
    if mode == "full":
        sm = on.smooth()
        assert len(sm) == len(drive.gt_stamp)


def test_consistent_fixes_never_trip_it(drive):
    eng, err = _run(drive, simulate_visual(drive, drift_conf["visual"]), ON)
    assert eng.stats().get("divergence", 0) == 0 and max(err.values()) < 1.0

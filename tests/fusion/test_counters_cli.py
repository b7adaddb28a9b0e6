"""Counters that stay true over re-initialisations; key=value overrides anywhere on the command line."""

import argparse

import numpy as np
import pytest

from fusion.drift import _events, _feed, drift_conf, simulate_visual
from fusion.drive import read_drive
from fusion.engine import FusionEngine
from fusion.synthetic import write_synthetic_drive
from pureacl.app.cli import build_parser, pull_overrides


@pytest.fixture(scope="module")
def drive(tmp_path_factory):
    return read_drive(write_synthetic_drive(tmp_path_factory.mktemp("drive"), conf={"duration_s": 30.0, "seed": 3}))


@pytest.mark.parametrize("mode", ["full", "fixed_lag"])
def test_each_measurement_counted_once_over_reinit(drive, mode):
    """A 40 m jump of PureACL re-initialises; the streak it re-decides is counted once, and the backend
    counters of the discarded solver are kept."""
    vis = simulate_visual(drive, drift_conf["visual"])
    moved = [{**m, "pose": m["pose"] + (np.array([40.0, -30.0, 0.0]) if m["key"] >= 150 else 0)} for m in vis]
    eng = FusionEngine({"mode": mode}, drive.origin)
    updates_seen = 0
    for e in _events(drive, moved, 0.0):
        _feed(eng, e[3], e[4])
        st = eng.stats()
        assert st["updates"] >= updates_seen          # never reset by a rebuilt backend
        updates_seen = st["updates"]
    st = eng.stats()
    assert st["reinit"] >= 1 and st["redecided"] > 0
    for kind in ("visual", "gps"):
        assert st[f"{kind}_accepted"] + st[f"{kind}_rejected"] + (st["buffered"] if kind == "visual" else 0) \
            + (st["pending_gps"] if kind == "gps" else 0) == st[f"{kind}_received"]
        reasons = sum(v for k, v in st.items() if k.startswith(f"{kind}_") and k.split("_", 1)[1] in
                      ("ok", "inflated", "gate", "not_converged", "too_late", "unknown_frame", "no_frame"))
        assert reasons == st[f"{kind}_accepted"] + st[f"{kind}_rejected"]
    assert st["updates"] > eng.backend.updates


def _parse(argv):
    parser = build_parser(argv[0])
    rest, pulled = pull_overrides(parser.command_parser, argv)
    args = parser.parse_args(rest)
    args.overrides = list(args.overrides) + pulled
    return args


def test_overrides_anywhere_on_every_subcommand_with_overrides():
    a = _parse(["smooth", "LOG", "--out", "X.tum", "odometry.corr_time=2", "--kitti", "K", "gps.k=2"])
    assert (a.log, a.out, a.kitti) == ("LOG", "X.tum", "K")
    assert a.overrides == ["odometry.corr_time=2", "gps.k=2"]
    a = _parse(["smooth", "mode=full", "LOG", "--out", "X.tum"])
    assert a.log == "LOG" and a.overrides == ["mode=full"]
    a = _parse(["drift", "--dataset", "D", "engine.mode=full", "--outlier-share", "0.1", "rpe_m=50"])
    assert a.dataset == "D" and a.outlier_share == 0.1 and a.overrides == ["engine.mode=full", "rpe_m=50"]
    # the value of an option is never taken for an override
    a = _parse(["smooth", "LOG", "--out", "a=b.tum"])
    assert a.out == "a=b.tum" and a.overrides == []
    for cmd in ("sim", "train", "eval", "serve", "demo", "drift", "smooth"):
        p = build_parser(cmd).command_parser
        assert any(x.dest == "overrides" for x in p._actions), cmd
    # a subcommand without overrides leaves key=value to argparse (an error, as before)
    rest, pulled = pull_overrides(build_parser("info").command_parser, ["info", "a=1"])
    assert rest == ["info", "a=1"] and pulled == []
    assert isinstance(build_parser("smooth").command_parser, argparse.ArgumentParser)

"""``pureacl drift --visual model``: the real model on a simulator drive, with satellite patches cut
at the resolution the weights were trained with, and frames off the satellite map skipped."""

from __future__ import annotations

import copy
import logging

import numpy as np
import pytest

from fusion.drive import find_drive, read_drive
from pureacl.app.model_visual import model_visual
from pureacl.config import merge_strict
from pureacl.data.tiles import MapCoverageError, TileSource
from pureacl.model import native_patch
from pureacl.sim.defaults import DEFAULT_CONF
from pureacl.sim.generate import generate

FRAMES = 6
SMALL_DRIVE = {
    "town": {"size_m": 200.0, "roads": {"grid": 2, "margin_m": 45.0}, "objects": {"building_tries": 200,
                                                                                    "park_trees": 10}},
    "drive": {"moving_cars": 2, "pedestrians": 2},
    "splits": {"train_towns": 1, "test_towns": 0, "drives_per_town": 1, "frames_per_drive": FRAMES,
               "val_frames": 0, "same_area_frames": 0},
    "write": {"kitti": False}, "rig": "front",
}


@pytest.fixture(scope="module")
def drive(tmp_path_factory):
    conf = merge_strict(copy.deepcopy(DEFAULT_CONF), SMALL_DRIVE)
    root = generate(conf, tmp_path_factory.mktemp("drive"), progress=False)
    return read_drive(find_drive(root))


@pytest.fixture()
def patch_calls(monkeypatch):
    calls = []
    real = TileSource.patch

    def recording(self, lat, lon, size_px, mpp, **kw):
        calls.append((size_px, mpp))
        return real(self, lat, lon, size_px, mpp, **kw)

    monkeypatch.setattr(TileSource, "patch", recording)
    return calls


def test_patches_at_the_weights_training_resolution(drive, patch_calls, shipped_front):
    out = model_visual(drive, {"weights": str(shipped_front)})
    assert [m["key"] for m in out] == list(range(FRAMES))
    assert set(patch_calls) == {native_patch(shipped_front)} == {(256, 0.32)}
    for m in out:
        assert np.isfinite(m["pose"]).all() and np.linalg.eigvalsh(m["cov_map"]).min() > 0
    gt = np.asarray(drive.gt_pose)[[m["key"] for m in out], :2]
    err = np.linalg.norm(np.stack([m["pose"][:2] for m in out]) - gt, axis=1)
    assert np.median(err) < 1.0  # from initial offsets of up to 5 m / 5 m (0.1-0.3 m when written)


def test_configured_patch_and_off_map_frames(drive, monkeypatch, patch_calls, shipped_front, caplog):
    real = TileSource.patch  # the recording wrapper

    def off_map_on_odd_calls(self, lat, lon, size_px, mpp, **kw):
        if len(patch_calls) % 2:
            patch_calls.append((size_px, mpp))
            raise MapCoverageError("no tiles here")
        return real(self, lat, lon, size_px, mpp, **kw)

    monkeypatch.setattr(TileSource, "patch", off_map_on_odd_calls)
    with caplog.at_level(logging.WARNING, logger="pureacl.app.model_visual"):
        out = model_visual(drive, {"weights": str(shipped_front), "sat_size": 192})
    assert [m["key"] for m in out] == [0, 2, 4]
    assert set(patch_calls) == {(192, 0.32)}
    assert "skipped 3 of 6 frames" in caplog.text


class _Predicting:
    """An engine stand-in whose prediction is the truth shifted by a known offset."""

    def __init__(self, drive, offset):
        self.drive, self.offset = drive, np.asarray(offset, float)

    def predict(self, stamp):
        k = int(np.argmin(np.abs(np.asarray(self.drive.gt_stamp) - stamp)))
        return np.asarray(self.drive.gt_pose[k]) + self.offset, np.eye(3)

    def map_offset(self):
        return None          # no map-offset state

    def predict_in_map(self, stamp):
        return self.predict(stamp)      # no map-offset state: the map's frame is the world's


def test_closed_loop_cuts_the_patch_at_the_engine_prediction(drive, monkeypatch, shipped_front):
    from pureacl.app.model_visual import closed_loop_localizer

    centres = []
    real = TileSource.patch

    def recording(self, lat, lon, size_px, mpp, **kw):
        centres.append(drive.origin.to_enu(lat, lon)[:2])
        return real(self, lat, lon, size_px, mpp, **kw)

    monkeypatch.setattr(TileSource, "patch", recording)
    localize = closed_loop_localizer(drive, {"weights": str(shipped_front), "every": 2})
    eng = _Predicting(drive, [2.0, -1.5, 0.05])
    fixes = [localize(eng, k, float(t)) for k, t in enumerate(drive.gt_stamp)]
    assert [f is not None for f in fixes] == [k % 2 == 0 for k in range(FRAMES)]  # every 2nd frame
    pred = np.asarray(drive.gt_pose)[::2, :2] + [2.0, -1.5]
    np.testing.assert_allclose(np.asarray(centres), pred, atol=1e-3)  # the patch is cut at the prediction
    err = [np.hypot(*(f["pose"][:2] - drive.gt_pose[f["key"]][:2])) for f in fixes if f is not None]
    assert np.median(err) < 1.0  # from a prediction 2.5 m off


def test_run_drift_closed_loop_feeds_fixes_through_the_engine(tmp_path):
    from fusion.drift import run_drift
    from fusion.synthetic import write_synthetic_drive

    syn = read_drive(write_synthetic_drive(tmp_path, conf={"duration_s": 40.0, "seed": 5}))
    priors = []

    def oracle(engine, k, stamp):  # a perfect PureACL that records the prior it was given
        pred = engine.predict(stamp)
        if pred is None:
            return None
        priors.append(k)
        cov = np.diag([0.2, 0.2, 0.01]) ** 2
        return {"key": k, "pose": np.asarray(syn.gt_pose[k], float), "cov_map": cov, "converged": True}

    res = run_drift(syn, {"visual": {"delay_s": 0.2}}, closed_loop=oracle)
    assert priors and priors[0] > 0  # nothing before start-up, then every frame
    assert np.isnan(res.traj["visual"][: priors[0], 0]).all() and np.isfinite(res.traj["visual"][priors, 0]).all()
    assert res.table["fused_online"]["ate_rmse"] < 0.5 * res.table["gps_odometry"]["ate_rmse"]
    nm = res.stats["nees_mean"]
    assert set(nm) == {"fused_online", "fused_offline", "visual", "gps_odometry"} and np.isfinite(nm["fused_online"])
    assert np.isfinite(nm["gps_odometry"]) and nm["gps_odometry"] > 0
    assert res.stats["visual_wrong_accepted"]["fixes"] == len(priors)


def test_closed_loop_takes_real_full_size_kitti_frames(drive, tmp_path, shipped_front):
    """``pureacl drift --visual model`` on a drive whose camera is the real KITTI one (1242x375
    frames and calibration from ../shared): the frames go in at full size, the model resizes."""
    import csv
    import shutil

    from pureacl.app.model_visual import closed_loop_localizer
    from pureacl.data.kitti import KittiDrive, load_calib, raw_root
    from pureacl.paths import kitti_sample_dir

    root = kitti_sample_dir()
    if not (root / "2011_09_26").is_dir():
        pytest.skip(f"KITTI raw sample not found at {root}")
    calib = load_calib(root / "2011_09_26")
    kd = KittiDrive(raw_root(root), "2011_09_26", "2011_09_26_drive_0009_sync")
    real = copy.copy(drive)
    real.path = tmp_path / "logs" / drive.path.name
    shutil.copytree(drive.path, real.path)
    (tmp_path / "tiles").symlink_to(drive.path.parents[1] / "tiles")
    T = calib.T_cam2body(1.65)
    T44 = np.eye(4)
    T44[:3, :3], T44[:3, 3] = T.R.double().numpy(), T.t.double().numpy()
    K = calib.K
    real.meta = {**drive.meta, "cameras": {"names": ["front"], "size": [1242, 375],
                                           "intrinsics": [[1242, 375, K[0, 0], K[1, 1], K[0, 2], K[1, 2]]],
                                           "extrinsics": [T44.tolist()]}}
    with open(real.path / "frames.csv", "w", newline="") as f:
        w = csv.writer(f)
        w.writerow(["frame", "front"])
        for k in range(FRAMES):
            w.writerow([k, str(kd.image_path(10 + k))])
    localize = closed_loop_localizer(real, {"weights": str(shipped_front)})
    eng = _Predicting(drive, [1.0, 0.5, 0.02])
    fixes = [localize(eng, k, float(t)) for k, t in enumerate(drive.gt_stamp[:2])]
    assert all(f is not None and np.isfinite(f["pose"]).all() and np.isfinite(f["cov_map"]).all() for f in fixes)


def test_model_fixes_get_the_maps_stated_misregistration_as_a_state(tmp_path):
    """The simulator states its map's error model (satellite.misregistration_m, the sigma of a per-town
    shift): model fixes against that map bring the map-offset state with that prior, unless configured."""
    from types import SimpleNamespace

    from fusion.drift import _map_spec

    (tmp_path / "logs" / "d1").mkdir(parents=True)
    (tmp_path / "sim_config.yaml").write_text("satellite:\n  misregistration_m: 0.3\n")
    drive = SimpleNamespace(path=tmp_path / "logs" / "d1")
    assert _map_spec(drive, {"gps": {}}) == {"gps": {}, "map_offset": {"enabled": True, "prior_sigma_m": 0.3}}
    assert _map_spec(drive, {"map_offset": {"enabled": False}}) == {"map_offset": {"enabled": False}}
    (tmp_path / "sim_config.yaml").write_text("satellite:\n  misregistration_m: 0.0\n")
    assert _map_spec(drive, {}) == {}                        # an exact map: no state
    (tmp_path / "sim_config.yaml").unlink()
    assert _map_spec(drive, {}) == {}                        # a map that states nothing: none either


def test_simulator_drives_bring_their_odometry_error_model():
    """A pureacl sim drive states its odometry's errors (meta.json noise.odom); its car never side-slips, so
    the engine's real-car slip terms give way to the simulator's small model residual unless stated or
    configured. Other drives keep the defaults."""
    from types import SimpleNamespace

    from fusion.drift import SIM_ODOM_RESIDUAL, _sensor_spec
    from fusion.engine import default_conf

    sim = SimpleNamespace(meta={"noise": {"odom": {"scale_sigma": 0.02, "yaw_rate_bias_sigma": 0.002}}})
    assert _sensor_spec(sim, {}) == {"odometry": {"rel_sigma_v": 0.02, "sigma_w_bias": 0.002,
                                                  "lateral_sigma": SIM_ODOM_RESIDUAL[0],
                                                  "yaw_sigma_per_m": SIM_ODOM_RESIDUAL[1]}}
    assert SIM_ODOM_RESIDUAL[0] < default_conf["odometry"]["lateral_sigma"]   # far less than a real car's slip
    mine = _sensor_spec(sim, {"odometry": {"lateral_sigma": 0.03}, "gps": {}})
    assert mine["odometry"]["lateral_sigma"] == 0.03 and mine["gps"] == {}
    stated = SimpleNamespace(meta={"noise": {"odom": {"lateral_slip_sigma": 0.01}}})
    assert _sensor_spec(stated, {})["odometry"] == {"lateral_sigma": 0.01, "yaw_sigma_per_m": SIM_ODOM_RESIDUAL[1]}
    other = SimpleNamespace(meta={"noise": {"odom_scale": 0.015}})   # fusion.synthetic: flat, no spec
    assert _sensor_spec(other, {"gps": {}}) == {"gps": {}}


def test_drives_bring_their_gps_bias_model():
    """A drive that states its receiver's Gauss-Markov bias (meta.json noise.gps, as pureacl sim and the KITTI
    OXTS case write it) gets it as the engine's bias state model; a configured one wins; the rest keep the
    defaults."""
    from types import SimpleNamespace

    from fusion.drift import _sensor_spec

    kitti = SimpleNamespace(meta={"noise": {"gps": {"white_sigma_m": 3.0, "bias_sigma_m": 1.5, "bias_tau_s": 30}}})
    assert _sensor_spec(kitti, {}) == {"states": {"gps_bias_sigma": 1.5, "gps_bias_tau_s": 30.0}}
    mine = _sensor_spec(kitti, {"states": {"gps_bias_sigma": 4.0}})
    assert mine["states"] == {"gps_bias_sigma": 4.0, "gps_bias_tau_s": 30.0}
    assert "odometry" not in mine                      # no odometry spec: its defaults stay
    assert _sensor_spec(SimpleNamespace(meta={}), {"states": {"odometry": False}}) == {"states": {"odometry": False}}


def test_kitti_oxts_case_states_its_receiver(tmp_path):
    """The KITTI OXTS case writes the receiver model it draws from into meta.json."""
    import json
    import os
    from pathlib import Path

    import pytest

    from fusion.cases import kitti_case_conf, write_kitti_oxts_drive

    sample = Path(os.environ.get("PUREACL_KITTI_SAMPLE", "../shared/data/kitti_raw_sample"))
    if not any(sample.glob("*/*_sync")):
        pytest.skip(f"KITTI raw sample not found at {sample}")
    out = write_kitti_oxts_drive(sample, tmp_path, {"gps_bias_sigma": 1.25})
    gps = json.loads((out / "meta.json").read_text())["noise"]["gps"]
    assert gps["bias_sigma_m"] == 1.25 and gps["bias_tau_s"] == kitti_case_conf["gps_bias_tau_s"]
    assert gps["report_sigma_m"] == kitti_case_conf["gps_sigma"]

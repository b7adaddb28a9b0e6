"""The training, evaluation, baseline and dataset configs are structured (declared by the dataclasses of
pureacl.train.conf and pureacl.data.conf): same keys and defaults as the plain dicts they replace, shipped
YAMLs and the checkpoints' stored confs still merge, and a value of the wrong type names its dotted key."""

from __future__ import annotations

import pickle
import subprocess
import sys
from pathlib import Path

import pytest
import torch
import yaml

from pureacl.config import ConfigError, OpenSection, Section, load_config, merge_strict, typed
from pureacl.data.conf import FordConf, KittiConf
from pureacl.data.ford import FordCrossView
from pureacl.data.kitti import KittiCrossView
from pureacl.paths import CONFIG_DIR
from pureacl.train.baseline import DEFAULT_BASELINE_CONF
from pureacl.train.conf import BaselineConf, EvalConf, TrainConf
from pureacl.train.studies import DEFAULT_EVAL_CONF
from pureacl.train.trainer import DEFAULT_TRAIN_CONF

WEIGHTS = sorted((Path(__file__).resolve().parents[1] / "pureacl" / "weights").glob("*.pt"))
TRAIN_YAMLS = sorted(CONFIG_DIR.glob("train_*.yaml"))
MODEL_YAMLS = sorted(CONFIG_DIR.glob("model_*.yaml"))
DATASETS = {"kitti": KittiCrossView, "ford": FordCrossView}

# the plain-dict defaults these schemas replaced: every key and value must survive the conversion
OLD_BASELINE = {"search_m": 7.5, "yaw_range_deg": 15.0, "yaw_step_deg": 2.0, "template_m": 25.0,
                "max_distance_m": 30.0, "min_coverage": 0.02, "feature": "gray"}
OLD_TRAIN = {
    "data": {"layout": "kitti", "root": "data/sim_front", "extra_roots": [], "train_split": "train",
             "val_split": "val", "conf": {}},
    "model": {},
    "init_from": None,
    "optim": {"lr": 1.0e-4, "weight_decay": 0.0, "grad_clip": 1.0, "schedule": "cosine", "warmup_steps": 0,
              "final_lr_factor": 0.1},
    "train": {"batch_size": 4, "max_steps": 1000, "max_minutes": 0.0, "stop_at_step": 0, "num_workers": 0,
              "seed": 0, "log_every": 10, "checkpoint_every": 100, "keep_checkpoints": 2, "device": "auto",
              "threads": 0, "find_unused_parameters": True, "progress": True,
              # added after the conversion (photometric training augmentation, off by default)
              "augment": {"enabled": False, "prob": 0.8, "satellite": True, "brightness": 0.4,
                          "white_balance": 0.1, "contrast": 0.3, "saturation": 0.4, "gamma": 0.25,
                          "blur_prob": 0.3, "blur_sigma": 1.2, "noise": 0.02}},
    "output": {"dir": "runs/train"},
}
OLD_EVAL = {
    "batch_size": 4, "max_frames": 0, "seed": 0, "offset_seed": 1234, "baselines": True,
    "baseline": OLD_BASELINE, "data": {}, "model": {},
    "convergence": {"translation_m": [5.0, 10.0, 15.0], "yaw_deg": [5.0, 15.0, 30.0, 45.0, 60.0],
                    "fixed_translation_m": 5.0, "fixed_yaw_deg": 15.0, "sat_size": 160},
    "figure": {"frames": [0, 1]}, "progress": True, "inlier_features": [], "calibration_dump": "",
    "uncertainty_form": "mix",
}
OFFSETS = {"lateral": 5.0, "longitudinal": 5.0, "yaw_deg": 15.0}
OLD_KITTI = {"image_size": None, "camera_height": 1.65, "sat_size": 256, "sat_mpp": 0.32, "sat_zoom": 18,
             "sat_scale": 2, "offset_ranges": OFFSETS, "seed": None, "require_satellite": True, "masks": False,
             "patch_offset_m": 0.0,   # added after the conversion (the evaluation of a reused satellite patch)
             "truth": "world"}        # added after it too (labels in the world or in the map's frame)
OLD_FORD = {"cameras": ["FL", "RR", "SL", "SR"], "image_size": None, "camera_heights": None, "sat_size": 256,
            "sat_mpp": 0.32, "offset_ranges": OFFSETS, "seed": None, "stride": 1, "require_satellite": True,
            "splits": {"train": ["2017-08-04-V2-Log4"], "val": ["2017-10-26-V2-Log4"],
                       "test": ["2017-10-26-V2-Log4"]}}


@pytest.mark.parametrize("conf, schema, old", [
    (DEFAULT_TRAIN_CONF, TrainConf, OLD_TRAIN), (DEFAULT_EVAL_CONF, EvalConf, OLD_EVAL),
    (DEFAULT_BASELINE_CONF, BaselineConf, OLD_BASELINE), (KittiCrossView.default_conf, KittiConf, OLD_KITTI),
    (FordCrossView.default_conf, FordConf, OLD_FORD)], ids=["train", "eval", "baseline", "kitti", "ford"])
def test_defaults_are_sections_with_the_old_keys_and_values(conf, schema, old):
    assert isinstance(conf, Section) and conf.schema is schema
    assert conf == old
    assert type(pickle.loads(pickle.dumps(conf))) is dict      # checkpoints keep holding plain dicts
    typed(conf, schema)


def test_nested_and_open_sections():
    for key in ("data", "optim", "train", "output"):
        assert isinstance(DEFAULT_TRAIN_CONF[key], Section)
    assert isinstance(DEFAULT_TRAIN_CONF["model"], OpenSection)
    assert isinstance(DEFAULT_TRAIN_CONF["data"]["conf"], OpenSection)
    assert isinstance(DEFAULT_EVAL_CONF["baseline"], Section) and DEFAULT_EVAL_CONF["baseline"] == DEFAULT_BASELINE_CONF
    assert isinstance(DEFAULT_EVAL_CONF["data"], OpenSection) and isinstance(DEFAULT_EVAL_CONF["model"], OpenSection)
    assert isinstance(KittiCrossView.default_conf["offset_ranges"], Section)
    assert isinstance(FordCrossView.default_conf["splits"], Section)
    assert typed(DEFAULT_TRAIN_CONF, TrainConf).optim.schedule == "cosine"
    # open sections take anyone's keys
    conf = merge_strict(DEFAULT_TRAIN_CONF, {"model": {"loss": {"yaw_lever_m": 50}}, "data": {"conf": {"masks": True}}})
    assert conf["model"]["loss"]["yaw_lever_m"] == 50 and conf["data"]["conf"]["masks"] is True


@pytest.mark.parametrize("path", TRAIN_YAMLS, ids=[p.stem for p in TRAIN_YAMLS])
def test_shipped_train_yamls_load(path):
    conf = load_config(DEFAULT_TRAIN_CONF, path)
    layout = conf["data"]["layout"]
    merge_strict(DATASETS[layout].default_conf, conf["data"]["conf"])


def test_shipped_yamls_found():
    assert {p.stem for p in TRAIN_YAMLS} >= {"train_cpu", "train_gpu", "train_surround_cpu"}
    assert MODEL_YAMLS


@pytest.mark.parametrize("path", MODEL_YAMLS, ids=[p.stem for p in MODEL_YAMLS])
def test_shipped_model_yamls_load_as_train_model_section(path):
    from pureacl.model import PureACL

    model = yaml.safe_load(path.read_text()) or {}
    conf = merge_strict(DEFAULT_TRAIN_CONF, {"model": model})
    merge_strict(PureACL.default_conf, conf["model"])


def _keeps(conf, stored) -> bool:
    if isinstance(stored, dict):
        return isinstance(conf, dict) and all(k in conf and _keeps(conf[k], v) for k, v in stored.items())
    return conf == stored


@pytest.mark.skipif(not WEIGHTS, reason="no shipped weights")
@pytest.mark.parametrize("path", WEIGHTS, ids=[p.stem for p in WEIGHTS])
def test_checkpoint_confs_merge(path):
    ckpt = torch.load(path, weights_only=False, map_location="cpu")
    stored = ckpt["extra"]["train_conf"]
    conf = merge_strict(DEFAULT_TRAIN_CONF, stored)
    assert _keeps(conf, stored)          # every stored value survives; keys added later take their defaults
    data = stored["data"]["conf"]
    merged = merge_strict(DATASETS[stored["data"]["layout"]].default_conf, data)
    assert all(merged[k] == v for k, v in data.items())


@pytest.mark.parametrize("overrides, where", [
    (["optim.schedule=linear"], "optim.schedule"),
    (["train.batch_size=2.5"], "train.batch_size"),
    (["train.device=tpu"], "train.device"),
    (["train.progress=3"], "train.progress"),
    (["data.layout=nuscenes"], "data.layout"),
    (["data.extra_roots=data/a"], "data.extra_roots"),
    (["optim.lr=fast"], "optim.lr"),
    (["output.dir=3"], "output.dir"),
])
def test_train_wrong_type_names_the_key(overrides, where):
    with pytest.raises(ConfigError, match=rf"'{where}'"):
        load_config(DEFAULT_TRAIN_CONF, "train_cpu", overrides)


def test_train_root_keys_checked():
    with pytest.raises(ConfigError, match="'init_from'"):
        merge_strict(DEFAULT_TRAIN_CONF, {"init_from": 3})
    assert merge_strict(DEFAULT_TRAIN_CONF, {"init_from": "a.pt"})["init_from"] == "a.pt"
    assert merge_strict(DEFAULT_TRAIN_CONF, {"optim": {"lr": 1}, "train": {"max_minutes": 11}})["optim"]["lr"] == 1


@pytest.mark.parametrize("update, where", [
    ({"baseline": {"feature": "edges"}}, "baseline.feature"),
    ({"baseline": {"search_m": "wide"}}, "baseline.search_m"),
    ({"convergence": {"translation_m": [5.0, "far"]}}, "convergence.translation_m"),
    ({"convergence": {"sat_size": 160.5}}, "convergence.sat_size"),
    ({"figure": {"frames": [0.5]}}, "figure.frames"),
    ({"batch_size": 2.5}, "batch_size"),
    ({"inlier_features": "log_cost"}, "inlier_features"),
])
def test_eval_wrong_type_names_the_key(update, where):
    with pytest.raises(ConfigError, match=rf"'{where}'"):
        merge_strict(DEFAULT_EVAL_CONF, update)


def test_baseline_feature_choice():
    with pytest.raises(ConfigError, match="'feature'"):
        merge_strict(DEFAULT_BASELINE_CONF, {"feature": "edges"})
    assert merge_strict(DEFAULT_BASELINE_CONF, {"feature": "grad"})["feature"] == "grad"


@pytest.mark.parametrize("cls", [KittiCrossView, FordCrossView], ids=["kitti", "ford"])
@pytest.mark.parametrize("update, where", [
    ({"sat_size": "big"}, "sat_size"),
    ({"sat_size": 256.5}, "sat_size"),
    ({"sat_mpp": "fine"}, "sat_mpp"),
    ({"seed": 1.5}, "seed"),
    ({"image_size": "320x96"}, "image_size"),
    ({"require_satellite": "yes"}, "require_satellite"),
    ({"offset_ranges": {"lateral": "far"}}, "offset_ranges.lateral"),
    ({"offset_ranges": 5.0}, "offset_ranges"),
])
def test_dataset_wrong_type_names_the_key(cls, update, where):
    with pytest.raises(ConfigError, match=rf"'{where}'"):
        merge_strict(cls.default_conf, update)
    with pytest.raises(ConfigError, match=rf"'{where}'"):
        cls("/nonexistent", [], update)                     # the dataset checks its conf first


def test_dataset_legal_values():
    k = merge_strict(KittiCrossView.default_conf, {"image_size": (32, 18), "seed": 0, "sat_mpp": 1, "masks": True})
    assert k["image_size"] == (32, 18) and k["sat_mpp"] == 1
    assert merge_strict(k, {"image_size": None, "seed": None})["seed"] is None
    f = merge_strict(FordCrossView.default_conf, {"camera_heights": {"FL": 1.6, "RR": 2}, "stride": 2,
                                                  "splits": {"test": ["log-a", "log-b"]}})
    assert f["camera_heights"]["RR"] == 2 and f["splits"]["test"] == ["log-a", "log-b"]
    with pytest.raises(ConfigError, match="'camera_heights'"):
        merge_strict(FordCrossView.default_conf, {"camera_heights": {"FL": "high"}})
    with pytest.raises(ConfigError, match="'splits.holdout'"):
        merge_strict(FordCrossView.default_conf, {"splits": {"holdout": ["log-a"]}})
    with pytest.raises(ConfigError, match="'masks'"):
        merge_strict(FordCrossView.default_conf, {"masks": True})          # a KITTI-only key


def test_schema_modules_do_not_import_torch():
    code = ("import sys, pureacl.train.conf, pureacl.data.conf; "
            "heavy = sorted(m for m in ('torch', 'numpy', 'cv2') if m in sys.modules); "
            "assert not heavy, heavy")
    subprocess.run([sys.executable, "-c", code], check=True, cwd=Path(__file__).resolve().parents[1])

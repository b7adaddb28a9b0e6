import json
import sys
from pathlib import Path

import pytest
import torch

from pureacl.cli import main
from pureacl.model import PureACL, load_model, save_checkpoint
from pureacl.train.studies import strip_timing

sys.path.insert(0, str(Path(__file__).parent))
from tiny_data import make_tiny_kitti  # noqa: E402

TINY_MODEL = {"backbone": {"encoder_channels": [8, 16, 16, 16], "feature_dims": [8, 8, 8]},
              "keypoints": {"num_per_camera": 64}, "optimizer": {"iterations": 5}}


@pytest.fixture(scope="module")
def tiny(tmp_path_factory):
    root = make_tiny_kitti(tmp_path_factory.mktemp("tiny_kitti"), frames=4)
    torch.manual_seed(0)
    ckpt = save_checkpoint(root / "model.pt", PureACL(TINY_MODEL),
                           extra={"train_conf": {"data": {"conf": {"sat_size": 192}}}})
    return root, ckpt


def _eval(root, ckpt, out, *extra):
    argv = ["eval", "--dataset", str(root), "--layout", "kitti", "--split", "test", "--checkpoint", str(ckpt),
            "--json", str(out), *extra, "progress=false", "batch_size=2", "baseline.search_m=3"]
    assert main(argv) == 0
    return json.loads(Path(out).read_text())


def test_eval_twice_identical_and_keys(tiny, tmp_path, capsys):
    root, ckpt = tiny
    a = _eval(root, ckpt, tmp_path / "a.json")
    b = _eval(root, ckpt, tmp_path / "b.json")
    assert strip_timing(a) == strip_timing(b)
    assert a["frames"] == 4 and a["seconds_per_frame"] > 0
    assert set(a["lateral"]) == {"mean", "median", "r0.25", "r0.5", "r1", "r2"}
    assert set(a["yaw"]) == {"mean", "median", "r1", "r2", "r4"}
    assert set(a["baselines"]) == {"initial pose", "IPM + NCC"}
    # the frozen offsets of the split define the initial pose: lateral fractions * 5 m
    offsets = [list(map(float, line.split()[1:])) for line in (root / "test_files.txt").read_text().splitlines()]
    init_lat = sorted(abs(o[0]) * 5.0 for o in offsets)
    assert a["baselines"]["initial pose"]["lateral"]["mean"] == pytest.approx(sum(init_lat) / 4, abs=1e-3)
    out = capsys.readouterr().out
    assert "| PureACL |" in out and "| IPM + NCC |" in out


def test_ablation_random_keypoints_repeatable(tiny, tmp_path):
    root, ckpt = tiny
    a = _eval(root, ckpt, tmp_path / "a.json", "--ablation", "kp_random")
    b = _eval(root, ckpt, tmp_path / "b.json", "--ablation", "kp_random")
    assert strip_timing(a) == strip_timing(b)
    assert a["variant"]["model"] == {"keypoints": {"mode": "random"}}
    with pytest.raises(ValueError, match="train a variant"):
        _eval(root, ckpt, tmp_path / "c.json", "--ablation", "no_embedding")


def test_calibration_writes_scale(tiny, tmp_path):
    root, ckpt = tiny
    out = tmp_path / "cal.pt"
    res = _eval(root, ckpt, tmp_path / "cal.json", "--study", "calibrate", "--val-split", "val",
                "--save-calibrated", str(out), "--plot", str(tmp_path / "cal.png"))
    model = load_model(out)
    assert float(model.cov_scale) == pytest.approx(res["cov_scale"])
    assert res["val"]["inside_95"] >= 0.75  # 4 frames: the fitted quantile puts 3 or 4 inside
    assert (tmp_path / "cal.png").stat().st_size > 1000


def test_convergence_study_and_figure(tiny, tmp_path):
    root, ckpt = tiny
    res = _eval(root, ckpt, tmp_path / "conv.json", "--study", "convergence", "--plot", str(tmp_path / "conv.png"),
                "convergence.translation_m=[5,15]", "convergence.yaw_deg=[5,60]")
    assert [r["translation_m"] for r in res["translation"]] == [5.0, 15.0]
    assert [r["yaw_deg"] for r in res["yaw"]] == [5.0, 60.0]
    # initial errors scale with the configured range (same frozen fractions)
    init5, init15 = (r["initial"]["lateral"]["mean"] for r in res["translation"])
    assert init15 == pytest.approx(3 * init5, rel=1e-3)
    assert (tmp_path / "conv.png").stat().st_size > 1000
    fig = _eval(root, ckpt, tmp_path / "fig.json", "--study", "figure", "--plot", str(tmp_path / "conf.png"))
    assert [Path(p).name for p in fig["figures"]] == ["conf_0.png", "conf_1.png"]
    assert all(Path(p).stat().st_size > 1000 for p in fig["figures"])


def test_calibration_with_the_basin_search_fits_the_uncertainty_model(tiny, tmp_path):
    root, ckpt = tiny
    out = tmp_path / "cal_basin.pt"
    res = _eval(root, ckpt, tmp_path / "cal_b.json", "--study", "calibrate", "--val-split", "val",
                "--save-calibrated", str(out), "--plot", str(tmp_path / "cal_b.png"),
                "model.optimizer.basin.enabled=true", "model.optimizer.basin.xy_step_m=2.0",
                "model.optimizer.basin.yaw_step_deg=7.5", "uncertainty_form=hetero")
    model = load_model(out)
    u = model.conf["uncertainty"]
    assert model.conf["optimizer"]["basin"]["enabled"] is True  # saved with the search it was fitted with
    assert u["basin_weight"] == pytest.approx(res["basin_weight"]) and len(u["inlier_coef"]) == 6
    assert u["outlier_weight"] == pytest.approx(res["outlier_weight"]) and len(u["outlier_cov"]) == 3
    assert set(res["inlier_model"]["features"]) >= {"log_cost", "log_basin_margin"}
    assert len(res["reliability"]) >= 1 and "mean_nees_capped" in res["test"]
    assert (tmp_path / "cal_b_reliability.png").stat().st_size > 1000
    # the heteroscedastic form: a per-frame scale over the same six features
    assert res["form"] == "hetero" and len(u["scale_coef"]) == 6
    assert u["scale_coef"] == pytest.approx(res["scale_model"]["scale_coef"])
    assert res["fitted_factor"] == 1.0 and set(res["hetero_table"]) >= {"0.0", "1.0"}


def test_tracking_calibration_is_stored_beside_the_wide_one_and_used_for_tracking_priors(tiny, tmp_path):
    root, ckpt = tiny
    out = tmp_path / "cal_track.pt"
    basin = ["model.optimizer.basin.enabled=true", "model.optimizer.basin.xy_step_m=2.0",
             "model.optimizer.basin.yaw_step_deg=7.5"]
    res = _eval(root, ckpt, tmp_path / "cal_t.json", "--study", "calibrate", "--val-split", "val", "--as", "tracking",
                "--save-calibrated", str(out), "data.offset_ranges={lateral: 1.0, longitudinal: 1.0, yaw_deg: 2.0}",
                *basin)
    before, model = load_model(ckpt), load_model(out)
    t = model.conf["uncertainty_tracking"]
    # the wide model is untouched; the tracking one carries its own scale and the ranges it was fitted for
    assert float(model.cov_scale) == pytest.approx(float(before.cov_scale))
    assert model.conf["uncertainty"]["basin_weight"] == before.conf["uncertainty"]["basin_weight"]
    assert res["target"] == "tracking" and t["enabled"] is True and t["prior_ranges"] == [1.0, 1.0, 2.0]
    assert t["cov_scale"] == pytest.approx(res["cov_scale"]) and t["basin_weight"] == pytest.approx(res["basin_weight"])
    assert len(t["inlier_coef"]) == 6
    from pureacl.train.studies import load_for_eval  # the calibrated file's own sidecar record
    assert "calibration_tracking" in load_for_eval(out, {})[1]
    # which model applies: tracking-sized priors only
    assert model.tracking_applies(torch.diag(torch.tensor([0.2, 0.2, 1e-4])).numpy())
    assert not model.tracking_applies(torch.diag(torch.tensor([1.0, 0.2, 1e-4])).numpy())   # 1 m std: too wide
    assert not model.tracking_applies(torch.diag(torch.tensor([0.2, 0.2, 0.01])).numpy())   # 5.7 deg std
    assert not model.tracking_applies(None) and not before.tracking_applies(torch.eye(3).numpy() * 1e-4)

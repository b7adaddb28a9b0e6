"""``splits.only``: render some splits of a dataset, with the same drives and frozen offsets as a full run."""

import copy

import pytest
import yaml

from pureacl.config import merge_strict
from pureacl.sim.generate import plan_drives, resolve_rig, selected_drives, write_splits


def _conf(base: dict, only=None, rig: str = "front") -> dict:
    return merge_strict(copy.deepcopy(base), {"rig": rig, "splits": {"only": only}})


def test_selected_drives_are_the_full_plans_drives(small_conf):
    full = plan_drives(_conf(small_conf))
    sel = selected_drives(_conf(small_conf, ["test2"]))
    assert sel and sel == [s for s in full if s.split == "test2"]
    assert selected_drives(_conf(small_conf)) == full
    with pytest.raises(ValueError, match="unknown split"):
        selected_drives(_conf(small_conf, ["test3"]))


def test_only_test2_writes_the_same_frozen_offsets(small_conf, tmp_path):
    full_conf, only_conf = _conf(small_conf), _conf(small_conf, ["test2"])
    write_splits(tmp_path / "full", full_conf, plan_drives(full_conf), resolve_rig(full_conf))
    write_splits(tmp_path / "only", only_conf, plan_drives(only_conf), resolve_rig(only_conf))
    full_files = sorted(p.name for p in (tmp_path / "full").rglob("*_files.txt"))
    only_files = sorted(p.name for p in (tmp_path / "only").rglob("*_files.txt"))
    assert only_files == ["test2_files.txt"] and "train_files.txt" in full_files
    f_full = next((tmp_path / "full").rglob("test2_files.txt")).read_text()
    f_only = next((tmp_path / "only").rglob("test2_files.txt")).read_text()
    assert f_only == f_full and len(f_only.splitlines()) > 0
    listed = yaml.safe_load((tmp_path / "only" / "splits.yaml").read_text())
    assert list(listed) == ["test2"]

"""Search paths name no machine: the shared data is found beside the repository, from any working directory."""

from pathlib import Path

from pureacl import paths

REPO = Path(__file__).resolve().parents[2]


def test_shared_data_defaults_beside_the_repository(monkeypatch, tmp_path):
    for var in ("PUREACL_SHARED_DATA", "PUREACL_KITTI_SAMPLE", "PUREACL_ORTHOPHOTOS"):
        monkeypatch.delenv(var, raising=False)
    monkeypatch.chdir(tmp_path)  # not the repository: the defaults must not depend on it
    shared = (REPO.parent / "shared" / "data").resolve()
    assert paths.shared_data_dir() == shared
    assert paths.kitti_sample_dir() == shared / "kitti_raw_sample"
    assert paths.orthophoto_dir() == shared / "orthophotos"


def test_environment_variables_win(monkeypatch, tmp_path):
    monkeypatch.setenv("PUREACL_SHARED_DATA", str(tmp_path / "s"))
    monkeypatch.delenv("PUREACL_ORTHOPHOTOS", raising=False)
    monkeypatch.setenv("PUREACL_KITTI_SAMPLE", str(tmp_path / "k"))
    assert paths.orthophoto_dir() == (tmp_path / "s" / "orthophotos").resolve()
    assert paths.kitti_sample_dir() == (tmp_path / "k").resolve()

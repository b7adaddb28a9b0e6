"""One drive-log lookup (fusion.drive.find_drive) for fusion, the service and the benchmarks."""

import pytest

from fusion.drive import find_drive
from service import offline, replay


@pytest.fixture
def root(tmp_path):
    for name in ("drive_b", "drive_a"):
        (tmp_path / "logs" / name).mkdir(parents=True)
        (tmp_path / "logs" / name / "meta.json").write_text("{}")
    (tmp_path / "logs" / "not_a_drive").mkdir()
    return tmp_path


def test_find_drive_from_a_drive_a_logs_folder_or_a_root(root):
    a = root / "logs" / "drive_a"
    assert find_drive(a) == a
    assert find_drive(root) == a and find_drive(root / "logs") == a  # the first in name order
    assert find_drive(root, "drive_b") == root / "logs" / "drive_b"
    with pytest.raises(FileNotFoundError, match="drive_c"):
        find_drive(root, "drive_c")
    with pytest.raises(FileNotFoundError):
        find_drive(root / "logs" / "not_a_drive")


def test_the_service_uses_the_same_lookup():
    assert replay.find_drive is find_drive and offline.find_drive is find_drive

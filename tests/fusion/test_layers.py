"""Architecture rules: fusion's API is torch-free, the light commands stay light, and the layers show."""

import json
import subprocess
import sys

PROBE = ("import sys; {stmt}; "
         "print(__import__('json').dumps(sorted(m for m in sys.modules if m.split('.')[0] in {mods!r})))")


def _loaded(stmt: str, mods=("torch", "scipy", "gtsam")) -> set[str]:
    """Top-level packages among ``mods`` that ``stmt`` imports in a fresh interpreter."""
    out = subprocess.run([sys.executable, "-c", PROBE.format(stmt=stmt, mods=set(mods))], capture_output=True,
                         text=True, check=True)
    return {m.split(".")[0] for m in json.loads(out.stdout.strip().splitlines()[-1])}


def test_fusion_imports_no_torch():
    assert "torch" not in _loaded("import fusion, fusion.engine, fusion.smoother, fusion.drift")


def test_covariance_helper_and_geo_origin_import_no_torch():
    assert "torch" not in _loaded("import pureacl.geometry.covariance; from pureacl.geometry import GeoOrigin")


def test_smooth_help_imports_nothing_heavy():
    stmt = ("from pureacl.cli import main\ntry:\n    main(['smooth', '--help'])\nexcept SystemExit:\n    pass")
    assert _loaded(f"exec({stmt!r})") == set()

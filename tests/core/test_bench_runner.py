"""benchmarks.run_all (``make bench``): every benchmark in its own process, skipped without its data."""

import json

from benchmarks import run_all


def test_runs_skips_and_fails_as_it_says(tmp_path, monkeypatch):
    monkeypatch.setattr(run_all, "BENCHMARKS", {
        "works": ("platform", [], None, ""),
        "no_data": ("platform", [], tmp_path / "missing", "make it with X"),
        "broken": ("benchmarks.no_such_benchmark", ["--json", "{out}/x.json"], None, ""),
    })
    res = run_all.run(["works", "no_data", "broken"], tmp_path / "out")
    assert res["works"]["status"] == "ok" and res["broken"]["status"] == "failed"
    assert res["no_data"] == {"status": "skipped", "why": f"{tmp_path / 'missing'} is missing: make it with X"}
    assert json.loads((tmp_path / "out" / "summary.json").read_text()) == res
    assert "No module named" in (tmp_path / "out" / "broken.log").read_text()
    assert run_all.main(["--only", "works", "--out", str(tmp_path / "o2")]) == 0
    assert run_all.main(["--only", "broken", "--out", str(tmp_path / "o3")]) == 1


def test_the_shipped_list_names_real_benchmark_modules():
    import importlib.util

    for module, args, _, _ in run_all.BENCHMARKS.values():
        assert importlib.util.find_spec(module) is not None, module
        assert any("{out}" in a for a in args)

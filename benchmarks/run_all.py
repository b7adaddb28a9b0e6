"""``make bench``: the quick benchmarks in one go, each in its own process, JSON under ``runs/bench/``.

Run: ``.venv/bin/python -m benchmarks.run_all [--out runs/bench] [--only NAME ...] [--list]``. Sizes are cut
down so that the whole set takes about 3-4 minutes on the 2-core CPU machine; every benchmark's own
docstring gives its full-size command, and docs/BENCHMARKS.md the recorded figures. A benchmark whose input
data is missing (a generated world under ``data/`` or the KITTI sample under ``../shared``) is skipped, and
says which command makes it. The exit status is 1 if any benchmark that ran failed.
"""

from __future__ import annotations

import argparse
import json
import os
import subprocess
import sys
import time
from pathlib import Path

SHARED = Path(os.environ.get("PUREACL_KITTI_SAMPLE", "../shared/data/kitti_raw_sample"))

# name -> (module, arguments with {out} for the output folder, a path it needs or None, how to make that path)
BENCHMARKS: dict[str, tuple[str, list[str], Path | None, str]] = {
    "model": ("benchmarks.bench_model", ["--runs", "1", "--learn-steps", "0", "--json", "{out}/model.json"],
              None, ""),
    "malloc": ("benchmarks.bench_malloc", ["--pairs", "1", "--json", "{out}/malloc.json"], None, ""),
    "fusion": ("benchmarks.bench_fusion", ["--frames", "2000", "--json", "{out}/fusion.json"], None, ""),
    "sim_consistency": ("benchmarks.sim_consistency", ["--drives", "2", "--frames", "500", "--json",
                                                       "{out}/sim_consistency.json"], None, ""),
    "kitti_oxts": ("benchmarks.bench_kitti_oxts", ["--seeds", "1", "--out", "{out}/kitti_oxts"], SHARED,
                   "the KITTI raw sample ($PUREACL_KITTI_SAMPLE)"),
    "smooth": ("benchmarks.bench_smooth", ["--frames", "500", "--json", "{out}/smooth.json"],
               Path("data/sim_drift_fresh"), "pureacl sim --out data/sim_drift_fresh ... (README, 'Fusion')"),
}


def run(names: list[str], out: Path) -> dict[str, dict]:
    out.mkdir(parents=True, exist_ok=True)
    env = {**os.environ, "OMP_NUM_THREADS": "1"}
    results: dict[str, dict] = {}
    for name in names:
        module, args, needs, make = BENCHMARKS[name]
        if needs is not None and not needs.exists():
            results[name] = {"status": "skipped", "why": f"{needs} is missing: {make}"}
            print(f"[bench] {name}: skipped ({needs} is missing; {make})", flush=True)
            continue
        argv = [sys.executable, "-m", module, *[a.format(out=out) for a in args]]
        print(f"[bench] {name}: {' '.join(argv[2:])}", flush=True)
        t0 = time.monotonic()
        proc = subprocess.run(argv, env=env, capture_output=True, text=True)
        wall = time.monotonic() - t0
        (out / f"{name}.log").write_text(proc.stdout + proc.stderr)
        results[name] = {"status": "ok" if proc.returncode == 0 else "failed", "returncode": proc.returncode,
                         "wall_s": round(wall, 1), "log": str(out / f"{name}.log")}
        print(f"[bench] {name}: {results[name]['status']} in {wall:.0f} s (log {out / f'{name}.log'})", flush=True)
    (out / "summary.json").write_text(json.dumps(results, indent=1))
    return results


def main(argv: list[str] | None = None) -> int:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--out", default="runs/bench")
    ap.add_argument("--only", nargs="*", default=None, help=f"a subset of {', '.join(BENCHMARKS)}")
    ap.add_argument("--list", action="store_true", help="list the benchmarks and exit")
    a = ap.parse_args(argv)
    if a.list:
        for name, (module, args, needs, _) in BENCHMARKS.items():
            print(f"{name:16s} python -m {module} {' '.join(args)}" + (f"  (needs {needs})" if needs else ""))
        return 0
    names = a.only or list(BENCHMARKS)
    unknown = [n for n in names if n not in BENCHMARKS]
    if unknown:
        ap.error(f"unknown benchmark(s) {unknown}; choose from {', '.join(BENCHMARKS)}")
    results = run(names, Path(a.out))
    return 1 if any(r["status"] == "failed" for r in results.values()) else 0


if __name__ == "__main__":
    raise SystemExit(main())

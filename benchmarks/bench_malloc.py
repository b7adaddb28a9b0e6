"""The allocator setting of the ``pureacl`` commands (:func:`pureacl.runtime.tune_malloc`) on the U-Net passes.

Run: ``.venv/bin/python -m benchmarks.bench_malloc [--pairs 3] [--json OUT]``. Each pair runs two fresh
processes on one thread, glibc as it is (``PUREACL_MALLOC_TUNE=0``) and tuned, each timing 30 passes of the
shipped front network's U-Net (after 5 warm-ups) on a 256-px satellite patch, a 320x96 front image and four
192x128 rig images; best and median ms per pass. Processes alternate, so machine noise hits both alike.
"""

from __future__ import annotations

import argparse
import json
import os
import subprocess
import sys
from pathlib import Path

SHAPES = {"satellite_256": (1, 256, 256), "front_320x96": (1, 96, 320), "rig_4x192x128": (4, 128, 192)}


def child() -> dict:
    import time

    import torch

    from pureacl.model import load_model
    from pureacl.runtime import tune_malloc

    torch.set_num_threads(1)
    tuned = tune_malloc()
    net = load_model().eval().backbone
    out = {"tuned": tuned}
    with torch.no_grad():
        for name, (b, h, w) in SHAPES.items():
            x = torch.randn(b, 6, h, w)
            for _ in range(5):
                net(x)
            ts = []
            for _ in range(30):
                t = time.perf_counter()
                net(x)
                ts.append(1e3 * (time.perf_counter() - t))
            ts.sort()
            out[name] = {"best_ms": ts[0], "median_ms": ts[len(ts) // 2]}
    return out


def main(argv: list[str] | None = None) -> int:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--pairs", type=int, default=3)
    ap.add_argument("--json", default=None)
    ap.add_argument("--child", action="store_true", help=argparse.SUPPRESS)
    a = ap.parse_args(argv)
    if a.child:
        print(json.dumps(child()))
        return 0
    rows = []
    for _ in range(a.pairs):
        for tune in ("0", "1"):
            env = {**os.environ, "PUREACL_MALLOC_TUNE": tune, "OMP_NUM_THREADS": "1"}
            res = subprocess.run([sys.executable, "-m", "benchmarks.bench_malloc", "--child"], env=env, check=True,
                                 capture_output=True, text=True)
            r = json.loads(res.stdout.strip().splitlines()[-1])
            rows.append(r)
            print(("tuned " if r["tuned"] else "plain ") + "  ".join(
                f"{k} {v['best_ms']:.1f}/{v['median_ms']:.1f}" for k, v in r.items() if k != "tuned"), flush=True)
    if a.json:
        Path(a.json).parent.mkdir(parents=True, exist_ok=True)
        Path(a.json).write_text(json.dumps(rows, indent=1))
    return 0


if __name__ == "__main__":
    raise SystemExit(main())

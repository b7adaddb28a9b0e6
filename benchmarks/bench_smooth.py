"""Offline smoothing cost (``fusion.smoother.smooth_log``): the iSAM2 replay and the batch LM, as shipped and
as they were before round 8.

Run: ``OMP_NUM_THREADS=1 .venv/bin/python -m benchmarks.bench_smooth --dataset data/sim_drift_fresh
--frames 500,1000 [--variants ours,before] [--json OUT]``.

The log is the one ``pureacl drift`` smooths: the drive's GPS and odometry with simulated PureACL fixes on
every frame (``fusion.drift`` defaults), cut after the first N frames. Variants:

- ``ours``: as shipped. The backend holds a Python handle on iSAM2's linearisation point and the batch LM
  runs its own loop (``fusion.batch.batch_optimize``), so Python factors get the solver's ``Values`` by
  reference;
- ``before``: iSAM2 without the handle and ``gtsam.LevenbergMarquardtOptimizer`` for the batch, as before
  round 8: each Python factor's callback got a copy of every variable, a cost quadratic in the length.

Per variant and length: wall time of the replay (the online engine, full mode), of each batch LM, of the
marginals, and of the whole call; and the largest pose difference to ``ours``.
"""

from __future__ import annotations

import argparse
import contextlib
import json
import time
from collections.abc import Iterator
from pathlib import Path

import gtsam
import numpy as np

from fusion import backend as backend_mod
from fusion import batch as batch_mod
from fusion import smoother
from fusion.drift import _engine_conf, _online, _sensor_spec, drift_conf, simulate_visual
from fusion.drive import read_drive
from pureacl.config import merge_strict

VARIANTS = ("ours", "before")


def drive_log(dataset: Path) -> tuple[list[dict], object, dict]:
    """The measurement log of ``pureacl drift``'s online run on the dataset's first drive (simulated fixes)."""
    drive = read_drive(next(p.parent for p in sorted(Path(dataset).glob("logs/*/measurements.jsonl"))))
    conf = merge_strict(drift_conf, {})
    conf["engine"] = _sensor_spec(drive, conf["engine"])
    _, _, eng = _online(drive, simulate_visual(drive, conf["visual"]), conf)
    return eng.to_log(), drive.origin, _engine_conf(conf)


def cut(records: list[dict], frames: int) -> list[dict]:
    """The log up to (and including) its ``frames``-th frame line."""
    out, n = [], 0
    for r in records:
        if r["type"] == "frame":
            n += 1
            if n > frames:
                break
        out.append(r)
    return out


def _gtsam_lm(graph: gtsam.NonlinearFactorGraph, initial: gtsam.Values, max_iterations: int = 100) -> gtsam.Values:
    p = gtsam.LevenbergMarquardtParams()
    p.setMaxIterations(max_iterations)
    p.setRelativeErrorTol(1e-14)
    p.setAbsoluteErrorTol(1e-14)
    return gtsam.LevenbergMarquardtOptimizer(graph, initial, p).optimize()


@contextlib.contextmanager
def variant(name: str, clock: dict[str, float]) -> Iterator[None]:
    """Patch the smoother into variant ``name``, adding the time of its stages into ``clock``."""
    lm = batch_mod.batch_optimize if name == "ours" else _gtsam_lm
    set_solver = backend_mod.Backend._set_solver
    saved = smoother.batch_optimize, smoother.replay, smoother.batch_marginals, set_solver

    def timed(key, fn):
        def run(*a, **k):
            t = time.perf_counter()
            try:
                return fn(*a, **k)
            finally:
                clock[key] = clock.get(key, 0.0) + time.perf_counter() - t
        return run

    def copying_solver(self, solver):        # before round 8: no handle on the linearisation point
        self.solver = solver

    smoother.batch_optimize = timed("batch_lm_s", lm)
    smoother.replay = timed("replay_s", saved[1])
    smoother.batch_marginals = timed("marginals_s", saved[2])
    if name == "before":
        backend_mod.Backend._set_solver = copying_solver
    try:
        yield
    finally:
        smoother.batch_optimize, smoother.replay, smoother.batch_marginals, backend_mod.Backend._set_solver = saved


def run(dataset: Path, lengths: list[int], variants: list[str]) -> list[dict]:
    records, origin, conf = drive_log(dataset)
    rows = []
    for n in lengths:
        log = cut(records, n)
        ref = None
        for name in variants:
            clock: dict[str, float] = {}
            with variant(name, clock):
                t = time.perf_counter()
                stamps, poses, info = smoother.smooth_log(log, origin, conf)
                clock["total_s"] = time.perf_counter() - t
            if ref is None:
                ref = poses
            diff = float(np.abs(poses - ref).max())
            rows.append({"variant": name, "frames": len(stamps), "factors": info["factors"], **clock,
                         "max_pose_diff": diff})
            print(f"{name:7s} {len(stamps):5d} frames: total {clock['total_s']:7.2f} s, replay "
                  f"{clock.get('replay_s', 0):7.2f} s, batch LM {clock.get('batch_lm_s', 0):7.2f} s, marginals "
                  f"{clock.get('marginals_s', 0):5.2f} s; max pose difference {diff:.1e}", flush=True)
    return rows


def main(argv: list[str] | None = None) -> int:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--dataset", default="data/sim_drift_fresh")
    ap.add_argument("--frames", default="500,1000", help="comma-separated log lengths (frames)")
    ap.add_argument("--variants", default="ours,before", help=f"comma-separated, of {', '.join(VARIANTS)}")
    ap.add_argument("--json", default=None)
    a = ap.parse_args(argv)
    variants = [v for v in a.variants.split(",") if v]
    bad = [v for v in variants if v not in VARIANTS]
    if bad:
        ap.error(f"unknown variant(s) {bad}; choose from {VARIANTS}")
    rows = run(Path(a.dataset), [int(x) for x in a.frames.split(",")], variants)
    if a.json:
        Path(a.json).parent.mkdir(parents=True, exist_ok=True)
        Path(a.json).write_text(json.dumps({"dataset": a.dataset, "rows": rows}, indent=1))
    return 0


if __name__ == "__main__":
    raise SystemExit(main())

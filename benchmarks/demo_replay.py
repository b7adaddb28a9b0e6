"""Replay a ``pureacl demo`` service journal through the engine under fusion variants (issue #14's demo figures).

Run after ``make demo``: ``OMP_NUM_THREADS=1 .venv/bin/python -m benchmarks.demo_replay [--journal
runs/demo/service_journal.sqlite] [--town data/demo/town42-82412ae037] [--json OUT]``.

Each variant replays the journal's measurements (the service's own inputs and PureACL fixes) with the demo's
fusion config plus the variant's overrides: online as first published (:func:`fusion.smoother.replay_online`,
which leaves out the provisional poses before start-up) and offline (:func:`fusion.smoother.smooth_log`).
Reported: the ATE against the truth and the mean position error after the first 5 s, which is what a map
misregistration leaves. ``round6_pull`` patches in the Gauss-Markov pull of rounds 1-6 (2/(tau sigma²), start
prior sigma), which made the GPS bias's long-term mean 2.9x too certain (docs/RESULTS.md "Round 7").
"""

from __future__ import annotations

import argparse
import contextlib
import json
from collections.abc import Iterator
from pathlib import Path

import gtsam
import numpy as np

from fusion import factors as F
from fusion.drive import read_drive
from fusion.smoother import replay_online, smooth_log
from pureacl.app.demo import VEHICLE, build_conf
from service.journal import Journal

VARIANTS = {
    "default": {},
    "builtin_step": {"states": {"gps_bias_step": "builtin"}},
    "round6_pull": {"states": {"gps_bias_step": "builtin"}},
    "no_map_offset": {"map_offset": {"enabled": False}},
}


@contextlib.contextmanager
def _round6_pull(active: bool) -> Iterator[None]:
    if not active:
        yield
        return
    saved = F.gauss_markov_factors, F.gauss_markov_start_sigma

    def old(key_i, key_j, dt, sigma, tau, step="builtin"):
        rw = gtsam.BetweenFactorPoint2(key_i, key_j, np.zeros(2),
                                       gtsam.noiseModel.Isotropic.Sigma(2, sigma * np.sqrt(2 * dt / tau)))
        pull = gtsam.PriorFactorPoint2(key_j, np.zeros(2),
                                       gtsam.noiseModel.Isotropic.Sigma(2, sigma * np.sqrt(tau / (2 * max(dt, 1e-6)))))
        return rw, pull

    F.gauss_markov_factors, F.gauss_markov_start_sigma = old, lambda s, step="builtin": float(s)
    try:
        yield
    finally:
        F.gauss_markov_factors, F.gauss_markov_start_sigma = saved


def _merge(a: dict, b: dict) -> dict:
    out = dict(a)
    for k, v in b.items():
        out[k] = _merge(dict(out.get(k) or {}), v) if isinstance(v, dict) else v
    return out


def _errors(gt_t: np.ndarray, gt: np.ndarray, stamps: np.ndarray, poses: np.ndarray) -> np.ndarray:
    i = np.clip(np.searchsorted(gt_t, stamps - 1e-6), 0, len(gt_t) - 1)
    return poses[:, :2] - gt[i, :2]


def run(journal: Path, town: Path) -> dict:
    drive = read_drive(next(p.parent for p in sorted(Path(town).glob("logs/*/measurements.jsonl"))))
    j = Journal(journal)
    try:
        records = list(j.measurements(VEHICLE))
    finally:
        j.close()
    base = dict(build_conf("demo")["service"]["fusion"])      # the demo config's fusion section
    out = {}
    for name, over in VARIANTS.items():
        conf = _merge(base, over)
        with _round6_pull(name == "round6_pull"):
            s_on, p_on, _, _ = replay_online(records, drive.origin, conf)
            s_off, p_off, _ = smooth_log(records, drive.origin, conf, marginals=False)
        row = {}
        for key, (s, p) in {"online": (s_on, p_on), "offline": (s_off, p_off)}.items():
            e = _errors(drive.gt_stamp, drive.gt_pose, s, p)
            late = s > s[0] + 5.0
            row[key] = {"ate_m": float(np.sqrt((e ** 2).sum(1).mean())), "poses": int(len(s)),
                        "mean_error_after_5s_m": e[late].mean(0).tolist()}
        out[name] = row
        print(f"{name:14s} online {row['online']['ate_m']:.3f} m (mean error after 5 s "
              f"{np.round(row['online']['mean_error_after_5s_m'], 2)}), offline {row['offline']['ate_m']:.3f} m "
              f"({np.round(row['offline']['mean_error_after_5s_m'], 2)})", flush=True)
    return out


def main(argv: list[str] | None = None) -> int:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--journal", default="runs/demo/service_journal.sqlite")
    ap.add_argument("--town", default="data/demo/town42-82412ae037")
    ap.add_argument("--json", default=None)
    a = ap.parse_args(argv)
    res = run(Path(a.journal), Path(a.town))
    if a.json:
        Path(a.json).write_text(json.dumps(res, indent=1))
    return 0


if __name__ == "__main__":
    raise SystemExit(main())

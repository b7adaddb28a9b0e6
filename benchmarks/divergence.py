"""Recovery from a confidently wrong estimate that accepts good PureACL fixes one by one (issue #15.1).

``OMP_NUM_THREADS=1 .venv/bin/python -m benchmarks.divergence [--shift 2.5] [--sigma 1.0] [--json OUT]``

A 60-s synthetic drive (``fusion.synthetic``, seed 4). Until ``--switch`` seconds the fixes are ``--shift`` m
east of the truth with a 5-cm sigma, so the engine converges there, confidently; then they are unbiased with
a ``--sigma`` m sigma. Each later fix passes the gate, so no rejection streak fires; the divergence test
(``kidnap.divergence_*``) re-initialises from them. Reported: the online position error at several times
after the switch, with the test on (``--window`` s, default 2; ``--prob``, default the engine's) and off
(``kidnap.divergence_window_s=0``, the engine's default).
"""

from __future__ import annotations

import argparse
import json
import tempfile
from pathlib import Path

import numpy as np

from fusion.drift import confident_then_honest, drift_conf, position_errors_online
from fusion.drive import read_drive
from fusion.synthetic import write_synthetic_drive

AFTER_S = (0.5, 1.0, 2.0, 3.0, 5.0, 10.0, 20.0)


def run(drive, vis, conf: dict, switch_s: float) -> dict:
    eng, err = position_errors_online(drive, vis, conf, 0.3)
    t = drive.gt_stamp - drive.gt_stamp[0]
    at = {f"{a:g}s": err[int(np.argmin(np.abs(t - switch_s - a)))] for a in AFTER_S}
    late = [v for k, v in err.items() if t[k] >= switch_s + 5.0]
    st = eng.stats()
    return {"error_after_switch_m": at, "rmse_from_5s_m": float(np.sqrt(np.mean(np.square(late)))),
            "divergence_restarts": st.get("divergence", 0), "reinit": st["reinit"]}


def main(argv: list[str] | None = None) -> dict:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--shift", type=float, default=2.5)
    ap.add_argument("--sigma", type=float, default=1.0)
    ap.add_argument("--switch", type=float, default=20.0)
    ap.add_argument("--window", type=float, default=2.0, help="kidnap.divergence_window_s of the 'on' run")
    ap.add_argument("--prob", type=float, default=None, help="kidnap.divergence_prob of the 'on' run")
    ap.add_argument("--json", default=None)
    args = ap.parse_args(argv)
    with tempfile.TemporaryDirectory() as tmp:
        drive = read_drive(write_synthetic_drive(Path(tmp), conf={"duration_s": 60.0, "seed": 4}))
    vis = confident_then_honest(drive, drift_conf["visual"], args.shift, args.sigma, args.switch)
    on = {k: v for k, v in (("divergence_window_s", args.window), ("divergence_prob", args.prob)) if v is not None}
    out = {"shift_m": args.shift, "sigma_m": args.sigma, "switch_s": args.switch,
           "divergence_on": run(drive, vis, {"kidnap": on}, args.switch),
           "divergence_off": run(drive, vis, {"kidnap": {"divergence_window_s": 0.0}}, args.switch)}
    print(json.dumps(out, indent=1))
    if args.json:
        Path(args.json).write_text(json.dumps(out, indent=1) + "\n")
    return out


if __name__ == "__main__":
    main()

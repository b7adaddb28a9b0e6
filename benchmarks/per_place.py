"""Per-place medians of PureACL, IPM + NCC and the initial pose on a real-photo world split.

``.venv/bin/python -m benchmarks.per_place [--dataset data/photo_front2] [--split test1]
[--checkpoint CKPT] [--json OUT] [--no-baseline] [model.key=value ...]``

``model.*`` overrides switch inference options of the checkpoint (for a training checkpoint, the shipped
settings: ``model.keypoints.num_per_camera=1024 model.optimizer.basin.enabled=false``).

Each frame's place is its drive's ``logs/<drive>/meta.json`` town, named by ``sim_config.yaml``
``photo.places``. PureACL, IPM + NCC (its defaults) and the prior run through ``pureacl eval``'s own
:func:`~pureacl.train.evaluate.run_model` / ``run_baseline`` on the same frames (the checkpoint's inference
settings, the split's frozen offsets). Errors are against the
world pose (``data.truth`` is not set).
"""

from __future__ import annotations

import argparse
import json
from pathlib import Path

import numpy as np
import torch
import yaml

from pureacl.config import ConfigError, parse_overrides
from pureacl.train.baseline import baseline_fn
from pureacl.train.evaluate import initial_results, run_baseline, run_model
from pureacl.train.studies import DEFAULT_EVAL_CONF, checkpoint_for, eval_dataset, load_for_eval


def per_place(root: str | Path, split: str, checkpoint: str | None = None, model_override: dict | None = None,
              baseline: bool = True) -> dict[str, dict[str, dict]]:
    """{place: {method: {frames, lateral_median, lateral_r1, longitudinal_median, longitudinal_r1, yaw_median}}}."""
    root = Path(root)
    places = yaml.safe_load((root / "sim_config.yaml").read_text())["photo"]["places"]
    model, extra = load_for_eval(checkpoint_for(checkpoint, "front"), model_override)
    ds = eval_dataset(root, "kitti", split, extra, DEFAULT_EVAL_CONF)
    res = run_model(model, ds, progress=False)
    methods = {"PureACL": res, "initial pose": initial_results(res)}
    if baseline:
        methods["IPM + NCC"] = run_baseline(baseline_fn(), ds, progress=False)
    drives = [name.split("/")[1] for name in res.names]      # names: <date>/<drive>/<frame>.png
    town = {d: int(json.loads((root / "logs" / d / "meta.json").read_text())["town"]) for d in set(drives)}
    place = np.array([places[town[d]] for d in drives])
    out: dict[str, dict[str, dict]] = {}
    for name, r in methods.items():
        e = r.errors()
        lat, lon, yaw = np.abs(e["lateral"]), np.abs(e["longitudinal"]), np.abs(e["yaw"])
        for p in dict.fromkeys(place):
            m = place == p
            out.setdefault(str(p), {})[name] = {
                "frames": int(m.sum()), "lateral_median": float(np.median(lat[m])),
                "lateral_r1": float(np.mean(lat[m] <= 1)), "longitudinal_median": float(np.median(lon[m])),
                "longitudinal_r1": float(np.mean(lon[m] <= 1)), "yaw_median": float(np.median(yaw[m]))}
    return out


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--dataset", default="data/photo_front2")
    ap.add_argument("--split", default="test1")
    ap.add_argument("--checkpoint", default=None, help="default: the shipped front weights")
    ap.add_argument("--json", default=None)
    ap.add_argument("--no-baseline", action="store_true", help="skip IPM + NCC")
    ap.add_argument("overrides", nargs="*", help="model.key=value inference overrides")
    args = ap.parse_args()
    torch.set_num_threads(1)
    res = per_place(args.dataset, args.split, args.checkpoint, model_overrides(args.overrides),
                    not args.no_baseline)
    print("| place | method | frames | lateral | <= 1 m | longitudinal | <= 1 m | yaw |")
    print("| --- | --- | --- | --- | --- | --- | --- | --- |")
    for place, methods in res.items():
        for name, r in methods.items():
            print(f"| {place} | {name} | {r['frames']} | {r['lateral_median']:.2f} m | {100 * r['lateral_r1']:.0f} % | "
                  f"{r['longitudinal_median']:.2f} m | {100 * r['longitudinal_r1']:.0f} % | {r['yaw_median']:.2f} |")
    if args.json:
        Path(args.json).write_text(json.dumps(res, indent=1))


def model_overrides(items: list[str]) -> dict:
    """``model.a.b=v`` items as the nested model conf override (:func:`pureacl.config.parse_overrides`)."""
    try:
        over = parse_overrides(items)
    except ConfigError as err:
        raise SystemExit(f"per_place: expected model.key=value: {err}") from None
    if set(over) - {"model"} or not all(isinstance(v, dict) for v in over.values()):
        raise SystemExit(f"per_place: expected model.key=value, got {items}")
    return over.get("model", {})


if __name__ == "__main__":
    main()

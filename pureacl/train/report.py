"""Markdown tables from the JSON files written by ``pureacl eval --json``.

    python -m pureacl.train.report table A.json [B.json ...]      # PureACL + baselines per split
    python -m pureacl.train.report ablation A.json                # an --ablation all run
    python -m pureacl.train.report convergence A.json             # a --study convergence run
    python -m pureacl.train.report calibration A.json             # a --study calibrate run
"""

from __future__ import annotations

import argparse
import json
from collections.abc import Mapping
from pathlib import Path
from typing import Any

from .metrics import format_table


def _load(path: str | Path) -> dict[str, Any]:
    return json.loads(Path(path).read_text())


def methods_table(results: Mapping[str, Any]) -> str:
    """PureACL and its baselines on one split."""
    rows = {"PureACL": results, **results.get("baselines", {})}
    title = f"{results.get('split', '')}: {results['frames']} frames, " \
            f"PureACL {1000 * results['seconds_per_frame']:.0f} ms/frame"
    return format_table(rows, title)


def ablation_table(results: Mapping[str, Any]) -> str:
    return format_table(results["ablations"], f"ablations on {results.get('split', '')}")


def convergence_table(results: Mapping[str, Any]) -> str:
    lines = ["| initial noise (±m, ±°) | init lat / lon / yaw median | PureACL lat median (m) | lon median (m) "
             "| yaw median (°) | lat r1m % | lon r1m % | yaw r1° % |", "| --- " * 8 + "|"]
    for kind in ("translation", "yaw"):
        for r in results[kind]:
            p, i = r["pureacl"], r["initial"]
            lines.append(f"| {r['translation_m']:g} m, {r['yaw_deg']:g}° | {i['lateral']['median']:.2f} / "
                         f"{i['longitudinal']['median']:.2f} / {i['yaw']['median']:.2f} | "
                         f"{p['lateral']['median']:.2f} | {p['longitudinal']['median']:.2f} | "
                         f"{p['yaw']['median']:.2f} | {100 * p['lateral']['r1']:.1f} | "
                         f"{100 * p['longitudinal']['r1']:.1f} | {100 * p['yaw']['r1']:.1f} |")
    return "\n".join(lines)


def calibration_table(results: Mapping[str, Any]) -> str:
    lines = [f"fitted covariance scale: x{results['fitted_factor']:.3g} (stored cov_scale {results['cov_scale']:.4g})",
             "", "| split | frames | mean NEES (ideal 3) | median NEES (ideal 2.37) | inside 68 % | inside 95 % "
             "| inside 99 % |", "| --- " * 7 + "|"]
    for name, key in (("validation (fit)", "val"), ("test, before calibration", "test_uncalibrated"),
                      ("test, calibrated", "test")):
        r = results[key]
        lines.append(f"| {name} | {r['frames']} | {r['mean_nees']:.2f} | {r['median_nees']:.2f} | "
                     f"{r['inside_68']:.3f} | {r['inside_95']:.3f} | {r['inside_99']:.3f} |")
    return "\n".join(lines)


def main(argv: list[str] | None = None) -> int:
    p = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    p.add_argument("kind", choices=("table", "ablation", "convergence", "calibration"))
    p.add_argument("files", nargs="+")
    a = p.parse_args(argv)
    fn = {"table": methods_table, "ablation": ablation_table, "convergence": convergence_table,
          "calibration": calibration_table}[a.kind]
    print("\n\n".join(fn(_load(f)) for f in a.files))
    return 0


if __name__ == "__main__":
    raise SystemExit(main())

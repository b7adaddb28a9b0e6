"""What the map-offset state does to the ATE against the truth, on drives over a map with a known shift.

``.venv/bin/python -m benchmarks.map_offset [--shifts 0.5 1.5] [--drives 4] [--duration 120] [--json OUT]``

Synthetic drives (fusion.synthetic: no images) in one map area whose satellite map is misregistered by a
known shift: the simulated PureACL fixes (0.3 m / 0.5 m / 1 deg) are in the map's frame, GPS is the
simulator's model (0.8 m white plus a 2-m Gauss-Markov bias, 60 s), the odometry drifts. Each drive runs
the online engine (fixed lag, defaults) three ways:

- ``no state``: ``map_offset.enabled=false`` (the fused trajectory follows the map);
- ``state, fresh``: the state on, zero-mean prior (``map_offset.prior_sigma_m``);
- ``state, carried``: the state on, its prior the previous drive's ``map_offsets()`` (a map-offset table
  kept across drives of the same area, as a fleet or a repeated commute would).

Reported per shift and drive: the online ATE of each, the offset estimate's error and its reported
1-sigma. Written to ``--json`` and plotted next to it (``map_offset.png``).
"""

from __future__ import annotations

import argparse
import json
import tempfile
from pathlib import Path

import numpy as np

from fusion.drift import _events, _feed, drift_conf, simulate_visual
from fusion.drive import read_drive
from fusion.engine import FusionEngine
from fusion.synthetic import write_synthetic_drive

GPS = {"gps_sigma": 0.8, "gps_bias_sigma": 2.0, "gps_bias_tau_s": 60.0, "gps_hz": 10.0}


def run_once(drive, shift: np.ndarray, engine_conf: dict) -> tuple[float, dict]:
    """Online ATE (m) of one drive and the engine's final map offsets."""
    eng = FusionEngine(engine_conf, drive.origin)
    vis = simulate_visual(drive, {**drift_conf["visual"], "map_offset_m": shift.tolist()})
    for ev in _events(drive, vis, drift_conf["visual"]["delay_s"]):
        _feed(eng, ev[3], ev[4])
    stamps, traj = eng.trajectory()
    rows = np.searchsorted(drive.gt_stamp, stamps)
    err = traj[:, :2] - drive.gt_pose[rows, :2]
    return float(np.sqrt(np.mean(np.sum(err**2, 1)))), eng.map_offsets()


def sequence(shift: np.ndarray, drives: int, duration: float, root: Path, gps: dict) -> list[dict]:
    """One shift, ``drives`` drives of the same area (new GPS and odometry errors each). The engine's GPS bias
    state is told the receiver's bias (``states.gps_bias_sigma`` / ``gps_bias_tau_s``)."""
    out, carried = [], []
    st = {"states": {"gps_bias_sigma": gps["gps_bias_sigma"], "gps_bias_tau_s": gps["gps_bias_tau_s"]}}
    for i in range(drives):
        d = read_drive(write_synthetic_drive(root, f"s{i}", {**gps, "duration_s": duration, "seed": 100 + i}))
        row = {"drive": i}
        row["ate_no_state"], _ = run_once(d, shift, {**st, "map_offset": {"enabled": False}})
        row["ate_fresh"], _ = run_once(d, shift, {**st, "map_offset": {"enabled": True}})
        row["ate_carried"], mo = run_once(d, shift, {**st, "map_offset": {"enabled": True, "prior": carried}})
        est = mo["all"]
        row["offset_error_m"] = float(np.hypot(*(np.asarray(est["offset"]) - shift)))
        row["offset_sigma_m"] = float(np.sqrt(np.trace(np.asarray(est["cov"])) / 2))
        # the next drive starts from this one's estimate (its marginal as the prior's sigma)
        carried = [{"area": "all", "offset": est["offset"], "sigma": np.sqrt(np.diag(est["cov"])).tolist()}]
        out.append(row)
        print(f"shift {np.hypot(*shift):.1f} m drive {i}: " + ", ".join(
            f"{k} {v:.3f}" for k, v in row.items() if k != "drive"), flush=True)
    return out


def plot(result: dict, path: Path) -> None:
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    fig, ax = plt.subplots(1, 2, figsize=(10, 3.8))
    for name, rows in result["shifts"].items():
        i = [r["drive"] + 1 for r in rows]
        for key, style in (("ate_no_state", ":"), ("ate_fresh", "--"), ("ate_carried", "-")):
            ax[0].plot(i, [r[key] for r in rows], style, marker="o", label=f"{name}: {key[4:].replace('_', ' ')}")
        ax[1].errorbar(i, [r["offset_error_m"] for r in rows], yerr=[r["offset_sigma_m"] for r in rows],
                       marker="o", capsize=3, label=f"shift {name}")
    ax[0].set(xlabel="drive over the same area", ylabel="online ATE vs truth (m)", title="fused ATE")
    ax[1].set(xlabel="drive over the same area", ylabel="|offset estimate - shift| (m)",
              title="offset error (bars: reported 1-sigma)")
    ax[0].legend(fontsize=7)
    ax[1].legend(fontsize=7)
    for a in ax:
        a.grid(alpha=0.3)
        a.xaxis.get_major_locator().set_params(integer=True)
    fig.tight_layout()
    fig.savefig(path, dpi=110)
    plt.close(fig)


def main(argv: list[str] | None = None) -> dict:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--shifts", type=float, nargs="+", default=[0.5, 1.5], help="shift magnitudes, m")
    ap.add_argument("--drives", type=int, default=4)
    ap.add_argument("--duration", type=float, default=120.0, help="seconds per drive")
    ap.add_argument("--gps-bias-sigma", type=float, default=GPS["gps_bias_sigma"],
                    help="the receiver's Gauss-Markov bias, m (2: the simulator's; 0.3: a good receiver)")
    ap.add_argument("--json", default="runs/map_offset/map_offset.json")
    a = ap.parse_args(argv)
    out = Path(a.json)
    out.parent.mkdir(parents=True, exist_ok=True)
    direction = np.array([0.6, -0.8])
    gps = {**GPS, "gps_bias_sigma": a.gps_bias_sigma}
    result = {"command": "python -m benchmarks.map_offset " + " ".join(argv or []), "gps": gps,
              "duration_s": a.duration, "shifts": {}}
    with tempfile.TemporaryDirectory() as tmp:
        for s in a.shifts:
            result["shifts"][f"{s:.1f} m"] = sequence(s * direction, a.drives, a.duration, Path(tmp), gps)
    out.write_text(json.dumps(result, indent=1))
    plot(result, out.with_suffix(".png"))
    print(f"wrote {out} and {out.with_suffix('.png')}")
    return result


if __name__ == "__main__":
    main()

"""Preview figure of a real-photo dataset: per place, a ground view beside the satellite patch the model
gets (256 px at 0.32 m/px around the initial pose), with the true pose and the imagery credits.

``python -m pureacl.sim.photo_preview data/photo_front docs/figures/photo_preview.png``
"""

from __future__ import annotations

import argparse
import json
from pathlib import Path

import matplotlib

matplotlib.use("Agg")
import matplotlib.pyplot as plt  # noqa: E402
import numpy as np  # noqa: E402
import yaml  # noqa: E402

from ..data.ford import FordCrossView  # noqa: E402
from ..data.kitti import KittiCrossView, read_split  # noqa: E402
from .photo import PLACES  # noqa: E402


def _pick(root: Path) -> list[tuple[str, str, int]]:
    """One (split, split line, town) per town: the middle frame of the town's first drive."""
    splits = yaml.safe_load((root / "splits.yaml").read_text())
    picks, seen = [], set()
    for split in ("train", "test2"):
        if not (root / f"{split}_files.txt").exists():
            continue
        entries = read_split(root, split)
        for drive in splits.get(split, []):
            town = json.loads((root / "logs" / drive / "meta.json").read_text())["town"]
            frames = [e for e in entries if e.drive == drive]
            if frames and town not in seen:
                seen.add(town)
                picks.append((split, frames[len(frames) // 2].line(), town))
    return picks


def make_photo_figure(root: str | Path, out: str | Path) -> Path:
    """Write the preview figure of the dataset at ``root`` (KITTI layout) to ``out``."""
    root = Path(root)
    conf = yaml.safe_load((root / "sim_config.yaml").read_text())
    places = conf["photo"]["places"]
    picks = _pick(root)
    fig, axes = plt.subplots(len(picks), 2, figsize=(9.5, 2.15 * len(picks)),
                             gridspec_kw={"width_ratios": [3.3, 1.0]})
    axes = np.atleast_2d(axes)
    for row, (_split, line, town) in enumerate(picks):
        ds = KittiCrossView(root, [line], {"seed": 0})
        s = ds[0]
        img = s["images"][0].permute(1, 2, 0).numpy()
        sat = s["sat_image"].permute(1, 2, 0).numpy()
        uv = s["sat_camera"].world2image(s["T_gt"].t[None].double()).numpy()[0]
        yaw = float(s["T_gt"].yaw)
        ax = axes[row, 0]
        ax.imshow(img)
        spec = PLACES[places[town]]
        role = "held-out test place (test2)" if places[town] in conf["photo"]["test_places"] else "training place"
        ax.set_title(f"{spec.place}: ray-cast ground view ({role})", fontsize=8, loc="left")
        ax.text(0, -0.08, f"imagery: {spec.credit}", transform=ax.transAxes, fontsize=6, va="top")
        ax.axis("off")
        ax = axes[row, 1]
        ax.imshow(sat)
        ax.plot(uv[0], uv[1], "o", ms=4, color="yellow")
        ax.arrow(uv[0], uv[1], 18 * np.cos(yaw), -18 * np.sin(yaw), color="yellow", width=1.5)
        ax.set_title("satellite patch, 82 m", fontsize=8)
        ax.axis("off")
    fig.suptitle("pureacl sim --config sim_photo: real orthophotos as satellite map and ground texture, "
                 "procedural occluders", fontsize=9)
    fig.tight_layout(rect=(0, 0.02, 1, 1))
    fig.text(0.01, 0.005, "Derived from the imagery credited under each view; as a derivative of CC BY-SA 4.0 "
             "imagery (SpaceNet) this figure is shared under CC BY-SA 4.0.", fontsize=6)
    return _save(fig, out, 120)


def make_photo_surround_figure(root: str | Path, out: str | Path, per_split: int = 1) -> Path:
    """The same for a Ford-layout (4-camera) dataset: the four views of a frame beside its patch."""
    root = Path(root)
    conf = yaml.safe_load((root / "sim_config.yaml").read_text())
    places = conf["photo"]["places"]
    splits = yaml.safe_load((root / "splits.yaml").read_text())
    drives = [(d, s) for s in ("train", "test2") for d in splits.get(s, [])]
    chosen, seen = [], set()
    for drive, split in drives:
        town = json.loads((root / "logs" / drive / "meta.json").read_text())["town"]
        if town not in seen and (split == "test2" or len(chosen) < per_split):
            seen.add(town)
            chosen.append((drive, town))
    fig, axes = plt.subplots(len(chosen), 5, figsize=(12, 2.3 * len(chosen)),
                             gridspec_kw={"width_ratios": [1.5, 1.5, 1.5, 1.5, 1.0]})
    axes = np.atleast_2d(axes)
    credits = []
    for row, (drive, town) in enumerate(chosen):
        ds = FordCrossView(root, [drive], {"seed": 0})
        s = ds[len(ds) // 2]
        spec = PLACES[places[town]]
        for k, name in enumerate(s["camera_names"]):
            axes[row, k].imshow(s["images"][k].permute(1, 2, 0).numpy())
            axes[row, k].set_title(f"{spec.place}: {name}" if k == 0 else name, fontsize=8, loc="left")
            axes[row, k].axis("off")
        credits.append(f"imagery: {spec.credit}")
        uv = s["sat_camera"].world2image(s["T_gt"].t[None].double()).numpy()[0]
        yaw = float(s["T_gt"].yaw)
        ax = axes[row, 4]
        ax.imshow(s["sat_image"].permute(1, 2, 0).numpy())
        ax.plot(uv[0], uv[1], "o", ms=4, color="yellow")
        ax.arrow(uv[0], uv[1], 18 * np.cos(yaw), -18 * np.sin(yaw), color="yellow", width=1.5)
        ax.set_title("satellite patch, 82 m", fontsize=8)
        ax.axis("off")
    fig.suptitle("pureacl sim --config sim_photo_surround: the 4-camera rig on real orthophotos", fontsize=9)
    fig.tight_layout(rect=(0, 0.03, 1, 1), h_pad=2.0)
    for row, text in enumerate(credits):
        box = axes[row, 0].get_position()
        fig.text(box.x0, box.y0 - 0.01, text, fontsize=6, va="top")
    fig.text(0.01, 0.005, "Derived from the imagery credited under each row; shared under the licence of that "
             "imagery (CC BY 4.0 / public domain; CC BY-SA 4.0 for SpaceNet rows).", fontsize=6)
    return _save(fig, out, 110)


def main(argv: list[str] | None = None) -> int:
    p = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    p.add_argument("root")
    p.add_argument("out")
    p.add_argument("--surround", action="store_true", help="a Ford-layout (4-camera) dataset")
    a = p.parse_args(argv)
    print(make_photo_surround_figure(a.root, a.out) if a.surround else make_photo_figure(a.root, a.out))
    return 0


if __name__ == "__main__":
    raise SystemExit(main())


def _save(fig, out, dpi: int) -> Path:
    """Write the figure as a PNG (creating folders), close it, return the path."""
    out = Path(out)
    out.parent.mkdir(parents=True, exist_ok=True)
    fig.savefig(out, dpi=dpi)
    plt.close(fig)
    return out

"""``pureacl info``: versions of the key dependencies, the torch device and search paths."""

from __future__ import annotations

import argparse
import importlib.metadata as md
import platform

from . import paths

PACKAGES = ("pureacl", "torch", "gtsam", "eclipse-zenoh", "opencv-python-headless", "numpy", "rosbags")


def collect() -> dict:
    """Everything ``pureacl info`` prints, as a dict."""
    import torch

    versions = {}
    for name in PACKAGES:
        try:
            versions[name] = md.version(name)
        except md.PackageNotFoundError:
            versions[name] = "not installed"
    device = "cuda" if torch.cuda.is_available() else "cpu"
    return {
        "python": platform.python_version(),
        "versions": versions,
        "torch_device": device,
        "torch_threads": torch.get_num_threads(),
        "paths": {
            "configs": str(paths.CONFIG_DIR),
            "weights": str(paths.weights_dir()),
            "data": str(paths.data_dir()),
            "runs": str(paths.runs_dir()),
            "kitti_sample": str(paths.kitti_sample_dir()),
        },
    }


def configure(parser: argparse.ArgumentParser) -> None:
    parser.add_argument("--json", action="store_true", help="print as JSON")


def run(args: argparse.Namespace) -> int:
    info = collect()
    if args.json:
        import json

        print(json.dumps(info, indent=2))
        return 0
    print(f"{'python':<24}{info['python']}")
    for k, v in info["versions"].items():
        print(f"{k:<24}{v}")
    print(f"{'torch device':<24}{info['torch_device']} ({info['torch_threads']} threads)")
    for k, v in info["paths"].items():
        print(f"{k + ' path':<14}{v}")
    return 0

"""``pureacl train --config CFG [key=value ...]``: train PureACL on a cross-view dataset.

Single process: ``pureacl train --config train_cpu``. Several processes or machines:
``torchrun --nproc_per_node=K -m pureacl.cli train --config train_gpu`` (DDP; gloo on CPU).
Re-running the same command continues an interrupted run from its newest checkpoint.
"""

from __future__ import annotations

import argparse

from ..config import load_config
from .components import pureacl_hooks
from .trainer import DEFAULT_TRAIN_CONF, train


def configure(parser: argparse.ArgumentParser) -> None:
    parser.add_argument("--config", default="train_cpu",
                        help="YAML file or shipped config name (train_cpu, train_gpu, train_surround_cpu)")
    parser.add_argument("--resume", default="auto",
                        help="auto (newest checkpoint of output.dir), never, or a checkpoint path")
    parser.add_argument("overrides", nargs="*", help="key=value config overrides, e.g. train.max_steps=100")


def run(args: argparse.Namespace) -> int:
    conf = load_config(DEFAULT_TRAIN_CONF, args.config, args.overrides)
    resume = None if args.resume == "never" else args.resume
    path = train(conf, pureacl_hooks(), resume=resume)
    print(f"final checkpoint: {path}")
    return 0

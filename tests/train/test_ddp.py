import subprocess
import sys
from pathlib import Path

import torch


def test_torchrun_two_processes_gloo(tmp_path):
    worker = Path(__file__).with_name("ddp_worker.py")
    cmd = [sys.executable, "-m", "torch.distributed.run", "--standalone", "--nproc_per_node=2",
           str(worker), str(tmp_path)]
    res = subprocess.run(cmd, capture_output=True, text=True, timeout=120,
                         env={**__import__("os").environ, "OMP_NUM_THREADS": "1"})
    assert res.returncode == 0, res.stderr[-3000:]
    r0 = torch.load(tmp_path / "rank0.pt", weights_only=False)
    r1 = torch.load(tmp_path / "rank1.pt", weights_only=False)
    # DDP keeps the replicas identical ...
    for k in r0["params"]:
        assert torch.equal(r0["params"][k], r1["params"][k]), k
    # ... while each process read its own disjoint half of the epoch (24 samples = 6 steps x 2 x 2)
    assert len(r0["seen"]) == len(r1["seen"]) == 6 * 2
    assert set(r0["seen"]) | set(r1["seen"]) == set(range(24))
    ckpt = torch.load(tmp_path / "run" / "checkpoint_0000006.pt", weights_only=False)
    assert ckpt["extra"]["step"] == 6
    assert torch.equal(ckpt["model"]["lin.weight"], r0["params"]["lin.weight"])

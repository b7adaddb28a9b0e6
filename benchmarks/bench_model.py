"""Per-frame CPU latency of the PureACL model at the default size, by stage.

Run: ``.venv/bin/python -m benchmarks.bench_model [--threads 1] [--repeats 15] [--runs 3] [--write]``.
``--write`` replaces the "## Model" section of docs/BENCHMARKS.md with the results.
"""

from __future__ import annotations

import argparse
import os
import platform
import resource
import statistics
import time
from collections.abc import Callable
from pathlib import Path

import torch

from pureacl.geometry import Camera, OrthoCamera, Pose2, Pose3, camera_extrinsics
from pureacl.model import PureACL, localize
from pureacl.model.backbone import num_parameters
from pureacl.model.fusion import fuse_levels
from pureacl.model.optimizer import LevelProblem, make_sat_level, optimize_level

DOC = Path(__file__).resolve().parents[1] / "docs" / "BENCHMARKS.md"
NOTES = """\
Where the time goes
- Features: the shared U-Net runs twice per frame (ground images, then the 256x256 satellite
  patch); the satellite pass is the larger part for one camera. Its cost scales with
  `backbone.encoder_channels` and the input sizes.
- LM: each iteration is one `grid_sample` of the stacked satellite maps (features, their central
  differences and the weight V*O, 3D+1 channels) at the P projected points, a per-point Gram
  matrix of (r, dF/du, dF/dv) and one batched matmul that yields the reduced 3x3 H and g
  (`ReducedSystem`), then `cholesky_ex` + `cholesky_solve`. About 40 small tensor operations, so
  at these sizes an iteration is bound by PyTorch's per-operation overhead (a few microseconds
  each) rather than by arithmetic, and it barely grows from 256 to 1024 points.
- The LM rows run without early stopping (all 3 x 20 iterations); `localize` stops early.
- Contention: the 2 cores were shared with the other engineers' simulators and tests while this
  ran (load average above). CPU time also inflates under contention (shared cores and caches);
  an earlier, quieter run (load 0.6) of the whole 1-camera frame took 85-90 ms wall.
"""
RIGS = {"front (1 x 320x96)": (1, 320, 96), "surround (4 x 192x128)": (4, 192, 128)}


def make_inputs(N: int, W: int, H: int, S: int = 256) -> dict:
    g = torch.Generator().manual_seed(0)
    cam = Camera.from_K([[0.6 * W, 0, W / 2 - 0.5], [0, 0.6 * W, H / 2 - 0.5], [0, 0, 1]], W, H)
    Ts = [camera_extrinsics(90.0 * i, 1.65) for i in range(N)]
    return {"images": torch.rand(1, N, 3, H, W, generator=g), "cameras": Camera(cam.data.expand(1, N, 6).clone()),
            "T_cam2body": Pose3(torch.stack([t.R for t in Ts])[None], torch.stack([t.t for t in Ts])[None]),
            "sat_image": torch.rand(1, 3, S, S, generator=g),
            "sat_camera": OrthoCamera(OrthoCamera.centred(S, S, 0.32, 0.0, 0.0).data[None]),
            "T_init": Pose2(torch.zeros(1, 3))}


def best_of(fn: Callable[[], object], repeats: int) -> tuple[float, float, float]:
    """Best and median wall time and best process CPU time (ms) over ``repeats`` runs."""
    fn()  # warm-up
    wall, cpu = [], []
    for _ in range(repeats):
        t, c = time.perf_counter(), time.process_time()
        fn()
        wall.append((time.perf_counter() - t) * 1e3)
        cpu.append((time.process_time() - c) * 1e3)
    return min(wall), statistics.median(wall), min(cpu)


def pad_points(prob: LevelProblem, P: int) -> LevelProblem:
    """The same problem with exactly P points (keypoints repeated cyclically)."""
    idx = torch.arange(P) % prob.valid.shape[1]
    return LevelProblem(prob.p3D_body[:, idx], prob.valid[:, idx] | True, prob.f_grd[:, idx], prob.w_grd[:, idx],
                        prob.sat)


def bench_rig(model: PureACL, b: dict, repeats: int) -> dict[str, tuple[float, float, float]]:
    images, cams, Tc, sat_image, sat_cam, T_init = model._inputs(b)
    _, N, _, H, W = images.shape
    o = model.conf["optimizer"]
    out = {}
    with torch.no_grad():
        grd, sat = model.extract(images, cams, Tc, sat_image, sat_cam, T_init)
        out["features (SAFCE, ground + satellite)"] = best_of(
            lambda: model.extract(images, cams, Tc, sat_image, sat_cam, T_init), repeats)
        out["features, satellite only"] = best_of(lambda: model.backbone(torch.cat(
            [sat_image, sat_image], 1)), repeats)

        def kp_fuse():
            _, kp = model.keypoints(grd, cams, Tc, (H, W))
            return fuse_levels(grd, kp, cams, Tc, (H, W), model.conf["fusion"]["mode"])

        out["keypoints + fusion (VOKD)"] = best_of(kp_fuse, repeats)
        p3D, valid, fused = kp_fuse()
        problems = [LevelProblem(p3D, valid, g.f, g.V * g.O, make_sat_level(
            lv.feat, lv.V, lv.O, sat_cam.scale(lv.feat.shape[-1] / sat_image.shape[-1]), o["grad_mode"]))
            for lv, g in zip(sat, fused)]
        st = model.lm_settings()
        st.early_stop = False

        def lm(probs):
            T = T_init.data
            for i, prob in enumerate(probs):
                T, _, _ = optimize_level(prob, T, o["iterations"], model.log_damping[i].exp(), st)
            return T

        out[f"LM 3 x {o['iterations']} iterations, {int(valid.sum())} keypoints found"] = best_of(
            lambda: lm(problems), repeats)
        P = model.conf["keypoints"]["num_per_camera"] * N
        padded = [pad_points(p, P) for p in problems]
        out[f"LM 3 x {o['iterations']} iterations, exactly {P} points"] = best_of(lambda: lm(padded), repeats)
        out["whole frame (localize, early stop)"] = best_of(
            lambda: localize(model, b["images"], b["cameras"], b["T_cam2body"], b["sat_image"], b["sat_camera"],
                             b["T_init"]), repeats)
    return out


def write_section(text: str) -> None:
    doc = DOC.read_text() if DOC.exists() else "# Benchmarks\n"
    start = doc.find("\n## Model\n")
    if start < 0:
        doc = doc.rstrip("\n") + "\n\n" + text
    else:
        end = doc.find("\n## ", start + 1)
        doc = doc[:start + 1] + text + (doc[end:] if end >= 0 else "")
    DOC.write_text(doc)


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--threads", type=int, default=1)
    ap.add_argument("--repeats", type=int, default=15)
    ap.add_argument("--runs", type=int, default=3, help="repeat the whole benchmark, keep each row's best")
    ap.add_argument("--write", action="store_true")
    args = ap.parse_args()
    torch.set_num_threads(args.threads)
    model = PureACL().eval()
    rss0 = resource.getrusage(resource.RUSAGE_SELF).ru_maxrss
    load = os.getloadavg()[0]
    lines = [f"- CPU: {platform.processor() or platform.machine()}, {os.cpu_count()} cores, torch {torch.__version__}, "
             f"{args.threads} thread(s), best / median of {args.repeats} repeats, best of {args.runs} runs, ms; "
             f"load average {load:.1f} at the start (other engineers' jobs share the 2 cores)",
             f"- parameters: {num_parameters(model):,} (default config, `pureacl/configs/model_cpu.yaml`)", ""]
    for name, (N, W, H) in RIGS.items():
        runs = [bench_rig(model, make_inputs(N, W, H), args.repeats) for _ in range(args.runs)]
        res = {k: tuple(min(r[k][i] for r in runs) for i in range(3)) for k in runs[0]}
        lines += [f"| {name} | best wall ms | median wall ms | best CPU ms |", "| --- | --- | --- | --- |"]
        lines += [f"| {k} | {a:.1f} | {m:.1f} | {c:.1f} |" for k, (a, m, c) in res.items()]
        lines.append("")
    x = torch.randn(256)
    tiny = best_of(lambda: [x * x for _ in range(1000)], args.repeats)
    lines.append(f"- contention gauge: one tiny tensor op (x * x, 256 floats) took {tiny[0]:.2f} us wall, "
                 f"{tiny[2]:.2f} us CPU at best (about 1 us on an idle core)")
    rss = resource.getrusage(resource.RUSAGE_SELF).ru_maxrss
    lines.append(f"- peak RSS {rss / 1024:.0f} MiB (model + both rigs; {(rss - rss0) / 1024:.0f} MiB above "
                 "the process after import and model build)")
    text = "\n".join(lines + ["", NOTES])
    print(text)
    if args.write:
        write_section("## Model\n\n" + text + "\n")


if __name__ == "__main__":
    main()

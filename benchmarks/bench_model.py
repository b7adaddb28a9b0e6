"""Per-frame CPU latency of the PureACL model at the default size, by stage.

Run: ``.venv/bin/python -m benchmarks.bench_model [--threads 1] [--repeats 15] [--runs 3] [--write]
[--json OUT] [--checkpoint CK | --default-config]``: by default each rig runs with its shipped weights and
settings (the front camera with ``pureacl_front.pt``, the 4-camera rig with ``pureacl_surround.pt``).
``--write`` replaces the "## Model ..." section of docs/BENCHMARKS.md with the results.
"""

from __future__ import annotations

import argparse
import dataclasses
import math
import os
import platform
import resource
import statistics
import time
from collections.abc import Callable
from pathlib import Path

import torch
import torch.nn.functional as F

from benchmarks.docs import replace_section
from pureacl.geometry import (
    Camera,
    OrthoCamera,
    Pose2,
    Pose3,
    camera_extrinsics,
    lift_to_ground,
    project_ground_to_sat,
)
from pureacl.model import PureACL, lm_fast, localize
from pureacl.model.backbone import num_parameters
from pureacl.model.camera_fusion import fuse_levels
from pureacl.model.embedding import pixel_grid
from pureacl.model.keypoints import sample_maps
from pureacl.model.optimizer import LevelProblem, make_sat_level, optimize_level
from pureacl.runtime import malloc_settings, tune_malloc

DOC = Path(__file__).resolve().parents[1] / "docs" / "BENCHMARKS.md"
NOTES = """\
Where the time goes
- Features: the shared U-Net runs twice per frame (ground images, then the 256x256 satellite
  patch). Its cost scales with `backbone.encoder_channels` and the input sizes. Without gradients
  its convolutions run channels-last (weights kept channels-last per module) and the glue between
  them is fused in C++ (`csrc/unet_kernels.cpp`: the input concatenation written channels-last,
  GroupNorm + ReLU in place, upsampling into the skip concatenation, both heads of a level as one
  matrix product per pixel); what is left is the convolutions, near the core's peak.
- Rigs: by default each runs with its shipped weights and settings (front: `pureacl_front.pt`,
  1024 keypoints, basin search on; 4 cameras: `pureacl_surround.pt`, 192x128, 256 keypoints per
  camera, no basin search); `--checkpoint CK` times one checkpoint on both.
- LM (target 3 x 20 iterations <= 5 ms): without gradients (`localize`, eval) a whole level
  is one call of a fused C++ kernel (`pureacl/model/lm_fast.py`, `csrc/lm_kernels.cpp`): per
  iteration and point one bilinear lookup of the 3D+1 stacked channels read channels-last, the
  Gram matrix of (r, dF/du, dF/dv), the reduced 3x3 normal equations accumulated in double and a
  closed-form 3x3 Cholesky solve, with no tensor operation or Python between iterations. The
  maps are built channels-last in one pass (`make_sat_level`), the covariance sums and the basin
  grid (one kernel call over the product grid of poses: dot tables f.F per point and pixel, the
  columns and rows found once per yaw and point, a vectorised log1p) likewise. The "PyTorch path" rows
  time the reference path (`optimizer.backend=torch`), which training uses (autograd) and which
  runs wherever the kernels cannot be built (one warning): ~35 tensor operations per iteration,
  bound by per-operation overhead. `torch.compile` of that iteration was slower than eager.
- The LM rows run all 3 x 20 iterations (no early stopping); `localize` stops early.
- Contention: the two vCPUs behave like one physical core (a job on one slows tiny ops on the
  other by ~1.7x), so the benchmark must run with nothing else on the machine; the tiny-op gauge
  above says how quiet it was.
"""
LOCALIZE_KEYS = ("images", "cameras", "T_cam2body", "sat_image", "sat_camera", "T_init")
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


def _no_sync() -> None:
    return None


def best_of(fn: Callable[[], object], repeats: int, sync: Callable[[], None] = _no_sync) -> tuple[float, float, float]:
    """Best and median wall time and best process CPU time (ms) over ``repeats`` runs (``sync``: waits for the
    device's queued work, e.g. ``torch.cuda.synchronize``, before each clock reading)."""
    fn()  # warm-up
    sync()
    wall, cpu = [], []
    for _ in range(repeats):
        t, c = time.perf_counter(), time.process_time()
        fn()
        sync()
        wall.append((time.perf_counter() - t) * 1e3)
        cpu.append((time.process_time() - c) * 1e3)
    return min(wall), statistics.median(wall), min(cpu)


def pad_points(prob: LevelProblem, P: int) -> LevelProblem:
    """The same problem with exactly P points (keypoints repeated cyclically)."""
    idx = torch.arange(P, device=prob.valid.device) % prob.valid.shape[1]
    return LevelProblem(prob.p3D_body[:, idx], prob.valid[:, idx] | True, prob.f_grd[:, idx], prob.w_grd[:, idx],
                        prob.sat)


def bench_rig(model: PureACL, b: dict, repeats: int, sync: Callable[[], None] = _no_sync
              ) -> dict[str, tuple[float, float, float]]:
    images, cams, Tc, sat_image, sat_cam, T_init = model._inputs(b)
    _, N, _, H, W = images.shape
    o = model.conf["optimizer"]
    out = {}
    with torch.inference_mode():  # as `localize`
        grd, sat = model.extract(images, cams, Tc, sat_image, sat_cam, T_init)
        out["features (SAFCE, ground + satellite)"] = best_of(
            lambda: model.extract(images, cams, Tc, sat_image, sat_cam, T_init), repeats, sync)
        out["features, satellite only"] = best_of(lambda: model.backbone(torch.cat(
            [sat_image, sat_image], 1)), repeats, sync)

        def kp_fuse():
            _, kp = model.keypoints(grd, cams, Tc, (H, W))
            return fuse_levels(grd, kp, cams, Tc, (H, W), model.conf["fusion"]["mode"])

        out["keypoints + fusion (VOKD)"] = best_of(kp_fuse, repeats, sync)
        p3D, valid, fused = kp_fuse()
        problems = [LevelProblem(p3D, valid, g.f, g.V * g.O, make_sat_level(
            lv.feat, lv.V, lv.O, sat_cam.scale(lv.feat.shape[-1] / sat_image.shape[-1]), o["grad_mode"]))
            for lv, g in zip(sat, fused)]
        st = model.lm_settings()
        st.early_stop = False

        def lm(probs, settings=st):
            T = T_init.data
            for i, prob in enumerate(probs):
                T, _, _ = optimize_level(prob, T, o["iterations"], model.log_damping[i].exp(), settings)
            return T

        out[f"LM 3 x {o['iterations']} iterations, {int(valid.sum())} keypoints found"] = best_of(
            lambda: lm(problems), repeats, sync)
        P = model.conf["keypoints"]["num_per_camera"] * N
        padded = [pad_points(p, P) for p in problems]
        out[f"LM 3 x {o['iterations']} iterations, exactly {P} points"] = best_of(lambda: lm(padded), repeats, sync)
        st_torch = dataclasses.replace(st, backend="torch")
        out[f"PyTorch path: LM 3 x {o['iterations']} iterations, exactly {P} points"] = best_of(
            lambda: lm(padded, st_torch), repeats, sync)
        out["whole frame (localize, early stop)"] = best_of(
            lambda: localize(model, b["images"], b["cameras"], b["T_cam2body"], b["sat_image"], b["sat_camera"],
                             b["T_init"]), repeats, sync)
        basin = model.conf["optimizer"]["basin"]
        n_poses = len(range(-round(basin["xy_m"] / basin["xy_step_m"]), round(basin["xy_m"] / basin["xy_step_m"]) + 1))
        n_poses = n_poses**2 * (2 * round(basin["yaw_deg"] / basin["yaw_step_deg"]) + 1)
        out[f"basin search (coarsest level, {n_poses} poses, {basin['max_points']} points)"] = best_of(
            lambda: model.basin(problems[0], T_init.data, st), repeats, sync)
        out["PyTorch path: basin search"] = best_of(lambda: model.basin(problems[0], T_init.data, st_torch), repeats,
                                                    sync)
        enabled = basin["enabled"]
        basin["enabled"] = True
        try:
            out["whole frame with the basin search"] = best_of(
                lambda: localize(model, b["images"], b["cameras"], b["T_cam2body"], b["sat_image"],
                                 b["sat_camera"], b["T_init"]), repeats, sync)
            if model.prior_free_satellite:   # one patch's features reused by later priors (FrameLocalizer)
                levels = model.satellite_levels(sat_image, sat_cam, T_init)
                out["whole frame with the basin search, satellite features reused"] = best_of(
                    lambda: localize(model, b["images"], b["cameras"], b["T_cam2body"], b["sat_image"],
                                     b["sat_camera"], b["T_init"], sat_levels=levels), repeats, sync)
        finally:
            basin["enabled"] = enabled
        if model.prior_free_satellite:
            out["whole frame (localize), satellite features reused"] = best_of(
                lambda: localize(model, b["images"], b["cameras"], b["T_cam2body"], b["sat_image"],
                                 b["sat_camera"], b["T_init"], sat_levels=levels), repeats, sync)
    return out


# stable JSON keys of `--json`: row-name prefix -> key
JSON_KEYS = {"whole frame (localize), satellite features reused": "frame_reuse_ms",
             "whole frame with the basin search, satellite features reused": "frame_basin_reuse_ms",
             "whole frame (localize": "frame_ms", "LM 3 x": "lm_ms", "features (SAFCE": "features_ms",
             "features, satellite": "sat_features_ms", "keypoints + fusion": "keypoints_ms",
             "basin search": "basin_ms", "whole frame with the basin": "frame_basin_ms",
             "PyTorch path: LM": "lm_torch_ms", "PyTorch path: basin": "basin_torch_ms"}


def rig_model(checkpoint: str | None, shipped_rig: str | None) -> tuple[PureACL, str]:
    """The model to time and what it is: ``checkpoint``, the shipped weights of ``shipped_rig``
    (``front``/``surround``) or the default config."""
    from pureacl.model import load_model
    from pureacl.model.api import checkpoint_path

    if shipped_rig is not None:
        path = checkpoint_path(None, shipped_rig)
        return load_model(path), str(path.name)
    if checkpoint:
        return load_model(checkpoint), checkpoint
    return PureACL().eval(), "default config"


def json_figures(res: dict[str, tuple[float, float, float]]) -> dict[str, float]:
    """Best wall ms per stage under the stable keys of :data:`JSON_KEYS` (the first LM row: the
    keypoints found), and the best process CPU ms under ``<key minus _ms>_cpu_ms`` (less
    inflated than wall time when other jobs preempt the benchmark)."""
    out: dict[str, float] = {}
    for name, (best, _, cpu) in res.items():
        for prefix, key in JSON_KEYS.items():
            if name.startswith(prefix) and key not in out:
                out[key] = round(best, 3)
                out[key[:-3] + "_cpu_ms"] = round(cpu, 3)
    return out


def ipm_batch(B: int, g: torch.Generator, W: int = 320, H: int = 96, S: int = 256) -> dict:
    """Front-camera samples whose ground image is the satellite texture seen from the true pose.

    The satellite patch is a random smooth texture centred on the initial pose (0, 0, 0); the
    ground image samples it at each ground pixel's true map position (sky colour above the
    horizon and beyond 60 m). The true pose is uniform in +-3 m, +-8 deg.
    """
    cam = Camera.from_K([[0.5 * W, 0, W / 2 - 0.5], [0, 0.5 * W, H / 2 - 0.5], [0, 0, 1]], W, H)
    Tc = camera_extrinsics(0.0, 1.65)
    sat_cam = OrthoCamera.centred(S, S, 0.32, 0.0, 0.0)
    p3D, ok = lift_to_ground(cam, Tc, pixel_grid(W, H))
    ok = ok & (p3D[:, :2].norm(dim=-1) < 60)
    coarse = F.interpolate(torch.rand(B, 3, S // 8, S // 8, generator=g), size=(S, S), mode="bicubic")
    fine = F.interpolate(torch.rand(B, 3, S // 2, S // 2, generator=g), size=(S, S), mode="bilinear")
    sat = ((coarse + 0.3 * fine) / 1.3).clamp(0, 1)
    T_gt = torch.cat([torch.rand(B, 2, generator=g) * 6 - 3,
                      (torch.rand(B, 1, generator=g) * 2 - 1) * math.radians(8)], -1)
    uv = project_ground_to_sat(Pose2(T_gt), p3D.expand(B, -1, 3), OrthoCamera(sat_cam.data.expand(B, 7)))
    col = torch.where(ok[None, :, None], sample_maps(sat, uv), torch.tensor([0.6, 0.7, 0.9]))
    return {"images": col.transpose(1, 2).reshape(B, 1, 3, H, W), "cameras": Camera(cam.data.expand(B, 1, 6)),
            "T_cam2body": Pose3(Tc.R.expand(B, 1, 3, 3), Tc.t.expand(B, 1, 3)), "sat_image": sat,
            "sat_camera": OrthoCamera(sat_cam.data.expand(B, 7)), "T_init": Pose2(torch.zeros(B, 3)),
            "T_gt": Pose2(T_gt)}


def learning_check(steps: int) -> str:
    """Train a fresh default model for ``steps`` Adam steps (batch 2) on :func:`ipm_batch` data."""
    torch.manual_seed(0)
    g = torch.Generator().manual_seed(0)
    val = ipm_batch(16, g)
    model = PureACL()

    def median_errors() -> tuple[float, float, float]:
        m = model.metrics({"pose": localize(model, *(val[k] for k in LOCALIZE_KEYS)).pose, "T_init": val["T_init"]},
                          val)
        return float(m["t_m"].median()), float(m["yaw_deg"].median()), float((m["t_m"] < 1).float().mean())

    before = median_errors()
    opt = torch.optim.Adam(model.parameters(), 1e-3)
    t0 = time.perf_counter()
    for _ in range(steps):
        model.train()
        b = ipm_batch(2, g)
        loss = model.loss(model(b), b)["total"].mean()
        opt.zero_grad()
        loss.backward()
        torch.nn.utils.clip_grad_norm_(model.parameters(), 1.0)
        opt.step()
    wall = time.perf_counter() - t0
    after = median_errors()
    init = float(val["T_gt"].t.norm(dim=-1).median())
    return (f"- learning check (`--learn-steps {steps}`): a fresh default model trained {steps} steps (batch 2, "
            f"{wall / max(steps, 1):.2f} s/step) on satellite-textured ground images (true pose +-3 m, +-8 deg; "
            f"initial median error {init:.2f} m). On 16 held-out samples, median error {before[0]:.2f} m / "
            f"{before[1]:.2f} deg before and {after[0]:.2f} m / {after[1]:.2f} deg after; "
            f"{100 * after[2]:.0f}% within 1 m (before {100 * before[2]:.0f}%).")


def write_section(text: str) -> None:
    replace_section("## Model ", text, DOC)


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--threads", type=int, default=1)
    ap.add_argument("--repeats", type=int, default=15)
    ap.add_argument("--runs", type=int, default=3, help="repeat the whole benchmark, keep each row's best")
    ap.add_argument("--learn-steps", type=int, default=0, help="also run the learning check (0: skip)")
    ap.add_argument("--write", action="store_true")
    ap.add_argument("--json", default=None, help="write every figure here under stable keys "
                    "(front.frame_ms, front.lm_ms, ..., surround.*, gauge_us)")
    which = ap.add_mutually_exclusive_group()
    which.add_argument("--checkpoint", default=None, help="time this checkpoint's model on both rigs")
    which.add_argument("--shipped", action="store_true", help="time each rig with its shipped weights and settings "
                       "(pureacl_front.pt on the front camera, pureacl_surround.pt on the 4-camera rig): the default")
    which.add_argument("--default-config", action="store_true", help="time an untrained model of the default config")
    ap.add_argument("--device", default="cpu", help="cpu or cuda (a GPU: the model and inputs moved there, each "
                    "timing synchronised; the C++ kernels are CPU-only, so the LM runs the PyTorch path)")
    ap.add_argument("--no-tune-malloc", action="store_true",
                    help="leave glibc malloc as it is (pureacl.runtime.tune_malloc: what the pureacl commands set)")
    args = ap.parse_args()
    torch.set_num_threads(args.threads)
    malloc = {} if args.no_tune_malloc else (malloc_settings() if tune_malloc() else {})
    shipped = not (args.checkpoint or args.default_config)
    device = torch.device(args.device)
    sync = torch.cuda.synchronize if device.type == "cuda" else _no_sync
    built = {name: rig_model(args.checkpoint, name.split()[0] if shipped else None) for name in RIGS}
    built = {name: (m.to(device), ck) for name, (m, ck) in built.items()}
    models = {name: m for name, (m, _) in built.items()}
    checkpoints = {name.split()[0]: ck for name, (_, ck) in built.items()}
    model = models[next(iter(RIGS))]
    with torch.inference_mode():  # builds the LM kernels on first use
        kernels = lm_fast.kernels_for_maps(torch.zeros(1, device=device), model.conf["optimizer"]["backend"])
    figures: dict = {"device": str(device), "device_name": torch.cuda.get_device_name(device) if device.type == "cuda"
                     else platform.processor() or platform.machine(),
                     "threads": args.threads, "torch": torch.__version__, "checkpoint": args.checkpoint,
                     "checkpoints": checkpoints,
                     "lm_backend": "cpp" if kernels is not None else "torch", "malloc": malloc}
    rss0 = resource.getrusage(resource.RUSAGE_SELF).ru_maxrss
    load = os.getloadavg()[0]
    lines = [f"- device: {figures['device_name']} ({device}); CPU: {platform.processor() or platform.machine()}, "
             f"{os.cpu_count()} cores, torch {torch.__version__}, "
             f"{args.threads} thread(s), best / median of {args.repeats} repeats, best of {args.runs} runs, ms; "
             f"load average {load:.1f} at the start; glibc malloc "
             + (f"tuned ({malloc['mmap_mb']} MiB mmap / {malloc['trim_mb']} MiB trim threshold, "
                "pureacl.runtime.tune_malloc)" if malloc else "as it is (`--no-tune-malloc` or not glibc)"),
             f"- parameters: {num_parameters(model):,} ({', '.join(f'{k}: {v}' for k, v in checkpoints.items())}); "
             "LM backend: "
             f"{figures['lm_backend']} (`optimizer.backend` / `$PUREACL_LM_BACKEND`; the 'PyTorch path' rows force "
             "`torch`)", ""]
    for name, (N, W, H) in RIGS.items():
        inputs = {k: v.to(device) for k, v in make_inputs(N, W, H).items()}
        runs = [bench_rig(models[name], inputs, args.repeats, sync) for _ in range(args.runs)]
        res = {k: tuple(min(r[k][i] for r in runs) for i in range(3)) for k in runs[0]}
        figures[name.split()[0]] = json_figures(res)
        lines += [f"| {name} | best wall ms | median wall ms | best CPU ms |", "| --- | --- | --- | --- |"]
        lines += [f"| {k} | {a:.1f} | {m:.1f} | {c:.1f} |" for k, (a, m, c) in res.items()]
        lines.append("")
    x = torch.randn(256)
    tiny = best_of(lambda: [x * x for _ in range(1000)], args.repeats)
    lines.append(f"- contention gauge: one tiny tensor op (x * x, 256 floats) took {tiny[0]:.2f} us wall, "
                 f"{tiny[2]:.2f} us CPU at best (about 1 us on an idle core)")
    figures["gauge_us"] = round(tiny[0], 3)
    rss = resource.getrusage(resource.RUSAGE_SELF).ru_maxrss
    figures["peak_rss_mib"] = round(rss / 1024, 1)
    if args.json:
        import json

        Path(args.json).parent.mkdir(parents=True, exist_ok=True)
        Path(args.json).write_text(json.dumps(figures, indent=1) + "\n")
    if args.learn_steps:
        lines.append(learning_check(args.learn_steps))
    lines.append(f"- peak RSS {rss / 1024:.0f} MiB (model + both rigs; {(rss - rss0) / 1024:.0f} MiB above "
                 "the process after import and model build)")
    text = "\n".join(lines + ["", NOTES])
    print(text)
    if args.write:
        write_section("## Model (`benchmarks/bench_model.py`)\n\n" + text + "\n")


if __name__ == "__main__":
    main()

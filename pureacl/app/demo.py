"""``pureacl demo``: the whole system end to end on a small simulator town the weights never saw.

Stages (each printed with its wall time):

1. **town**: generate (or reuse, cached by config under ``$PUREACL_DATA/demo`` or ``./data/demo``)
   one town of a seed outside every training dataset, with one front-camera drive (noisy GPS,
   drifting odometry) and its satellite XYZ tiles;
2. **service**: start the zenoh localization service in this process, peer mode on loopback
   (``tcp/127.0.0.1:<fresh port>``, multicast scouting off), with the shipped weights;
3. **replay**: publish the drive's images, GPS and odometry over zenoh (``--rate`` times real
   time) while a client session collects ``pose/fused`` and ``pose/visual`` exactly as any
   client would (:class:`service.echo.PoseCollector`); the service drops stale frames;
4. **evaluate**: GPS only, odometry only, PureACL only, fused online and smoothed offline (the
   batch smoother of :mod:`fusion.smoother` over the service's journal) against the ground truth;
5. **report**: one self-contained HTML page (:mod:`pureacl.report`) in ``--out``.

Public API: :data:`DEFAULT_CONF` (structured: declared by :class:`pureacl.app.demo_conf.DemoConf`),
:data:`TINY` (overrides of it), :func:`build_conf`, :func:`run_demo`, :class:`DemoError`.
"""

from __future__ import annotations

import argparse
import copy
import hashlib
import json
import logging
import math
import os
import sys
import threading
import time
from collections.abc import Iterator
from contextlib import contextmanager
from pathlib import Path
from typing import Any

import numpy as np
import torch
import yaml
import zenoh
from tqdm import tqdm

from fusion.drift import dead_reckon, sensor_spec
from fusion.drive import read_drive
from fusion.metrics import ate
from fusion.smoother import smooth_log
from pureacl import report as R
from pureacl.app.demo_conf import DEFAULT_CONF
from pureacl.config import load_config, merge_strict
from pureacl.data.sample import read_rgb_uint8
from pureacl.data.tiles import TileSource
from pureacl.geometry import Pose2, pose_errors
from pureacl.model import FrameLocalizer, plot_confidence, rig_for
from pureacl.model.api import read_checkpoint, training_data
from pureacl.paths import data_dir, weights_dir
from pureacl.sim.defaults import DEFAULT_CONF as SIM_DEFAULT
from pureacl.sim.generate import generate, town_origin, town_seed
from service.drive_events import events
from service.echo import PoseCollector, query_json
from service.journal import Journal
from service.localizer import patch_geometry
from service.protocol import Keys
from service.replay import ReplayStats, replay_drive
from service.server import Service
from service.settings import load_service_config
from service.vehicles import load_vehicle_setup
from service.zconf import client_conf, free_port, make_zenoh_config

VEHICLE = "car1"
PREFIX = "pureacl/v1"

# `--tiny`: the size of the test (a few seconds of driving in a small town, small images); overrides of
# DEFAULT_CONF, merged strictly (and so type-checked) by build_conf.
TINY: dict[str, Any] = {
    "sim": {"duration_s": 8.0, "frame_rate_hz": 5.0, "size": "160x48", "road_margin_m": 45.0,
            "overrides": {"town": {"size_m": 200.0, "roads": {"grid": 2},
                                   "objects": {"building_tries": 200, "max_buildings": 20, "park_trees": 10}},
                          "drive": {"moving_cars": 5, "pedestrians": 5}}},
    "service": {"sat_size": 256, "odom_wait_s": 0.0},  # the weights' own 82-m patch (128 px: fixes ran away)
    "replay": {"rate": 2.0, "drain_timeout_s": 30.0},
}

class DemoError(RuntimeError):
    """The demo cannot run as configured (e.g. its town is one the weights were trained on)."""


AFTER_STARTUP = "fused online, after start-up"
METHODS = ("GPS only", "odometry only", "visual only (PureACL)", "fused online", AFTER_STARTUP, "smoothed offline")
COLUMNS = ("method", "poses", "ATE RMSE (m)", "lateral RMSE (m)", "longitudinal RMSE (m)", "yaw RMSE (deg)")


# ------------------------------------------------------------------------------------------ CLI
def configure(parser: argparse.ArgumentParser) -> None:
    parser.add_argument("--out", default="runs/demo", help="output folder (report, results.json, journal)")
    parser.add_argument("--frames", type=int, help="camera frames of the drive (default: duration x rate)")
    parser.add_argument("--rate", type=float, help="replay speed-up over real time (0: as fast as possible)")
    parser.add_argument("--tiny", action="store_true", help="tiny size (small town, images, drive): the test's")
    parser.add_argument("--config", help="YAML over the demo defaults (a path or a shipped name, e.g. demo)")
    parser.add_argument("--checkpoint", help="PureACL checkpoint (default: the shipped front weights)")
    parser.add_argument("--no-report", action="store_true", help="print the table only, write no HTML report")
    parser.add_argument("--no-progress", action="store_true", help="no progress bars")
    parser.add_argument("overrides", nargs="*", help="config overrides key=value (e.g. sim.duration_s=60)")


def build_conf(config: str | Path | None = "demo", tiny: bool = False, frames: int | None = None,
               rate: float | None = None, checkpoint: str | None = None, report: bool = True,
               overrides: list[str] | tuple[str, ...] = ()) -> dict:
    """Defaults <- config file <- ``--tiny`` <- flags <- ``key=value`` overrides (all strict)."""
    conf = load_config(DEFAULT_CONF, config)
    if tiny:
        conf = merge_strict(conf, TINY)
    flags: dict[str, Any] = {}
    if frames is not None:
        flags.setdefault("sim", {})["frames"] = int(frames)
    if rate is not None:
        flags.setdefault("replay", {})["rate"] = float(rate)
    if checkpoint is not None:
        flags["model"] = {"checkpoint": str(checkpoint)}
    if not report:
        flags["report"] = {"enabled": False}
    return load_config(merge_strict(conf, flags), None, overrides)


def run(args: argparse.Namespace) -> int:
    conf = build_conf(args.config or "demo", args.tiny, args.frames, args.rate, args.checkpoint,
                      not args.no_report, args.overrides or [])
    try:
        result = run_demo(conf, args.out, progress=not args.no_progress)
    except (FileNotFoundError, DemoError) as e:  # no weights, or a town the weights saw: say so, no traceback
        print(f"pureacl demo: {e}", file=sys.stderr)
        return 2
    return 0 if result["ok"] else 1


# ------------------------------------------------------------------------------------- stages
@contextmanager
def stage(name: str, timings: dict[str, float]) -> Iterator[None]:
    """Print a stage line before and after, and record its wall time in ``timings``."""
    print(f"[demo] {name} ...", flush=True)
    t0 = time.monotonic()
    yield
    timings[name] = time.monotonic() - t0
    print(f"[demo] {name}: done in {timings[name]:.1f} s", flush=True)


def sim_conf_of(conf: dict) -> dict:
    """The full ``pureacl sim`` config of the demo town: one cross-area town with one drive."""
    s = conf["sim"]
    frames = int(s["frames"]) if s["frames"] else int(round(s["duration_s"] * s["frame_rate_hz"])) + 1
    if frames < 2:
        raise ValueError(f"the demo drive needs at least 2 frames, got {frames}")
    sim = merge_strict(SIM_DEFAULT, {
        "seed": int(s["seed"]), "rig": "front", "size": s["size"],
        "origin": {"lat": float(s["origin"]["lat"]), "lon": float(s["origin"]["lon"])},
        "splits": {"train_towns": 0, "test_towns": 1, "drives_per_town": 1, "frames_per_drive": frames,
                   "val_frames": 0, "same_area_frames": 0},
        "town": {"roads": {"margin_m": float(s["road_margin_m"])}},
        "drive": {"rate_hz": float(s["frame_rate_hz"])},
        "gps": {"rate_hz": float(s["gps_rate_hz"] or s["frame_rate_hz"])}})
    return merge_strict(sim, s["overrides"] or {})


def town_cache_dir(conf: dict, sim: dict) -> Path:
    """``<root>/town<seed>-<hash of the sim config>``: one folder per distinct town and drive."""
    root = Path(conf["data"]["root"]) if conf["data"]["root"] else data_dir() / "demo"
    key = hashlib.sha1(json.dumps(sim, sort_keys=True).encode()).hexdigest()[:10]
    return root / f"town{sim['seed']}-{key}"


def training_towns(checkpoint: Path, exclude: Path) -> list[tuple[int, Any, str]]:
    """(town seed, GeoOrigin, source) of every town of the shipped simulator configs, of the
    datasets named in the checkpoint's training config and of the datasets under ``data_dir()``."""
    sources: list[tuple[str, dict]] = []
    for name in ("sim_default", "sim_surround"):
        sources.append((name, load_config(SIM_DEFAULT, name)))
    roots = {p.parent for p in data_dir().glob("*/sim_config.yaml")}
    try:
        data = training_data(read_checkpoint(checkpoint).get("extra") or {})
        roots |= {Path(r) for r in [data.get("root"), *(data.get("extra_roots") or [])] if r}
    except Exception:  # noqa: BLE001 - a checkpoint without a training record: the configs above still count
        pass
    for root in sorted(roots):
        f = root / "sim_config.yaml"
        if f.exists() and exclude.resolve() not in (root.resolve(), *root.resolve().parents):
            with open(f) as fh:
                sources.append((str(root), merge_strict(SIM_DEFAULT, yaml.safe_load(fh) or {})))
    out = []
    for src, c in sources:
        n = c["splits"]["train_towns"] + c["splits"]["test_towns"]
        out += [(town_seed(c, t), town_origin(c, t), src) for t in range(n)]
    return out


def check_unseen(sim: dict, checkpoint: Path, cache_root: Path, min_distance_m: float = 1000.0) -> None:
    """Raise if the demo town's seed or area is one of a training dataset's towns."""
    seed, origin = town_seed(sim, 0), town_origin(sim, 0)
    for s, o, src in training_towns(checkpoint, cache_root):
        if s == seed:
            raise DemoError(f"demo town seed {seed} is also a town of {src}: pick another sim.seed")
        d = float(np.linalg.norm(origin.to_enu(o.lat, o.lon, o.alt)[:2]))
        if d < min_distance_m:
            raise DemoError(f"demo town lies {d:.0f} m from a town of {src}: move sim.origin")


def ensure_town(sim: dict, folder: Path, progress: bool) -> Path:
    """Generate the town into ``folder`` unless it is already complete; returns the drive folder."""
    if not (folder / "DATA_READY").exists():
        generate(sim, folder, progress=progress)
    drives = sorted(p.parent for p in (folder / "logs").glob("*/DONE"))
    if not drives:
        raise DemoError(f"no finished drive in {folder}")
    return drives[0]


def resolve_checkpoint(conf: dict) -> Path:
    path = Path(conf["model"]["checkpoint"]) if conf["model"]["checkpoint"] else weights_dir() / "pureacl_front.pt"
    if not path.exists():
        raise FileNotFoundError(f"no PureACL weights at {path}: train and ship them (docs/TRAINING.md) or pass "
                                "--checkpoint PATH")
    return path


@contextmanager
def _quiet_service_warnings() -> Iterator[None]:
    """Per-input rejection warnings of the service would interleave with the progress bar; they are
    counted in its status (printed after the replay). Errors still show."""
    logger = logging.getLogger("service")
    level = logger.level
    logger.setLevel(logging.ERROR)
    try:
        yield
    finally:
        logger.setLevel(level)


def service_conf(conf: dict, drive: Path, checkpoint: Path, endpoint: str, journal: Path) -> dict:
    """The service's config: one vehicle calibrated by the drive, listening on ``endpoint``."""
    sc = conf["service"]
    threads = max(1, min(int(sc["threads"]), os.cpu_count() or 1))
    return load_service_config(update={
        "zenoh": client_conf(listen=[endpoint], mode="peer", multicast_scouting=False),
        "prefix": PREFIX, "vehicles": {VEHICLE: {"calibration": str(drive / "meta.json"), **_receiver(sc, drive)}},
        "localizer": {"kind": "model", "checkpoint": str(checkpoint), "threads": threads,
                      "sat_size": int(sc["sat_size"]), "every_n": int(sc["every_n"]),
                      "sat_reuse_m": float(sc["sat_reuse_m"]),
                      "startup_prior": None if sc["startup_prior"] is None else
                      {"max_sigma_xy": float(sc["startup_prior"][0]), "max_sigma_yaw": float(sc["startup_prior"][1])}},
        "journal": {"path": str(journal)}, "sync": {"odom_wait_s": float(sc["odom_wait_s"])},
        "fusion": _fusion_conf(sc, drive)})


def _receiver(sc: dict, drive: Path) -> dict:
    """The vehicle's GPS receiver white noise from the drive's noise spec where ``service.sensor_spec``
    (meta.json ``noise.gps.white_sigma_m``), for the provisional heading before start-up."""
    if not sc["sensor_spec"]:
        return {}
    gps = (json.loads((drive / "meta.json").read_text()).get("noise") or {}).get("gps") or {}
    return {"gps_white_sigma_m": float(gps["white_sigma_m"])} if gps.get("white_sigma_m") else {}


def _fusion_conf(sc: dict, drive: Path) -> dict:
    """The service's fusion overrides, with the drive's sensor error models where ``service.sensor_spec``."""
    fusion = dict(sc["fusion"] or {})
    if not sc["sensor_spec"]:
        return fusion
    return sensor_spec(json.loads((drive / "meta.json").read_text()), fusion)


def _fresh(path: Path) -> Path:
    for p in (path, Path(f"{path}-wal"), Path(f"{path}-shm")):
        p.unlink(missing_ok=True)
    return path


# ----------------------------------------------------------------------------- online stage
def replay_and_collect(conf: dict, svc_conf: dict, drive: Path, endpoint: str, progress: bool) -> dict:
    """Start the service, replay the drive over zenoh, collect the poses; the service is closed on return."""
    n_frames = sum(1 for _ in open(drive / "frames.csv")) - 1
    keys = Keys(PREFIX, VEHICLE)
    stop = threading.Event()
    box: dict[str, Any] = {}
    t_service = time.monotonic()
    svc = Service(svc_conf)  # loads the model and the tiles
    session = None
    try:
        svc.start()
        print(f"[demo] service serving {VEHICLE} on {endpoint} (peer, scouting off), "
              f"started in {time.monotonic() - t_service:.1f} s", flush=True)
        session = zenoh.open(make_zenoh_config(client_conf([endpoint], mode="peer", multicast_scouting=False)))
        with PoseCollector(session, PREFIX, VEHICLE) as fused, \
                PoseCollector(session, PREFIX, VEHICLE, stream="pose/visual") as visual:
            _wait_for_service(session, keys, timeout=20.0)

            def publish() -> None:
                try:
                    box["stats"] = replay_drive(drive, rate=conf["replay"]["rate"], session=session, prefix=PREFIX,
                                                vehicle=VEHICLE, encoding=conf["replay"]["encoding"],
                                                lockstep=conf["replay"]["lockstep"], stop_event=stop)
                except BaseException as e:  # noqa: BLE001 - re-raised in the main thread
                    box["error"] = e

            t0 = time.monotonic()
            th = threading.Thread(target=publish, name="pureacl-demo-replay", daemon=True)
            th.start()
            with tqdm(total=n_frames, desc="replay: fused poses", unit="pose", disable=not progress) as bar:
                while th.is_alive():
                    th.join(0.25)
                    bar.n = len(fused.poses)
                    bar.refresh()
                if "error" in box:
                    raise box["error"]
                stats: ReplayStats = box["stats"]
                status = _drain(session, keys, stats.frames, conf["replay"]["drain_timeout_s"])
                fused.wait_for(lambda p: len(p) >= _processed(status), 2.0)
                bar.n = len(fused.poses)
                bar.refresh()
            wall = time.monotonic() - t0
            traj = query_json(session, keys.trajectory, "trajectory") or {"poses": []}
            return {"fused": list(fused.poses), "visual": list(visual.poses), "replay": stats, "status": status,
                    "trajectory": traj, "frames_published": stats.frames, "wall_s": wall}
    finally:
        stop.set()
        if session is not None:
            session.close()
        svc.close()


def _wait_for_service(session, keys, timeout: float) -> None:
    """Until the service answers its status query (its subscribers are declared by then)."""
    deadline = time.monotonic() + timeout
    while time.monotonic() < deadline:
        if query_json(session, keys.status, "status", timeout=1.0) is not None:
            return
    raise TimeoutError(f"the service did not answer {keys.status} within {timeout} s")


def _vehicle_status(status: dict | None) -> dict:
    return ((status or {}).get("vehicles") or {}).get(VEHICLE, {})


def _processed(status: dict | None) -> int:
    return int(_vehicle_status(status).get("counters", {}).get("frames", 0))


def _drain(session, keys, n_frames: int, timeout: float) -> dict:
    """Wait until the service has handled (processed or dropped) every published frame and its
    queues are empty; returns its last status."""
    deadline = time.monotonic() + timeout
    status: dict = {}
    pause = threading.Event()
    while time.monotonic() < deadline:
        status = query_json(session, keys.status, "status", timeout=2.0) or status
        v = _vehicle_status(status)
        q = v.get("queued", {})
        if v.get("sets_handled", 0) >= n_frames and not q.get("fifo") and not q.get("images"):
            break
        pause.wait(0.1)
    return status


# ------------------------------------------------------------------------------- evaluation
def _match(gt_t: np.ndarray, t: np.ndarray, tol: float = 0.02) -> tuple[np.ndarray, np.ndarray]:
    """Indices (into ``t``, into ``gt_t``) of stamps with a ground-truth stamp within ``tol`` s."""
    if len(t) == 0:
        return np.zeros(0, int), np.zeros(0, int)
    j = np.clip(np.searchsorted(gt_t, t), 1, len(gt_t) - 1)
    j = np.where(np.abs(gt_t[j - 1] - t) < np.abs(gt_t[j] - t), j - 1, j)
    ok = np.abs(gt_t[j] - t) <= tol
    return np.flatnonzero(ok), j[ok]


def error_series(gt_t: np.ndarray, gt: np.ndarray, t: np.ndarray, est: np.ndarray) -> dict[str, np.ndarray]:
    """Errors of estimates ``est`` [M, 3] at stamps ``t`` against the ground truth at the same stamps:
    ``stamps``, ``position`` (m), ``lateral``/``longitudinal`` (m, GT vehicle frame), ``yaw`` (rad), ``gt``, ``est``."""
    i, j = _match(gt_t, np.asarray(t, float))
    est, ref = np.asarray(est, float).reshape(-1, 3)[i], gt[j]
    e = pose_errors(Pose2(torch.as_tensor(est, dtype=torch.float64)), Pose2(torch.as_tensor(ref, dtype=torch.float64)))
    return {"stamps": gt_t[j], "position": e["translation"].numpy(), "lateral": e["lateral"].numpy(),
            "longitudinal": e["longitudinal"].numpy(), "yaw": e["yaw"].numpy(), "gt": ref, "est": est}


def table_row(name: str, s: dict[str, np.ndarray]) -> dict[str, Any]:
    if len(s["stamps"]) == 0:
        return {"method": name, "poses": 0, "ate_m": math.nan, "lateral_m": math.nan, "longitudinal_m": math.nan,
                "yaw_deg": math.nan}
    a = ate(s["gt"], s["est"])
    rms = lambda x: float(np.sqrt(np.mean(np.square(x))))  # noqa: E731
    return {"method": name, "poses": int(len(s["stamps"])), "ate_m": a["rmse"], "lateral_m": rms(s["lateral"]),
            "longitudinal_m": rms(s["longitudinal"]), "yaw_deg": float(np.degrees(a["yaw_rmse"]))}


def gps_track(drive) -> tuple[np.ndarray, np.ndarray]:
    """GPS fixes as poses: ENU position and the course over ground of the fixes 1 s around (yaw)."""
    t = drive.gps[:, 0]
    p = np.asarray(drive.origin.to_enu(drive.gps[:, 1], drive.gps[:, 2]), float).reshape(-1, 3)[:, :2]
    lo = np.clip(np.searchsorted(t, t - 0.5), 0, len(t) - 1)
    hi = np.clip(np.searchsorted(t, t + 0.5), 0, len(t) - 1)
    d = p[hi] - p[lo]
    return t, np.column_stack([p, np.arctan2(d[:, 1], d[:, 0])])


def smooth_journal(journal: Path, origin, fusion_conf: dict) -> tuple[np.ndarray, np.ndarray]:
    """Batch-smoothed trajectory of the service's journaled measurements (fusion.smoother)."""
    j = Journal(journal)
    try:
        records = list(j.measurements(VEHICLE))
    finally:
        j.close()
    stamps, poses, _ = smooth_log(records, origin, fusion_conf)
    return stamps, poses


def evaluate(drive_dir: Path, online: dict, journal: Path, svc_conf: dict) -> dict[str, dict[str, np.ndarray]]:
    """Error series of the methods (METHODS): the fused online poses also without the provisional ones
    published before start-up (``initializing``)."""
    drive = read_drive(drive_dir)
    gt_t, gt = drive.gt_stamp, drive.gt_pose
    t_gps, gps = gps_track(drive)
    odo = dead_reckon(drive, merge_strict(svc_conf["fusion"], {})["odometry"])
    arr = lambda poses: (np.array([p["stamp"] for p in poses]),  # noqa: E731
                         np.array([[p["x"], p["y"], p["yaw"]] for p in poses]).reshape(-1, 3))
    try:
        s_off, p_off = smooth_journal(journal, drive.origin, svc_conf["fusion"])
    except RuntimeError as e:  # never initialised (e.g. a drive too short for start-up): an empty row
        print(f"[demo] offline smoothing: {e}")
        s_off, p_off = np.zeros(0), np.zeros((0, 3))
    series = {"GPS only": (t_gps, gps), "odometry only": (gt_t, odo),
              "visual only (PureACL)": arr(online["visual"]), "fused online": arr(online["fused"]),
              AFTER_STARTUP: arr([p for p in online["fused"] if not p.get("initializing", False)]),
              "smoothed offline": (s_off, p_off)}
    return {k: error_series(gt_t, gt, t, p) for k, (t, p) in series.items()}


def format_table(rows: list[dict]) -> str:
    w = max([24] + [len(r["method"]) + 2 for r in rows])
    head = f"{'method':<{w}}{'poses':>7}{'ATE (m)':>10}{'lateral (m)':>13}{'longit. (m)':>13}{'yaw (deg)':>11}"
    lines = [head, "-" * len(head)]
    for r in rows:
        lines.append(f"{r['method']:<{w}}{r['poses']:>7d}{r['ate_m']:>10.2f}{r['lateral_m']:>13.2f}"
                     f"{r['longitudinal_m']:>13.2f}{r['yaw_deg']:>11.2f}")
    return "\n".join(lines)


# ------------------------------------------------------------------------------------ report
def confidence_figure(path: Path, drive_dir: Path, checkpoint: Path, visual: list[dict], svc_conf: dict,
                      gt_t: np.ndarray, gt: np.ndarray) -> Path | None:
    """PureACL's confidence maps and keypoints on the middle PureACL frame, from the prior the
    service used (``init`` of its pose/visual message)."""


    if not visual:
        return None
    v = visual[len(visual) // 2]
    frames = {round(e.stamp, 4): e for e in events(drive_dir) if e.kind == "frame"}
    ev = frames.get(round(v["stamp"], 4))
    if ev is None:
        return None
    setup = load_vehicle_setup(svc_conf["vehicles"][VEHICLE], svc_conf)
    names = setup.rig.names
    size, mpp = patch_geometry(svc_conf["localizer"], rig_for(len(names)))
    frame = FrameLocalizer.from_checkpoint(checkpoint, setup.rig, TileSource(setup.tiles, setup.zoom), setup.origin,
                                           size, mpp)
    fix = frame.localize({n: read_rgb_uint8(ev.data["images"][n]) for n in names}, np.asarray(v["init"]),
                         diagnostics=True)
    res, inputs = fix.result, fix.inputs
    j = int(np.argmin(np.abs(gt_t - v["stamp"])))
    T_gt = Pose2(torch.tensor(gt[j], dtype=torch.float32)[None])
    fig = plot_confidence(res.diagnostics, inputs["images"][None], inputs["sat_image"][None],
                          inputs["sat_camera"][None], pose=res.pose, T_gt=T_gt, camera_names=names)
    fig.suptitle(f"PureACL at t = {v['stamp'] - gt_t[0]:.1f} s: keypoints (top left), confidence maps C, V, O; "
                 "satellite patch centred on the prior (red), estimate (green), truth (cyan)", fontsize=9)
    fig.tight_layout()
    fig.savefig(path)
    return path


def satellite_background(drive_dir: Path, size_px: int = 1200) -> tuple[np.ndarray, list[float]] | None:
    """The whole town's satellite image (north-up, from its XYZ tiles) and its extent (ENU metres)."""


    drive = read_drive(drive_dir)
    root, tiles = drive_dir.parents[1], drive.meta["tiles"]
    src = TileSource(root / tiles["folder"], int(tiles["zoom"]))
    size_m = float(yaml.safe_load((root / "sim_config.yaml").read_text())["town"]["size_m"])
    for span in (size_m - 4.0, 0.8 * size_m, 0.5 * size_m):  # the town is centred on its origin
        try:
            img, _ = src.patch(drive.origin.lat, drive.origin.lon, size_px, span / size_px, origin=drive.origin)
        except LookupError:
            continue
        return img, [-span / 2, span / 2, -span / 2, span / 2]
    return None


def write_report(out: Path, conf: dict, drive_dir: Path, checkpoint: Path, svc_conf: dict, online: dict,
                 series: dict, rows: list[dict], details: dict) -> Path:
    gt_t, gt = series["odometry only"]["stamps"], series["odometry only"]["gt"]
    series = {k: s for k, s in series.items() if k != AFTER_STARTUP}  # the same poses as fused online's
    fused = online["fused"]
    tracks = {k: s["est"] for k, s in series.items()}
    cov = np.array([p["cov"] for p in fused], float).reshape(-1, 3, 3)
    tracks["fused online"] = np.array([[p["x"], p["y"], p["yaw"]] for p in fused]).reshape(-1, 3)
    centre = tracks["fused online"][len(fused) // 2, :2] if fused else gt[len(gt) // 2, :2]
    figs = []
    png = R.plot_map(out / "map.png", gt, tracks, cov, satellite_background(drive_dir), centre,
                     conf["report"]["zoom_half_m"], title=f"{drive_dir.name}: estimates against the ground truth")
    figs.append(("Trajectories on the satellite map", png,
                 "Black: ground truth. Dots: GPS fixes and raw PureACL results. Lines: odometry dead reckoning, "
                 "the service's fused online poses and the offline smoothed trajectory. Cyan: 95 % position "
                 "ellipses of the fused poses (map frame); the right panel zooms on the yellow square."))
    png = R.plot_errors(out / "errors.png", gt_t[0], {k: (s["stamps"], s["position"], s["yaw"])
                                                       for k, s in series.items()})
    figs.append(("Error over time", png, "Distance to the ground-truth position and absolute yaw error "
                                         "at each estimate's stamp (log scales)."))
    conf_png = confidence_figure(out / "confidence.png", drive_dir, checkpoint, online["visual"], svc_conf, gt_t, gt)
    if conf_png is not None:
        figs.append(("PureACL confidence maps and keypoints of one frame", conf_png,
                     "The ground image with its selected keypoints (colour: score), the merged confidence C and "
                     "its view-consistent (V) and on-ground (O) factors; below, the satellite patch with the "
                     "keypoints projected under the prior, the estimate and the truth, and the satellite V and O."))
    pub = online["replay"].publish_times
    e2e = np.array([1e3 * (p["_received"] - pub[p["stamp"]]) for p in fused if p["stamp"] in pub])
    comp = np.array([p.get("timing_ms", {}).get("localize", 0.0) for p in fused])
    png = R.plot_latency(out / "latency.png", e2e, comp[comp > 0])
    figs.append(("Service latency", png, "Per processed frame: from the replay publishing the image to this client "
                                         "receiving the fused pose (zenoh both ways), and the PureACL compute time "
                                         "inside the service."))
    table = [[r["method"], r["poses"], *(f"{r[k]:.2f}" for k in ("ate_m", "lateral_m", "longitudinal_m", "yaw_deg"))]
             for r in rows]
    intro = ("A simulated car drives through a town that the shipped PureACL weights never saw. Its camera images, "
             "noisy GPS and drifting wheel odometry were replayed over zenoh into the localization service, which "
             "fuses PureACL's cross-view poses (ground image against satellite tiles) with GPS and odometry in an "
             "iSAM2 factor graph. The fused poses were collected from the service's output key like any client "
             "would. Errors are RMSE against the simulator's ground truth; lateral and longitudinal errors are in "
             "the true vehicle frame. Figures come from a simulator, not from real-world data."
             "<ul><li><b>GPS only</b>: the raw fixes (yaw: course over ground of the fixes 1 s around);</li>"
             "<li><b>odometry only</b>: dead reckoning of the wheel odometry from the true first pose;</li>"
             "<li><b>visual only</b>: PureACL's raw results, each started from the service's predicted pose;</li>"
             "<li><b>fused online</b>: the service's <code>pose/fused</code> messages as published, one per "
             "processed frame, using only the past;</li><li><b>smoothed offline</b>: batch Levenberg-Marquardt "
             "over every measurement the service journaled (<code>fusion.smoother</code>), using the future too."
             "</li></ul>")
    return R.write_html(out / "report.html", "PureACL demo: cross-view localization + fusion over zenoh", intro,
                        COLUMNS, table, figs, details)


# ------------------------------------------------------------------------------------- main
def run_demo(conf: dict, out: str | Path = "runs/demo", progress: bool = True) -> dict:
    """Run every stage; returns ``{ok, rows, report, timings, status, processed, published, dropped}``."""
    out = Path(out)
    out.mkdir(parents=True, exist_ok=True)
    timings: dict[str, float] = {}
    t_all = time.monotonic()
    sim = sim_conf_of(conf)
    folder = town_cache_dir(conf, sim)
    checkpoint = resolve_checkpoint(conf)
    check_unseen(sim, checkpoint, folder.parent)
    with stage("1/5 town", timings):
        reused = (folder / "DATA_READY").exists()
        drive = ensure_town(sim, folder, progress)
        n = sum(1 for _ in open(drive / "frames.csv")) - 1
        print(f"[demo] {'reused' if reused else 'generated'} town seed {sim['seed']} ({folder}): drive {drive.name}, "
              f"{n} frames at {sim['drive']['rate_hz']:g} Hz, GPS {sim['gps']['rate_hz']:g} Hz, "
              f"odometry {sim['odom']['rate_hz']:g} Hz", flush=True)
    journal = _fresh(out / "service_journal.sqlite")
    endpoint = f"tcp/127.0.0.1:{free_port()}"
    svc_conf = service_conf(conf, drive, checkpoint, endpoint, journal)
    with stage("2/5 service + replay over zenoh", timings), _quiet_service_warnings():
        online = replay_and_collect(conf, svc_conf, drive, endpoint, progress)
    status = _vehicle_status(online["status"])
    if status.get("errors"):
        print(f"[demo] inputs the service rejected (counted in its status): {status['errors']}", flush=True)
    processed, published = _processed(online["status"]), online["frames_published"]
    print(f"[demo] published {published} frames in {online['wall_s']:.1f} s (rate {conf['replay']['rate']:g}x); "
          f"the service processed {processed}, dropped {status.get('dropped_frames', 0)} stale ones; "
          f"{len(online['fused'])} fused and {len(online['visual'])} PureACL poses received", flush=True)
    with stage("3/5 evaluate", timings):
        series = evaluate(drive, online, journal, svc_conf)
        rows = [table_row(m, series[m]) for m in METHODS]
    print(format_table(rows), flush=True)
    reinit = int(status.get("fusion", {}).get("reinit", 0))
    if reinit and rows[-1]["poses"] < processed:
        print(f"[demo] the fusion re-initialised {reinit} time(s) (kidnap recovery); the offline smoother covers "
              f"the last segment ({rows[-1]['poses']} of {processed} frames)", flush=True)
    lat = status.get("latency_ms", {})
    details = {"town": f"seed {sim['seed']} (town seed {sim['seed'] * 1000}), {folder}", "drive": str(drive),
               "frames": f"{published} published, {processed} processed by the service, "
                         f"{status.get('dropped_frames', 0)} dropped as stale",
               "replay rate": f"{conf['replay']['rate']:g}x real time ({online['wall_s']:.1f} s)",
               "checkpoint": str(checkpoint), "zenoh": f"peer on {endpoint}, multicast scouting off",
               "service latency (status)": f"median {lat.get('median') or math.nan:.0f} ms, "
                                           f"p95 {lat.get('p95') or math.nan:.0f} ms",
               "fusion": json.dumps(status.get("fusion", {})), "rejected": json.dumps(status.get("rejected", {}))}
    traj = np.asarray(online["trajectory"].get("poses") or np.zeros((0, 4)), float).reshape(-1, 4)
    tq = table_row("trajectory query", error_series(series["odometry only"]["stamps"], series["odometry only"]["gt"],
                                                    traj[:, 0], traj[:, 1:]))
    details["service trajectory query"] = (f"{tq['poses']} poses, ATE {tq['ate_m']:.2f} m, yaw RMSE "
                                           f"{tq['yaw_deg']:.2f} deg (the service's own smoothed estimate)")
    print(f"[demo] the service's trajectory queryable (its smoothed estimate of every frame): {tq['poses']} poses, "
          f"ATE {tq['ate_m']:.2f} m, yaw RMSE {tq['yaw_deg']:.2f} deg", flush=True)
    report = None
    if conf["report"]["enabled"]:
        with stage("4/5 report", timings):
            details["stage wall times (s)"] = json.dumps({k: round(v, 1) for k, v in timings.items()})
            report = write_report(out, conf, drive, checkpoint, svc_conf, online, series, rows, details)
    timings["total"] = time.monotonic() - t_all
    ok = all(math.isfinite(r["ate_m"]) for r in rows)
    result = {"ok": ok, "rows": rows, "report": str(report) if report else None, "timings": timings,
              "processed": processed, "published": published, "dropped": int(status.get("dropped_frames", 0)),
              "fused": len(online["fused"]), "visual": len(online["visual"]), "town": str(folder)}
    (out / "results.json").write_text(json.dumps(result, indent=1))
    print(f"[demo] 5/5 done in {timings['total']:.1f} s" + (f"; report: {report}" if report else ""), flush=True)
    return copy.deepcopy(result)

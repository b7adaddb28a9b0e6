"""The same drive processed without zenoh, through the same :class:`~service.core.VehicleProcessor`.

This is the reference the end-to-end test and the benchmarks compare the service against.
"""

from __future__ import annotations

from pathlib import Path

import numpy as np

from fusion.drive import find_drive

from .core import Output, VehicleProcessor
from .drive_events import events
from .factories import EngineFactory, LocalizerFactory, build_processor
from .journal import Journal
from .protocol import GpsMsg, Limits, OdomMsg, ServiceError, decode_image
from .replay import image_payload
from .settings import load_service_config
from .vehicles import load_vehicle_setup


def feed_sensor(proc: VehicleProcessor, ev) -> bool:
    """Give an odometry or GPS event of a drive log (:func:`service.drive_events.events`) to ``proc``;
    returns False, doing nothing, for a camera event."""
    d = ev.data
    if ev.kind == "odom":
        proc.on_odom(OdomMsg(ev.stamp, d["v"], d["yaw_rate"], d["var_v"], d["var_yaw_rate"]))
    elif ev.kind == "gps":
        cov = np.array([[d["cov_ee"], d["cov_en"]], [d["cov_en"], d["cov_nn"]]])
        proc.on_gps(GpsMsg(ev.stamp, d["lat"], d["lon"], d.get("alt", 0.0), cov))
    else:
        return False
    return True


def camera_images(ev, limits: Limits, encoding: str = "jpeg") -> dict:
    """The images of a camera event as the service decodes them after ``pureacl replay`` encoded them."""
    return {c: decode_image(image_payload(ev.stamp, c, p, encoding), limits).image
            for c, p in ev.data["images"].items()}


def process_drive(dataset: str | Path, conf: dict | None = None, vehicle: str = "car1", drive: str | None = None,
                  max_frames: int | None = None, localizer_factory: LocalizerFactory | None = None,
                  engine_factory: EngineFactory | None = None,
                  encoding: str = "jpeg") -> dict:
    """Run one vehicle's processing over a drive log in stamp order, every frame, no drops.

    Images go through the same wire encoding as ``pureacl replay`` (``encoding``) so that the
    offline and online runs see identical pixels.

    Returns:
        dict with ``stamps`` [K], ``poses`` [K, 3] (the engine's smoothed trajectory),
        ``fused``/``visual`` (pose_fused/pose_visual bodies as published online) and ``errors`` (codes).
    """
    drive_dir = find_drive(dataset, drive)
    if conf is None:
        conf = load_service_config(update={"vehicles": {vehicle: {"calibration": str(drive_dir / "meta.json")}}})
    setup = load_vehicle_setup(conf["vehicles"][vehicle], conf)
    journal = Journal(":memory:")
    proc = build_processor(vehicle, setup, conf, journal, localizer_factory, engine_factory)
    limits = Limits(conf["limits"]["max_payload_bytes"], conf["limits"]["max_image_side"])
    fused: list[dict] = []
    visual: list[dict] = []
    errors: list[str] = []
    for ev in events(drive_dir, max_frames):
        try:
            if not feed_sensor(proc, ev):
                outs: list[Output] = proc.on_camera_set(ev.stamp, camera_images(ev, limits, encoding))
                fused += [o.body for o in outs if o.stream == "pose/fused"]
                visual += [o.body for o in outs if o.stream == "pose/visual"]
        except ServiceError as e:  # a rejected input or an engine failure, as the service reports them
            errors.append(e.code)
        errors += [e.code for e in proc.pop_errors()]   # PureACL failures of frames that were still fused
    stamps, poses = proc.engine.trajectory()
    journal.close()
    return {"stamps": np.asarray(stamps), "poses": np.asarray(poses), "fused": fused, "visual": visual,
            "errors": errors}

"""Publish a recorded or simulated drive over zenoh (``pureacl replay``)."""

from __future__ import annotations

import threading
import time
from dataclasses import dataclass, field
from pathlib import Path

import cv2
import numpy as np
import zenoh

from fusion.drive import find_drive

from . import protocol as P
from .drive_events import Event, events
from .zconf import make_zenoh_config


@dataclass
class ReplayStats:
    frames: int = 0
    gps: int = 0
    odom: int = 0
    bytes: int = 0
    wall_s: float = 0.0
    publish_times: dict = field(default_factory=dict)  # frame stamp -> time.monotonic() of its first image


def image_payload(stamp: float, camera: str, path: Path, encoding: str) -> bytes:
    """Wire bytes of one image file: coded files are sent as they are, else re-encoded."""
    data = path.read_bytes()
    ext = path.suffix.lower()
    native = {".png": "png", ".jpg": "jpeg", ".jpeg": "jpeg"}.get(ext)
    img = cv2.imdecode(np.frombuffer(data, np.uint8), cv2.IMREAD_COLOR)
    if img is None:
        raise ValueError(f"cannot read image {path}")
    rgb = cv2.cvtColor(img, cv2.COLOR_BGR2RGB)
    if native == encoding:
        return P.pack({"type": "image", "stamp": stamp, "camera": camera, "encoding": encoding,
                       "width": rgb.shape[1], "height": rgb.shape[0]}, data)
    return P.encode_image(stamp, camera, rgb, encoding)


def _payload(ev: Event, encoding: str) -> list[tuple[str, bytes]]:
    d = ev.data
    if ev.kind == "odom":
        return [("odom", P.encode_odom(ev.stamp, d["v"], d["yaw_rate"], d["var_v"], d["var_yaw_rate"]))]
    if ev.kind == "gps":
        cov = [[d["cov_ee"], d["cov_en"]], [d["cov_en"], d["cov_nn"]]]
        return [("gps", P.encode_gps(ev.stamp, d["lat"], d["lon"], d.get("alt", 0.0), cov))]
    return [(f"camera/{cam}/image", image_payload(ev.stamp, cam, path, encoding)) for cam, path in d["images"].items()]


class _Lockstep:
    """Waits until the service has handled ``n`` frames (its status counters), by status queries."""

    def __init__(self, session: zenoh.Session, keys: P.Keys, timeout: float):
        self.session, self.keys, self.timeout = session, keys, timeout

    def handled(self) -> int:
        for reply in self.session.get(self.keys.status, timeout=2.0):
            if reply.ok is not None:
                st = P.decode_json(reply.ok.payload.to_bytes(), "status")
                v = st["vehicles"].get(self.keys.vehicle, {})
                return v.get("sets_handled", 0)
        return -1

    def wait(self, n: int, stop: threading.Event | None) -> None:
        deadline = time.monotonic() + self.timeout
        while self.handled() < n:
            if time.monotonic() > deadline or (stop is not None and stop.is_set()):
                raise TimeoutError(f"service handled fewer than {n} frames within {self.timeout} s")
            time.sleep(0.002)  # between two status round trips


def replay_drive(dataset: str | Path, drive: str | None = None, rate: float = 1.0, session_conf: dict | None = None,
                 prefix: str = "pureacl/v1", vehicle: str = "car1", encoding: str = "jpeg",
                 lockstep: bool = False, max_frames: int | None = None, start_frame: int = 0,
                 stop_event: threading.Event | None = None, session: zenoh.Session | None = None,
                 lockstep_timeout: float = 60.0, stamp_offset: float = 0.0) -> ReplayStats:
    """Publish a drive's odometry, GPS and images in stamp order.

    Args:
        dataset: a drive folder (with meta.json) or the dataset ROOT (then ``drive`` picks one).
        rate: speed-up over real time; 0 publishes as fast as possible.
        lockstep: before each frame, wait until the service has handled every earlier frame
            (deterministic runs for tests and accuracy comparisons).
        max_frames, start_frame: publish frames ``[start_frame, max_frames)`` (and the odometry/GPS between).
        session / session_conf: an open session to use, or the ``zenoh`` section to open one.
        stamp_offset: added to every stamp (loop a drive with increasing stamps).
    """
    evs = events(find_drive(dataset, drive), max_frames)
    for ev in evs:
        ev.stamp += stamp_offset
    frame_idx = [i for i, e in enumerate(evs) if e.kind == "frame"]
    if start_frame > 0:
        first = frame_idx[start_frame - 1] + 1 if start_frame <= len(frame_idx) else len(evs)
        evs = evs[first:]
    own = session is None
    session = session or zenoh.open(make_zenoh_config(session_conf or {}))
    keys = P.Keys(prefix, vehicle)
    stats = ReplayStats()
    step = _Lockstep(session, keys, lockstep_timeout) if lockstep else None
    try:
        base = step.handled() if step else 0
        t0, s0 = time.monotonic(), evs[0].stamp if evs else 0.0
        for ev in evs:
            if stop_event is not None and stop_event.is_set():
                break
            if rate > 0:
                delay = t0 + (ev.stamp - s0) / rate - time.monotonic()
                if delay > 0 and (stop_event.wait(delay) if stop_event else time.sleep(delay)):
                    break
            if ev.kind == "frame" and step is not None:
                step.wait(base + stats.frames, stop_event)
            for tail, payload in _payload(ev, encoding):
                if ev.kind == "frame":
                    stats.publish_times.setdefault(ev.stamp, time.monotonic())
                session.put(f"{keys.base}/{tail}", payload)
                stats.bytes += len(payload)
            attr = "frames" if ev.kind == "frame" else ev.kind
            setattr(stats, attr, getattr(stats, attr) + 1)
        if step is not None and stats.frames:
            step.wait(base + stats.frames, stop_event)
        stats.wall_s = time.monotonic() - t0
    finally:
        if own:
            session.close()
    return stats

"""Subscribe to fused (or visual) poses: print them, record them, write TUM (``pureacl echo``)."""

from __future__ import annotations

import math
import threading
import time
from pathlib import Path

import zenoh

from . import protocol as P
from .zconf import make_zenoh_config


class PoseCollector:
    """Collects ``pose/fused`` (or ``pose/visual``) messages of ``vehicle`` (``*`` = all vehicles).

    Use as a context manager on an open session; :meth:`wait` blocks until ``n`` poses arrived.
    """

    def __init__(self, session: zenoh.Session, prefix: str = "pureacl/v1", vehicle: str = "*",
                 stream: str = "pose/fused", on_pose=None):
        self.session, self.key = session, f"{prefix}/{vehicle}/{stream}"
        self.kind = "pose_fused" if stream == "pose/fused" else "pose_visual"
        self.poses: list[dict] = []
        self.on_pose = on_pose
        self._cond = threading.Condition()
        self._sub = None

    def __enter__(self) -> PoseCollector:
        self._sub = self.session.declare_subscriber(self.key, self._on_sample)
        return self

    def __exit__(self, *exc) -> None:
        if self._sub is not None:
            self._sub.undeclare()
            self._sub = None

    def _on_sample(self, sample: zenoh.Sample) -> None:
        try:
            pose = P.decode_json(sample.payload.to_bytes(), self.kind)
        except P.BadInput:
            return
        pose["_received"] = time.monotonic()
        with self._cond:
            self.poses.append(pose)
            self._cond.notify_all()
        if self.on_pose is not None:
            self.on_pose(pose)

    def wait(self, n: int, timeout: float) -> bool:
        """True once at least ``n`` poses arrived, False on timeout."""
        with self._cond:
            return self._cond.wait_for(lambda: len(self.poses) >= n, timeout)

    def wait_for(self, predicate, timeout: float) -> bool:
        with self._cond:
            return self._cond.wait_for(lambda: predicate(self.poses), timeout)


def collect_poses(session_conf: dict, n: int | None = None, timeout: float | None = None, prefix: str = "pureacl/v1",
                  vehicle: str = "*", stream: str = "pose/fused", stop_event: threading.Event | None = None,
                  on_pose=None) -> list[dict]:
    """Open a session and collect poses until ``n`` arrived, ``timeout`` passed or ``stop_event`` is set."""
    stop_event = stop_event or threading.Event()
    deadline = math.inf if timeout is None else time.monotonic() + timeout
    with zenoh.open(make_zenoh_config(session_conf)) as session, \
            PoseCollector(session, prefix, vehicle, stream, on_pose) as col:
        while not stop_event.is_set() and time.monotonic() < deadline:
            if n is not None and col.wait(n, min(0.2, max(0.0, deadline - time.monotonic()))):
                break
            if n is None:
                stop_event.wait(min(0.2, max(0.0, deadline - time.monotonic())))
        return list(col.poses)


def tum_line(pose: dict) -> str:
    """``stamp x y z qx qy qz qw`` with z = 0 and the yaw about +z."""
    yaw = pose["yaw"]
    return f"{pose['stamp']:.6f} {pose['x']:.4f} {pose['y']:.4f} 0 0 0 {math.sin(yaw / 2):.8f} {math.cos(yaw / 2):.8f}"


def write_tum(path: str | Path, poses: list[dict]) -> None:
    Path(path).write_text("".join(tum_line(p) + "\n" for p in sorted(poses, key=lambda p: p["stamp"])))


def query_json(session: zenoh.Session, key: str, kind: str, timeout: float = 5.0) -> dict | None:
    """First successful reply of a ``status``/``trajectory`` queryable, decoded (None if no reply)."""
    for reply in session.get(key, timeout=timeout):
        if reply.ok is not None:
            return P.decode_json(reply.ok.payload.to_bytes(), kind)
    return None

"""Bounded image rings (newest kept) and camera-set assembly by stamp."""

from __future__ import annotations

import threading
from collections import deque
from dataclasses import dataclass
from typing import Any


@dataclass
class Frame:
    """One camera image waiting for its set: stamp, decoded header, raw payload, arrival time."""

    camera: str
    stamp: float
    payload: Any
    arrival: float


class Ring:
    """Thread-safe bounded FIFO that drops the **oldest** item when full (and counts it)."""

    def __init__(self, size: int):
        self._items: deque = deque()
        self.size = max(1, int(size))
        self.dropped = 0
        self._lock = threading.Lock()

    def push(self, item) -> None:
        with self._lock:
            if len(self._items) >= self.size:
                self._items.popleft()
                self.dropped += 1
            self._items.append(item)

    def drain(self) -> list:
        with self._lock:
            items = list(self._items)
            self._items.clear()
        return items

    def __len__(self) -> int:
        return len(self._items)


class CameraSetAssembler:
    """Groups frames of ``names`` whose stamps lie within ``tolerance`` of the reference camera's.

    Only the newest complete set is ever returned; frames older than it are dropped and counted,
    so a slow consumer stays current. At most ``keep`` frames wait per camera.
    """

    def __init__(self, names: list[str], tolerance: float, keep: int = 4):
        self.names, self.tolerance, self.keep = list(names), float(tolerance), int(keep)
        self.pending: dict[str, list[Frame]] = {n: [] for n in self.names}
        self.dropped = 0

    def add(self, frame: Frame) -> None:
        lst = self.pending[frame.camera]
        lst.append(frame)
        lst.sort(key=lambda f: f.stamp)
        while len(lst) > self.keep:
            lst.pop(0)
            self.dropped += 1

    def newest(self) -> tuple[float, dict[str, Frame]] | None:
        """The newest complete set (stamp of the reference camera, frames by camera) without removing it."""
        ref, others = self.names[0], self.names[1:]
        for f0 in reversed(self.pending[ref]):
            chosen = {ref: f0}
            for n in others:
                best = min(self.pending[n], key=lambda f: abs(f.stamp - f0.stamp), default=None)
                if best is None or abs(best.stamp - f0.stamp) > self.tolerance:
                    break
                chosen[n] = best
            else:
                return f0.stamp, chosen
        return None

    def take(self, stamp: float, chosen: dict[str, Frame]) -> None:
        """Remove ``chosen`` and every frame not newer than the set (those count as dropped)."""
        limit = stamp + self.tolerance
        for n in self.names:
            keep = []
            for f in self.pending[n]:
                if f is chosen.get(n):
                    continue
                if f.stamp <= limit:
                    self.dropped += 1
                else:
                    keep.append(f)
            self.pending[n] = keep

    def waiting(self) -> int:
        return sum(len(v) for v in self.pending.values())

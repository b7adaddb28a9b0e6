"""Procedural road network: a jittered grid of nodes joined by straight or curved roads.

Nodes with three or more roads may become roundabouts. Each road stores a 1-m polyline from
its first to its second node, its width and its lanes per direction. Town ENU metres.
"""

from __future__ import annotations

from dataclasses import dataclass, field

import numpy as np

LANE_W_LOCAL = 3.5
LANE_W_MAIN = 3.4
SIDEWALK_W = 3.0


@dataclass
class Road:
    a: int
    b: int
    pts: np.ndarray  # [K, 2] from node a to node b, about 1 m apart
    lanes: int  # per direction
    lane_w: float
    parking: tuple[bool, bool] = (False, False)  # (right side, left side) seen from a to b

    @property
    def width(self) -> float:
        return 2 * self.lanes * self.lane_w

    def oriented(self, start: int) -> np.ndarray:
        """Polyline leaving node ``start``."""
        return self.pts if start == self.a else self.pts[::-1]


@dataclass
class RoadNetwork:
    nodes: np.ndarray  # [Nn, 2]
    roads: list[Road]
    roundabout: np.ndarray  # [Nn] bool
    ring_radius: float = 15.0
    island_radius: float = 7.5
    adjacency: dict = field(default_factory=dict)  # node -> list of road indices

    def trim(self, node: int) -> float:
        """Distance from a node's centre at which its roads' markings stop."""
        if self.roundabout[node]:
            return self.ring_radius + 2.0
        widths = [self.roads[r].width for r in self.adjacency[node]]
        return max(widths) / 2 + SIDEWALK_W + 1.0


def polyline_normals(pts: np.ndarray) -> np.ndarray:
    """[K, 2] unit right-hand normals (tangent rotated clockwise)."""
    t = np.gradient(pts, axis=0)
    t /= np.linalg.norm(t, axis=1, keepdims=True) + 1e-12
    return np.stack([t[:, 1], -t[:, 0]], 1)


def arclength(pts: np.ndarray) -> np.ndarray:
    """[K] cumulative length along a polyline."""
    return np.concatenate([[0.0], np.cumsum(np.linalg.norm(np.diff(pts, axis=0), axis=1))])


def resample(pts: np.ndarray, step: float) -> np.ndarray:
    """Resample a polyline at a uniform arc-length step."""
    s = arclength(pts)
    n = max(2, int(np.ceil(s[-1] / step)) + 1)
    q = np.linspace(0, s[-1], n)
    return np.stack([np.interp(q, s, pts[:, 0]), np.interp(q, s, pts[:, 1])], 1)


def _curve(p0: np.ndarray, p1: np.ndarray, bend: float) -> np.ndarray:
    """Quadratic Bezier from p0 to p1 bulging by ``bend`` times the chord, sampled at 1 m."""
    d = p1 - p0
    length = np.linalg.norm(d)
    ctrl = (p0 + p1) / 2 + bend * length * np.array([d[1], -d[0]]) / max(length, 1e-9)
    t = np.linspace(0, 1, max(3, int(length * 1.3)))[:, None]
    pts = (1 - t) ** 2 * p0 + 2 * (1 - t) * t * ctrl + t**2 * p1
    return resample(pts, 1.0)


def _connected(n: int, edges: list[tuple[int, int]]) -> bool:
    adj = {i: [] for i in range(n)}
    for a, b in edges:
        adj[a].append(b)
        adj[b].append(a)
    seen, stack = {0}, [0]
    while stack:
        for j in adj[stack.pop()]:
            if j not in seen:
                seen.add(j)
                stack.append(j)
    return len(seen) == n and all(len(v) >= 2 for v in adj.values())


def make_network(rng: np.random.Generator, size_m: float, conf: dict) -> RoadNetwork:
    """A connected network of ``conf['grid']``² jittered nodes (every node has degree >= 2)."""
    g = conf["grid"]
    span = size_m - 2 * conf["margin_m"]
    spacing = span / (g - 1)
    ij = np.stack(np.meshgrid(np.arange(g), np.arange(g), indexing="ij"), -1).reshape(-1, 2)
    nodes = -span / 2 + ij[:, ::-1] * spacing + rng.normal(0, conf["jitter"] * spacing, (g * g, 2))
    edges = [(i * g + j, i * g + j + 1) for i in range(g) for j in range(g - 1)]
    edges += [(i * g + j, (i + 1) * g + j) for i in range(g - 1) for j in range(g)]
    candidates = list(edges)
    for k in rng.permutation(len(candidates)):
        if rng.random() < conf["drop_prob"]:
            trial = [e for e in edges if e != candidates[k]]
            if _connected(g * g, trial):
                edges = trial
    roads = []
    for a, b in edges:
        bend = rng.uniform(0.12, 0.28) * rng.choice([-1, 1]) if rng.random() < conf["curve_prob"] else 0.0
        main = rng.random() < conf["main_prob"]
        park = (bool(rng.random() < conf["parking_prob"]), bool(rng.random() < conf["parking_prob"]))
        roads.append(Road(a, b, _curve(nodes[a], nodes[b], bend), 2 if main else 1,
                          LANE_W_MAIN if main else LANE_W_LOCAL, park))
    adjacency = {i: [] for i in range(len(nodes))}
    for k, r in enumerate(roads):
        adjacency[r.a].append(k)
        adjacency[r.b].append(k)
    degree = np.array([len(adjacency[i]) for i in range(len(nodes))])
    ring = (degree >= 3) & (rng.random(len(nodes)) < conf["roundabout_prob"])
    return RoadNetwork(nodes, roads, ring, adjacency=adjacency)

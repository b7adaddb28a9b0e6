"""Town-compatible worlds built from real orthophotos (``conf['photo']``; see docs/TRAINING.md).

A place's orthophoto, resampled onto the town grid (:mod:`pureacl.sim.photo`), replaces the
procedural ground: it is the satellite map (with its own degradation) and, re-lit for each
drive time, the ground texture of the ray-cast views. Roads are the centre lines shipped in
``roads_geojson/<place>.geojson`` (WGS 84 lon/lat). Procedural occluders stand on it: parked
cars along the road edges, trees, poles, walls and facades, moving cars and pedestrians; their
shadows are painted into both the satellite top view and the ground texture.

Ego drives stay on the parts of the roads where a satellite patch of the model's size, moved by
the largest initial offset, lies wholly inside valid imagery (``photo.patch_half_m``).
"""

from __future__ import annotations

import json
from collections.abc import Callable
from pathlib import Path

import cv2
import numpy as np

from ..geometry import mercator_mpp
from . import primitives as P
from . import seasons as S
from .assets import DriveSpec, TownAssets, town_seed
from .motion import Trajectory, route_polyline, speed_profile
from .photo import PLACES, PhotoRaster, drivable, read_photo, to_town_grid
from .raycast import GroundRenderer, RenderOutput
from .render import Scene, jpeg
from .roads import Road, RoadNetwork, arclength, polyline_normals, resample
from .town import ASPHALT, FACADES, GRASS, Town, _Occupancy, _Painter, _tree, rect

ROADS_DIR = Path(__file__).resolve().parent / "roads_geojson"
OCC_MPP = 0.5  # occupancy grid of the object placement (town._Occupancy.RES)

# vegetation tint of the drive time's season (multiplies green, ExG-selected pixels)
VEG_TINT = {"summer": (1.0, 1.0, 1.0), "spring": (0.95, 1.08, 0.88), "autumn": (1.3, 1.0, 0.62),
            "winter": (1.05, 0.9, 0.85)}
VEG_DESAT = {"summer": 0.0, "spring": 0.0, "autumn": 0.15, "winter": 0.55}


# ---------------------------------------------------------------------------------------------- roads
def roads_path(place: str, roads_dir: str | Path | None = None) -> Path:
    """The centre-line GeoJSON of ``place`` (in ``roads_dir``, default the shipped folder)."""
    return Path(roads_dir if roads_dir is not None else ROADS_DIR) / f"{place}.geojson"


def load_centre_lines(path: str | Path, origin) -> list[dict]:
    """LineStrings of a centre-line GeoJSON (lon/lat) in the origin's ENU metres.

    Returns:
        one dict per line: ``pts [K, 2]`` (1-m spacing), ``lanes`` (per direction), ``lane_w``.
    """
    with open(path) as f:
        fc = json.load(f)
    out = []
    for feat in fc["features"]:
        if feat["geometry"]["type"] != "LineString":
            continue
        ll = np.asarray(feat["geometry"]["coordinates"], np.float64)
        enu = origin.to_enu(ll[:, 1], ll[:, 0], origin.alt)[:, :2]
        props = feat.get("properties") or {}
        out.append({"pts": resample(enu, 1.0), "lanes": int(props.get("lanes", 1)),
                    "lane_w": float(props.get("lane_w_m", 3.5)), "id": props.get("id", "")})
    return out


def virtual_centre_lines(rng: np.random.Generator, room: Callable[[np.ndarray], np.ndarray], size_m: float,
                         count: int, length_m: tuple[float, float], lane_w: float = 3.0) -> list[dict]:
    """``count`` untraced one-lane centre lines, gently curved, wherever the drivable region has room.

    Each line grows both ways from a random start with a random heading (a heading random walk of
    2 deg per metre) until it reaches its drawn length or comes within ``lane_w + 1.5`` m of the
    drivable region's edge; lines shorter than ``length_m[0]`` are dropped.

    Args:
        room: ENU points [K, 2] -> [K] metres to the edge of the drivable region (0 outside).
        size_m: side of the square world, centred on the ENU origin.
    Returns:
        dicts as :func:`load_centre_lines` gives (``pts [K, 2]`` at 1-m spacing, ``lanes``, ``lane_w``, ``id``).
    """
    need = lane_w + 1.5
    half = size_m / 2
    out: list[dict] = []
    for _ in range(40 * count):
        if len(out) >= count:
            break
        p0 = rng.uniform(-half, half, 2)
        if room(p0[None])[0] < need + 1.0:
            continue
        target = rng.uniform(*length_m)
        heading = rng.uniform(-np.pi, np.pi)
        sides = []
        for h0 in (heading, heading + np.pi):  # grow forwards, then backwards
            pts, h = [p0], h0
            while len(pts) < target / 2:
                h += rng.normal(0.0, np.radians(2.0))
                q = pts[-1] + np.array([np.cos(h), np.sin(h)])
                if room(q[None])[0] < need:
                    break
                pts.append(q)
            sides.append(np.array(pts))
        pts = np.concatenate([sides[1][::-1], sides[0][1:]])
        if len(pts) - 1 >= length_m[0]:
            out.append({"pts": resample(pts, 1.0), "lanes": 1, "lane_w": float(lane_w), "id": f"virtual-{len(out)}"})
    return out


def split_at_junctions(lines: list[dict], snap_m: float = 2.0) -> list[dict]:
    """Split every line where another line ends on its interior (a T-junction), within ``snap_m``."""
    out = [dict(ln) for ln in lines]
    changed = True
    while changed:
        changed = False
        ends = [p for ln in out for p in (ln["pts"][0], ln["pts"][-1])]
        for k, ln in enumerate(out):
            pts = ln["pts"]
            s = arclength(pts)
            for e in ends:
                d = np.linalg.norm(pts - e, axis=1)
                i = int(np.argmin(d))
                if d[i] < snap_m and snap_m < s[i] < s[-1] - snap_m:
                    a, b = dict(ln), dict(ln)
                    a["pts"], b["pts"] = np.concatenate([pts[:i], e[None]]), np.concatenate([e[None], pts[i + 1:]])
                    out[k:k + 1] = [a, b]
                    changed = True
                    break
            if changed:
                break
    return out


def build_network(lines: list[dict], snap_m: float = 2.0) -> RoadNetwork:
    """A road network whose nodes are the lines' end points (merged within ``snap_m``); a line end on
    another line's interior splits that line there."""
    lines = split_at_junctions(lines, snap_m)
    nodes: list[np.ndarray] = []

    def node_of(p: np.ndarray) -> int:
        for i, q in enumerate(nodes):
            if np.linalg.norm(p - q) < snap_m:
                return i
        nodes.append(p.copy())
        return len(nodes) - 1

    roads = []
    for ln in lines:
        pts = ln["pts"].copy()
        a, b = node_of(pts[0]), node_of(pts[-1])
        pts[0], pts[-1] = nodes[a], nodes[b]
        roads.append(Road(a, b, pts, ln["lanes"], ln["lane_w"]))
    return _network(np.array(nodes).reshape(-1, 2), roads)


def _network(nodes: np.ndarray, roads: list[Road]) -> RoadNetwork:
    adjacency = {i: [] for i in range(len(nodes))}
    for k, r in enumerate(roads):
        adjacency[r.a].append(k)
        adjacency[r.b].append(k)
    return RoadNetwork(nodes, roads, np.zeros(len(nodes), bool), adjacency=adjacency)


def clip_network(net: RoadNetwork, keep: Callable[[np.ndarray, Road], np.ndarray], min_len_m: float = 12.0
                 ) -> RoadNetwork:
    """The sub-network of road points where ``keep(pts [K, 2], road) -> [K] bool`` holds.

    Road pieces shorter than ``min_len_m`` are dropped; a kept road end at an original node
    keeps that node (so junctions stay junctions), a cut end becomes a dead end.
    """
    nodes, roads, index = [], [], {}

    def node(key, p) -> int:
        if key not in index:
            index[key] = len(nodes)
            nodes.append(np.asarray(p, float))
        return index[key]

    for k, road in enumerate(net.roads):
        ok = keep(road.pts, road)
        edges = np.flatnonzero(np.diff(np.concatenate([[0], ok.astype(np.int8), [0]])))
        for i0, i1 in zip(edges[::2], edges[1::2]):
            pts = road.pts[i0:i1]
            if len(pts) < 2 or arclength(pts)[-1] < min_len_m:
                continue
            a = node(("n", road.a) if i0 == 0 else ("c", k, i0), pts[0])
            b = node(("n", road.b) if i1 == len(road.pts) else ("c", k, i1), pts[-1])
            roads.append(Road(a, b, pts, road.lanes, road.lane_w, road.parking))
    return _network(np.array(nodes).reshape(-1, 2), roads)


# ---------------------------------------------------------------------------------------------- objects
def _road_material(net: RoadNetwork, size_m: float, res: float) -> np.ndarray:
    """[n, n] uint8 coarse material: ASPHALT under every road (its full width), GRASS elsewhere."""
    n = int(round(size_m / res))
    mat = np.full((n, n), GRASS, np.uint8)
    p = _Painter(mat, size_m, res)
    for road in net.roads:
        p.line(road.pts, road.width, ASPHALT)
    for i, c in enumerate(net.nodes):
        widths = [net.roads[k].width for k in net.adjacency[i]]
        p.disc(c, max(widths) / 2, ASPHALT)
    return mat


def _along(road: Road, s: np.ndarray, d: float, off: float) -> tuple[np.ndarray, float]:
    """Point at arclength ``d`` offset ``off`` to the right, and the road heading there."""
    i = int(np.clip(np.searchsorted(s, d), 0, len(s) - 1))
    nrm = polyline_normals(road.pts)[i]
    t = road.pts[min(i + 1, len(s) - 1)] - road.pts[max(i - 1, 0)]
    return road.pts[i] + off * nrm, float(np.arctan2(t[1], t[0]))


def furnish(rng: np.random.Generator, net: RoadNetwork, size_m: float, conf: dict
            ) -> tuple[P.Primitives, np.ndarray, list]:
    """Static occluders along the roads of a photo world (also sets each road's ``parking`` sides).

    Returns:
        static primitives, parking slots ``[K, 3]`` (x, y, yaw) and pedestrian paths.
    """
    occ = _Occupancy(_road_material(net, size_m, OCC_MPP), size_m, OCC_MPP)
    b = P.PrimitiveBuilder()
    slots, paths = [], []
    for road in net.roads:
        s = arclength(road.pts)
        if s[-1] < 10:
            continue
        half = road.width / 2
        park = [bool(rng.random() < conf["parking_prob"]) for _ in range(2)]
        road.parking = (park[0], park[1])
        for side, on in zip((1.0, -1.0), park):
            kerb = half + (2.5 if on else 0.0)
            paths.append(road.pts + side * polyline_normals(road.pts) * (kerb + 1.5))
            if on:
                for d in np.arange(rng.uniform(2, 5), s[-1] - 3, 5.5):
                    q, yaw = _along(road, s, d, side * (half + 1.6))
                    if occ.free(rect(*q, 2.3, 0.95, yaw)):
                        occ.mark(rect(*q, 2.3, 0.95, yaw))
                        slots.append([q[0], q[1], yaw])
            if rng.random() < conf["tree_row_prob"]:
                for d in np.arange(rng.uniform(0, 6), s[-1], rng.uniform(8, 15)):
                    q, _ = _along(road, s, d, side * (kerb + 2.2))
                    if occ.free(rect(*q, 0.8, 0.8, 0.0)):
                        occ.mark(rect(*q, 0.8, 0.8, 0.0))
                        _tree(rng, b, *q)
            for d in np.arange(rng.uniform(3, 15), s[-1], rng.uniform(22, 34)):
                q, _ = _along(road, s, d, side * (kerb + 0.6))
                if occ.free(rect(*q, 0.3, 0.3, 0.0)):
                    occ.mark(rect(*q, 0.3, 0.3, 0.0))
                    b.cyl(*q, 0.0, rng.uniform(5, 8), 0.09, [0.4, 0.42, 0.45], P.POLE)
            if rng.random() < conf["wall_prob"]:
                _wall_or_facade(rng, b, occ, road, s, side, kerb, conf)
    return b.build(), np.array(slots).reshape(-1, 3), paths


def _wall_or_facade(rng, b: P.PrimitiveBuilder, occ: _Occupancy, road: Road, s: np.ndarray, side: float,
                    kerb: float, conf: dict) -> None:
    a0 = rng.uniform(0, max(s[-1] - 12, 0.1))
    a1 = min(s[-1], a0 + rng.uniform(12, 40))
    facade = rng.random() < conf["facade_prob"]
    depth = rng.uniform(3, 7) if facade else 0.12
    off = side * (kerb + rng.uniform(3.0, 6.0) + depth)
    height = rng.uniform(4, 12) if facade else rng.uniform(0.9, 2.2)
    colour = FACADES[rng.integers(len(FACADES))] if facade else np.array([0.7, 0.66, 0.6]) * rng.uniform(0.7, 1.1)
    tex = rng.uniform(0, 1000)
    for d in np.arange(a0, a1 - 3, 3.0):
        p0, _ = _along(road, s, d, off)
        p1, _ = _along(road, s, d + 3.0, off)
        c, t = (p0 + p1) / 2, p1 - p0
        yaw = float(np.arctan2(t[1], t[0]))
        foot = rect(*c, np.linalg.norm(t) / 2 + 0.05, depth, yaw)
        if not occ.free(foot):
            continue
        occ.mark(foot)
        b.box(*c, 0.0, height, np.linalg.norm(t) / 2 + 0.05, depth, yaw, colour,
              P.BUILDING if facade else P.WALL, tex=tex)


# ---------------------------------------------------------------------------------------------- looks
def vegetation_weight(rgb: np.ndarray) -> np.ndarray:
    """[H, W] float32 in [0, 1]: how green a pixel is (excess-green index, smoothed)."""
    f = rgb.astype(np.float32)
    exg = (2 * f[..., 1] - f[..., 0] - f[..., 2]) / (f.sum(-1) + 30.0)
    return np.clip((exg - 0.03) / 0.12, 0, 1).astype(np.float32)


def photo_albedo(raster: PhotoRaster, veg: np.ndarray, time: S.TimeOfCapture, look: dict,
                 shadows: np.ndarray | None, chunk: int = 512) -> np.ndarray:
    """[H, W, 3] uint8 ground colour of a photo world at ``time`` under ``look``.

    ``look``: ``gain [3]`` (white balance times exposure), ``gamma``, ``season`` (vegetation
    tint of that season, or None for none) and ``shadow`` (darkening of full shadow).
    """
    h, w = raster.valid.shape
    out = np.empty((h, w, 3), np.uint8)
    light = time.brightness * np.asarray(time.tint, np.float32) * np.asarray(look["gain"], np.float32)
    season = look["season"]
    tint = np.asarray(VEG_TINT[season] if season else (1.0, 1.0, 1.0), np.float32)
    desat = VEG_DESAT[season] if season else 0.0
    for r0 in range(0, h, chunk):
        r1 = min(h, r0 + chunk)
        col = (raster.rgb[r0:r1].astype(np.float32) / 255) ** np.float32(look["gamma"])
        v = veg[r0:r1, :, None]
        lum = col.mean(-1, keepdims=True)
        veg_col = (col * (1 - desat) + desat * lum * np.array([1.05, 0.95, 0.85], np.float32)) * tint
        col = col * (1 - v) + veg_col * v
        if shadows is not None:
            col = col * (1 - look["shadow"] * shadows[r0:r1, :, None].astype(np.float32) / 255)
        out[r0:r1] = np.clip(col * light * 255, 0, 255).astype(np.uint8)
    return out


def camera_look(images: np.ndarray, params: dict, rng: np.random.Generator) -> np.ndarray:
    """Camera of a drive: exposure, white balance, defocus/motion blur, sensor noise and JPEG.

    Args:
        images: [N, H, W, 3] uint8; params: ``ev``, ``wb [3]``, ``blur_px``, ``noise``, ``jpeg``.
    Returns:
        [N, H, W, 3] uint8.
    """
    out = []
    gain = (2.0 ** params["ev"]) * np.asarray(params["wb"], np.float32)
    for img in images:
        x = img.astype(np.float32) / 255 * gain
        if params["blur_px"] > 0.05:
            x = cv2.GaussianBlur(x, (0, 0), params["blur_px"])
        x = x + rng.normal(0, params["noise"], x.shape).astype(np.float32) * np.sqrt(np.clip(x, 0.02, 1))
        x = np.clip(x * 255, 0, 255).astype(np.uint8)
        out.append(jpeg(x, int(params["jpeg"])))
    return np.stack(out)


class PhotoRenderer(GroundRenderer):
    """:class:`GroundRenderer` plus the drive's camera look (drawn per scene, noise per pose)."""

    def __init__(self, *args, look: dict, **kwargs):
        super().__init__(*args, **kwargs)
        self.look = look

    def camera_params(self, scene: Scene) -> dict:
        key = (int(round(scene.time.sun_azimuth * 1e6)) & 0x3FFFFFFF) + sorted(S.SEASONS).index(scene.time.season)
        rng = np.random.default_rng([key, 71])
        c = self.look
        return {"ev": rng.uniform(-c["ev"], c["ev"]), "wb": rng.uniform(1 - c["wb"], 1 + c["wb"], 3),
                "blur_px": rng.uniform(*c["blur_px"]), "noise": rng.uniform(*c["noise"]),
                "jpeg": int(rng.integers(c["jpeg"][0], c["jpeg"][1] + 1)), "key": key}

    def render(self, scene: Scene, moving: P.Primitives, pose: tuple[float, float, float]) -> RenderOutput:
        out = super().render(scene, moving, pose)
        params = self.camera_params(scene)
        q = [int(round(v * 1000)) & 0x7FFFFFFF for v in pose]
        out.images = camera_look(out.images, params, np.random.default_rng([params["key"], *q]))
        return out


# ---------------------------------------------------------------------------------------------- assets
class PhotoAssets(TownAssets):
    """A photo place as a :class:`TownAssets`: same satellite/tile/scene interface, real ground."""

    def __init__(self, conf: dict, town: int):
        pc = conf["photo"]
        self.conf, self.id = conf, town
        self.seed = town_seed(conf, town)
        self.place = pc["places"][town]
        spec = PLACES[self.place]
        src = read_photo(spec, pc["root"])
        self.raster: PhotoRaster = to_town_grid(src, float(pc["mpp"]), float(pc["margin_m"]), multiple=4)
        self.origin = self.raster.origin
        check_tile_covers_patch(conf, self.origin.lat, self.place)
        self.drivable = drivable(self.raster.valid, self.raster.mpp, float(pc["patch_half_m"]))
        self._room = cv2.distanceTransform(self.drivable.astype(np.uint8), cv2.DIST_L2, 5) * self.raster.mpp
        rng = np.random.default_rng([self.seed, 7919])
        net = build_network(self._centre_lines(pc))
        static, slots, paths = furnish(rng, net, self.raster.size_m, pc["objects"])
        n = self.raster.valid.shape[0]
        self.town = Town(self.seed, self.raster.size_m, self.raster.mpp, np.zeros((n, n), np.uint8), {}, net,
                         static, slots, paths)
        self.ego_roads = clip_network(net, lambda pts, road: self.room(pts) >= road.width / 2 + 1.0)
        if not self.ego_roads.roads:
            raise ValueError(f"photo place {self.place}: no road stretch where the satellite patch fits the "
                             "valid imagery; trace more roads or choose another place")
        self.veg = vegetation_weight(self.raster.rgb)
        self.scenes: dict = {}
        self._sat = None

    def _centre_lines(self, pc: dict) -> list[dict]:
        """The place's traced centre lines, plus ``photo.virtual_roads`` random ones on a training place."""
        path = roads_path(self.place, pc["roads_dir"])
        n_virtual = 0 if self.place in pc["test_places"] else int(pc["virtual_roads"])
        if not path.exists() and n_virtual == 0:
            raise FileNotFoundError(f"photo place {self.place}: no centre lines at {path}; trace them or set "
                                    "photo.virtual_roads > 0 (training places only)")
        lines = load_centre_lines(path, self.origin) if path.exists() else []
        if n_virtual:
            rng = np.random.default_rng([self.seed, 7927])
            lines += virtual_centre_lines(rng, self.room, self.raster.size_m, n_virtual,
                                          tuple(pc["virtual_road_m"]))
        return lines

    def room(self, pts: np.ndarray) -> np.ndarray:
        """[K] metres from ENU points [K, 2] to the edge of the drivable region (0 outside)."""
        uv = np.round(self.raster.enu_to_px(pts)).astype(int)
        h, w = self._room.shape
        inside = (uv[:, 0] >= 0) & (uv[:, 0] < w) & (uv[:, 1] >= 0) & (uv[:, 1] < h)
        out = np.zeros(len(pts))
        out[inside] = self._room[uv[inside, 1], uv[inside, 0]]
        return out

    def _look(self, time_seed: int, season: str) -> dict:
        c = self.conf["photo"]["appearance"]
        rng = np.random.default_rng([self.seed, 89, time_seed])
        if time_seed == 0:  # the satellite: the photo itself, with this place's own colour cast
            return {"gain": rng.uniform(1 - c["sat_gain"], 1 + c["sat_gain"], 3),
                    "gamma": rng.uniform(1 - c["sat_gamma"], 1 + c["sat_gamma"]), "season": None,
                    "shadow": 0.45}
        return {"gain": rng.uniform(1 - c["drive_gain"], 1 + c["drive_gain"], 3),
                "gamma": rng.uniform(1 - c["drive_gamma"], 1 + c["drive_gamma"]), "season": season,
                "shadow": 0.5}

    def albedo(self, time, shadows: np.ndarray, season: str, time_seed: int) -> np.ndarray:
        """The orthophoto under this scene's look and shadows (the rest of :meth:`TownAssets.scene`)."""
        return photo_albedo(self.raster, self.veg, time, self._look(time_seed, season), shadows)

    def motion(self, spec: DriveSpec) -> Trajectory:
        """50-Hz ground truth of a drive on the ego roads, every frame where the patch fits."""
        conf = self.conf
        duration = (spec.frames - 1) / conf["drive"]["rate_hz"]
        frame_t = np.arange(spec.frames) / conf["drive"]["rate_hz"]
        for attempt in range(60):
            rng = np.random.default_rng([self.seed, 17, spec.index, attempt])
            path = route_polyline(rng, self.ego_roads, conf["drive"]["speed_max"] * duration + 20,
                                  conf["drive"]["lane_change_prob"])
            traj = speed_profile(rng, path, conf["drive"], conf["odom"]["rate_hz"], duration)
            st = traj.at(frame_t)
            if (self.room(np.stack([st["x"], st["y"]], 1)) > 0.25).all():
                return traj
        raise RuntimeError(f"photo place {self.place}: no drive of {spec.frames} frames stays inside the "
                           "drivable region in 60 attempts")


def check_photo_conf(conf: dict) -> None:
    """Raise unless the photo places are known and the held-out places are exactly the test towns."""
    pc, sp = conf["photo"], conf["splits"]
    unknown = [p for p in pc["places"] if p not in PLACES]
    if unknown:
        raise ValueError(f"photo.places: unknown place(s) {unknown}; known: {sorted(PLACES)}")
    if sp["train_towns"] + sp["test_towns"] != len(pc["places"]):
        raise ValueError(f"photo mode: splits.train_towns + splits.test_towns ({sp['train_towns']} + "
                         f"{sp['test_towns']}) must equal the number of photo.places ({len(pc['places'])})")
    if list(pc["places"][sp["train_towns"]:]) != list(pc["test_places"]):
        raise ValueError(f"photo.test_places {pc['test_places']} must be the last {sp['test_towns']} entries of "
                         f"photo.places (the cross-area towns), got {pc['places'][sp['train_towns']:]}")


def check_tile_covers_patch(conf: dict, lat: float, where: str = "") -> None:
    """Raise unless the per-frame tile (``satellite.tile_size`` px at ``mercator_mpp(lat, 18, 2)``) holds
    the perturbed patch (``2 * photo.patch_half_m``) at latitude ``lat``."""
    side = int(conf["satellite"]["tile_size"]) * mercator_mpp(lat, 18, 2)
    need = 2 * float(conf["photo"]["patch_half_m"])
    if side < need:
        raise ValueError(f"photo place {where} at {lat:.2f} deg: satellite.tile_size "
                         f"{conf['satellite']['tile_size']} px covers {side:.1f} m, the perturbed patch needs "
                         f"{need:.1f} m; raise satellite.tile_size")

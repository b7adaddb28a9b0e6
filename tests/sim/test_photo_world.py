"""Real-photo worlds: roads from GeoJSON, drives inside the valid imagery, occluder masks, held-out place,
determinism (pureacl.sim.photo_world) on a small synthetic orthophoto."""

import copy
import json

import cv2
import numpy as np
import pytest
import rasterio
import rasterio.crs
import rasterio.warp
from rasterio.transform import from_origin

from pureacl.config import load_config, merge_strict
from pureacl.paths import orthophoto_dir
from pureacl.sim import primitives as P
from pureacl.sim.defaults import DEFAULT_CONF
from pureacl.sim.generate import make_assets, make_renderer, plan_drives, resolve_rig, write_mask
from pureacl.sim.photo import PLACES, PlaceSpec, photo_origin, place_origin, place_path, read_photo
from pureacl.sim.photo_world import (
    ROADS_DIR,
    PhotoAssets,
    build_network,
    check_photo_conf,
    clip_network,
    load_centre_lines,
    virtual_centre_lines,
)
from pureacl.sim.raycast import GroundRenderer
from pureacl.sim.render import Scene
from pureacl.sim.rigs import make_rig

X0, Y0, RES, SIDE = 617100.0, 3344400.0, 0.5, 300  # a 150-m UTM 14N tile at 0.5 m


@pytest.fixture(scope="module")
def synth(tmp_path_factory):
    """A synthetic textured orthophoto with a road cross, its centre lines and a one-place config."""
    root = tmp_path_factory.mktemp("ortho")
    rng = np.random.default_rng(3)
    img = rng.integers(60, 160, (3, SIDE, SIDE)).astype(np.uint8)
    img[:, SIDE // 2 - 8:SIDE // 2 + 8] = 70  # E-W asphalt band
    img[:, :, SIDE // 2 - 8:SIDE // 2 + 8] = 70  # N-S band
    img[1, :40, :] = 180  # a green strip (vegetation)
    (root / "synth").mkdir()
    tf = from_origin(X0, Y0, RES, RES)
    with rasterio.open(root / "synth" / "img.tif", "w", driver="GTiff", width=SIDE, height=SIDE, count=3,
                       dtype="uint8", crs="EPSG:26914", transform=tf) as ds:
        ds.write(img)
    spec = PlaceSpec("synth", "img.tif", "synthetic", "none", "none")
    origin = photo_origin(read_photo(spec, root))
    roads = root / "roads"
    roads.mkdir()
    lines = {"ew": [(-75, 0), (0, 0), (75, 0)], "ns": [(0, -75), (0, 0)], "ns2": [(0, 0), (0, 75)]}
    feats = []
    for name, pts in lines.items():
        ll = [origin.from_enu(e, n, 0.0) for e, n in pts]
        feats.append({"type": "Feature", "properties": {"id": name, "lanes": 1, "lane_w_m": 3.5},
                      "geometry": {"type": "LineString", "coordinates": [[float(lo), float(la)] for la, lo, _ in ll]}})
    (roads / "synth.geojson").write_text(json.dumps({"type": "FeatureCollection", "features": feats}))
    conf = merge_strict(copy.deepcopy(DEFAULT_CONF), {
        "splits": {"train_towns": 1, "test_towns": 0, "drives_per_town": 1, "frames_per_drive": 12,
                   "val_frames": 0, "same_area_frames": 0},
        "drive": {"speed_min": 3.0, "speed_max": 8.0, "moving_cars": 2, "pedestrians": 2},
        "photo": {"places": ["synth"], "root": str(root), "roads_dir": str(roads), "mpp": 0.25}})
    PLACES["synth"] = spec
    yield conf, origin
    PLACES.pop("synth", None)


def test_centre_lines_build_a_junction(synth):
    conf, origin = synth
    lines = load_centre_lines(f"{conf['photo']['roads_dir']}/synth.geojson", origin)
    assert np.abs(lines[0]["pts"][0] - [-75, 0]).max() < 0.05  # lon/lat -> ENU round trip
    net = build_network(lines)
    assert len(net.nodes) == 5 and len(net.roads) == 4  # the E-W line is split where the N-S lines end
    centre = int(np.argmin(np.linalg.norm(net.nodes, axis=1)))
    assert len(net.adjacency[centre]) == 4
    clipped = clip_network(net, lambda pts, road: np.abs(pts).max(1) < 30)
    assert all(np.abs(r.pts).max() < 30 for r in clipped.roads) and len(clipped.roads) == 4
    assert sum(len(v) == 4 for v in clipped.adjacency.values()) == 1  # the junction survives the clip


def test_drives_stay_where_the_perturbed_patch_is_valid(synth):
    conf, _ = synth
    a = make_assets(conf, 0)
    assert isinstance(a, PhotoAssets)
    r = a.raster
    half = conf["photo"]["patch_half_m"]
    for spec in plan_drives(conf):
        st = a.motion(spec).at(np.arange(spec.frames) / conf["drive"]["rate_hz"])
        for x, y in zip(st["x"], st["y"]):
            (u0, v0), (u1, v1) = np.round(r.enu_to_px(np.array([[x - half, y + half], [x + half, y - half]])))
            assert u0 >= 0 and v0 >= 0 and r.valid[int(v0):int(v1) + 1, int(u0):int(u1) + 1].all()


def test_virtual_lines_stay_inside_the_drivable_region():
    rng = np.random.default_rng(0)
    room = lambda p: np.clip(30.0 - np.abs(p).max(1), 0.0, None)  # noqa: E731  (a 60-m drivable square)
    lines = virtual_centre_lines(rng, room, 200.0, 5, (20.0, 50.0), lane_w=3.0)
    assert len(lines) == 5
    for ln in lines:
        steps = np.linalg.norm(np.diff(ln["pts"], axis=0), axis=1)
        assert 20.0 - 1.0 <= steps.sum() <= 50.0 + 1.0 and np.allclose(steps, 1.0, atol=0.05)
        assert (room(ln["pts"]) >= 3.0 + 1.5 - 1e-9).all()
    assert virtual_centre_lines(rng, lambda p: np.zeros(len(p)), 200.0, 3, (20.0, 50.0)) == []  # no room: none


def test_a_place_without_traced_roads_drives_on_virtual_lines_and_a_test_place_never_does(synth, tmp_path):
    conf, _ = synth
    conf = merge_strict(copy.deepcopy(conf), {"photo": {"roads_dir": str(tmp_path), "virtual_roads": 4}})
    a = make_assets(conf, 0)
    assert a.ego_roads.roads and all(r.lanes == 1 for r in a.town.roads.roads)
    spec = plan_drives(conf)[0]
    st = a.motion(spec).at(np.arange(spec.frames) / conf["drive"]["rate_hz"])
    assert (a.room(np.stack([st["x"], st["y"]], 1)) > 0.25).all()
    held_out = merge_strict(copy.deepcopy(conf), {"photo": {"test_places": ["synth"]}})
    with pytest.raises(FileNotFoundError, match="virtual_roads"):
        make_assets(held_out, 0)


def test_occluder_masks_match_rendered_occluders(synth, tmp_path):
    conf, _ = synth
    a = make_assets(conf, 0)
    scene = a.scene("summer", 100, 0.6)
    spec = plan_drives(conf)[0]
    st = a.motion(spec).at(np.array([0.0]))
    pose = (float(st["x"][0]), float(st["y"][0]), float(st["yaw"][0]))
    rig = make_rig("front", (160, 48))
    b = P.PrimitiveBuilder()  # a moving car 10 m ahead in the ego lane
    c, s = np.cos(pose[2]), np.sin(pose[2])
    P.car(b, pose[0] + 10 * c, pose[1] + 10 * s, pose[2], [0.9, 0.1, 0.1], True, np.random.default_rng(0))
    moving = b.build()
    ren = GroundRenderer(rig.cameras, rig.T_cam2body, haze_m=None)
    full = ren.render(scene, moving, pose)
    bare = ren.render(Scene(scene.town, scene.albedo, scene.time, P.Primitives()), P.Primitives(), pose)
    changed = (full.images[0] != bare.images[0]).any(-1)
    off = full.offground[0]
    assert off.any() and full.moving[0].any() and (full.offground[0] & ~full.moving[0]).any()
    assert not (changed & ~off).any()  # only occluder pixels differ from the bare photo ground
    assert (changed & off).sum() > 0.97 * off.sum()
    write_mask(tmp_path / "m.png", full, 0)
    m = cv2.imread(str(tmp_path / "m.png"), cv2.IMREAD_UNCHANGED)
    assert ((m == 3) == full.moving[0]).all() and ((m >= 2) == off).all() and ((m == 0) == full.ground[0]).all()


def test_same_seed_same_world_other_seed_other_objects(synth):
    conf, _ = synth
    a, b = make_assets(conf, 0), make_assets(conf, 0)
    assert np.array_equal(a.town.static.box, b.town.static.box) and np.array_equal(a.town.static.cyl, b.town.static.cyl)
    assert np.array_equal(a.scene("autumn", 101, 0.6).albedo, b.scene("autumn", 101, 0.6).albedo)
    assert np.array_equal(a.satellite()[0], b.satellite()[0])
    spec = plan_drives(conf)[0]
    ta, tb = a.motion(spec), b.motion(spec)
    assert np.array_equal(ta.x, tb.x) and np.array_equal(ta.yaw, tb.yaw)
    rig = resolve_rig(conf)
    pose = (float(ta.x[0]), float(ta.y[0]), float(ta.yaw[0]))
    ia = make_renderer(conf, rig).render(a.scene("autumn", 101, 0.6), P.Primitives(), pose).images
    ib = make_renderer(conf, rig).render(b.scene("autumn", 101, 0.6), P.Primitives(), pose).images
    assert np.array_equal(ia, ib)
    other = make_assets(merge_strict(conf, {"seed": 5}), 0)
    assert not np.array_equal(other.town.static.cyl, a.town.static.cyl)
    # the ground view's season changes the photo's vegetation, the satellite keeps the photo's own colours
    summer, autumn = a.scene("summer", 101, 0.6).albedo, a.scene("autumn", 101, 0.6).albedo
    green = a.veg > 0.5
    assert green.any() and summer[green].mean(0)[1] / summer[green].mean(0)[0] > \
        autumn[green].mean(0)[1] / autumn[green].mean(0)[0] + 0.05


@pytest.mark.parametrize("name", ["sim_photo", "sim_photo_surround"])
def test_held_out_place_only_in_test2(name):
    conf = load_config(DEFAULT_CONF, name)
    check_photo_conf(conf)
    held = conf["photo"]["test_places"]
    assert held == ["deepforest-pdok-gorinchem"]
    places = conf["photo"]["places"]
    by_split = {}
    for s in plan_drives(conf):
        by_split.setdefault(s.split, set()).add(places[s.town])
    assert not set(held) & (by_split["train"] | by_split["val"] | by_split["test1"])
    assert by_split["test2"] == set(held)
    swapped = merge_strict(conf, {"photo": {"places": [places[-1], *places[:-1]]}})
    with pytest.raises(ValueError, match="test_places"):
        check_photo_conf(swapped)
    with pytest.raises(ValueError, match="unknown"):
        check_photo_conf(merge_strict(conf, {"photo": {"places": ["nowhere", *places[1:]]}}))


def test_every_shipped_geojson_is_lonlat_linestrings():
    files = sorted(ROADS_DIR.glob("*.geojson"))
    assert {f.stem for f in files} <= set(PLACES) and len(files) >= 5
    for f in files:
        fc = json.loads(f.read_text())
        for feat in fc["features"]:
            assert feat["geometry"]["type"] == "LineString"
            ll = np.asarray(feat["geometry"]["coordinates"])
            assert ll.shape[1] == 2 and (np.abs(ll[:, 0]) <= 180).all() and (np.abs(ll[:, 1]) <= 90).all()


@pytest.mark.skipif(not (orthophoto_dir() / "PROVENANCE.md").exists(), reason="shared orthophotos not present")
def test_shipped_roads_lie_on_their_images():
    for f in sorted(ROADS_DIR.glob("*.geojson")):
        spec = PLACES[f.stem]
        origin = place_origin(spec)
        with rasterio.open(place_path(spec)) as ds:
            crs = ds.crs or rasterio.crs.CRS.from_string(spec.crs)
            lon, lat = rasterio.warp.transform(crs, "EPSG:4326", [ds.bounds.left, ds.bounds.right],
                                               [ds.bounds.bottom, ds.bounds.top])
        corners = origin.to_enu(np.array(lat), np.array(lon), 0.0)[:, :2]
        lo, hi = corners.min(0) - 60, corners.max(0) + 60  # traced lines may run a little past the edge
        for ln in load_centre_lines(f, origin):
            assert (ln["pts"] > lo).all() and (ln["pts"] < hi).all(), f.stem
            inside = ((ln["pts"] > corners.min(0)) & (ln["pts"] < corners.max(0))).all(1)
            assert inside.mean() > 0.5, f.stem  # mostly over the image


def test_tile_must_hold_the_perturbed_patch_at_the_place_latitude():
    from pureacl.sim.photo_world import check_tile_covers_patch

    conf = load_config(DEFAULT_CONF, "sim_photo")
    small = merge_strict(conf, {"satellite": {"tile_size": 512}})
    check_tile_covers_patch(small, 30.22)  # Austin: 512 px x 0.258 m = 132 m
    with pytest.raises(ValueError, match="tile_size"):
        check_tile_covers_patch(small, 51.84)  # Gorinchem: 512 px x 0.1845 m = 94.5 m < 96.4 m
    check_tile_covers_patch(conf, 51.84)


@pytest.mark.skipif(not (orthophoto_dir() / "PROVENANCE.md").exists(), reason="shared orthophotos not present")
def test_sim_photo_configs_fit_every_place():
    from pureacl.sim.photo_world import check_tile_covers_patch

    for name in ("sim_photo", "sim_photo_surround", "sim_photo_more"):
        conf = load_config(DEFAULT_CONF, name)
        check_photo_conf(conf)
        for place in conf["photo"]["places"]:
            check_tile_covers_patch(conf, place_origin(PLACES[place]).lat, place)

"""Your own vehicle and map: a calibration YAML, a GeoTIFF map, real 1242x375 KITTI frames -> fused poses."""

from __future__ import annotations

import argparse
from pathlib import Path

import numpy as np
import pytest
import yaml

from pureacl.data.kitti import load_calib
from pureacl.errors import ConfigError
from pureacl.geometry import camera_extrinsics
from pureacl.paths import kitti_sample_dir, orthophoto_dir
from service import protocol as P
from service.cli_serve import one_vehicle
from service.echo import PoseCollector, query_json
from service.settings import load_service_config
from service.vehicles import load_vehicle_setup
from service.zconf import client_conf

KITTI = kitti_sample_dir() / "2011_09_26"
FRAMES = KITTI / "2011_09_26_drive_0009_sync" / "image_02" / "data"
ORTHO = orthophoto_dir()
AUSTIN = ORTHO / "deeposlandia-inria-austin" / "aerial_sample.tif"
KEYS = P.Keys("pureacl/v1", "car1")


def _calibration_yaml(path: Path, K: np.ndarray, size: tuple[int, int], origin: dict | None = None) -> Path:
    doc = {"cameras": {"front": {"K": np.asarray(K, float).tolist(), "width": size[0], "height": size[1],
                                 "T_cam2body": camera_extrinsics(0.0, 1.65).matrix().double().tolist()}}}
    if origin:
        doc["origin"] = origin
    path.write_text(yaml.safe_dump(doc))
    return path


@pytest.mark.skipif(not (FRAMES.is_dir() and AUSTIN.exists()), reason="KITTI raw sample or orthophotos not found")
def test_real_kitti_frames_on_a_geotiff_map_give_fused_and_visual_poses(tmp_path, endpoint, client, running,
                                                                        wait_until):
    """Calibration YAML from KITTI's own calibration, the Austin GeoTIFF (EPSG:26914) as the map, its
    centre as the ENU origin; GPS + odometry bring fusion up, then real 1242x375 PNG frames are localized."""
    calib = load_calib(KITTI)
    assert calib.image_size == (1242, 375)
    cal = _calibration_yaml(tmp_path / "car.yaml", calib.K, calib.image_size)
    conf = load_service_config(
        update={"zenoh": client_conf([endpoint], mode="peer", multicast_scouting=False),
                "journal": {"path": ":memory:"}, "sync": {"odom_wait_s": 0.0}, "localizer": {"threads": 1}},
        vehicles={"car1": {"calibration": str(cal), "tiles": {"source": str(AUSTIN)}}})
    svc = running(conf)
    origin = svc.workers["car1"].proc.origin
    pubs = {k: client.declare_publisher(k) for k in (KEYS.odom, KEYS.gps, KEYS.image("front"))}
    assert wait_until(lambda: all(p.matching_status.matching for p in pubs.values()), 20)
    with PoseCollector(client, vehicle="car1") as fused, PoseCollector(client, vehicle="car1",
                                                                       stream="pose/visual") as visual:
        for k in range(61):  # 6 s east at 5 m/s from 15 m west of the map's centre, GPS at 1 Hz
            t = 0.1 * k
            pubs[KEYS.odom].put(P.encode_odom(t, 5.0, 0.0, 0.01, 1e-4))
            if k % 10 == 0:
                lat, lon, _ = origin.from_enu(-15.0 + 5.0 * t, 0.0)
                pubs[KEYS.gps].put(P.encode_gps(t, float(lat), float(lon), 150.0, np.eye(2)))
        def counted() -> bool:  # GPS and odometry reach the worker before the images (other keys: no order)
            st = query_json(client, KEYS.status, "status", timeout=5.0)
            c = st["vehicles"]["car1"]["counters"] if st else {}
            return c.get("gps") == 7 and c.get("odom") == 61

        assert wait_until(counted, 20)
        stamps = [6.0, 6.1]
        for i, t in enumerate(stamps):
            pubs[KEYS.odom].put(P.encode_odom(t + 0.05, 5.0, 0.0, 0.01, 1e-4))
            head = {"type": "image", "stamp": t, "camera": "front", "encoding": "png", "width": 1242, "height": 375}
            pubs[KEYS.image("front")].put(P.pack(head, (FRAMES / f"{i:010d}.png").read_bytes()))
            assert fused.wait_for(lambda ps, t=t: any(p["stamp"] == t for p in ps), timeout=30)
        assert visual.wait(1, timeout=10), "PureACL never ran"
    got = {p["stamp"]: p for p in fused.poses}
    assert set(stamps) <= set(got)
    timing = got[stamps[-1]]["timing_ms"]
    assert not got[stamps[-1]]["initializing"] and timing["localize"] > 0
    assert timing["patch"] > 0 and timing["model"] > 0 and timing["patch"] + timing["model"] <= timing["localize"]
    v = visual.poses[-1]
    assert np.isfinite([v["x"], v["y"], v["yaw"]]).all() and np.asarray(v["cov"]).shape == (3, 3)
    assert abs(v["x"] - 15.0) < 10 and abs(v["y"]) < 10  # near the prior (the map is not KITTI's street)
    for p in pubs.values():
        p.undeclare()


def test_calibration_yaml_and_one_vehicle_flags(tmp_path):
    K = [[500.0, 0, 320], [0, 500.0, 120], [0, 0, 1]]
    cal = _calibration_yaml(tmp_path / "c.yaml", np.array(K), (640, 240), {"lat": 48.1, "lon": 11.5, "alt": 500})
    args = argparse.Namespace(map=str(tmp_path / "tiles"), calibration=str(cal), vehicle="van7", zoom=19,
                              origin=None)
    (tmp_path / "tiles" / "19").mkdir(parents=True)
    conf = load_service_config(vehicles=one_vehicle(args))
    assert list(conf["vehicles"]) == ["van7"]  # the shipped config's vehicles are replaced
    setup = load_vehicle_setup(conf["vehicles"]["van7"], conf)
    assert setup.rig.size["front"] == (640, 240) and setup.zoom == 19 and setup.origin.lat == 48.1
    np.testing.assert_allclose(setup.rig.K["front"], K)
    args.origin = "48.2,11.6"
    assert one_vehicle(args)["van7"]["origin"] == {"lat": 48.2, "lon": 11.6, "alt": 0.0}
    with pytest.raises(ConfigError):
        one_vehicle(argparse.Namespace(map=None, calibration=str(cal), vehicle="v", zoom=None, origin=None))
    doc = yaml.safe_load(cal.read_text())
    doc["cameras"]["front"]["T_cam2body"][0][0] = 2.0  # not a rotation
    (tmp_path / "bad.yaml").write_text(yaml.safe_dump(doc))
    with pytest.raises(ConfigError, match="rigid"):
        load_vehicle_setup({"calibration": str(tmp_path / "bad.yaml"), "cameras": None, "origin": None,
                            "tiles": None}, conf)


def test_no_origin_and_no_geotiff_is_a_clear_error(tmp_path):
    cal = _calibration_yaml(tmp_path / "c.yaml", np.array([[500.0, 0, 320], [0, 500.0, 120], [0, 0, 1]]),
                            (640, 240))
    conf = load_service_config(vehicles={"car1": {"calibration": str(cal),
                                                  "tiles": "https://tiles.invalid/{z}/{x}/{y}.png"}})
    with pytest.raises(ConfigError, match="origin"):
        load_vehicle_setup(conf["vehicles"]["car1"], conf)



def test_the_readme_calibration_example_loads(tmp_path):
    """README "Your own vehicle": its car.yaml is a valid calibration (a forward camera 1.65 m up)."""
    import re

    readme = (Path(__file__).resolve().parents[2] / "README.md").read_text()
    block = re.search(r"`car.yaml`:\n\n```yaml\n(.*?)```", readme, re.S)
    assert block is not None, "README lost its car.yaml example"
    (tmp_path / "car.yaml").write_text(block.group(1))
    conf = load_service_config(vehicles={"car1": {"calibration": str(tmp_path / "car.yaml")}})
    setup = load_vehicle_setup(conf["vehicles"]["car1"], conf)
    assert setup.rig.size["front"] == (1242, 375)
    np.testing.assert_allclose(setup.rig.T_cam2body["front"], camera_extrinsics(0.0, 1.65).matrix().double(),
                               atol=1e-9)

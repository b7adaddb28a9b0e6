"""The service on real zenoh sessions (loopback router, multicast off, fresh port per test)."""

from __future__ import annotations

import json

import numpy as np
import pytest

from pureacl.app.doubles import OracleLocalizer
from service import protocol as P
from service.echo import PoseCollector, query_json
from service.replay import replay_drive

KEYS = P.Keys("pureacl/v1", "car1")


def _status(client, key=KEYS.status) -> dict:
    st = query_json(client, key, "status", timeout=5.0)
    assert st is not None, "status queryable did not answer"
    return st


def _counter(client, name: str) -> int | None:
    """car1's counter ``name`` for polling: None (poll again) when a status query goes unanswered, as one
    may under load while the service is busy with its first inputs."""
    st = query_json(client, KEYS.status, "status", timeout=5.0)
    return None if st is None else st["vehicles"]["car1"]["counters"].get(name)


def test_replay_produces_fused_poses_and_queryables(endpoint, client, drive1, make_conf, running):
    svc = running(make_conf(endpoint, drive1))
    with PoseCollector(client, vehicle="car1") as fused, PoseCollector(client, vehicle="car1",
                                                                       stream="pose/visual") as visual:
        stats = replay_drive(drive1, rate=0, session=client, lockstep=True, lockstep_timeout=30)
        assert stats.frames == 60
        assert fused.wait(30, timeout=20), f"only {len(fused.poses)} fused poses"
        st = _status(client)
        v = st["vehicles"]["car1"]
        assert fused.wait(v["latency_ms"]["n"], timeout=10)  # every published pose arrives
    assert st["health"] == "ok" and v["counters"]["frames"] == 60 and v["dropped_frames"] == 0
    assert v["counters"]["odom"] > 0 and v["counters"]["gps"] > 0
    assert v["latency_ms"]["n"] == len(fused.poses) and v["latency_ms"]["p95"] is not None
    stamps = [p["stamp"] for p in fused.poses]
    assert stamps == sorted(stamps) and len(set(stamps)) == len(stamps)
    p = fused.poses[-1]
    assert p["schema"] == P.SCHEMA_VERSION and np.asarray(p["cov"]).shape == (3, 3) and p["cov_frame"] == "map"
    assert abs(p["lat"] - svc.workers["car1"].proc.origin.lat) < 0.1
    assert visual.poses and all("accepted" in q and "quality" in q for q in visual.poses)
    traj = query_json(client, KEYS.trajectory, "trajectory")
    assert traj is not None and len(traj["poses"]) >= len(fused.poses)
    alive = [str(r.ok.key_expr) for r in client.liveliness().get("pureacl/v1/**", timeout=2.0) if r.ok]
    assert KEYS.alive in alive and "pureacl/v1/_service/svc-0/alive" in alive
    inst = _status(client, "pureacl/v1/_service/svc-0/status")
    assert "car1" in inst["vehicles"]


def _good_image(stamp: float, size=(64, 48), camera="front", encoding="png") -> bytes:
    rng = np.random.default_rng(0)
    return P.encode_image(stamp, camera, (rng.random((size[1], size[0], 3)) * 255).astype(np.uint8), encoding)


def _corrupt(payload: bytes) -> bytes:
    head, _, body = payload.partition(b"\n")
    return head + b"\n" + body[:40] + bytes(range(256)) * 4 + body[-12:]


BAD_INPUTS = [
    ("corrupt_png", "camera/front/image", lambda: _corrupt(_good_image(1.0)), "image_decode"),
    ("truncated_jpeg", "camera/front/image", lambda: _good_image(1.0, encoding="jpeg")[:-400], "image_decode"),
    ("wrong_size", "camera/front/image", lambda: _good_image(1.0, size=(32, 24)), "image_size"),
    ("raw_short", "camera/front/image", lambda: P.pack({"type": "image", "stamp": 1.0, "camera": "front",
                                                        "encoding": "rgb8", "width": 64, "height": 48}, b"\x01" * 99),
     "image_size"),
    ("encoding", "camera/front/image", lambda: P.pack({"type": "image", "stamp": 1.0, "camera": "front",
                                                       "encoding": "yuv422", "width": 64, "height": 48}, b"\x01"),
     "image_encoding"),
    ("gps_nan", "gps", lambda: b'{"schema":1,"type":"gps","stamp":1.0,"lat":NaN,"lon":11.0,"alt":0,'
                               b'"cov":[[1,0],[0,1]]}', "nonfinite"),
    ("gps_inf_cov", "gps", lambda: b'{"schema":1,"type":"gps","stamp":1.0,"lat":48.0,"lon":11.0,"alt":0,'
                                   b'"cov":[[Infinity,0],[0,1]]}', "nonfinite"),
    ("gps_range", "gps", lambda: P.encode_gps(1.0, 95.0, 11.0, 0.0, np.eye(2)), "gps_range"),
    ("wrong_schema", "odom", lambda: json.dumps({"schema": 99, "type": "odom", "stamp": 1.0}).encode(),
     "schema_version"),
    ("oversized", "odom", lambda: P.encode_odom(1.0, 1.0, 0.0, 0.1, 0.1) + b" " * 5000, "oversized"),
    ("unknown_camera", "camera/rear/image", lambda: _good_image(1.0, camera="rear"), "unknown_camera"),
    ("not_json", "gps", lambda: b"\xff\xfe garbage", "malformed"),
]


@pytest.mark.parametrize("name,tail,make,code", BAD_INPUTS, ids=[b[0] for b in BAD_INPUTS])
def test_bad_input_is_reported_and_service_keeps_running(name, tail, make, code, endpoint, client, drive1,
                                                         make_conf, running, errors, wait_until):
    running(make_conf(endpoint, drive1, limits={"max_payload_bytes": 4096 if name == "oversized" else 1 << 20}))
    pub = client.declare_publisher(f"{KEYS.base}/{tail}")
    try:  # publish only once the service's subscriber is routed to this client (a fresh service may not be yet)
        assert wait_until(lambda: pub.matching_status.matching, 20), "the service never subscribed"
        pub.put(make())
    finally:
        pub.undeclare()
    err = errors.wait_code(code)
    assert err is not None, f"no {code} error; got {[e['code'] for e in errors.errors]}"
    assert err["vehicle"] == "car1" and err["message"] and err["key"].endswith(tail)
    # still serving: a good odometry reading is accepted afterwards and counted
    client.put(KEYS.odom, P.encode_odom(50.0, 1.0, 0.0, 0.1, 0.1))
    st = _status(client)
    assert st["vehicles"]["car1"]["errors"].get(code, 0) >= 1 or st["errors"].get(code, 0) >= 1
    assert st["health"] == "ok"


def test_stamps_backwards_future_and_unknown_vehicle(endpoint, client, drive1, make_conf, running, errors,
                                                     wait_until):
    running(make_conf(endpoint, drive1))
    client.put(KEYS.odom, P.encode_odom(100.0, 1.0, 0.0, 0.1, 0.1))
    assert wait_until(lambda: _counter(client, "odom") == 1)
    client.put(KEYS.odom, P.encode_odom(99.0, 1.0, 0.0, 0.1, 0.1))
    assert errors.wait_code("stamp_backwards") is not None
    client.put(KEYS.gps, P.encode_gps(100.0 + 1e6, 48.1, 11.5, 0.0, np.eye(2)))
    assert errors.wait_code("stamp_future") is not None
    client.put("pureacl/v1/truck9/odom", P.encode_odom(1.0, 1.0, 0.0, 0.1, 0.1))
    err = errors.wait_code("unknown_vehicle")
    assert err is not None and err["vehicle"] == "truck9"
    st = _status(client)
    assert st["errors"]["unknown_vehicle"] == 1 and st["vehicles"]["car1"]["counters"]["odom"] == 1


def test_map_coverage_error_is_clear(endpoint, client, drive1, make_conf, running, errors):
    class OffMap(OracleLocalizer):
        def localize(self, images, T_init, stamp, prior_cov=None):
            raise P.BadInput("map_coverage", f"satellite map does not cover ENU ({T_init[0]:.1f}, {T_init[1]:.1f})")

    running(make_conf(endpoint, drive1), localizer_factory=lambda n, s, c: OffMap(s.drive_dir))
    with PoseCollector(client, vehicle="car1"):
        replay_drive(drive1, rate=0, session=client, max_frames=40, lockstep=True, lockstep_timeout=20)
    err = errors.wait_code("map_coverage")
    assert err is not None and "does not cover" in err["message"]
    assert _status(client)["health"] == "ok"


def test_overload_drops_frames_and_stays_current(endpoint, client, drive1, make_conf, running, wait_until):
    """Frames at ~2x the processing rate: drops are counted, latency stays bounded, output stays current."""
    delay = 0.05
    running(make_conf(endpoint, drive1), localizer_factory=lambda n, s, c: OracleLocalizer(s.drive_dir,
                                                                                           delay_s=delay))
    with PoseCollector(client, vehicle="car1") as fused:
        stats = replay_drive(drive1, rate=4.0, session=client)  # 40 Hz frames vs ~20 Hz processing
        last = max(stats.publish_times)
        assert fused.wait_for(lambda ps: ps and ps[-1]["stamp"] >= last - 0.25, timeout=10)

    def accounted() -> bool:
        v = _status(client)["vehicles"]["car1"]
        return v["counters"]["frames"] + v["dropped_frames"] == stats.frames

    assert wait_until(accounted), "every frame is either processed or counted as dropped"
    v = _status(client)["vehicles"]["car1"]
    assert v["dropped_frames"] > 0
    assert v["latency_ms"]["p95"] < 1e3 * 0.6  # bounded: an unbounded backlog would reach ~1.5 s here


def test_two_cameras_sets_grouped_within_tolerance(endpoint, client, drive4, make_conf, running):
    running(make_conf(endpoint, drive4, sync={"camera_tolerance_s": 0.01}))
    with PoseCollector(client, vehicle="car1") as fused:
        replay_drive(drive4, rate=0, session=client, lockstep=True, lockstep_timeout=20)
    v = _status(client)["vehicles"]["car1"]
    assert v["counters"]["frames"] == 30 and v["dropped_frames"] == 0 and fused.poses


def test_vehicles_shard_across_instances(endpoint, client, drive1, make_conf, running, errors):
    a = running(make_conf(endpoint, drive1, vehicles=("car1",), shard=["car1"], instance="a"))
    b = running(make_conf(endpoint, drive1, vehicles=("car2",), shard=["car2"], instance="b"))
    with PoseCollector(client, vehicle="*") as fused:
        for v in ("car1", "car2"):
            replay_drive(drive1, rate=0, session=client, vehicle=v, max_frames=40, lockstep=True, lockstep_timeout=20)
        assert fused.wait_for(lambda ps: {p["vehicle"] for p in ps} == {"car1", "car2"}, timeout=10)
    assert a.workers.keys() == {"car1"} and b.workers.keys() == {"car2"}
    assert not any(e["code"] == "unknown_vehicle" for e in errors.errors)
    for inst, v in (("a", "car1"), ("b", "car2")):
        st = _status(client, f"pureacl/v1/_service/{inst}/status")
        assert st["vehicles"][v]["counters"]["frames"] == 40


def test_ros2_topics_in_and_pose_out(endpoint, client, drive1, make_conf, running, wait_until):
    """rmw_zenoh-style inputs (CDR on ROS key expressions) drive the service; poses go out as ROS messages."""
    import threading

    from service import ros2
    from service.drive_events import events

    topics = {"images": {"front": "/car1/front/image_raw"}, "gps": "/car1/fix", "odom": "/car1/odom",
              "pose": "/car1/pose"}
    running(make_conf(endpoint, drive1, ros2={"enabled": True, "domain": 7, "topics": {"car1": topics}}))
    got, done = [], threading.Event()

    def on_pose(sample):
        got.append((ros2.cdr_to_pose(sample.payload.to_bytes()), ros2.Attachment.decode(sample.attachment.to_bytes())))
        done.set()

    sub = client.declare_subscriber(ros2.topic_key(7, "/car1/pose", ros2.POSE_COV), on_pose)
    try:
        import cv2

        # publish only once the service's ROS subscribers are matched: nothing sent before is lost
        keys = [ros2.topic_key(7, topics["odom"], ros2.ODOMETRY), ros2.topic_key(7, topics["gps"], ros2.NAVSATFIX),
                ros2.topic_key(7, topics["images"]["front"], ros2.IMAGE)]
        pubs = {k: client.declare_publisher(k) for k in keys}
        assert wait_until(lambda: all(p.matching_status.matching for p in pubs.values()), 20), \
            "the service never subscribed to its ROS 2 topics"
        n_gps, odo, last = 0, np.zeros(3), None  # nav_msgs/Odometry carries the dead-reckoned pose (fused)
        for ev in events(drive1):
            d = ev.data
            n_gps += ev.kind == "gps"
            if ev.kind == "odom":
                if last is not None:
                    dt = ev.stamp - last[0]
                    odo = odo + [last[1] * dt * np.cos(odo[2]), last[1] * dt * np.sin(odo[2]), last[2] * dt]
                last = (ev.stamp, d["v"], d["yaw_rate"])
                key = ros2.topic_key(7, topics["odom"], ros2.ODOMETRY)
                buf = ros2.odometry_to_cdr(ev.stamp, "odom", "base_link", *odo, d["v"], d["yaw_rate"],
                                           d["var_v"], d["var_yaw_rate"])
            elif ev.kind == "gps":
                key = ros2.topic_key(7, topics["gps"], ros2.NAVSATFIX)
                cov = np.array([[d["cov_ee"], d["cov_en"]], [d["cov_en"], d["cov_nn"]]])
                buf = ros2.navsatfix_to_cdr(ev.stamp, "gps", d["lat"], d["lon"], d["alt"], cov)
            else:
                key = ros2.topic_key(7, topics["images"]["front"], ros2.IMAGE)
                rgb = cv2.cvtColor(cv2.imread(str(d["images"]["front"])), cv2.COLOR_BGR2RGB)
                buf = ros2.image_to_cdr(ev.stamp, "front_optical", rgb)
            pubs[key].put(buf, attachment=ros2.Attachment(1, 0, bytes(16)).encode())
            if ev.kind not in ("odom", "gps") and n_gps and done.wait(0.1):
                break  # paced by an event wait: the pose subscriber's declaration has time to reach the service
        assert done.wait(20), "no PoseWithCovarianceStamped from ROS 2 inputs"
    finally:
        sub.undeclare()
    (stamp, frame, x, y, yaw, cov), att = got[-1]
    assert frame == "map" and np.all(np.linalg.eigvalsh(cov) > 0) and att.sequence_number >= 1
    assert wait_until(lambda: (_counter(client, "gps") or 0) > 0)
    st = _status(client)["vehicles"]["car1"]
    assert st["counters"]["odom"] > 0 and st["counters"]["frames"] > 0


def test_calibration_message_updates_the_rig(endpoint, client, drive1, make_conf, running, errors, wait_until):
    svc = running(make_conf(endpoint, drive1))
    K = np.array([[16.0, 0, 15.5], [0, 16.0, 11.5], [0, 0, 1]])
    client.put(f"{KEYS.base}/camera/front/calibration", P.encode_calibration("front", K, 32, 24, np.eye(4)))
    client.put(f"{KEYS.base}/camera/rear/calibration", P.encode_calibration("rear", K, 32, 24, np.eye(4)))
    assert errors.wait_code("unknown_camera") is not None
    assert wait_until(lambda: svc.workers["car1"].rig.size["front"] == (32, 24))
    assert np.allclose(svc.workers["car1"].rig.K["front"], K)
    client.put(KEYS.image("front"), _good_image(5.0, size=(64, 48)))  # the old size is now wrong
    assert errors.wait_code("image_size") is not None

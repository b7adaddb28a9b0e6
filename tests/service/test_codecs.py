"""Wire protocol, ROS 2 codec, buffers and journal: round trips, published formats, fuzzing."""

from __future__ import annotations

import math

import cv2
import numpy as np
import pytest
import zenoh.ext as zext
from hypothesis import HealthCheck, given, settings
from hypothesis import strategies as st

from pureacl.geometry.covariance import cov_body_to_map, cov_map_to_body
from service import protocol as P
from service import ros2
from service.buffers import CameraSetAssembler, Frame, Ring
from service.journal import Journal

LIM = P.Limits(max_payload_bytes=1 << 20, max_image_side=512)
FUZZ = settings(max_examples=150, deadline=None, suppress_health_check=[HealthCheck.too_slow])


def _img(w=40, h=30, seed=0):
    """A smooth random image (JPEG-friendly)."""
    small = np.random.default_rng(seed).random((3, 4, 3)).astype(np.float32) * 255
    return cv2.resize(small, (w, h), interpolation=cv2.INTER_LINEAR).astype(np.uint8)


# protocol -----------------------------------------------------------------------------------
@pytest.mark.parametrize("encoding", ["png", "rgb8", "jpeg"])
def test_image_round_trip(encoding):
    img = _img()
    m = P.decode_image(P.encode_image(12.5, "front", img, encoding), LIM)
    assert m.stamp == 12.5 and m.camera == "front" and m.image.shape == img.shape
    err = np.abs(m.image.astype(int) - img).mean()
    assert err == 0 if encoding != "jpeg" else err < 3


def test_bgr_and_mono_raw_images_become_rgb():
    img = _img(8, 6)
    bgr = P.pack({"type": "image", "stamp": 1.0, "camera": "c", "encoding": "bgr8", "width": 8, "height": 6},
                 img[..., ::-1].tobytes())
    assert np.array_equal(P.decode_image(bgr, LIM).image, img)
    mono = P.pack({"type": "image", "stamp": 1.0, "camera": "c", "encoding": "mono8", "width": 8, "height": 6},
                  img[..., 0].tobytes())
    assert np.array_equal(P.decode_image(mono, LIM).image[..., 2], img[..., 0])


def test_gps_odom_calibration_round_trip():
    g = P.decode_gps(P.encode_gps(3.0, 48.1, 11.5, 520.0, [[4.0, 0.5], [0.5, 9.0]]), LIM)
    assert (g.lat, g.lon, g.alt) == (48.1, 11.5, 520.0) and g.cov_en[1, 1] == 9.0
    o = P.decode_odom(P.encode_odom(3.0, 5.0, 0.1, 0.01, 0.001), LIM)
    assert (o.v, o.yaw_rate, o.var_v, o.var_yaw_rate) == (5.0, 0.1, 0.01, 0.001)
    c = P.decode_calibration(P.encode_calibration("front", np.diag([100.0, 100, 1]), 64, 48, np.eye(4)), LIM)
    assert c.width == 64 and c.K[0, 0] == 100.0


@pytest.mark.parametrize("payload,code", [
    (P.encode_gps(1.0, 48.0, 181.0, 0.0, np.eye(2)), "gps_range"),
    (P.encode_gps(1.0, 48.0, 11.0, 1e6, np.eye(2)), "gps_range"),
    (P.encode_gps(1.0, 48.0, 11.0, 0.0, [[1.0, 2.0], [2.0, 1.0]]), "malformed"),  # not positive definite
    (b'{"schema":1,"type":"gps","stamp":Infinity,"lat":1,"lon":1,"alt":0,"cov":[[1,0],[0,1]]}', "nonfinite"),
    (b'{"schema":2,"type":"gps"}', "schema_version"),
    (b'{"type":"gps"}', "schema_version"),
    (b'[1,2]', "malformed"),
    (P.encode_odom(1.0, 1.0, 0.0, 0.0, 0.1), "malformed"),
])
def test_gps_odom_rejections(payload, code):
    decode = P.decode_gps if b'"gps"' in payload else P.decode_odom
    with pytest.raises(P.BadInput) as e:
        decode(payload, LIM)
    assert e.value.code == code and e.value.message


def test_oversized_and_wrong_type():
    with pytest.raises(P.BadInput, match="oversized"):
        P.decode_odom(P.encode_odom(1.0, 1.0, 0.0, 0.1, 0.1), P.Limits(max_payload_bytes=10))
    with pytest.raises(P.BadInput, match="expected type"):
        P.decode_odom(P.encode_gps(1.0, 1.0, 1.0, 0.0, np.eye(2)), LIM)


def test_parse_key():
    assert P.parse_key("p/v1", "p/v1/car1/camera/FL/image") == ("car1", "image", "FL")
    assert P.parse_key("p/v1", "p/v1/car1/gps") == ("car1", "gps", None)
    for bad in ("p/v1/car1/lidar", "q/car1/gps", "p/v1/car1/camera/FL/depth"):
        with pytest.raises(P.BadInput):
            P.parse_key("p/v1", bad)


def _fuzz_decoder(decode, data: bytes) -> None:
    try:
        decode(data, LIM)
    except P.BadInput as e:
        assert e.code in P.ERROR_CODES


@FUZZ
@given(st.binary(max_size=2000))
def test_fuzz_decoders_random_bytes(data):
    for decode in (P.decode_image, P.decode_gps, P.decode_odom, P.decode_calibration):
        _fuzz_decoder(decode, data)


json_values = st.recursive(st.none() | st.booleans() | st.floats(allow_nan=True) | st.integers() | st.text(max_size=8),
                           lambda c: st.lists(c, max_size=4) | st.dictionaries(st.text(max_size=6), c, max_size=4),
                           max_leaves=12)


@FUZZ
@given(st.sampled_from(["image", "gps", "odom", "calibration"]),
       st.dictionaries(st.sampled_from(["stamp", "lat", "lon", "alt", "cov", "v", "yaw_rate", "var_v", "var_yaw_rate",
                                        "camera", "encoding", "width", "height", "K", "T_cam2body"]), json_values),
       st.binary(max_size=300))
def test_fuzz_decoders_structured_headers(kind, fields, body):
    """Well-framed messages with arbitrary field values: only BadInput, never another exception."""
    import json

    head = json.dumps({"schema": 1, "type": kind, **fields}).encode()
    decode = {"image": P.decode_image, "gps": P.decode_gps, "odom": P.decode_odom,
              "calibration": P.decode_calibration}[kind]
    _fuzz_decoder(decode, head + b"\n" + body)


@FUZZ
@given(st.integers(0, 3000), st.binary(min_size=1, max_size=64))
def test_fuzz_image_body_corruption(cut, noise):
    """Truncated or overwritten PNG/JPEG bodies are rejected with BadInput (or decode to the right size)."""
    for enc in ("png", "jpeg"):
        payload = P.encode_image(1.0, "c", _img(), enc)
        head, _, body = payload.partition(b"\n")
        corrupted = head + b"\n" + body[:cut] + noise + body[cut + len(noise):]
        try:
            m = P.decode_image(corrupted, LIM)
            assert m.image.shape == (30, 40, 3)
        except P.BadInput as e:
            assert e.code in ("image_decode", "image_size")


@FUZZ
@given(st.text(max_size=60))
def test_fuzz_parse_key(key):
    try:
        vehicle, stream, _ = P.parse_key("pureacl/v1", key)
        assert stream in ("image", "calibration", "gps", "odom") and vehicle
    except P.BadInput as e:
        assert e.code == "malformed"


# ROS 2 --------------------------------------------------------------------------------------
# RIHS01 hashes as published by ROS 2 Jazzy (`ros2 topic info -v`, rosidl golden-hash tests)
PUBLISHED_HASHES = {
    "sensor_msgs/msg/Image": "RIHS01_d31d41a9a4c4bc8eae9be757b0beed306564f7526c88ea6a4588fb9582527d47",
    "sensor_msgs/msg/NavSatFix": "RIHS01_62223ab3fe210a15976021da7afddc9e200dc9ec75231c1b6a557fc598a65404",
    "nav_msgs/msg/Odometry": "RIHS01_3cc97dc7fb7502f8714462c526d369e35b603cfc34d946e3f2eda2766dfec6e0",
    "geometry_msgs/msg/PoseWithCovarianceStamped":
        "RIHS01_26432f9803e43727d3c8f668d1fdb3c630f548af631e2f4e31382371bfea3b6e",
    "std_msgs/msg/String": "RIHS01_df668c740482bbd48fb39d76a70dfd4bd59db1288021743503259e948f6b1a18",
}


@pytest.mark.parametrize("msgtype", list(PUBLISHED_HASHES))
def test_type_hash_matches_published(msgtype):
    assert ros2.type_hash(msgtype) == PUBLISHED_HASHES[msgtype]


def test_topic_key_expression_format():
    # rmw_zenoh design doc example: 0/chatter/std_msgs::msg::dds_::String_/RIHS01_df66...
    assert ros2.topic_key(0, "/chatter", "std_msgs/msg/String") == \
        "0/chatter/std_msgs::msg::dds_::String_/" + PUBLISHED_HASHES["std_msgs/msg/String"]
    assert ros2.topic_key(3, "/robot1/odom", ros2.ODOMETRY) == \
        "3/robot1/odom/nav_msgs::msg::dds_::Odometry_/" + PUBLISHED_HASHES[ros2.ODOMETRY]


def test_attachment_matches_zenoh_ext_serializer():
    gid = bytes(range(16))
    a = ros2.Attachment(42, 1_700_000_000_123_456_789, gid)
    ref = zext.z_serialize(("sequence_number", zext.Int64(42), "source_timestamp",
                            zext.Int64(1_700_000_000_123_456_789), "source_gid", gid)).to_bytes()
    assert a.encode() == ref
    assert ros2.Attachment.decode(ref) == a
    with pytest.raises(P.BadInput):
        ros2.Attachment.decode(ref[:-3])


def test_attachment_decoder_survives_a_forged_length():
    """zenoh.ext.z_deserialize aborts the process on this (a petabyte allocation); ours says malformed."""
    forged = b"\x0fsequence_number" + bytes(8) + b"\x10source_timestamp" + bytes(8) + b"\x0asource_gid" + \
        b"\xff\xff\xff\xff\xff\xff\xff\x7f"
    with pytest.raises(P.BadInput, match="16 bytes"):
        ros2.Attachment.decode(forged)
    with pytest.raises(P.BadInput):
        ros2.Attachment.decode(b"\xff\xff\xff\xff\xff\xff\xff\x7f" + b"x" * 8)


def test_error_codes_are_the_wire_strings():
    assert P.ERROR_CODES == ("oversized", "schema_version", "malformed", "image_decode", "image_size",
                             "image_encoding", "gps_range", "nonfinite", "stamp_backwards", "stamp_future",
                             "unknown_camera", "unknown_vehicle", "map_coverage", "internal")
    body = P.decode_json(P.encode_error("car1", P.ErrorCode.MAP_COVERAGE, "off the map", "k"), "error")
    assert body["code"] == "map_coverage" and type(body["code"]) is str
    with pytest.raises(ValueError):
        P.BadInput("no_such_code", "codes are an enum")
    assert isinstance(P.InternalError("x"), P.ServiceError) and not isinstance(P.InternalError("x"), P.BadInput)


def test_ros_gps_and_odometry_are_validated_like_wire_messages():
    """The service passes ROS fields to the validators directly: same message, same rejections."""
    cov = np.array([[4.0, 0.5], [0.5, 9.0]])
    fix = ros2.cdr_to_navsatfix(ros2.navsatfix_to_cdr(12.5, "gps", 49.0, 8.4, 115.0, cov))
    direct = P.gps_from_fields({"stamp": fix[0], "lat": fix[1], "lon": fix[2], "alt": fix[3], "cov": fix[4].tolist()})
    wire = P.decode_gps(P.encode_gps(*fix), LIM)
    assert direct.stamp == wire.stamp and (direct.lat, direct.lon, direct.alt) == (wire.lat, wire.lon, wire.alt)
    assert np.array_equal(direct.cov_en, wire.cov_en)
    with pytest.raises(P.BadInput) as e:
        P.gps_from_fields({"stamp": 1.0, "lat": 91.0, "lon": 8.4, "alt": 0.0, "cov": cov.tolist()})
    assert e.value.code == "gps_range"
    with pytest.raises(P.BadInput) as e:
        P.odom_from_fields({"stamp": 1.0, "v": math.nan, "yaw_rate": 0.0, "var_v": 0.1, "var_yaw_rate": 0.1})
    assert e.value.code == "nonfinite"
    pose = P.odom_from_fields({"form": "pose", "stamp": 2.0, "x": 1.0, "y": 2.0, "yaw": 0.3})
    assert isinstance(pose, P.OdomPoseMsg) and pose.pose.tolist() == [1.0, 2.0, 0.3]


@FUZZ
@given(st.binary(max_size=120))
def test_fuzz_ros_decoders(data):
    for decode in (ros2.cdr_to_image, ros2.cdr_to_navsatfix, ros2.cdr_to_odometry, ros2.cdr_to_pose,
                   ros2.Attachment.decode):
        try:
            decode(data)
        except P.BadInput:
            pass


def test_ros_round_trips():
    img = _img(7, 5)
    stamp, frame, out = ros2.cdr_to_image(ros2.image_to_cdr(1.25, "front", img))
    assert stamp == 1.25 and frame == "front" and np.array_equal(out, img)
    cov = np.array([[4.0, 1.0], [1.0, 9.0]])
    s, lat, lon, alt, c = ros2.cdr_to_navsatfix(ros2.navsatfix_to_cdr(2.5, "gps", 48.1, 11.5, 500.0, cov))
    assert (s, lat, lon, alt) == (2.5, 48.1, 11.5, 500.0) and np.array_equal(c, cov)
    o = ros2.cdr_to_odometry(ros2.odometry_to_cdr(3.0, "odom", "base_link", 1.0, 2.0, 0.5, 7.0, 0.1, 0.01, 0.001))
    assert o["v"] == 7.0 and o["yaw_rate"] == 0.1 and o["var_v"] == 0.01 and math.isclose(o["yaw"], 0.5)
    cw = np.array([[0.5, 0.1, 0.01], [0.1, 0.3, 0.02], [0.01, 0.02, 0.004]])
    s, frame, x, y, yaw, c3 = ros2.cdr_to_pose(ros2.pose_to_cdr(4.0, "map", 1.0, -2.0, -2.0, cw))
    assert (s, frame, x, y) == (4.0, "map", 1.0, -2.0) and math.isclose(yaw, -2.0) and np.allclose(c3, cw)


def test_covariance_body_to_map_matches_sampling():
    yaw = 0.7
    cov_body = np.array([[0.04, 0.01, 0.002], [0.01, 0.25, 0.003], [0.002, 0.003, 0.001]])
    cw = cov_body_to_map(cov_body, yaw)
    assert np.allclose(cov_map_to_body(cw, yaw), cov_body)
    # Monte Carlo: perturb on the right (body frame), measure the spread in world axes
    rng = np.random.default_rng(0)
    xi = rng.multivariate_normal(np.zeros(3), cov_body * 1e-4, 100_000)
    c, s = math.cos(yaw), math.sin(yaw)
    d_world = np.stack([c * xi[:, 0] - s * xi[:, 1], s * xi[:, 0] + c * xi[:, 1], xi[:, 2]], 1)
    assert np.allclose(np.cov(d_world.T) * 1e4, cw, atol=2e-3)


# buffers and journal -------------------------------------------------------------------------
def test_ring_keeps_newest_and_counts_drops():
    r = Ring(2)
    for i in range(5):
        r.push(i)
    assert r.drain() == [3, 4] and r.dropped == 3 and len(r) == 0


def test_camera_sets_grouped_by_stamp_within_tolerance():
    a = CameraSetAssembler(["A", "B"], tolerance=0.01, keep=4)
    for cam, t in (("A", 1.0), ("B", 1.004), ("A", 1.1), ("B", 1.2), ("A", 1.2005)):
        a.add(Frame(cam, t, None, 0.0))
    stamp, chosen = a.newest()
    assert stamp == 1.2005 and chosen["B"].stamp == 1.2
    a.take(stamp, chosen)
    assert a.waiting() == 0 and a.dropped == 3  # A@1.0, B@1.004 and A@1.1 are stale
    a.add(Frame("A", 2.0, None, 0.0))
    a.add(Frame("B", 2.05, None, 0.0))
    assert a.newest() is None  # 50 ms apart: no set


def test_journal_records_and_suppresses_duplicate_stamps(tmp_path):
    j = Journal(tmp_path / "j.sqlite")
    j.append("car1", {"type": "odom", "stamp": 1.0, "v": 1.0}, {"type": "frame", "stamp": 1.1, "key": 0})
    j.append("car2", {"type": "gps", "stamp": 1.0})
    assert j.record_pose("car1", "fused", 1.1, {"x": 1}) and not j.record_pose("car1", "fused", 1.1, {"x": 2})
    j.close()
    j = Journal(tmp_path / "j.sqlite")
    assert [r["type"] for r in j.measurements("car1")] == ["odom", "frame"]
    assert j.published_stamps("car1", "fused") == [1.1] and sorted(j.vehicles()) == ["car1", "car2"]
    assert j.published("car1", "fused") == [{"x": 1}] and j.published("car2", "fused") == []
    j.close()

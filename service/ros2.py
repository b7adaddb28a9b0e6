"""ROS 2 codec for rmw_zenoh interoperability (CDR via ``rosbags``, no ROS install needed).

rmw_zenoh (Jazzy and later) publishes a topic ``/ns/name`` of type ``pkg/msg/Type`` on the key
``<domain>/ns/name/pkg::msg::dds_::Type_/RIHS01_<sha256 hex>`` (one leading and trailing ``/``
stripped from the name) and attaches to every sample the zenoh-ext serialisation of
``("sequence_number", int64, "source_timestamp", int64, "source_gid", bytes[16])``: strings
and byte buffers are LEB128-length-prefixed, integers little-endian (:class:`Attachment`).

Covariances: ROS ``PoseWithCovarianceStamped`` holds a 6x6 covariance of (x, y, z, rot_x,
rot_y, rot_z) in the **world** (header) frame, while GTSAM's ``Pose2`` marginals are in the
**body** tangent frame; :mod:`pureacl.geometry.covariance` converts. Fusion outputs are already in
map axes (``docs/CONTRACTS.md``), so the service publishes them unchanged.
"""

from __future__ import annotations

import math
import struct
from dataclasses import dataclass
from functools import lru_cache

import numpy as np
from rosbags.serde import SerdeError
from rosbags.typesys import Stores, get_typestore
from zenoh.ext import Int64, z_serialize

from .protocol import BadInput, ErrorCode

IMAGE = "sensor_msgs/msg/Image"
NAVSATFIX = "sensor_msgs/msg/NavSatFix"
ODOMETRY = "nav_msgs/msg/Odometry"
POSE_COV = "geometry_msgs/msg/PoseWithCovarianceStamped"
MSG_TYPES = (IMAGE, NAVSATFIX, ODOMETRY, POSE_COV)
GID_SIZE = 16
UNOBSERVED_VARIANCE = 1e6  # z, roll and pitch of planar poses


@lru_cache(maxsize=1)
def typestore():
    """The ROS 2 Jazzy type store (built once; per-type first use is slow, see :func:`warm_up`)."""
    return get_typestore(Stores.ROS2_JAZZY)


def warm_up() -> None:
    """Serialise and parse one message of each type so that the first real call is fast."""
    cdr_to_image(image_to_cdr(0.0, "cam", np.zeros((2, 2, 3), np.uint8)))
    cdr_to_navsatfix(navsatfix_to_cdr(0.0, "gps", 0.0, 0.0, 0.0, np.eye(2)))
    cdr_to_odometry(odometry_to_cdr(0.0, "map", "base_link", 0.0, 0.0, 0.0, 1.0, 0.0, 0.1, 0.1))
    cdr_to_pose(pose_to_cdr(0.0, "map", 0.0, 0.0, 0.0, np.eye(3)))
    for msgtype in MSG_TYPES:
        type_hash(msgtype)


def dds_type_name(msgtype: str) -> str:
    """``sensor_msgs/msg/Image`` -> ``sensor_msgs::msg::dds_::Image_``."""
    pkg, kind, name = msgtype.split("/")
    return f"{pkg}::{kind}::dds_::{name}_"


def type_hash(msgtype: str) -> str:
    """RIHS01 type hash (``RIHS01_`` + 64 lowercase hex digits)."""
    return typestore().hash_rihs01(msgtype)


def topic_key(domain: int, topic: str, msgtype: str) -> str:
    """rmw_zenoh key expression of a ROS 2 topic."""
    name = topic[1:] if topic.startswith("/") else topic
    name = name[:-1] if name.endswith("/") else name
    return f"{domain}/{name}/{dds_type_name(msgtype)}/{type_hash(msgtype)}"


# graph discovery (rmw_zenoh liveliness tokens) ------------------------------------------------
QOS_DEFAULT = "::,10:,:,:,,"  # reliable, volatile, keep-last 10 (only values that differ from rmw_zenoh's are written)
QOS_BEST_EFFORT = "2::,10:,:,:,,"  # best effort: matches reliable and best-effort publishers alike


def mangle(name: str) -> str:
    """rmw_zenoh's name mangling: every ``/`` becomes ``%`` (so an empty namespace ``/`` is ``%``)."""
    return name.replace("/", "%")


def liveliness_key(domain: int, zid: str, nid: int, eid: int, kind: str, node: str, namespace: str = "/",
                   enclave: str = "/", topic: str | None = None, msgtype: str | None = None,
                   qos: str = QOS_DEFAULT) -> str:
    """rmw_zenoh (Jazzy) liveliness token of a node (``NN``), publisher (``MP``) or subscription (``MS``):

    ``@ros2_lv/<domain>/<zid>/<nid>/<eid>/<kind>/<enclave>/<namespace>/<node>[/<topic>/<type>/<hash>/<qos>]``
    """
    if kind not in ("NN", "MP", "MS"):
        raise ValueError(f"entity kind {kind!r}: NN, MP or MS")
    parts = ["@ros2_lv", str(domain), zid, str(nid), str(eid), kind, mangle(enclave), mangle(namespace), mangle(node)]
    if kind != "NN":
        if topic is None or msgtype is None:
            raise ValueError("a publisher or subscription token needs its topic and type")
        parts += [mangle(topic if topic.startswith("/") else "/" + topic), dds_type_name(msgtype), type_hash(msgtype),
                  qos]
    return "/".join(parts)


def node_name(instance: str) -> str:
    """A valid ROS 2 node name for a service instance (letters, digits and underscores)."""
    return "pureacl_" + "".join(c if c.isalnum() else "_" for c in instance)


# attachment ---------------------------------------------------------------------------------
def _read_leb128(buf: bytes, i: int) -> tuple[int, int]:
    n = shift = 0
    while True:
        if i >= len(buf) or shift > 63:
            raise BadInput(ErrorCode.MALFORMED, "truncated rmw_zenoh attachment")
        b = buf[i]
        n |= (b & 0x7F) << shift
        i, shift = i + 1, shift + 7
        if not b & 0x80:
            return n, i


@dataclass(frozen=True)
class Attachment:
    """rmw_zenoh per-sample attachment."""

    sequence_number: int
    source_timestamp: int  # nanoseconds
    source_gid: bytes  # 16 bytes

    def encode(self) -> bytes:
        return z_serialize(("sequence_number", Int64(self.sequence_number), "source_timestamp",
                            Int64(self.source_timestamp), "source_gid", bytes(self.source_gid))).to_bytes()

    @classmethod
    def decode(cls, buf: bytes) -> Attachment:
        """Bounds-checked by hand: ``zenoh.ext.z_deserialize`` aborts the whole process (a Rust allocation
        failure, not an exception) on a length prefix of petabytes, so it must never see untrusted bytes."""
        buf, i, values = bytes(buf), 0, []
        for key in ("sequence_number", "source_timestamp", "source_gid"):
            n, i = _read_leb128(buf, i)
            if buf[i:i + n] != key.encode():
                raise BadInput(ErrorCode.MALFORMED, f"rmw_zenoh attachment lacks {key!r}")
            i += n
            if key == "source_gid":
                n, i = _read_leb128(buf, i)
                if n != GID_SIZE or i + n > len(buf):
                    raise BadInput(ErrorCode.MALFORMED, "rmw_zenoh attachment gid must have 16 bytes")
                values.append(buf[i:i + n])
            else:
                if i + 8 > len(buf):
                    raise BadInput(ErrorCode.MALFORMED, "truncated rmw_zenoh attachment")
                values.append(struct.unpack_from("<q", buf, i)[0])
                i += 8
        return cls(*values)


# stamps and frames --------------------------------------------------------------------------
def _time(stamp: float):
    sec = math.floor(stamp)
    nsec = min(int(round((stamp - sec) * 1e9)), 999_999_999)
    return typestore().types["builtin_interfaces/msg/Time"](sec=int(sec), nanosec=nsec)


def _header(stamp: float, frame_id: str):
    return typestore().types["std_msgs/msg/Header"](stamp=_time(stamp), frame_id=frame_id)


def _stamp(header) -> float:
    return header.stamp.sec + header.stamp.nanosec * 1e-9


def _planar_to_6x6(cov3: np.ndarray) -> np.ndarray:
    idx = [0, 1, 5]
    cov6 = np.diag([0.0, 0.0, UNOBSERVED_VARIANCE, UNOBSERVED_VARIANCE, UNOBSERVED_VARIANCE, 0.0])
    cov6[np.ix_(idx, idx)] = cov3
    return cov6


def _quat_yaw(yaw: float):
    return typestore().types["geometry_msgs/msg/Quaternion"](x=0.0, y=0.0, z=math.sin(yaw / 2), w=math.cos(yaw / 2))


def _yaw_of(q) -> float:
    return math.atan2(2 * (q.w * q.z + q.x * q.y), 1 - 2 * (q.y * q.y + q.z * q.z))


def _ser(msg, msgtype: str) -> bytes:
    return bytes(typestore().serialize_cdr(msg, msgtype))


def _deser(buf: bytes, msgtype: str):
    try:
        return typestore().deserialize_cdr(bytes(buf), msgtype)
    except SerdeError as e:  # rosbags wraps every failure to parse CDR in it
        raise BadInput(ErrorCode.MALFORMED, f"bad CDR for {msgtype}: {e}") from None


# messages -----------------------------------------------------------------------------------
def image_to_cdr(stamp: float, frame_id: str, rgb: np.ndarray) -> bytes:
    """uint8 [H, W, 3] RGB -> CDR ``sensor_msgs/Image`` (rgb8)."""
    h, w = rgb.shape[:2]
    msg = typestore().types[IMAGE](header=_header(stamp, frame_id), height=h, width=w, encoding="rgb8",
                                   is_bigendian=0, step=3 * w, data=np.ascontiguousarray(rgb, np.uint8).reshape(-1))
    return _ser(msg, IMAGE)


def cdr_to_image(buf: bytes) -> tuple[float, str, np.ndarray]:
    """CDR ``sensor_msgs/Image`` (rgb8, bgr8, mono8) -> (stamp, frame_id, uint8 [H, W, 3] RGB)."""
    m = _deser(buf, IMAGE)
    channels = {"rgb8": 3, "bgr8": 3, "mono8": 1}.get(m.encoding)
    if channels is None:
        raise BadInput(ErrorCode.IMAGE_ENCODING, f"ROS image encoding {m.encoding!r} unsupported (rgb8, bgr8, mono8)")
    if m.step < m.width * channels or len(m.data) != m.step * m.height or m.width == 0 or m.height == 0:
        raise BadInput(ErrorCode.IMAGE_SIZE, f"ROS image {m.width}x{m.height} step {m.step} has {len(m.data)} bytes")
    a = np.asarray(m.data, np.uint8).reshape(m.height, m.step)[:, :m.width * channels].reshape(m.height, m.width, -1)
    a = np.repeat(a, 3, axis=2) if channels == 1 else (a[..., ::-1] if m.encoding == "bgr8" else a)
    return _stamp(m.header), m.header.frame_id, np.ascontiguousarray(a)


def navsatfix_to_cdr(stamp: float, frame_id: str, lat: float, lon: float, alt: float, cov_en: np.ndarray,
                     var_up: float = 100.0) -> bytes:
    """Fix + [2, 2] east/north covariance (m²) -> CDR ``NavSatFix`` (ENU 3x3 row-major covariance)."""
    t = typestore().types
    cov = np.zeros((3, 3))
    cov[:2, :2] = cov_en
    cov[2, 2] = var_up
    msg = t[NAVSATFIX](header=_header(stamp, frame_id), status=t["sensor_msgs/msg/NavSatStatus"](status=0, service=1),
                       latitude=lat, longitude=lon, altitude=alt, position_covariance=cov.reshape(-1),
                       position_covariance_type=3)
    return _ser(msg, NAVSATFIX)


def cdr_to_navsatfix(buf: bytes) -> tuple[float, float, float, float, np.ndarray]:
    """CDR ``NavSatFix`` -> (stamp, lat, lon, alt, cov_en [2, 2])."""
    m = _deser(buf, NAVSATFIX)
    if m.status.status < 0:
        raise BadInput(ErrorCode.GPS_RANGE, "NavSatFix has no fix (status < 0)")
    cov = np.asarray(m.position_covariance, float).reshape(3, 3)[:2, :2]
    return _stamp(m.header), float(m.latitude), float(m.longitude), float(m.altitude), cov


def odometry_to_cdr(stamp: float, frame_id: str, child_frame_id: str, x: float, y: float, yaw: float,
                    v: float, yaw_rate: float, var_v: float, var_yaw_rate: float,
                    cov_pose_world: np.ndarray | None = None) -> bytes:
    """Planar odometry -> CDR ``nav_msgs/Odometry`` (pose in world frame, twist in the child frame)."""
    t = typestore().types
    pose_cov = _planar_to_6x6(np.eye(3) * UNOBSERVED_VARIANCE if cov_pose_world is None else cov_pose_world)
    twist_cov = np.diag([var_v, UNOBSERVED_VARIANCE, UNOBSERVED_VARIANCE, UNOBSERVED_VARIANCE,
                         UNOBSERVED_VARIANCE, var_yaw_rate])
    vec = t["geometry_msgs/msg/Vector3"]
    msg = t[ODOMETRY](
        header=_header(stamp, frame_id), child_frame_id=child_frame_id,
        pose=t["geometry_msgs/msg/PoseWithCovariance"](pose=_pose(x, y, yaw), covariance=pose_cov.reshape(-1)),
        twist=t["geometry_msgs/msg/TwistWithCovariance"](
            twist=t["geometry_msgs/msg/Twist"](linear=vec(x=v, y=0.0, z=0.0), angular=vec(x=0.0, y=0.0, z=yaw_rate)),
            covariance=twist_cov.reshape(-1)))
    return _ser(msg, ODOMETRY)


def cdr_to_odometry(buf: bytes) -> dict:
    """CDR ``Odometry`` -> dict(stamp, x, y, yaw, v, yaw_rate, var_v, var_yaw_rate)."""
    m = _deser(buf, ODOMETRY)
    tc = np.asarray(m.twist.covariance, float).reshape(6, 6)
    p = m.pose.pose
    return {"stamp": _stamp(m.header), "x": p.position.x, "y": p.position.y, "yaw": _yaw_of(p.orientation),
            "v": m.twist.twist.linear.x, "yaw_rate": m.twist.twist.angular.z, "var_v": tc[0, 0],
            "var_yaw_rate": tc[5, 5]}


def _pose(x: float, y: float, yaw: float):
    t = typestore().types
    point = t["geometry_msgs/msg/Point"](x=x, y=y, z=0.0)
    return t["geometry_msgs/msg/Pose"](position=point, orientation=_quat_yaw(yaw))


def pose_to_cdr(stamp: float, frame_id: str, x: float, y: float, yaw: float, cov_world: np.ndarray) -> bytes:
    """Planar pose + [3, 3] world-axes covariance (x, y, yaw) -> CDR ``PoseWithCovarianceStamped``."""
    t = typestore().types
    msg = t[POSE_COV](header=_header(stamp, frame_id), pose=t["geometry_msgs/msg/PoseWithCovariance"](
        pose=_pose(x, y, yaw), covariance=_planar_to_6x6(np.asarray(cov_world, float)).reshape(-1)))
    return _ser(msg, POSE_COV)


def cdr_to_pose(buf: bytes) -> tuple[float, str, float, float, float, np.ndarray]:
    """CDR ``PoseWithCovarianceStamped`` -> (stamp, frame_id, x, y, yaw, cov_world [3, 3])."""
    m = _deser(buf, POSE_COV)
    c6 = np.asarray(m.pose.covariance, float).reshape(6, 6)
    idx = [0, 1, 5]
    p = m.pose.pose
    return _stamp(m.header), m.header.frame_id, p.position.x, p.position.y, _yaw_of(p.orientation), c6[np.ix_(idx, idx)]

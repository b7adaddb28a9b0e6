"""Wire protocol v1 of the localization service (documented in ``docs/PROTOCOL.md``).

Every message is ``header + b"\\n" + body``: ``header`` is one line of compact UTF-8 JSON (an
object with at least ``"schema"`` (the schema version) and ``"type"``), ``body`` is an optional binary
payload (encoded or raw image bytes). JSON messages without a body may omit the newline.
Any zenoh client in any language can split at the first ``\\n`` and parse JSON.

Decoders validate everything and raise :class:`BadInput` with a stable ``code`` that the
service counts in its status and reports on the ``errors`` topic.
"""

from __future__ import annotations

import json
import math
import re
import struct
from dataclasses import dataclass, field
from enum import StrEnum
from typing import Any

import cv2
import numpy as np

from pureacl.errors import PureACLError

SCHEMA_VERSION = 1
MAX_JSON_DEPTH = 8  # deepest nesting a header may have (a 3x3 matrix inside an object is 3)
RAW_ENCODINGS = {"rgb8": 3, "bgr8": 3, "mono8": 1}
CODED_ENCODINGS = ("jpeg", "png")


class ErrorCode(StrEnum):
    """The ``code`` of an error message (str-valued: on the wire it is the plain string)."""

    OVERSIZED = "oversized"
    SCHEMA_VERSION = "schema_version"
    MALFORMED = "malformed"
    IMAGE_DECODE = "image_decode"
    IMAGE_SIZE = "image_size"
    IMAGE_ENCODING = "image_encoding"
    GPS_RANGE = "gps_range"
    NONFINITE = "nonfinite"
    STAMP_BACKWARDS = "stamp_backwards"
    STAMP_FUTURE = "stamp_future"
    UNKNOWN_CAMERA = "unknown_camera"
    UNKNOWN_VEHICLE = "unknown_vehicle"
    MAP_COVERAGE = "map_coverage"
    INTERNAL = "internal"


ERROR_CODES = tuple(c.value for c in ErrorCode)


class ServiceError(PureACLError):
    """An error the service answers on ``<prefix>/<vehicle>/errors``: an :class:`ErrorCode` and a message."""

    def __init__(self, code: ErrorCode | str, message: str):
        self.code = ErrorCode(code)
        self.message = message
        super().__init__(f"{self.code}: {message}")


class BadInput(ServiceError, ValueError):
    """A rejected input message (malformed, out of range, out of order, unknown key)."""


class FrameError(ServiceError):
    """PureACL gave no fix for one camera set (``map_coverage``, ``nonfinite``, a failing localizer); the set is
    still fused from odometry and GPS."""


class InternalError(ServiceError):
    """A failure inside the service (``internal``), e.g. the fusion engine raised and was rebuilt."""

    def __init__(self, message: str):
        super().__init__(ErrorCode.INTERNAL, message)


# keys ---------------------------------------------------------------------------------------
@dataclass(frozen=True)
class Keys:
    """Key expressions of one vehicle under ``prefix`` (e.g. ``pureacl/v1``)."""

    prefix: str
    vehicle: str

    @property
    def base(self) -> str:
        return f"{self.prefix}/{self.vehicle}"

    def image(self, cam: str) -> str:
        return f"{self.base}/camera/{cam}/image"

    def calibration(self, cam: str) -> str:
        return f"{self.base}/camera/{cam}/calibration"

    @property
    def gps(self) -> str:
        return f"{self.base}/gps"

    @property
    def odom(self) -> str:
        return f"{self.base}/odom"

    @property
    def pose_fused(self) -> str:
        return f"{self.base}/pose/fused"

    @property
    def pose_visual(self) -> str:
        return f"{self.base}/pose/visual"

    @property
    def status(self) -> str:
        return f"{self.base}/status"

    @property
    def trajectory(self) -> str:
        return f"{self.base}/trajectory"

    @property
    def errors(self) -> str:
        return f"{self.base}/errors"

    @property
    def alive(self) -> str:
        return f"{self.base}/alive"


def parse_key(prefix: str, key: str) -> tuple[str, str, str | None]:
    """``<prefix>/<vehicle>/<stream...>`` -> (vehicle, stream, camera or None).

    stream is ``image``, ``calibration``, ``gps`` or ``odom``; raises :class:`BadInput`.
    """
    if not key.startswith(prefix + "/"):
        raise BadInput(ErrorCode.MALFORMED, f"key {key!r} is not under {prefix!r}")
    parts = key[len(prefix) + 1:].split("/")
    if len(parts) == 2 and parts[1] in ("gps", "odom"):
        return parts[0], parts[1], None
    if len(parts) == 4 and parts[1] == "camera" and parts[3] in ("image", "calibration"):
        return parts[0], parts[3], parts[2]
    raise BadInput(ErrorCode.MALFORMED, f"key {key!r} is not an input stream")


# framing ------------------------------------------------------------------------------------
def pack(header: dict[str, Any], body: bytes = b"") -> bytes:
    """Header dict (``schema`` added) + optional binary body -> wire bytes."""
    head = json.dumps({"schema": SCHEMA_VERSION, **header}, separators=(",", ":"), allow_nan=False)
    return head.encode() + b"\n" + body if body else head.encode()


def unpack(payload: bytes, expect_type: str, max_bytes: int) -> tuple[dict[str, Any], bytes]:
    """Wire bytes -> (header, body); checks size, JSON (nesting at most :data:`MAX_JSON_DEPTH`),
    schema version (an integer, never a bool) and type."""
    if len(payload) > max_bytes:
        raise BadInput(ErrorCode.OVERSIZED,
                       f"{expect_type} payload of {len(payload)} bytes exceeds the limit {max_bytes}")
    head, _, body = bytes(payload).partition(b"\n")
    depth = json_depth(head)
    if depth > MAX_JSON_DEPTH:
        raise BadInput(ErrorCode.MALFORMED, f"{expect_type} header nests {depth} levels deep (limit {MAX_JSON_DEPTH})")
    try:
        header = json.loads(head.decode("utf-8"), parse_constant=_reject_constant)
    except BadInput:
        raise
    except (UnicodeDecodeError, json.JSONDecodeError, ValueError, RecursionError) as e:
        raise BadInput(ErrorCode.MALFORMED, f"{expect_type} header is not JSON: {e}") from None
    if not isinstance(header, dict):
        raise BadInput(ErrorCode.MALFORMED, f"{expect_type} header is not a JSON object")
    schema = header.get("schema")
    if type(schema) is not int or schema != SCHEMA_VERSION:
        raise BadInput(ErrorCode.SCHEMA_VERSION, f"{expect_type} has schema version {schema!r}, "
                                                 f"this service speaks {SCHEMA_VERSION} (an integer)")
    if header.get("type") != expect_type:
        raise BadInput(ErrorCode.MALFORMED, f"expected type {expect_type!r}, got {header.get('type')!r}")
    return header, body


_JSON_STRING = re.compile(rb'"(?:[^"\\]|\\.)*"')


def json_depth(text: bytes) -> int:
    """Deepest ``[``/``{`` nesting of a JSON text (brackets inside strings do not count); linear time,
    no recursion, so a hostile header cannot exhaust the stack of the parser that follows."""
    a = np.frombuffer(_JSON_STRING.sub(b'""', bytes(text)), np.uint8)
    if a.size == 0:
        return 0
    step = np.isin(a, (0x5B, 0x7B)).astype(np.int32) - np.isin(a, (0x5D, 0x7D)).astype(np.int32)
    return int(np.cumsum(step).max(initial=0))


def _reject_constant(name: str) -> float:
    raise BadInput(ErrorCode.NONFINITE, f"non-finite number {name} in message")


def _number(header: dict, key: str, what: str) -> float:
    value = header.get(key)
    if isinstance(value, bool) or not isinstance(value, int | float):
        raise BadInput(ErrorCode.MALFORMED, f"{what}.{key} must be a number, got {value!r}")
    value = float(value)
    if not math.isfinite(value):
        raise BadInput(ErrorCode.NONFINITE, f"{what}.{key} is {value}")
    return value


def _is_number(v: Any) -> bool:
    return isinstance(v, int | float) and not isinstance(v, bool)


def _strict_array(value: Any, shape: tuple[int, ...], what: str) -> np.ndarray:
    """Nested JSON lists of numbers (bools and strings refused) of exactly ``shape`` -> float64 array."""
    rows = value if isinstance(value, list) else None
    if rows is None or len(rows) != shape[0] or not all(
            isinstance(r, list) and len(r) == shape[1] and all(_is_number(v) for v in r) for r in rows):
        raise BadInput(ErrorCode.MALFORMED,
                       f"{what} must be a {shape[0]}x{shape[1]} list of numbers, got {value!r:.80}")
    m = np.asarray(rows, dtype=np.float64)
    if not np.isfinite(m).all():
        raise BadInput(ErrorCode.NONFINITE, f"{what} has non-finite entries")
    return m


def _integer(header: dict, key: str, what: str) -> int:
    value = header.get(key)
    if type(value) is not int:
        raise BadInput(ErrorCode.MALFORMED, f"{what}.{key} must be an integer, got {value!r}")
    return value


def _matrix(header: dict, key: str, n: int, what: str) -> np.ndarray:
    m = _strict_array(header.get(key), (n, n), f"{what}.{key}")
    if not np.allclose(m, m.T, atol=1e-9) or np.linalg.eigvalsh(m).min() <= 0:
        raise BadInput(ErrorCode.MALFORMED, f"{what}.{key} is not symmetric positive definite")
    return m


# messages -----------------------------------------------------------------------------------
@dataclass
class ImageMsg:
    stamp: float
    camera: str
    image: np.ndarray  # uint8 [H, W, 3] RGB


@dataclass
class GpsMsg:
    stamp: float
    lat: float
    lon: float
    alt: float
    cov_en: np.ndarray  # [2, 2] m^2, east/north


@dataclass
class OdomMsg:
    stamp: float
    v: float  # body forward speed, m/s
    yaw_rate: float  # rad/s, CCW
    var_v: float
    var_yaw_rate: float


@dataclass
class OdomPoseMsg:
    stamp: float
    pose: np.ndarray  # [3] (x, y, yaw) of the odometry source in its own fixed frame, m and rad (CCW)
    cov: np.ndarray | None  # [3, 3] motion covariance since the previous one (Pose2 tangent of the earlier frame)


@dataclass
class CalibrationMsg:
    camera: str
    K: np.ndarray  # [3, 3]
    width: int
    height: int
    T_cam2body: np.ndarray  # [4, 4]


@dataclass
class Limits:
    """Validation limits (from the service config ``limits`` section)."""

    max_payload_bytes: int = 8 << 20
    max_image_side: int = 4096
    extra: dict = field(default_factory=dict)


def encode_image(stamp: float, camera: str, image_rgb: np.ndarray, encoding: str = "jpeg",
                 quality: int = 90) -> bytes:
    """uint8 [H, W, 3] RGB -> wire bytes (``jpeg``/``png`` coded or raw ``rgb8``)."""
    h, w = image_rgb.shape[:2]
    if encoding in CODED_ENCODINGS:
        ext, params = (".jpg", [cv2.IMWRITE_JPEG_QUALITY, quality]) if encoding == "jpeg" else (".png", [])
        ok, buf = cv2.imencode(ext, cv2.cvtColor(image_rgb, cv2.COLOR_RGB2BGR), params)
        if not ok:
            raise ValueError("image encoding failed")
        body = buf.tobytes()
    elif encoding == "rgb8":
        body = np.ascontiguousarray(image_rgb, dtype=np.uint8).tobytes()
    else:
        raise ValueError(f"unsupported encoding {encoding!r}")
    return pack({"type": "image", "stamp": float(stamp), "camera": camera, "encoding": encoding,
                 "width": int(w), "height": int(h)}, body)


def decode_image(payload: bytes, limits: Limits) -> ImageMsg:
    """Wire bytes -> :class:`ImageMsg` (RGB uint8); rejects corrupt, truncated or mis-sized images."""
    header, body = parse_image_header(payload, limits)
    check_image_body(header, body)
    return decode_image_body(header, body, limits)


def parse_image_header(payload: bytes, limits: Limits) -> tuple[dict[str, Any], bytes]:
    """Cheap first stage of :func:`decode_image`: validated header (``stamp`` a float) and raw body."""
    header, body = unpack(payload, "image", limits.max_payload_bytes)
    header["stamp"] = _number(header, "stamp", "image")
    camera = header.get("camera")
    if not isinstance(camera, str) or not camera:
        raise BadInput(ErrorCode.MALFORMED, "image.camera must be a non-empty string")
    w, h = _integer(header, "width", "image"), _integer(header, "height", "image")
    if not (0 < w <= limits.max_image_side and 0 < h <= limits.max_image_side):
        raise BadInput(ErrorCode.IMAGE_SIZE, f"image size {w}x{h} outside 1..{limits.max_image_side}")
    enc = header.get("encoding")
    if enc not in RAW_ENCODINGS and enc not in CODED_ENCODINGS:
        raise BadInput(ErrorCode.IMAGE_ENCODING, f"unknown image encoding {enc!r}; use one of "
                                                 f"{sorted(RAW_ENCODINGS) + list(CODED_ENCODINGS)}")
    return header, body


def check_image_body(header: dict[str, Any], body: bytes) -> None:
    """Cheap body checks at arrival, before the image enters the ring (no pixel decoding): a raw body
    has exactly width x height x channels bytes; a coded body is present, starts and ends like its
    format and declares the header's size in its own frame header (PNG IHDR, JPEG SOFn)."""
    enc, w, h = header["encoding"], header["width"], header["height"]
    if enc in RAW_ENCODINGS:
        c = RAW_ENCODINGS[enc]
        if len(body) != w * h * c:
            raise BadInput(ErrorCode.IMAGE_SIZE,
                           f"raw {enc} body has {len(body)} bytes, expected {w}x{h}x{c} = {w * h * c}")
        return
    if not body:
        raise BadInput(ErrorCode.IMAGE_DECODE, f"{enc} image has no body (the header must be followed by a newline "
                                               "and the coded file)")
    _check_coded_markers(body, enc)
    size = _png_size(body) if enc == "png" else _jpeg_size(body)
    if size != (w, h):
        raise BadInput(ErrorCode.IMAGE_SIZE, f"{enc} body is {size[0]}x{size[1]}, header says {w}x{h}")


def _check_coded_markers(body: bytes, enc: str) -> None:
    magic = {"jpeg": b"\xff\xd8", "png": b"\x89PNG\r\n\x1a\n"}[enc]
    if not body.startswith(magic):
        raise BadInput(ErrorCode.IMAGE_DECODE, f"body is not a {enc} stream")
    if enc == "jpeg" and not body.rstrip(b"\x00").endswith(b"\xff\xd9"):
        raise BadInput(ErrorCode.IMAGE_DECODE, "jpeg stream is truncated (no end-of-image marker)")
    if enc == "png" and b"IEND" not in body[-16:]:
        raise BadInput(ErrorCode.IMAGE_DECODE, "png stream is truncated (no IEND chunk)")


def _png_size(body: bytes) -> tuple[int, int]:
    if len(body) < 24 or body[12:16] != b"IHDR":
        raise BadInput(ErrorCode.IMAGE_DECODE, "png stream has no IHDR chunk")
    w, h = struct.unpack(">II", body[16:24])
    return int(w), int(h)


_JPEG_SOF = {0xC0, 0xC1, 0xC2, 0xC3, 0xC5, 0xC6, 0xC7, 0xC9, 0xCA, 0xCB, 0xCD, 0xCE, 0xCF}


def _jpeg_size(body: bytes) -> tuple[int, int]:
    """Width and height from the first SOFn segment (walks the segment headers, not the entropy data)."""
    i, n = 2, len(body)
    for _ in range(4096):  # segments before the frame header: a handful in practice
        while i < n and body[i] == 0xFF and i + 1 < n and body[i + 1] == 0xFF:
            i += 1  # fill bytes
        if i + 4 > n or body[i] != 0xFF:
            break
        marker = body[i + 1]
        if marker in _JPEG_SOF:
            if i + 9 > n:
                break
            h, w = struct.unpack(">HH", body[i + 5:i + 9])
            return int(w), int(h)
        if 0xD0 <= marker <= 0xD9 or marker == 0x01:
            i += 2
            continue
        i += 2 + struct.unpack(">H", body[i + 2:i + 4])[0]
    raise BadInput(ErrorCode.IMAGE_DECODE, "jpeg stream has no frame header (SOF)")


def decode_image_body(header: dict[str, Any], body: bytes, limits: Limits) -> ImageMsg:
    """Second stage of :func:`decode_image`: pixels of a header from :func:`parse_image_header`."""
    enc, w, h = header["encoding"], header["width"], header["height"]
    image = _decode_raw(body, enc, w, h) if enc in RAW_ENCODINGS else _decode_coded(body, enc)
    if image.shape[:2] != (h, w):
        raise BadInput(ErrorCode.IMAGE_SIZE, f"image decodes to {image.shape[1]}x{image.shape[0]}, header says {w}x{h}")
    return ImageMsg(header["stamp"], header["camera"], image)


def _decode_raw(body: bytes, enc: str, w: int, h: int) -> np.ndarray:
    c = RAW_ENCODINGS[enc]
    if len(body) != w * h * c:
        raise BadInput(ErrorCode.IMAGE_SIZE,
                       f"raw {enc} body has {len(body)} bytes, expected {w}x{h}x{c} = {w * h * c}")
    a = np.frombuffer(body, np.uint8).reshape(h, w, c)
    if enc == "mono8":
        return np.repeat(a, 3, axis=2)
    return a[..., ::-1].copy() if enc == "bgr8" else a.copy()


def _decode_coded(body: bytes, enc: str) -> np.ndarray:
    _check_coded_markers(body, enc)
    img = cv2.imdecode(np.frombuffer(body, np.uint8), cv2.IMREAD_COLOR)
    if img is None:
        raise BadInput(ErrorCode.IMAGE_DECODE, f"corrupt {enc} image")
    return cv2.cvtColor(img, cv2.COLOR_BGR2RGB)


def encode_gps(stamp: float, lat: float, lon: float, alt: float, cov_en) -> bytes:
    return pack({"type": "gps", "stamp": float(stamp), "lat": float(lat), "lon": float(lon), "alt": float(alt),
                 "cov": np.asarray(cov_en, float).reshape(2, 2).tolist()})


def decode_gps(payload: bytes, limits: Limits) -> GpsMsg:
    """Wire bytes -> :class:`GpsMsg`; rejects NaN/inf and out-of-range fixes."""
    header, _ = unpack(payload, "gps", limits.max_payload_bytes)
    return gps_from_fields(header)


def gps_from_fields(header: dict[str, Any]) -> GpsMsg:
    """The fields of a GPS message (``stamp``, ``lat``, ``lon``, ``alt``, ``cov`` as nested lists) -> validated
    :class:`GpsMsg`, whether they came over the wire or from a ROS ``NavSatFix``."""
    stamp = _number(header, "stamp", "gps")
    lat, lon, alt = (_number(header, k, "gps") for k in ("lat", "lon", "alt"))
    if not (-90.0 <= lat <= 90.0 and -180.0 <= lon <= 180.0):
        raise BadInput(ErrorCode.GPS_RANGE, f"gps lat/lon ({lat}, {lon}) out of range")
    if not (-1000.0 <= alt <= 20000.0):
        raise BadInput(ErrorCode.GPS_RANGE, f"gps alt {alt} m out of range [-1000, 20000]")
    cov = _matrix(header, "cov", 2, "gps")
    if np.sqrt(np.diag(cov)).max() > 1e4:
        raise BadInput(ErrorCode.GPS_RANGE, "gps standard deviation above 10 km")
    return GpsMsg(stamp, lat, lon, alt, cov)


def encode_odom(stamp: float, v: float, yaw_rate: float, var_v: float, var_yaw_rate: float) -> bytes:
    return pack({"type": "odom", "stamp": float(stamp), "v": float(v), "yaw_rate": float(yaw_rate),
                 "var_v": float(var_v), "var_yaw_rate": float(var_yaw_rate)})


def encode_odom_pose(stamp: float, x: float, y: float, yaw: float, cov=None) -> bytes:
    """Odometry in pose form (``"form": "pose"``); ``cov`` [3, 3] optional."""
    head = {"type": "odom", "form": "pose", "stamp": float(stamp), "x": float(x), "y": float(y), "yaw": float(yaw)}
    if cov is not None:
        head["cov"] = np.asarray(cov, float).reshape(3, 3).tolist()
    return pack(head)


def decode_odom(payload: bytes, limits: Limits) -> OdomMsg | OdomPoseMsg:
    """Wire bytes -> :class:`OdomMsg` (twist form: forward speed and yaw rate with variances, the default)
    or :class:`OdomPoseMsg` (``"form": "pose"``: x, y, yaw in the odometry's own frame, optional ``cov``)."""
    header, _ = unpack(payload, "odom", limits.max_payload_bytes)
    return odom_from_fields(header)


def odom_from_fields(header: dict[str, Any]) -> OdomMsg | OdomPoseMsg:
    """The fields of an odometry message -> validated :class:`OdomMsg` or :class:`OdomPoseMsg`, whether they
    came over the wire or from a ROS ``nav_msgs/Odometry``."""
    stamp = _number(header, "stamp", "odom")
    form = header.get("form", "twist")
    if form == "pose":
        x, y, yaw = (_number(header, k, "odom") for k in ("x", "y", "yaw"))
        if max(abs(x), abs(y)) > 1e7:
            raise BadInput(ErrorCode.MALFORMED, f"odom pose ({x}, {y}) m out of range")
        cov = _matrix(header, "cov", 3, "odom") if header.get("cov") is not None else None
        return OdomPoseMsg(stamp, np.array([x, y, yaw]), cov)
    if form != "twist":
        raise BadInput(ErrorCode.MALFORMED, f"odom.form must be \"twist\" or \"pose\", got {form!r}")
    v, w, var_v, var_w = (_number(header, k, "odom") for k in ("v", "yaw_rate", "var_v", "var_yaw_rate"))
    if abs(v) > 100.0 or abs(w) > 10.0:
        raise BadInput(ErrorCode.MALFORMED, f"odom speed {v} m/s or yaw rate {w} rad/s out of range")
    if var_v <= 0 or var_w <= 0:
        raise BadInput(ErrorCode.MALFORMED, "odom variances must be positive")
    return OdomMsg(stamp, v, w, var_v, var_w)


def encode_calibration(camera: str, K, width: int, height: int, T_cam2body) -> bytes:
    return pack({"type": "calibration", "camera": camera, "K": np.asarray(K, float).tolist(),
                 "width": int(width), "height": int(height), "T_cam2body": np.asarray(T_cam2body, float).tolist()})


def decode_calibration(payload: bytes, limits: Limits) -> CalibrationMsg:
    header, _ = unpack(payload, "calibration", limits.max_payload_bytes)
    camera = header.get("camera")
    if not isinstance(camera, str) or not camera:
        raise BadInput(ErrorCode.MALFORMED, "calibration.camera must be a non-empty string")
    K = _strict_array(header.get("K"), (3, 3), "calibration.K")
    T = _strict_array(header.get("T_cam2body"), (4, 4), "calibration.T_cam2body")
    w, h = _integer(header, "width", "calibration"), _integer(header, "height", "calibration")
    if not (0 < w <= limits.max_image_side and 0 < h <= limits.max_image_side) or K[0, 0] <= 0 or K[1, 1] <= 0:
        raise BadInput(ErrorCode.MALFORMED, "calibration size or focal length invalid")
    return CalibrationMsg(camera, K, w, h, T)


def encode_error(vehicle: str, code: ErrorCode | str, message: str, key: str, stamp: float | None = None) -> bytes:
    return pack({"type": "error", "vehicle": vehicle, "code": ErrorCode(code).value, "message": message, "key": key,
                 "stamp": stamp})


def decode_json(payload: bytes, expect_type: str, max_bytes: int = 64 << 20) -> dict[str, Any]:
    """Output messages (poses, status, trajectory, errors) -> header dict."""
    return unpack(payload, expect_type, max_bytes)[0]

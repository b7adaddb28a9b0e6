"""The zenoh localization service: subscribers that only enqueue, one worker thread per vehicle.

Delivery semantics:
    * camera images go to a bounded :class:`~service.buffers.Ring` per camera that keeps the
      newest frames (overflow and stale frames are counted as dropped);
    * GPS, odometry and calibration go to an unbounded FIFO per vehicle (lossless);
    * every subscriber uses a callback handler that returns in microseconds, so no undrained
      FIFO can stall the session's receive thread.

Each vehicle's worker drains its FIFO in order, then localizes the newest complete camera set
and publishes the fused and visual poses. Queryables answer from snapshots the workers keep.
"""

from __future__ import annotations

import json
import logging
import math
import queue
import threading
import time
from collections import Counter, deque
from dataclasses import dataclass
from pathlib import Path

import numpy as np
import zenoh

from pureacl.geometry import GeoOrigin

from . import protocol as P
from . import ros2
from .buffers import CameraSetAssembler, Frame, Ring
from .core import Output, VehicleProcessor
from .factories import EngineFactory, LocalizerFactory, build_processor
from .journal import Journal
from .localizer import Rig
from .protocol import ErrorCode
from .vehicles import load_vehicle_setup
from .zconf import endpoints, make_zenoh_config, security_warnings

log = logging.getLogger(__name__)

@dataclass
class _Item:
    stream: str  # gps | odom | calibration | ros_gps | ros_odom
    key: str
    payload: bytes
    camera: str | None
    arrival: float


class VehicleWorker:
    """Queues, camera-set assembly and the processing thread of one vehicle."""

    def __init__(self, svc: Service, name: str, proc: VehicleProcessor, rig: Rig):
        self.svc, self.name, self.proc, self.rig = svc, name, proc, rig
        sync = svc.conf["sync"]
        self.fifo: queue.SimpleQueue = queue.SimpleQueue()
        self.rings = {c: Ring(sync["ring_size"]) for c in rig.names}
        self.assembler = CameraSetAssembler(rig.names, sync["camera_tolerance_s"], keep=sync["ring_size"])
        self.wake = threading.Event()
        self.keys = P.Keys(svc.conf["prefix"], name)
        self.latency_ms: deque = deque(maxlen=svc.conf["status"]["latency_window"])
        self.compute_ms: deque = deque(maxlen=svc.conf["status"]["latency_window"])
        self.errors: Counter = Counter()
        self._arrival_lock = threading.Lock()
        self._last_arrival: dict[str, float] = {}  # newest accepted image stamp per camera
        self.bad_images = 0
        self.sets_handled = 0  # camera sets taken (processed or rejected), for lockstep replays
        self.thread = threading.Thread(target=self._run, name=f"pureacl-{name}", daemon=True)

    # called from zenoh callbacks: validate the header, enqueue ----------------------------------
    def put_image(self, camera: str, payload: bytes, key: str, ros: bool) -> None:
        """Check an image when it arrives (header, size, encoding, body length, stamp order: no pixel
        decoding for native images) and ring it; a rejected image is answered at once with one error."""
        stamp = None
        try:
            header, body = self._arrival_header(camera, payload, ros)
            stamp = header["stamp"]
            with self._arrival_lock:
                self._check_stamp(camera, stamp)
                self._last_arrival[camera] = stamp
        except P.BadInput as e:
            self.bad_images += 1
            self.svc.report(self.name, e.code, e.message, key, stamp)
            return
        except Exception as e:  # a bug must not leave the input unanswered (or escape into zenoh's thread)
            log.exception("image on %s", key)
            self.bad_images += 1
            self.svc.report(self.name, ErrorCode.INTERNAL, f"{type(e).__name__}: {e}", key, stamp)
            return
        self.rings[camera].push(Frame(camera, stamp, (header, body, key, ros), time.monotonic()))
        self.wake.set()

    def _arrival_header(self, camera: str, payload: bytes, ros: bool) -> tuple[dict, object]:
        if ros:
            stamp, frame_id, rgb = ros2.cdr_to_image(payload)
            if not math.isfinite(stamp):
                raise P.BadInput(ErrorCode.NONFINITE, f"ROS image stamp is {stamp}")
            header = {"stamp": stamp, "camera": camera, "width": rgb.shape[1], "height": rgb.shape[0]}
            body = rgb
        else:
            header, body = P.parse_image_header(payload, self.svc.limits)
            if header["camera"] != camera:
                raise P.BadInput(ErrorCode.UNKNOWN_CAMERA, f"image header camera {header['camera']!r} published on "
                                                           f"the key of camera {camera!r}")
        w, h = self.rig.size[camera]
        if (header["width"], header["height"]) != (w, h):
            raise P.BadInput(ErrorCode.IMAGE_SIZE, f"camera {camera} image is {header['width']}x{header['height']}, "
                                                   f"calibrated for {w}x{h}")
        if not ros:
            P.check_image_body(header, body)
        return header, body

    def _check_stamp(self, camera: str, stamp: float) -> None:
        prev = self._last_arrival.get(camera)
        if camera == self.rig.names[0]:  # a set's stamp is its first camera's: also after the journal's frames
            fused = self.proc.clock.last.get("frame")
            prev = fused if prev is None else (prev if fused is None else max(prev, fused))
        if prev is not None and stamp <= prev:
            raise P.BadInput(ErrorCode.STAMP_BACKWARDS, f"camera {camera} image stamp {stamp:.6f} is not after the "
                                                        f"previous {prev:.6f}")
        newest, limit = self.proc.clock.newest, self.proc.clock.max_future_s
        if newest is not None and stamp > newest + limit:
            raise P.BadInput(ErrorCode.STAMP_FUTURE, f"camera {camera} image stamp {stamp:.3f} lies "
                                                     f"{stamp - newest:.1f} s after the newest stamp (limit {limit} s)")

    def put(self, item: _Item) -> None:
        self.fifo.put(item)
        self.wake.set()

    # worker thread -------------------------------------------------------------------------
    def _run(self) -> None:
        while not self.svc.stop.is_set():
            self.wake.wait(0.05)
            self.wake.clear()
            try:
                # images first, then the measurements: callbacks run in arrival order, so every odometry and
                # GPS message that arrived before a collected image is in the engine before that image is fused
                self._collect_images()
                self._drain_fifo()
                self._process_newest_set()
                self._publish(self.proc.pop_pending())
            except Exception as e:  # a bug must not kill the vehicle: report and go on
                log.exception("worker %s", self.name)
                self.svc.report(self.name, ErrorCode.INTERNAL, f"{type(e).__name__}: {e}", self.keys.base)

    def _drain_fifo(self) -> None:
        while True:
            try:
                item = self.fifo.get_nowait()
            except queue.Empty:
                return
            try:
                self._handle(item)
            except P.ServiceError as e:  # a rejected input, or an engine failure (rebuilt from the journal)
                self.svc.report(self.name, e.code, e.message, item.key)
            except Exception as e:  # a bug on one input: answer it on its own key and go on
                log.exception("worker %s: %s on %s", self.name, item.stream, item.key)
                self.svc.report(self.name, ErrorCode.INTERNAL, f"{type(e).__name__}: {e}", item.key)

    def _handle(self, item: _Item) -> None:
        lim = self.svc.limits
        if item.stream == "gps":
            self.proc.on_gps(P.decode_gps(item.payload, lim))
        elif item.stream == "odom":
            self.proc.on_odom(P.decode_odom(item.payload, lim))
        elif item.stream == "calibration":
            self._calibrate(P.decode_calibration(item.payload, lim))
        elif item.stream == "ros_gps":  # validated like a wire message, without a JSON round trip
            stamp, lat, lon, alt, cov = ros2.cdr_to_navsatfix(item.payload)
            self.proc.on_gps(P.gps_from_fields({"stamp": stamp, "lat": lat, "lon": lon, "alt": alt,
                                                "cov": cov.tolist()}))
        elif item.stream == "ros_odom":  # nav_msgs/Odometry: its pose (ros2.odom_form pose) or its twist
            o = ros2.cdr_to_odometry(item.payload)
            if self.svc.conf["ros2"]["odom_form"] == "pose":
                fields = {"form": "pose", "stamp": o["stamp"], "x": o["x"], "y": o["y"], "yaw": o["yaw"]}
            else:
                fields = {k: o[k] for k in ("stamp", "v", "yaw_rate", "var_v", "var_yaw_rate")}
            self.proc.on_odom(P.odom_from_fields(fields))

    def _calibrate(self, c: P.CalibrationMsg) -> None:
        if c.camera not in self.rig.names:
            raise P.BadInput(ErrorCode.UNKNOWN_CAMERA, f"calibration for camera {c.camera!r}; rig has {self.rig.names}")
        self.rig.K[c.camera], self.rig.size[c.camera], self.rig.T_cam2body[c.camera] = c.K, (c.width, c.height), \
            c.T_cam2body
        if hasattr(self.proc.localizer, "set_rig"):
            self.proc.localizer.set_rig(self.rig)

    def _collect_images(self) -> None:
        for ring in self.rings.values():
            for frame in ring.drain():
                self.assembler.add(frame)

    def _process_newest_set(self) -> None:
        found = self.assembler.newest()
        if found is None:
            return
        stamp, frames = found
        wait = self.svc.conf["sync"]["odom_wait_s"]
        last_odom = self.proc.last_odom_stamp
        oldest = min(f.arrival for f in frames.values())
        if wait > 0 and (last_odom is None or last_odom < stamp) and time.monotonic() - oldest < wait:
            return  # odometry for this stamp is probably still on its way
        self.assembler.take(stamp, frames)
        key = frames[self.rig.names[0]].payload[2]
        try:
            images = {}
            for c, f in frames.items():
                key = f.payload[2]
                images[c] = self._decode(f)
            key = frames[self.rig.names[0]].payload[2]
            t0 = time.monotonic()
            outs = self.proc.on_camera_set(stamp, images)
            self.compute_ms.append(1e3 * (time.monotonic() - t0))
            self._publish(outs)
            if any(o.stream == "pose/fused" for o in outs):
                self.latency_ms.append(1e3 * (time.monotonic() - max(f.arrival for f in frames.values())))
        except P.ServiceError as e:
            self.svc.report(self.name, e.code, e.message, key, stamp)
        finally:
            for e in self.proc.pop_errors():  # PureACL failed (e.g. map_coverage) but the frame was fused
                self.svc.report(self.name, e.code, e.message, key, stamp)
            self.sets_handled += 1

    def _decode(self, f: Frame) -> np.ndarray:
        header, body, key, ros = f.payload
        image = body if ros else P.decode_image_body(header, body, self.svc.limits).image
        w, h = self.rig.size[f.camera]
        if image.shape[:2] != (h, w):
            raise P.BadInput(ErrorCode.IMAGE_SIZE, f"camera {f.camera} image is {image.shape[1]}x{image.shape[0]}, "
                                                   f"calibrated for {w}x{h}")
        return image

    def _publish(self, outs: list[Output]) -> None:
        """Publish each output on its own: one that cannot be encoded (the encoder refuses NaN and
        infinity) is reported as ``internal`` and never keeps the others from going out."""
        for o in outs:
            key = self.keys.pose_fused if o.stream == "pose/fused" else self.keys.pose_visual
            try:
                payload = P.pack(o.body)
            except ValueError as e:
                self.svc.report(self.name, ErrorCode.INTERNAL,
                                f"{o.stream} at {o.body.get('stamp')} not published: {e}", key, o.body.get("stamp"))
                continue
            self.svc.session.put(key, payload)
            if o.stream == "pose/fused":
                self.svc.publish_ros_pose(self.name, o.body)

    def dropped(self) -> int:
        return self.assembler.dropped + sum(r.dropped for r in self.rings.values())

    def status(self) -> dict:
        lat = np.asarray(self.latency_ms, float)
        comp = np.asarray(self.compute_ms, float)
        with self.proc.lock:
            fusion_stats = {k: v for k, v in self.proc.stats_snapshot.items() if isinstance(v, int | float | str)}
        return {"counters": dict(self.proc.counters), "errors": dict(self.errors), "rejected": dict(self.proc.rejected),
                "dropped_frames": self.dropped(), "queued": {"fifo": self.fifo.qsize(),
                                                             "images": sum(len(r) for r in self.rings.values())},
                "latency_ms": _summary(lat), "compute_ms": _summary(comp), "fusion": fusion_stats,
                "alive": self.thread.is_alive(),
                "sets_handled": self.sets_handled + (self.bad_images + self.dropped()) // len(self.rig.names)}


def _summary(a: np.ndarray) -> dict:
    if a.size == 0:
        return {"n": 0, "median": None, "p95": None}
    return {"n": int(a.size), "median": float(np.median(a)), "p95": float(np.percentile(a, 95))}


class Service:
    """All vehicles of one instance on one zenoh session. Use as a context manager or call close()."""

    def __init__(self, conf: dict, localizer_factory: LocalizerFactory | None = None,
                 engine_factory: EngineFactory | None = None):
        self.conf = conf
        self.limits = P.Limits(conf["limits"]["max_payload_bytes"], conf["limits"]["max_image_side"])
        self.stop = threading.Event()
        self.started = time.monotonic()
        self.errors: Counter = Counter()
        self.journal = Journal(conf["journal"]["path"])
        self.session: zenoh.Session | None = None
        self._decls: list = []
        self._ros_pubs: dict[str, tuple[str, int]] = {}
        self.workers: dict[str, VehicleWorker] = {}
        self._restored: dict[str, list[Output]] = {}
        for name, vconf in conf["vehicles"].items():
            setup = load_vehicle_setup(vconf, conf)
            proc = build_processor(name, setup, conf, self.journal, localizer_factory, engine_factory)
            self._restored[name] = proc.restore()
            self.workers[name] = VehicleWorker(self, name, proc, setup.rig)
        if conf["ros2"]["enabled"]:
            ros2.warm_up()

    # lifecycle -----------------------------------------------------------------------------
    def start(self) -> Service:
        zc = make_zenoh_config(self.conf["zenoh"])
        mode = self.conf["zenoh"]["mode"]
        self.session = zenoh.open(zc)
        log.info("zenoh %s session %s: listening on %s (port 0: chosen by the system), connecting to %s",
                 mode, self.session.zid(), endpoints(zc, "listen", mode) or "nothing", endpoints(zc, "connect", mode)
                 or "nothing")
        for warning in security_warnings(zc, mode):
            log.warning("SECURITY: %s", warning)
        prefix = self.conf["prefix"]
        # exact keys per served vehicle (an access-control list that confines a vehicle's user to its own
        # prefix lets these declarations through, not a wildcard); the shard wildcards only catch inputs for
        # vehicles this instance does not serve (unknown_vehicle)
        for w in self.workers.values():
            for cam in w.rig.names:
                for key in (w.keys.image(cam), w.keys.calibration(cam)):
                    self._decls.append(self.session.declare_subscriber(key, self._on_sample))
            for key in (w.keys.gps, w.keys.odom):
                self._decls.append(self.session.declare_subscriber(key, self._on_sample))
        for shard in self.conf["shard"]:
            for tail in ("camera/*/image", "camera/*/calibration", "gps", "odom"):
                self._decls.append(self.session.declare_subscriber(f"{prefix}/{shard}/{tail}", self._on_unserved))
        inst = f"{prefix}/_service/{self.conf['instance']}"
        self._decls.append(self.session.declare_queryable(f"{inst}/status", self._on_status_query))
        self._decls.append(self.session.liveliness().declare_token(f"{inst}/alive"))
        for w in self.workers.values():
            self._decls.append(self.session.declare_queryable(w.keys.status, self._on_status_query))
            self._decls.append(self.session.declare_queryable(w.keys.trajectory, self._on_trajectory_query))
            self._decls.append(self.session.liveliness().declare_token(w.keys.alive))
        self._declare_ros()
        for name, w in self.workers.items():
            w._publish(self._restored.pop(name, []))
            w.thread.start()
        log.info("service %s serving %s under %s", self.conf["instance"], sorted(self.workers), prefix)
        return self

    def close(self) -> None:
        self.stop.set()
        for w in self.workers.values():
            w.wake.set()
            if w.thread.is_alive():
                w.thread.join(timeout=10)
        for d in reversed(self._decls):
            try:
                d.undeclare()
            except zenoh.ZError:  # already gone at shutdown
                pass
        self._decls.clear()
        if self.session is not None:
            self.session.close()
            self.session = None
        self.journal.close()

    def __enter__(self) -> Service:
        return self.start()

    def __exit__(self, *exc) -> None:
        self.close()

    # callbacks (enqueue only) --------------------------------------------------------------
    def _on_unserved(self, sample: zenoh.Sample) -> None:
        """Shard wildcard: inputs of served vehicles arrive on their exact subscriptions, so only the
        rest (unknown vehicles, unknown cameras, malformed keys) is handled here."""
        key = str(sample.key_expr)
        try:
            vehicle, stream, camera = P.parse_key(self.conf["prefix"], key)
        except P.BadInput:
            vehicle, stream, camera = None, None, None
        w = self.workers.get(vehicle)
        if w is not None and (stream in ("gps", "odom") or camera in w.rig.names):
            return
        self._on_sample(sample)

    def _on_sample(self, sample: zenoh.Sample) -> None:
        key = str(sample.key_expr)
        payload = sample.payload.to_bytes()
        try:
            vehicle, stream, camera = P.parse_key(self.conf["prefix"], key)
        except P.BadInput as e:
            self.report("_unknown", e.code, e.message, key)
            return
        w = self.workers.get(vehicle)
        if w is None:
            self.report(vehicle, ErrorCode.UNKNOWN_VEHICLE, f"vehicle {vehicle!r} is not served by instance "
                                                            f"{self.conf['instance']} (serves {sorted(self.workers)})",
                        key)
        elif len(payload) > self.limits.max_payload_bytes:
            self.report(vehicle, ErrorCode.OVERSIZED, f"{stream} payload of {len(payload)} bytes exceeds the limit "
                                                      f"{self.limits.max_payload_bytes}", key)
        elif stream == "image":
            if camera not in w.rings:
                self.report(vehicle, ErrorCode.UNKNOWN_CAMERA, f"camera {camera!r} is not in the rig {w.rig.names}",
                            key)
            else:
                w.put_image(camera, payload, key, ros=False)
        else:
            w.put(_Item(stream, key, payload, camera, time.monotonic()))

    def report(self, vehicle: str, code: ErrorCode, message: str, key: str, stamp: float | None = None) -> None:
        """Count, log and publish one rejected input on ``<prefix>/<vehicle>/errors``."""
        self.errors[code] += 1
        if vehicle in self.workers:
            self.workers[vehicle].errors[code] += 1
        log.warning("rejected input on %s: %s: %s", key, code, message)
        if self.session is not None:
            try:
                self.session.put(P.Keys(self.conf["prefix"], vehicle).errors,
                                 P.encode_error(vehicle, code, message, key, stamp))
            except zenoh.ZError:  # e.g. a vehicle chunk that is no valid key; counted and logged above
                log.warning("could not publish error for %s", key)

    def status(self) -> dict:
        vehicles = {n: w.status() for n, w in self.workers.items()}
        healthy = all(v["alive"] for v in vehicles.values())
        return {"type": "status", "instance": self.conf["instance"], "health": "ok" if healthy else "degraded",
                "uptime_s": time.monotonic() - self.started, "errors": dict(self.errors), "vehicles": vehicles,
                "journal": self.conf["journal"]["path"]}

    def _on_status_query(self, query: zenoh.Query) -> None:
        status = self.status()
        parts = str(query.key_expr).split("/")
        if parts[-2] in self.workers and parts[-3] != "_service":
            status["vehicles"] = {parts[-2]: status["vehicles"][parts[-2]]}
        query.reply(query.key_expr, P.pack(status))

    def _on_trajectory_query(self, query: zenoh.Query) -> None:
        name = str(query.key_expr).split("/")[-2]
        w = self.workers.get(name)
        if w is not None:
            query.reply(query.key_expr, P.pack(w.proc.trajectory_body()))

    # ROS 2 ---------------------------------------------------------------------------------
    def _declare_ros(self) -> None:
        """ROS 2 subscriptions and publishers on rmw_zenoh keys, announced in the ROS graph with rmw_zenoh's
        liveliness tokens (one node, one token per publisher and subscription), so that ``ros2 topic list``
        and ``ros2 topic echo /car1/pose`` work without ``--type``."""
        rc = self.conf["ros2"]
        if not rc["enabled"]:
            return
        zid, node, dom = str(self.session.zid()), ros2.node_name(self.conf["instance"]), rc["domain"]
        eids = iter(range(1, 1 << 31))

        def announce(kind: str, topic: str, msgtype: str, qos: str) -> None:
            key = ros2.liveliness_key(dom, zid, 0, next(eids), kind, node, topic=topic, msgtype=msgtype, qos=qos)
            self._decls.append(self.session.liveliness().declare_token(key))

        self._decls.append(self.session.liveliness().declare_token(ros2.liveliness_key(dom, zid, 0, 0, "NN", node)))
        for vehicle, topics in rc["topics"].items():
            w = self.workers.get(vehicle)
            if w is None:
                raise ValueError(f"ros2.topics names vehicle {vehicle!r}, which this instance does not serve")
            for cam, topic in (topics.get("images") or {}).items():
                key = ros2.topic_key(dom, topic, ros2.IMAGE)
                self._decls.append(self.session.declare_subscriber(key, _ros_image_cb(w, cam, key)))
                announce("MS", topic, ros2.IMAGE, ros2.QOS_BEST_EFFORT)
            for stream, msgtype in (("gps", ros2.NAVSATFIX), ("odom", ros2.ODOMETRY)):
                if topics.get(stream):
                    key = ros2.topic_key(dom, topics[stream], msgtype)
                    self._decls.append(self.session.declare_subscriber(key, _ros_fifo_cb(w, "ros_" + stream, key)))
                    announce("MS", topics[stream], msgtype, ros2.QOS_BEST_EFFORT)
            if topics.get("pose"):
                self._ros_pubs[vehicle] = (ros2.topic_key(dom, topics["pose"], ros2.POSE_COV), 0)
                announce("MP", topics["pose"], ros2.POSE_COV, ros2.QOS_DEFAULT)

    def publish_ros_pose(self, vehicle: str, body: dict) -> None:
        if vehicle not in self._ros_pubs:
            return
        key, seq = self._ros_pubs[vehicle]
        self._ros_pubs[vehicle] = (key, seq + 1)
        cdr = ros2.pose_to_cdr(body["stamp"], self.conf["ros2"]["frame_id"], body["x"], body["y"], body["yaw"],
                               np.asarray(body["cov"]))
        gid = bytes.fromhex(str(self.session.zid()).rjust(32, "0"))[-ros2.GID_SIZE:]
        att = ros2.Attachment(seq + 1, time.time_ns(), gid).encode()
        self.session.put(key, cdr, attachment=att)


def _ros_image_cb(w: VehicleWorker, cam: str, key: str):
    return lambda sample: w.put_image(cam, sample.payload.to_bytes(), key, ros=True)


def _ros_fifo_cb(w: VehicleWorker, stream: str, key: str):
    return lambda sample: w.put(_Item(stream, key, sample.payload.to_bytes(), None, time.monotonic()))


def run_service(conf: dict, stop_event: threading.Event, ready_event: threading.Event | None = None,
                localizer_factory: LocalizerFactory | None = None,
                engine_factory: EngineFactory | None = None) -> dict:
    """Serve until ``stop_event`` is set; returns the final status. Sets ``ready_event`` once declared."""
    with Service(conf, localizer_factory, engine_factory) as svc:
        if ready_event is not None:
            ready_event.set()
        while not stop_event.wait(0.2):
            pass
        return svc.status()


def write_status(path: str | Path, status: dict) -> None:
    Path(path).write_text(json.dumps(status, indent=1))


__all__ = ["Service", "run_service", "VehicleWorker", "GeoOrigin"]

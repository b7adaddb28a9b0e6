"""Every rejected input answered once (also under load), strict decoding, provisional poses, GPS anchors."""

from __future__ import annotations

import json
import threading

import numpy as np
import pytest
from scipy.stats import chi2

from pureacl.app.doubles import OracleLocalizer
from service import protocol as P
from service.drive_events import ground_truth
from service.echo import PoseCollector, query_json
from service.offline import process_drive
from service.replay import replay_drive

KEYS = P.Keys("pureacl/v1", "car1")
LIM = P.Limits(1 << 20, 4096)


def _img(stamp: float, size=(64, 48), encoding="png") -> bytes:
    rng = np.random.default_rng(1)
    return P.encode_image(stamp, "front", (rng.random((size[1], size[0], 3)) * 255).astype(np.uint8), encoding)


def _head(stamp: float, w: int, h: int, enc: str, body: bytes | None) -> bytes:
    head = {"type": "image", "stamp": stamp, "camera": "front", "encoding": enc, "width": w, "height": h}
    return P.pack(head) if body is None else P.pack(head, body)


# bad images whose fault a header check finds: (name, payload at stamp s, code)
BAD_IMAGES = [
    ("calibration_size", lambda s: _img(s, size=(32, 24)), "image_size"),
    ("stamp_backwards", lambda s: _img(1.0), "stamp_backwards"),
    ("huge_16_bytes", lambda s: _head(s, 100000, 100000, "rgb8", b"\x01" * 16), "image_size"),
    ("raw_one_short", lambda s: _head(s, 64, 48, "rgb8", b"\x01" * (64 * 48 * 3 - 1)), "image_size"),
    ("no_body", lambda s: _head(s, 64, 48, "png", None), "image_decode"),
    ("png_other_size", lambda s: _head(s, 64, 48, "png", P.unpack(_img(s, size=(48, 64)), "image", 1 << 20)[1]),
     "image_size"),
    ("jpeg_truncated", lambda s: _img(s, encoding="jpeg")[:-300], "image_decode"),
    ("not_json", lambda s: b"{\"schema\": 1, \"type\": \"image\"" + b"\n" + b"\x00" * 10, "malformed"),
]


def test_bad_images_interleaved_with_a_full_rate_stream_are_each_answered_once(
        endpoint, client, drive1, make_conf, running, errors, wait_until):
    """While a drive streams at full rate into a slow localizer (frames are dropped), every bad image
    gets exactly one error with its code on its key; the ring only ever holds valid images."""
    running(make_conf(endpoint, drive1, sync={"ring_size": 1}),
            localizer_factory=lambda n, s, c: OracleLocalizer(s.drive_dir, delay_s=0.03))
    pub = client.declare_publisher(KEYS.image("front"))
    assert wait_until(lambda: pub.matching_status.matching, 20), "the service never subscribed"
    pub.put(_img(999.5))  # one good frame first, so that an image at stamp 1.0 goes backwards
    assert wait_until(lambda: query_json(client, KEYS.status, "status", timeout=5.0)["vehicles"]["car1"]
                      ["counters"].get("frames", 0) == 1)
    sent: list[str] = []
    stop = threading.Event()

    def stream() -> None:
        replay_drive(drive1, rate=0, session=client, stop_event=stop)

    t = threading.Thread(target=stream)
    t.start()
    try:
        for rnd in range(3):
            for _name, make, code in BAD_IMAGES:
                pub.put(make(2000.0 + rnd))  # far ahead: were it accepted, the stream's frames would go backwards
                sent.append(code)
    finally:
        t.join(timeout=60)
        stop.set()
        pub.undeclare()
    expected = {c: sent.count(c) for c in set(sent)}

    def answered() -> bool:
        got = [e["code"] for e in errors.errors]
        return all(got.count(c) >= n for c, n in expected.items())

    assert wait_until(answered, 20), f"missing answers: sent {expected}, got {[e['code'] for e in errors.errors]}"
    st = query_json(client, KEYS.status, "status", timeout=5.0)
    assert {c: st["errors"].get(c, 0) for c in expected} == expected, "each bad image answered exactly once"
    assert all(e["key"] == KEYS.image("front") and e["vehicle"] == "car1" for e in errors.errors)
    v = st["vehicles"]["car1"]
    assert set(v["errors"]) == set(expected)
    assert wait_until(lambda: query_json(client, KEYS.status, "status", timeout=5.0)["vehicles"]["car1"]
                      ["counters"].get("frames", 0) > 1), "the stream's frames are still processed"
    v = query_json(client, KEYS.status, "status", timeout=5.0)["vehicles"]["car1"]
    assert v["dropped_frames"] > 0, "the stream outran the localizer (the load this test is about)"


def test_deep_json_on_odom_is_malformed_on_the_odom_key(endpoint, client, drive1, make_conf, running, errors,
                                                       wait_until):
    running(make_conf(endpoint, drive1))
    pub = client.declare_publisher(KEYS.odom)
    assert wait_until(lambda: pub.matching_status.matching, 20)
    pub.put(b"[" * 100000 + b"]" * 100000)
    pub.put(json.dumps({"schema": True, "type": "odom", "stamp": 1.0, "v": 1.0, "yaw_rate": 0.0, "var_v": 0.1,
                        "var_yaw_rate": 0.1}).encode())
    pub.undeclare()
    err = errors.wait_code("malformed")
    assert err is not None and err["key"] == KEYS.odom and "levels deep" in err["message"]
    err = errors.wait_code("schema_version")
    assert err is not None and err["key"] == KEYS.odom
    assert not any(e["code"] == "internal" for e in errors.errors)


@pytest.mark.parametrize("header,code", [
    ({"schema": True}, "schema_version"),
    ({"stamp": True}, "malformed"),
    ({"v": "1.0"}, "malformed"),
    ({"stamp": 1e400}, "nonfinite"),
])
def test_odom_types_are_strict(header, code):
    body = {"schema": 1, "type": "odom", "stamp": 1.0, "v": 1.0, "yaw_rate": 0.0, "var_v": 0.1, "var_yaw_rate": 0.1}
    payload = json.dumps({**body, **header}).encode()
    with pytest.raises(P.BadInput) as e:
        P.decode_odom(payload, LIM)
    assert e.value.code == code


def test_gps_and_calibration_types_are_strict():
    gps = {"schema": 1, "type": "gps", "stamp": 1.0, "lat": 48.0, "lon": 11.0, "alt": 0.0,
           "cov": [[True, 0], [0, 1]]}
    with pytest.raises(P.BadInput, match="list of numbers"):
        P.decode_gps(json.dumps(gps).encode(), LIM)
    cal = json.loads(P.encode_calibration("front", np.eye(3) * 100, 64, 48, np.eye(4)))
    P.decode_calibration(json.dumps(cal).encode(), LIM)  # the good one passes
    for bad in ({"width": True}, {"height": 48.0}, {"K": [[1, 0, 0], [0, 1, 0]]}):
        with pytest.raises(P.BadInput) as e:
            P.decode_calibration(json.dumps({**cal, **bad}).encode(), LIM)
        assert e.value.code == "malformed"


def test_json_depth_ignores_brackets_inside_strings():
    assert P.json_depth(b'{"a": [[1, 2], [3]], "s": "[[[[{{{{"}') == 3
    assert P.json_depth(b'"\\"[[[["') == 0
    assert P.json_depth(b"[" * 50) == 50


def test_every_camera_set_gets_one_fused_pose_and_provisional_ones_are_honest(drive1):
    """Before fusion's start-up the poses are provisional (GPS + odometry), marked initializing, and their
    covariance covers the true error (chi-square 99.9 % on x, y for at least 95 % of them)."""
    out = process_drive(drive1, _offline_conf(drive1), localizer_factory=lambda n, s, c: OracleLocalizer(s.drive_dir))
    n = sum(1 for _ in open(drive1 / "frames.csv")) - 1
    stamps = [p["stamp"] for p in out["fused"]]
    assert len(stamps) == n == len(set(stamps)), "one pose_fused per camera set"
    init = [p for p in out["fused"] if p["initializing"]]
    assert 0 < len(init) < n and all(not p["initializing"] for p in out["fused"][len(init):])
    gt_t, gt = ground_truth(drive1)
    thr = chi2.ppf(0.999, 2)
    inside = []
    for p in init:
        e = gt[np.argmin(np.abs(gt_t - p["stamp"])), :2] - [p["x"], p["y"]]
        cov = np.asarray(p["cov"])[:2, :2]
        inside.append(float(e @ np.linalg.solve(cov, e)) < thr)
        assert np.all(np.linalg.eigvalsh(np.asarray(p["cov"])) > 0)
    assert np.mean(inside) >= 0.95, f"{np.mean(inside):.2f} of provisional poses within their covariance"
    # PureACL runs from fusion's prediction, so from the set after the one that completed start-up
    after = [p["stamp"] for p in out["fused"][len(init) + 1:]]
    assert [v["stamp"] for v in out["visual"]] == after, "one pose_visual per PureACL run"


def test_first_frame_before_any_gps_is_published_as_unknown(drive1):
    from service.core import VehicleProcessor
    from service.factories import build_processor
    from service.journal import Journal
    from service.provisional import UNKNOWN_VAR
    from service.vehicles import load_vehicle_setup

    conf = _offline_conf(drive1)
    setup = load_vehicle_setup(conf["vehicles"]["car1"], conf)
    proc: VehicleProcessor = build_processor("car1", setup, conf, Journal(":memory:"),
                                             lambda n, s, c: OracleLocalizer(s.drive_dir))
    outs = proc.on_camera_set(1000.0, {"front": np.zeros((48, 64, 3), np.uint8)})
    (fused,) = [o.body for o in outs if o.stream == "pose/fused"]
    assert fused["initializing"] and fused["cov"][0][0] == UNKNOWN_VAR and P.pack(fused)


def test_gps_attaches_when_the_camera_frames_around_it_were_dropped(drive1):
    """Only every 4th camera set is processed (the others dropped): no fix is lost to ``no_frame``."""
    from service.drive_events import events
    from service.factories import build_processor
    from service.journal import Journal
    from service.offline import feed_sensor
    from service.vehicles import load_vehicle_setup

    conf = _offline_conf(drive1)
    setup = load_vehicle_setup(conf["vehicles"]["car1"], conf)
    proc = build_processor("car1", setup, conf, Journal(":memory:"), lambda n, s, c: OracleLocalizer(s.drive_dir))
    n_gps, k = 0, 0
    for ev in events(drive1):
        if feed_sensor(proc, ev):
            n_gps += ev.kind == "gps"
            continue
        if k % 4 == 0:
            proc.on_camera_set(ev.stamp, {"front": np.zeros((48, 64, 3), np.uint8)})
        k += 1
    assert proc.rejected.get("gps:no_frame", 0) == 0, dict(proc.rejected)
    assert proc.counters["gps_anchor_frames"] > 0 and n_gps > 0
    assert proc.counters["frames"] == (k + 3) // 4


def test_nonfinite_pureacl_result_is_rejected_and_the_set_still_fused(endpoint, client, drive1, make_conf,
                                                                      running, errors):
    class NaNSometimes(OracleLocalizer):
        def localize(self, images, T_init, stamp, prior_cov=None):
            est = super().localize(images, T_init, stamp)
            if self.calls % 3 == 0:
                est.cov_map = est.cov_map * np.nan
            return est

    running(make_conf(endpoint, drive1), localizer_factory=lambda n, s, c: NaNSometimes(s.drive_dir))
    with PoseCollector(client, vehicle="car1") as fused:
        replay_drive(drive1, rate=0, session=client, max_frames=40, lockstep=True, lockstep_timeout=20)
        assert fused.wait(40, timeout=20), f"{len(fused.poses)} of 40 fused poses"
    err = errors.wait_code("nonfinite")
    assert err is not None and err["key"] == KEYS.image("front")
    assert not any(e["code"] == "internal" for e in errors.errors)


def _offline_conf(drive):
    from service.settings import load_service_config

    return load_service_config(update={"vehicles": {"car1": {"calibration": str(drive / "meta.json")}},
                                       "localizer": {"kind": "oracle"}, "journal": {"path": ":memory:"}})


def test_odometry_in_pose_form_is_decoded_strictly_and_fused(drive1):
    """``"form": "pose"`` odometry (x, y, yaw in the odometry's own frame) drives fusion like the twist form."""
    from service.drive_events import events
    from service.factories import build_processor
    from service.journal import Journal
    from service.offline import feed_sensor
    from service.vehicles import load_vehicle_setup

    m = P.decode_odom(P.encode_odom_pose(2.0, 1.0, -2.0, 0.5, np.diag([0.01, 0.01, 1e-4])), LIM)
    assert isinstance(m, P.OdomPoseMsg) and m.stamp == 2.0 and m.pose.tolist() == [1.0, -2.0, 0.5]
    for bad in ({"form": "velocity"}, {"x": True}, {"cov": [[1, 0], [0, 1]]}):
        head = {"schema": 1, "type": "odom", "form": "pose", "stamp": 1.0, "x": 0.0, "y": 0.0, "yaw": 0.0, **bad}
        with pytest.raises(P.BadInput):
            P.decode_odom(json.dumps(head).encode(), LIM)
    conf = _offline_conf(drive1)
    setup = load_vehicle_setup(conf["vehicles"]["car1"], conf)
    runs = {}
    for form in ("twist", "pose"):
        proc = build_processor("car1", setup, conf, Journal(":memory:"), lambda n, s, c: OracleLocalizer(s.drive_dir))
        odo, last, fused = np.array([5.0, -3.0, 1.0]), None, []  # any fixed frame of the odometry's own
        for ev in events(drive1):
            if ev.kind == "odom" and form == "pose":
                d = ev.data
                if last is not None:
                    dt = ev.stamp - last[0]
                    odo = odo + [last[1] * dt * np.cos(odo[2]), last[1] * dt * np.sin(odo[2]), last[2] * dt]
                last = (ev.stamp, d["v"], d["yaw_rate"])
                proc.on_odom(P.OdomPoseMsg(ev.stamp, odo.copy(), None))
            elif not feed_sensor(proc, ev):
                outs = proc.on_camera_set(ev.stamp, {"front": np.zeros((48, 64, 3), np.uint8)})
                fused += [o.body for o in outs if o.stream == "pose/fused" and not o.body["initializing"]]
        runs[form] = fused
    gt_t, gt = ground_truth(drive1)
    for form, fused in runs.items():
        err = [np.hypot(*(gt[np.argmin(np.abs(gt_t - p["stamp"])), :2] - [p["x"], p["y"]])) for p in fused]
        assert len(fused) > 20 and np.median(err) < 0.5, (form, np.median(err))

"""A vehicle that drives off the satellite map (or whose PureACL raises) keeps getting fused poses.

Regression: a ``map_coverage`` error (or a localizer exception) left the camera set out of the fusion, so no
fused pose was published for it and the GPS fixes of those frames found no frame to attach to.
"""

from __future__ import annotations

import numpy as np

from pureacl.app.doubles import OracleLocalizer
from service import protocol as P
from service.core import VehicleProcessor
from service.drive_events import events, ground_truth
from service.echo import PoseCollector, query_json
from service.journal import Journal
from service.offline import feed_sensor
from service.protocol import ServiceError
from service.replay import replay_drive
from service.settings import load_service_config
from service.vehicles import load_vehicle_setup

KEYS = P.Keys("pureacl/v1", "car1")
RADIUS_M = 15.0     # the "tiles" cover this disc around the start


class OffMapAfter(OracleLocalizer):
    """Oracle inside a disc around the start of the drive, ``map_coverage`` outside (as PatchCache raises)."""

    def localize(self, images, T_init, stamp, prior_cov=None):
        if np.linalg.norm(np.asarray(T_init[:2]) - self.poses[0, :2]) > RADIUS_M:
            raise P.BadInput("map_coverage", f"satellite map does not cover ENU ({T_init[0]:.1f}, {T_init[1]:.1f})")
        return super().localize(images, T_init, stamp)


class RaisesAfter(OracleLocalizer):
    """A localizer bug on every frame after ``after`` stamps."""

    after = 20

    def localize(self, images, T_init, stamp, prior_cov=None):
        if self.calls >= self.after:
            raise RuntimeError("simulated PureACL failure")
        return super().localize(images, T_init, stamp)


def test_off_map_frames_are_still_fused_over_zenoh(endpoint, client, drive1, make_conf, running, errors):
    running(make_conf(endpoint, drive1), localizer_factory=lambda n, s, c: OffMapAfter(s.drive_dir))
    stamps_gt, poses_gt = ground_truth(drive1)
    off = np.linalg.norm(poses_gt[:, :2] - poses_gt[0, :2], axis=1) > RADIUS_M + 5.0
    assert 20 <= off.sum() < len(off) - 10        # the drive leaves the covered disc for good
    with PoseCollector(client, vehicle="car1") as fused:
        replay_drive(drive1, rate=0, session=client, lockstep=True, lockstep_timeout=30)
        st = query_json(client, KEYS.status, "status", timeout=5.0)["vehicles"]["car1"]
        assert fused.wait(st["latency_ms"]["n"], timeout=10)
    assert errors.wait_code("map_coverage") is not None
    n_err = st["errors"]["map_coverage"]
    assert n_err >= off.sum() and st["counters"]["localize_errors"] == n_err
    assert st["counters"]["frames_without_prior"] >= n_err and st["counters"]["frames"] == len(stamps_gt)
    by_stamp = {p["stamp"]: p for p in fused.poses}
    off_stamps = stamps_gt[off]
    assert all(s in by_stamp for s in off_stamps)            # a fused pose for every off-map frame
    err = [np.hypot(by_stamp[s]["x"] - p[0], by_stamp[s]["y"] - p[1]) for s, p in zip(off_stamps, poses_gt[off])]
    assert max(err) < 6.0                                    # odometry + GPS keep it on the road
    fusion = st["fusion"]                                    # every fix found a frame and was used
    assert fusion.get("gps_no_frame", 0) == 0 and fusion["gps_accepted"] >= fusion["gps_received"] - 2


def test_localizer_exception_still_fuses_the_frame(drive1):
    conf = load_service_config(update={"vehicles": {"car1": {"calibration": str(drive1 / "meta.json")}}})
    setup = load_vehicle_setup(conf["vehicles"]["car1"], conf)
    from fusion.engine import FusionEngine

    proc = VehicleProcessor("car1", FusionEngine(conf["fusion"], setup.origin), RaisesAfter(setup.drive_dir),
                            setup.origin, Journal(":memory:"))
    fused, errs, frames, raised = {}, [], [], []
    for ev in events(drive1):
        try:
            if not feed_sensor(proc, ev):
                frames.append(ev.stamp)
                outs = proc.on_camera_set(ev.stamp, {"front": np.zeros((48, 64, 3), np.uint8)})
                fused.update({o.body["stamp"]: o.body for o in outs if o.stream == "pose/fused"})
                errs += proc.pop_errors()
        except ServiceError as e:
            raised.append(e)
    assert not raised
    assert len(errs) >= 15 and all(e.code == "internal" and "simulated" in e.message for e in errs)
    assert proc.counters["localize_errors"] == len(errs) and proc.counters["frames"] == len(frames)
    failed = frames[-len(errs):]                            # PureACL fails from some frame on, for good
    assert all(s in fused for s in failed)                  # every failed frame still has a fused pose
    stamps_gt, poses_gt = ground_truth(drive1)
    err = [np.hypot(fused[s]["x"] - poses_gt[i, 0], fused[s]["y"] - poses_gt[i, 1])
           for s, i in zip(failed, np.searchsorted(stamps_gt, failed))]
    assert max(err) < 6.0
    st = proc.engine.stats()
    assert st["frames"] == len(frames) and st.get("gps_no_frame", 0) == 0 and st["gps_accepted"] > 0


def test_the_localizer_gets_fusions_prediction_and_its_covariance(drive1):
    """PureACL's prior comes with fusion's predicted covariance, which picks its uncertainty model."""
    from fusion.engine import FusionEngine

    class Records(OracleLocalizer):
        seen: list = []

        def localize(self, images, T_init, stamp, prior_cov=None):
            self.seen.append((stamp, np.array(T_init, float), None if prior_cov is None else np.array(prior_cov)))
            return super().localize(images, T_init, stamp)

    conf = load_service_config(update={"vehicles": {"car1": {"calibration": str(drive1 / "meta.json")}}})
    setup = load_vehicle_setup(conf["vehicles"]["car1"], conf)
    loc = Records(setup.drive_dir)
    proc = VehicleProcessor("car1", FusionEngine(conf["fusion"], setup.origin), loc, setup.origin, Journal(":memory:"))
    checked = 0
    for ev in events(drive1):
        if not feed_sensor(proc, ev):
            before = proc.engine.predict(ev.stamp)
            proc.on_camera_set(ev.stamp, {"front": np.zeros((48, 64, 3), np.uint8)})
            if before is not None and loc.seen and loc.seen[-1][0] == ev.stamp:
                assert np.allclose(loc.seen[-1][1], before[0]) and np.allclose(loc.seen[-1][2], before[1])
                checked += 1
    assert checked > 20
    covs = [c for _, _, c in loc.seen if c is not None]
    assert len(covs) > 20 and all(c.shape == (3, 3) and np.all(np.linalg.eigvalsh(c) > 0) for c in covs)

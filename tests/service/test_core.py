"""VehicleProcessor without zenoh: an engine failure is contained and the engine rebuilt from the journal."""

from __future__ import annotations

import numpy as np

from fusion.engine import FusionEngine
from pureacl.app.doubles import OracleLocalizer
from service.core import VehicleProcessor
from service.drive_events import events
from service.journal import Journal
from service.offline import feed_sensor
from service.protocol import ServiceError
from service.settings import load_service_config
from service.vehicles import load_vehicle_setup


class FlakyEngine(FusionEngine):
    """Raises once, on the ``fail_at``-th add_frame of the whole test (after touching its state)."""

    calls = 0

    def __init__(self, conf, origin, fail_at: int):
        super().__init__(conf, origin)
        self.fail_at = fail_at

    def add_frame(self, stamp):
        FlakyEngine.calls += 1
        if FlakyEngine.calls == self.fail_at:
            self.stamps.append(float(stamp))  # leave the engine inconsistent, as a real bug would
            raise IndexError("simulated iSAM2 failure")
        return super().add_frame(stamp)


def _run(drive, fail_at: int | None):
    conf = load_service_config(update={"vehicles": {"car1": {"calibration": str(drive / "meta.json")}}})
    setup = load_vehicle_setup(conf["vehicles"]["car1"], conf)
    FlakyEngine.calls = 0

    def make():
        return FlakyEngine(conf["fusion"], setup.origin, fail_at or -1)

    proc = VehicleProcessor("car1", make(), OracleLocalizer(setup.drive_dir), setup.origin, Journal(":memory:"),
                            engine_factory=make)
    errors, fused = [], {}
    for ev in events(drive):
        try:
            if not feed_sensor(proc, ev):
                outs = proc.on_camera_set(ev.stamp, {"front": np.zeros((48, 64, 3), np.uint8)}) + proc.pop_pending()
                fused.update({o.body["stamp"]: o.body for o in outs if o.stream == "pose/fused"})
        except ServiceError as e:
            errors.append(e)
    return proc, errors, fused


def test_engine_failure_rebuilds_from_journal(drive1):
    ref, ref_err, ref_fused = _run(drive1, None)
    proc, errors, fused = _run(drive1, fail_at=40)
    assert not ref_err and [e.code for e in errors] == ["internal"] and "rebuilt" in errors[0].message
    assert proc.counters["engine_rebuilds"] == 1 and proc.counters["frames"] == ref.counters["frames"] - 1
    dropped = set(ref_fused) - set(fused)
    assert len(dropped) == 1  # only the failing frame is missing; every later frame is fused again
    later = [s for s in ref_fused if s > max(dropped) + 1.0]
    assert later and all(abs(fused[s]["x"] - ref_fused[s]["x"]) < 0.5 for s in later)

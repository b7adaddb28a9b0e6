"""How one vehicle's processing is put together: fusion engine, localizer, processor.

The zenoh server (:mod:`service.server`) and the offline reference (:mod:`service.offline`) both build
their :class:`~service.core.VehicleProcessor` with :func:`build_processor`, so the two agree by construction.
The service builds only the real PureACL localizer; a caller that wants another one (a test double such as
``pureacl.app.doubles.OracleLocalizer`` for ``localizer.kind: oracle``) passes a ``localizer_factory``.
"""

from __future__ import annotations

from collections.abc import Callable
from typing import TYPE_CHECKING, Any

import torch

from pureacl.errors import ConfigError
from pureacl.model import FrameLocalizer, rig_for

from .core import VehicleProcessor
from .journal import Journal
from .localizer import Localizer, ModelLocalizer, patch_geometry
from .provisional import ReceiverNoise
from .vehicles import VehicleSetup, open_vehicle_map

if TYPE_CHECKING:  # gtsam is imported only when an engine is built: replay, echo and healthcheck need none
    from fusion.engine import FusionEngine

__all__ = ["LocalizerFactory", "EngineFactory", "build_processor", "build_map_localizer",
           "default_engine_factory", "default_localizer_factory"]

# (vehicle name, its setup, the service config) -> a localizer / a fresh fusion engine
LocalizerFactory = Callable[[str, VehicleSetup, dict[str, Any]], Localizer]
EngineFactory = Callable[[str, VehicleSetup, dict[str, Any]], "FusionEngine"]


def default_engine_factory(name: str, setup: VehicleSetup, conf: dict[str, Any]) -> FusionEngine:
    """The ``fusion`` section's :class:`fusion.engine.FusionEngine` in the vehicle's ENU frame."""
    from fusion.engine import FusionEngine  # here, not at the top: importing the service needs no gtsam

    return FusionEngine(conf["fusion"], setup.origin)


def default_localizer_factory(name: str, setup: VehicleSetup, conf: dict[str, Any]) -> Localizer:
    """PureACL (``localizer.kind: model``); other kinds are the caller's to inject."""
    kind = conf["localizer"]["kind"]
    if kind != "model":
        raise ConfigError(f"localizer.kind {kind!r} is not built by the service: pass a localizer_factory "
                          "(`pureacl serve` and the tests use pureacl.app.doubles.localizer_factory)")
    return build_map_localizer(setup, conf)


def build_map_localizer(setup: VehicleSetup, conf: dict[str, Any]) -> ModelLocalizer:
    """PureACL (``localizer.checkpoint`` or the shipped weights for the rig) on patches of the vehicle's map
    source, whatever it is (XYZ folder, MBTiles, GeoTIFF, URL template: :func:`pureacl.data.maps.open_map`)."""
    lc = conf["localizer"]
    if lc["threads"]:
        torch.set_num_threads(int(lc["threads"]))
    source = open_vehicle_map(setup, conf)
    size, mpp = patch_geometry(lc, rig_for(len(setup.rig.names)))
    return ModelLocalizer(FrameLocalizer.from_checkpoint(lc["checkpoint"], setup.rig, source, setup.origin, size,
                                                         mpp, lc["device"], sat_reuse_m=lc["sat_reuse_m"]),
                          lc["tracking_uncertainty"])


def build_processor(name: str, setup: VehicleSetup, conf: dict[str, Any], journal: Journal,
                    localizer_factory: LocalizerFactory | None = None,
                    engine_factory: EngineFactory | None = None) -> VehicleProcessor:
    """One vehicle's processor (fusion engine, localizer, journal) as the service builds it; the
    offline reference (:func:`service.offline.process_drive`) uses the same construction."""
    make_engine = _bind(engine_factory or default_engine_factory, name, setup, conf)
    sp = conf["localizer"]["startup_prior"]
    engine = make_engine()
    return VehicleProcessor(name, engine, (localizer_factory or default_localizer_factory)(name, setup, conf),
                            setup.origin, journal, conf["limits"]["max_future_s"], conf["localizer"]["every_n"],
                            make_engine, None if sp is None else (sp["max_sigma_xy"], sp["max_sigma_yaw"]),
                            receiver_noise(setup.gps_white_sigma_m, getattr(engine, "conf", {}).get("states")))


def receiver_noise(white_sigma_m: float | None, states: dict | None) -> ReceiverNoise | None:
    """The GPS receiver's error model for the provisional heading: its white noise (None: unknown, so None)
    plus the slow errors fusion models as states (``states.gps_bias*``, ``gps_multipath*``)."""
    if white_sigma_m is None:
        return None
    st, slow = states or {}, []
    if st.get("gps_bias"):
        slow.append((float(st["gps_bias_sigma"]), float(st["gps_bias_tau_s"])))
    if float(st.get("gps_multipath_sigma", 0.0)) > 0:
        slow.append((float(st["gps_multipath_sigma"]), float(st["gps_multipath_tau_s"])))
    return ReceiverNoise(float(white_sigma_m), tuple(slow))


def _bind(factory: EngineFactory, name: str, setup: VehicleSetup, conf: dict[str, Any]) -> Callable[[], FusionEngine]:
    return lambda: factory(name, setup, conf)

"""The structured configs of the cross-view datasets (:class:`~pureacl.data.kitti.KittiCrossView`,
:class:`~pureacl.data.ford.FordCrossView`): one dataclass per section, turned into the datasets'
``default_conf`` by :func:`pureacl.config.structured`. Light on purpose (no torch, no numpy): the schemas
can be read, checked and documented without loading the datasets.
"""

from __future__ import annotations

from dataclasses import dataclass, field
from typing import Literal

from ..config import list_field

__all__ = ["OffsetRangesConf", "KittiConf", "FordSplitsConf", "FordConf"]


@dataclass
class OffsetRangesConf:
    """Largest initial-pose offsets; a sample's offsets are fractions in [-1, 1] of these."""

    lateral: float = 5.0
    longitudinal: float = 5.0
    yaw_deg: float = 15.0


@dataclass
class KittiConf:
    """:attr:`KittiCrossView.default_conf <pureacl.data.kitti.KittiCrossView.default_conf>`."""

    image_size: list[int] | None = None     # [W, H] to resize to, None keeps the native size
    camera_height: float = 1.65             # camera 02 above the ground (m)
    sat_size: int = 256                     # patch side given to the model (px)
    sat_mpp: float = 0.32                   # patch resolution (m/px)
    sat_zoom: int = 18                      # tile resolution: mercator_mpp(lat, zoom, scale)
    sat_scale: int = 2
    offset_ranges: OffsetRangesConf = field(default_factory=OffsetRangesConf)
    seed: int | None = None                 # None: fresh offsets per access; int: reproducible per index
    require_satellite: bool = True          # False: no sat_image / sat_camera (e.g. raw KITTI without tiles)
    # True: add ``ground_mask`` int8 [1, H, W] from ROOT/masks/<date>/<drive>/<frame>.png (simulator:
    # 1 ground plane, 0 sky or object; -1 everywhere when a frame has no mask file)
    masks: bool = False
    # evaluation of a reused satellite patch (pureacl.model.FrameLocalizer sat_reuse_m): the patch is cut
    # around a point this many metres from the prior, in a direction drawn per index; 0: around the prior
    patch_offset_m: float = 0.0
    # the frame of T_gt and T_init: "world" (the vehicle's true pose) or "map" (the pose the satellite map
    # shows: the world pose shifted by the map's misregistration, ROOT/logs/<drive>/meta.json "map_shift_m",
    # which simulator worlds record). Train on "map": a network cannot see a map's shift, only learn places
    truth: Literal["world", "map"] = "world"


@dataclass
class FordSplitsConf:
    """Split name -> Ford-CVL log ids."""

    train: list[str] = list_field("2017-08-04-V2-Log4")
    val: list[str] = list_field("2017-10-26-V2-Log4")
    test: list[str] = list_field("2017-10-26-V2-Log4")


@dataclass
class FordConf:
    """:attr:`FordCrossView.default_conf <pureacl.data.ford.FordCrossView.default_conf>`."""

    # a non-empty subset of the rig's cameras FL, RR, SL, SR (checked by FordCrossView)
    cameras: list[str] = list_field("FL", "RR", "SL", "SR")
    image_size: list[int] | None = None            # [W, H] for every camera; None keeps the native size
    camera_heights: dict[str, float] | None = None  # {name: m} overrides (see the pureacl.data.ford docstring)
    sat_size: int = 256
    sat_mpp: float = 0.32
    offset_ranges: OffsetRangesConf = field(default_factory=OffsetRangesConf)
    seed: int | None = None                        # None: fresh offsets per access; int: reproducible per index
    stride: int = 1                                # keep every stride-th frame
    require_satellite: bool = True
    splits: FordSplitsConf = field(default_factory=FordSplitsConf)


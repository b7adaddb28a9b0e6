"""The one place where every frame, axis and sign convention of the project is fixed.

Every other module (model, simulator, loaders, fusion, service) uses these conventions and
does not restate them. Names follow the grammar ``T_a2b`` (maps coordinates in frame a to
frame b), ``p3D_a`` (a 3-D point in frame a), ``p2D_sat`` (a satellite pixel) and
``J_out_in`` (Jacobian of ``out`` with respect to ``in``).

Map frame (``map``)
    Local East-North-Up (ENU) metres, anchored at a geodetic origin (lat0, lon0, alt0) on
    the WGS84 ellipsoid (see :mod:`pureacl.geometry.geodesy`). x = east, y = north, z = up.

Body frame (``body``), 3-D
    The vehicle frame of the paper: x forward, y right, z down (FRD). Its origin lies on the
    ground plane, directly below the vehicle reference point, so the ground is the plane
    ``z = 0`` and a point ``h`` metres above the ground has ``z = -h``. A camera's height
    above the ground is ``-T_cam2body.t[2]``.

Planar body frame (``plane``)
    What a 2-D pose acts on: the body frame seen from above with the map's handedness,
    x forward, y **left**. A body point (x, y, z) has planar coordinates (x, -y); use
    :func:`body_to_plane` / :func:`plane_to_body`, never an inline sign flip.

2-D pose ``Pose2`` (x, y, yaw)
    ``T_body2map``: position of the body origin in map metres and the heading. yaw is the
    angle from map east to the body's forward axis, counter-clockwise (towards north)
    positive, in radians, wrapped to [-pi, pi). yaw = 0 faces east, yaw = pi/2 faces north.
    This is the same convention as ``gtsam.Pose2`` and ROS REP-103 (ENU, FLU), so a
    ``Pose2`` converts to GTSAM without sign changes (see :mod:`fusion.adapter`).

Camera frame (``cam``)
    OpenCV: x right, y down, z forward (optical axis). ``T_cam2body`` is a rigid SE(3)
    transform (:class:`pureacl.geometry.se3.Pose3`). Pixel (u, v): u to the right, v down,
    the centre of the top-left pixel is (0, 0). Scaling an image by s maps a pixel
    coordinate c to ``(c + 0.5) * s - 0.5``; cropping at (x0, y0) maps c to ``c - x0``.

Satellite image (``sat``), north-up orthographic
    u grows east, v grows south. :class:`pureacl.geometry.camera.OrthoCamera` holds the
    metres per pixel and the pixel (cu, cv) at which the map point (e0, n0) is imaged:
    ``u = cu + (E - e0) / mpp`` and ``v = cv - (N - n0) / mpp``. Web-Mercator resolution is
    ``156543.03392 * cos(lat) / 2**zoom / scale`` m/px.

Satellite tile centre
    A tile "centred on" a position (a KITTI ``satmap`` centred on the frame's OXTS lat/lon, a
    tile cut for the service, a patch around the prior) images that position at the
    geometric centre of its pixel grid, ``((W - 1) / 2, (H - 1) / 2)`` in the pixel-centre
    convention above: 255.5 for a 512-px KITTI satmap, which is 256 in pixel-*edge*
    coordinates (the boundary between pixels 255 and 256, where a Web-Mercator static-map
    request centred on that point puts it). Reading it as pixel 256 would shift every
    satellite patch by half a pixel, ~0.1 m at 0.2 m/px. :meth:`OrthoCamera.centred` is the
    one place this is written; ``tests/data/test_satmap_centre.py`` checks the writer and
    the reader against it.

Errors (as the papers report them)
    Given an estimate and the ground truth ``T_gt`` (both ``T_body2map``), the position error
    ``t_est - t_gt`` is expressed in the **ground-truth** body frame: its forward component
    is the *longitudinal* error and its right component (body y) the *lateral* error. The
    yaw error is the wrapped difference ``yaw_est - yaw_gt``.

Initial-pose noise
    Offsets of the initial pose are drawn in the ground-truth body frame (longitudinal,
    lateral, yaw), uniform in ±range. An offset triple in [-1, 1]^3 of a KITTI split file is
    (lateral, longitudinal, yaw) as fractions of the ranges.
"""

from __future__ import annotations

import torch

__all__ = ["body_to_plane", "plane_to_body", "wrap_angle"]


def body_to_plane(p_body: torch.Tensor) -> torch.Tensor:
    """Planar coordinates (forward, left) of body points.

    Args:
        p_body: [..., 2] or [..., 3] points in the FRD body frame.
    Returns:
        [..., 2] points in the planar body frame (x forward, y left).
    """
    return torch.stack([p_body[..., 0], -p_body[..., 1]], dim=-1)


def plane_to_body(p_plane: torch.Tensor, z: torch.Tensor | float = 0.0) -> torch.Tensor:
    """FRD body points from planar points, at height ``z`` (down positive, 0 = ground).

    Args:
        p_plane: [..., 2] planar points (forward, left).
        z: scalar or [...] down coordinate.
    Returns:
        [..., 3] body points.
    """
    z = torch.as_tensor(z, dtype=p_plane.dtype, device=p_plane.device).expand(p_plane.shape[:-1])
    return torch.stack([p_plane[..., 0], -p_plane[..., 1], z], dim=-1)


def wrap_angle(a: torch.Tensor) -> torch.Tensor:
    """Wrap angles in radians to [-pi, pi)."""
    return torch.remainder(a + torch.pi, 2 * torch.pi) - torch.pi

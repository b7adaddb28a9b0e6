"""The ground views and the satellite view agree on the ground plane (same season and time)."""

import numpy as np
import torch

from pureacl.geometry import OrthoCamera, Pose2, lift_to_ground, project_ground_to_sat
from pureacl.sim import primitives as P
from pureacl.sim.raycast import GroundRenderer
from pureacl.sim.render import Scene, satellite_top
from pureacl.sim.rigs import make_rig
from pureacl.sim.roads import polyline_normals


def raster_camera(town) -> OrthoCamera:
    """OrthoCamera of the town-grid raster: pixel (0, 0) images ENU (-L/2 + mpp/2, L/2 - mpp/2)."""
    h = town.size_m / 2
    n = town.shape[0]
    return OrthoCamera(torch.tensor([n, n, town.mpp, 0.0, 0.0, -h + town.mpp / 2, h - town.mpp / 2],
                                    dtype=torch.float64))


def lane_pose(town, road=0, frac=0.5):
    r = town.roads.roads[road]
    k = int(len(r.pts) * frac)
    p, t = r.pts[k], r.pts[k + 1] - r.pts[k]
    n = polyline_normals(r.pts)[k]
    return (float(p[0] + n[0] * 1.7), float(p[1] + n[1] * 1.7), float(np.arctan2(t[1], t[0])))


def bilinear(img: np.ndarray, uv: np.ndarray) -> np.ndarray:
    import cv2

    u = uv[:, 0].astype(np.float32)[None]
    v = uv[:, 1].astype(np.float32)[None]
    return cv2.remap(img.astype(np.float32), u, v, cv2.INTER_LINEAR)[0]


def test_ground_pixels_match_satellite_view(small_town):
    """Every ground pixel of every camera shows the satellite-view texture at its lifted point."""
    scene = small_town.scene("summer", 0, 0.6)
    top = satellite_top(scene, P.Primitives())  # the satellite view at the same time
    sat_cam = raster_camera(small_town.town)
    pose = lane_pose(small_town.town)
    T_body2map = Pose2(torch.tensor(pose, dtype=torch.float64))
    for kind in ("front", "surround"):
        rig = make_rig(kind, (96, 48))
        out = GroundRenderer(rig.cameras, rig.T_cam2body, haze_m=None).render(scene, P.Primitives(), pose)
        for c, (cam, T) in enumerate(zip(rig.cameras, rig.T_cam2body)):
            w, h = (int(v) for v in cam.size.tolist())
            vv, uu = np.nonzero(out.ground[c])
            assert len(vv) > 0.08 * w * h
            p2D = torch.tensor(np.stack([uu, vv], 1), dtype=torch.float64)
            p3D, valid = lift_to_ground(cam.to(torch.float64), T.to(torch.float64), p2D)
            assert bool(valid.all())
            uv_sat = project_ground_to_sat(T_body2map, p3D, sat_cam).numpy()
            expect = bilinear(top, uv_sat)
            got = out.images[c][vv, uu].astype(np.float32)
            # ground pixels where the satellite shows a roof/canopy are excluded (occluded from above)
            visible_from_above = np.abs(bilinear(scene.albedo, uv_sat) - expect).max(1) < 1
            visible_from_above &= sat_cam.in_image(torch.from_numpy(uv_sat)).numpy()  # inside the town
            assert visible_from_above.mean() > 0.5
            err = np.abs(got - expect)[visible_from_above]
            assert err.max() <= 1.5, (kind, c, err.max())


def test_planted_marker_seen_where_projected(small_town):
    """A red marker on the ground is red in the satellite view and at its projection in each camera."""
    base = small_town.scene("summer", 0, 0.0)
    town = small_town.town
    pose = lane_pose(town, road=1, frac=0.4)
    rig = make_rig("surround", (160, 96))
    sat_cam = raster_camera(town)
    R = np.array([[np.cos(pose[2]), -np.sin(pose[2])], [np.sin(pose[2]), np.cos(pose[2])]])
    for c, (cam, T) in enumerate(zip(rig.cameras, rig.T_cam2body)):
        # a ground point 6 m along the camera's optical axis
        axis_b = T.R[:, 2].double().numpy()
        p_b = T.t.double().numpy()[:2] + 6.0 * axis_b[:2] / np.linalg.norm(axis_b[:2])
        p_map = np.array(pose[:2]) + R @ np.array([p_b[0], -p_b[1]])
        albedo = base.albedo.copy()
        uv = sat_cam.world2image(torch.tensor(p_map[None])).numpy()[0]
        iu, iv = int(round(uv[0])), int(round(uv[1]))
        albedo[iv - 3:iv + 4, iu - 3:iu + 4] = (255, 0, 0)
        scene = Scene(town, albedo, base.time, P.Primitives())
        top = satellite_top(scene, P.Primitives())
        assert tuple(top[iv, iu]) == (255, 0, 0) or top[iv, iu, 0] > 200
        out = GroundRenderer(rig.cameras, rig.T_cam2body, haze_m=None).render(scene, P.Primitives(), pose)
        p_cam = T.inv().transform(torch.tensor([[p_b[0], p_b[1], 0.0]], dtype=T.R.dtype))
        p2D, vis = cam.project(p_cam)
        assert bool(vis[0])
        u, v = (int(round(x)) for x in p2D[0].tolist())
        px = out.images[c][v, u].astype(int)
        light = base.time.brightness * np.array(base.time.tint)
        assert px[0] > 150 * min(light[0], 1) and px[1] < 40 and px[2] < 40, (rig.names[c], px)
        red = (out.images[c][..., 0] > 150) & (out.images[c][..., 1] < 40)
        assert red.sum() >= 1

"""Off-ground and moving masks flag exactly the pixels of planted objects; occlusion is nearest-hit."""

import numpy as np
import torch

from pureacl.sim import primitives as P
from pureacl.sim.raycast import GroundRenderer
from pureacl.sim.render import Scene
from pureacl.sim.rigs import make_rig


def empty_scene(town_assets) -> Scene:
    base = town_assets.scene("summer", 0, 0.0)
    return Scene(base.town, base.albedo, base.time, P.Primitives())


def project(rig, p_body: np.ndarray) -> np.ndarray:
    cam, T = rig.cameras[0], rig.T_cam2body[0]
    p2D, vis = cam.project(T.inv().transform(torch.tensor(p_body, dtype=T.R.dtype)))
    assert bool(vis.all())
    return p2D.numpy()


def test_planted_box_and_moving_car_masks(small_town):
    scene = empty_scene(small_town)
    rig = make_rig("front", (160, 48))
    pose = (0.0, 0.0, 0.7)  # body at the town centre, heading 40 deg north of east
    c, s = np.cos(pose[2]), np.sin(pose[2])

    def to_map(fwd, right):
        return fwd * c + right * s, fwd * s - right * c  # planar (fwd, left=-right) rotated by yaw

    b = P.PrimitiveBuilder()
    bx, by = to_map(12.0, -3.0)  # static box 12 m ahead, 3 m left
    b.box(bx, by, 0.0, 2.0, 1.0, 1.0, pose[2], [0.2, 0.4, 0.8], P.WALL)
    mx, my = to_map(20.0, 3.0)  # moving car 20 m ahead, 3 m right
    P.car(b, mx, my, pose[2], [0.9, 0.1, 0.1], True, np.random.default_rng(0))
    out = GroundRenderer(rig.cameras, rig.T_cam2body, haze_m=None).render(scene, b.build(), pose)
    off, mov, gnd = out.offground[0], out.moving[0], out.ground[0]
    (u1, v1), (u2, v2) = project(rig, np.array([[11.0, -3.0, -1.0], [18.0, 3.0, -0.7]])).round().astype(int)
    assert off[v1, u1] and not mov[v1, u1] and not gnd[v1, u1]
    assert abs(out.depth[0][v1, u1] - np.linalg.norm([11.0, -3.0, -1.0 + 1.65])) < 0.05
    assert off[v2, u2] and mov[v2, u2]
    assert not (mov & ~off).any() and not (off & gnd).any()
    # nothing else is off the ground: a pixel is off-ground iff its ray meets a planted object
    assert off.sum() == (off & (out.depth[0] < 30)).sum()
    below = np.zeros_like(gnd)
    below[30:] = True
    assert (gnd | off)[below].all()  # everything below the horizon is ground or object
    sky = ~gnd & ~off
    assert sky[:5].all() and not sky[30:].any()


def test_nearest_hit_wins(small_town):
    scene = empty_scene(small_town)
    rig = make_rig("front", (64, 24))
    b = P.PrimitiveBuilder()
    b.box(10.0, 0.0, 0.0, 3.0, 0.5, 2.0, 0.0, [0.0, 0.0, 1.0], P.WALL)  # near, blue
    b.box(15.0, 0.0, 0.0, 3.0, 0.5, 4.0, 0.0, [1.0, 0.0, 0.0], P.WALL)  # far, red, larger
    out = GroundRenderer(rig.cameras, rig.T_cam2body, haze_m=None).render(scene, b.build(), (0.0, 0.0, 0.0))
    img, d = out.images[0].astype(int), out.depth[0]
    u, v = 31, 11  # image centre: looks straight at both boxes
    assert img[v, u, 2] > img[v, u, 0] and abs(d[v, u] - 9.5) < 0.05
    far = out.offground[0] & (d > 14) & (d < 16)
    assert far.any() and (img[far][:, 0] > img[far][:, 2]).all()

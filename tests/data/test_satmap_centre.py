"""The satellite tile-centre convention: a 512-px KITTI satmap centred on the OXTS position images
it at pixel 255.5 (the grid's geometric centre, pixel-centre coordinates), and the reader's patch
puts the true position at its own centre."""

import numpy as np
import torch

from pureacl.data.kitti import KittiCrossView, KittiLayoutWriter, write_split
from pureacl.geometry import OrthoCamera, camera_extrinsics


def _centroid(img: np.ndarray) -> tuple[float, float]:
    w = img.astype(np.float64)
    w = np.clip(w - np.median(w), 0, None)
    v, u = np.mgrid[0:img.shape[0], 0:img.shape[1]]
    return float((u * w).sum() / w.sum()), float((v * w).sum() / w.sum())


def test_orthocamera_centred_is_the_grid_centre():
    cam = OrthoCamera.centred(512, 512, 0.2, 10.0, -3.0, dtype=torch.float64)
    p = cam.world2image(torch.tensor([[10.0, -3.0]], dtype=torch.float64))
    assert p.tolist() == [[255.5, 255.5]]
    # pixel 256 is half a pixel = 0.1 m east (and 0.1 m south) of the centre
    e, n = cam.image2world(torch.tensor([[256.0, 256.0]], dtype=torch.float64))[0].tolist()
    assert abs(e - 10.1) < 1e-9 and abs(n - (-3.1)) < 1e-9


def test_kitti_satmap_centre_round_trip(tmp_path):
    W, H = 320, 96
    K = [[160.0, 0, 159.5], [0, 160.0, 47.5], [0, 0, 1]]
    sat = np.full((512, 512, 3), 40, np.uint8)
    sat[255:257, 255:257] = 255          # a 2x2 marker whose centroid is pixel (255.5, 255.5)
    assert _centroid(sat[..., 0]) == (255.5, 255.5)
    oxts = [49.0, 8.4, 110.0, 0, 0, 0.7] + [0.0] * 17 + [0.1, 0.1, 4, 10, 5, 5, 6]
    with KittiLayoutWriter(tmp_path, "2011_09_26", "2011_09_26_drive_0001_sync", K, (W, H),
                           camera_extrinsics(0.0, 1.65), 1.65) as w:
        w.add_frame(0, np.zeros((H, W, 3), np.uint8), oxts, 1.3e9, sat)
    write_split(tmp_path, "test", ["2011_09_26/2011_09_26_drive_0001_sync/0000000000.png 0 0 0"])  # no offset
    s = KittiCrossView(tmp_path, "test", {"sat_size": 256, "sat_mpp": 0.196})[0]
    patch = s["sat_image"][0].numpy()
    # the true position (the patch's origin with zero offsets) is imaged at the patch centre...
    c = s["sat_camera"].world2image(s["T_gt"].t[None].double())[0]
    assert torch.allclose(c, torch.tensor([127.5, 127.5], dtype=c.dtype), atol=1e-6)
    # ... and so is the marker, to a small fraction of a pixel (a 256-px reading would be off by ~0.5)
    u, v = _centroid(patch)
    assert abs(u - 127.5) < 0.1 and abs(v - 127.5) < 0.1

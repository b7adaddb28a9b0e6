"""Ford-CVL writer -> reader round trip with four cameras, and the satellite pairing."""

import math

import numpy as np
import pytest
import torch

from pureacl.data.ford import (
    PUBLISHED_HEIGHTS,
    FordCrossView,
    FordLayoutWriter,
    R_to_quat,
    parse_satellite_name,
    quat_to_R,
)
from pureacl.data.sample import SatelliteCoverageError, collate
from pureacl.geometry import Camera, GeoOrigin, camera_extrinsics, mercator_mpp, pose_errors

LOG = "2017-10-26-V2-Log4"
W, H, TILE = 64, 36, 640
RIG = {"FL": (0.0, 1.60, 1.2, -0.4), "RR": (160.0, 1.62, -0.9, 0.5), "SL": (-90.0, 1.55, 0.2, -0.8),
       "SR": (90.0, 1.53, 0.2, 0.8)}
ORIGIN = GeoOrigin(42.30, -83.23, 180.0)


@pytest.fixture(scope="module")
def layout(tmp_path_factory, pattern_tile):
    root = tmp_path_factory.mktemp("ford")
    cams = {n: (Camera(torch.tensor([W, H, 50.0 + i, 51.0 + i, 31.5, 17.0 + i])),
                camera_extrinsics(yaw, h, x, y, pitch_deg=2.0))
            for i, (n, (yaw, h, x, y)) in enumerate(RIG.items())}
    rng = np.random.default_rng(0)
    truth, sats = [], []
    with FordLayoutWriter(root, LOG, cams, ORIGIN) as w:
        for i in range(5):
            e, n = 6.0 * i - 10, -4.0 * i + 3
            lat, lon, _ = ORIGIN.from_enu(e, n)
            yaw = 2.5 - 1.4 * i
            images = {c: rng.integers(0, 256, (H, W, 3), dtype=np.uint8) for c in cams}
            sat = {}
            if i in (0, 3):  # two satellite images, each serving the following frames
                slat, slon, _ = ORIGIN.from_enu(e + 5, n - 7)
                sat = {"sat_tile": pattern_tile(TILE, mercator_mpp(float(slat), 18, 2)),
                       "sat_lat": float(slat), "sat_lon": float(slon)}
                sats.append((float(slat), float(slon)))
            w.add_frame(i, 1508000000.0 + 0.1 * i, images, float(lat), float(lon), 180.0, yaw, **sat)
            truth.append((images, float(lat), float(lon), yaw, len(sats) - 1))
    return root, cams, truth, sats


def test_quaternion_round_trip():
    for yaw, pitch in ((0, 0), (170, 5), (-90, 30), (180, 0)):
        R = camera_extrinsics(yaw, 1.5, pitch_deg=pitch, dtype=torch.float64).R.numpy()
        np.testing.assert_allclose(quat_to_R(*R_to_quat(R)), R, atol=1e-12)


def test_layout_files(layout):
    root, _, _, sats = layout
    info = root / LOG / "info_files"
    assert (info / f"{LOG}-FL-names.txt").read_text().splitlines()[0] == f"{LOG}-FL"
    assert np.load(info / "groundview_gps.npy").shape == (5, 3)
    np.testing.assert_array_equal(np.load(info / "groundview_satellite_pair.npy"), [0, 0, 0, 1, 1])
    names = sorted(p.name for p in (root / LOG / "Satellite_Images_18").glob("*.png"))
    assert [parse_satellite_name(n)[0] for n in names] == [0, 1]
    assert names[0].endswith("_zoom_18_size_320x320_scale_2.png")
    assert parse_satellite_name(names[1])[1:] == pytest.approx(sats[1])
    for f in ("cameraFrontLeftIntrinsics.yaml", "cameraSideRight_body.yaml"):
        assert (root / "V2" / f).exists()


def test_round_trip_four_cameras(layout):
    root, cams, truth, _ = layout
    ds = FordCrossView(root, LOG, {"seed": 0})
    assert len(ds) == 5
    s = ds[4]
    images, lat, lon, yaw, _ = truth[4]
    assert s["camera_names"] == ["FL", "RR", "SL", "SR"] and s["images"].shape == (4, 3, H, W)
    for k, name in enumerate(s["camera_names"]):
        np.testing.assert_array_equal((s["images"][k].permute(1, 2, 0) * 255).round().byte().numpy(), images[name])
        torch.testing.assert_close(s["cameras"].data[k], cams[name][0].data.float())
        torch.testing.assert_close(s["T_cam2body"].R[k], cams[name][1].R.float(), atol=1e-6, rtol=0)
        torch.testing.assert_close(s["T_cam2body"].t[k], cams[name][1].t.float(), atol=1e-6, rtol=0)
    assert float(s["T_gt"].yaw) == pytest.approx(math.remainder(yaw, 2 * math.pi), abs=1e-6)
    e, n, _ = GeoOrigin(s["meta"]["lat"], s["meta"]["lon"]).to_enu(lat, lon)
    torch.testing.assert_close(s["T_gt"].t.double(), torch.tensor([e, n]), atol=1e-3, rtol=0)
    assert s["meta"]["stamp"] == pytest.approx(1508000000.4, abs=1e-6)
    assert s["meta"]["name"] == f"{LOG}/1508000000400000.png"


def test_satellite_pairing_and_no_leak(layout, pattern):
    root, _, truth, sats = layout
    ds = FordCrossView(root, [LOG], {"seed": 3, "cameras": ["RR", "SL"]})
    S = 256
    uv = torch.stack(torch.meshgrid(torch.arange(S), torch.arange(S), indexing="xy"), -1).reshape(-1, 2).double()
    for i in range(5):
        s = ds[i]
        assert s["images"].shape[0] == 2 and s["camera_names"] == ["RR", "SL"]
        origin = GeoOrigin(s["meta"]["lat"], s["meta"]["lon"])
        sat_centre = origin.to_enu(*sats[truth[i][4]])[:2]
        p = s["sat_camera"].to(torch.float64).image2world(uv).numpy() - sat_centre
        expect = pattern(p[:, 0], p[:, 1]).reshape(S, S, 3)
        err = np.abs(s["sat_image"].permute(1, 2, 0).double().numpy() * 255 - expect)
        assert err.mean() < 1.0 and err.max() < 4
        torch.testing.assert_close(s["sat_camera"].world2image(s["T_init"].t[None])[0], torch.tensor([127.5, 127.5]))
        off = np.array(s["meta"]["offsets"])
        err = pose_errors(s["T_init"].to(torch.float64), s["T_gt"].to(torch.float64))
        assert float(err["lateral"]) == pytest.approx(5 * off[0], abs=2e-3)
        assert float(err["longitudinal"]) == pytest.approx(5 * off[1], abs=2e-3)
    b = collate([ds[0], ds[1]])
    assert b["images"].shape == (2, 2, 3, H, W) and b["T_cam2body"].R.shape == (2, 2, 3, 3)


def test_heights_override_and_published_defaults(layout):
    root, cams, _, _ = layout
    ds = FordCrossView(root, LOG, {"camera_heights": {"RR": 1.7}, "require_satellite": False})
    assert ds[0]["T_cam2body"].t[1, 2].item() == pytest.approx(-1.7)
    assert ds[0]["T_cam2body"].t[0, 2].item() == pytest.approx(-1.60)  # from the writer's sidecar
    (root / "V2" / "camera_heights.yaml").rename(root / "V2" / "heights.bak")
    try:  # the release has no sidecar: the published heights apply
        t = FordCrossView(root, LOG, {"require_satellite": False}).T_cam2body.t
        np.testing.assert_allclose(-t[:, 2].numpy(), [PUBLISHED_HEIGHTS[n] for n in RIG], rtol=1e-6)
    finally:
        (root / "V2" / "heights.bak").rename(root / "V2" / "camera_heights.yaml")


def test_resize_and_coverage(layout):
    root, cams, _, _ = layout
    s = FordCrossView(root, LOG, {"image_size": [32, 18], "seed": 1, "stride": 2})[1]
    assert s["images"].shape == (4, 3, 18, 32) and s["meta"]["frame"] == 2
    torch.testing.assert_close(s["cameras"].data[0], cams["FL"][0].resize(32, 18).data.float())
    with pytest.raises(SatelliteCoverageError):
        FordCrossView(root, LOG, {"sat_size": 400, "seed": 1})[0]
    with pytest.raises(ValueError, match="subset"):
        FordCrossView(root, LOG, {"cameras": ["FR"]})

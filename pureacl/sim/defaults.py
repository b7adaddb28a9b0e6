"""Default configuration of ``pureacl sim`` (every key a YAML file or override may set)."""

from __future__ import annotations

DEFAULT_CONF: dict = {
    "seed": 0,
    "rig": "front",  # front | surround
    "size": None,  # "WxH" per camera; None = rig default
    "origin": {"lat": 49.011, "lon": 8.416, "alt": 115.0, "town_spacing_deg": 0.01},
    "splits": {
        "train_towns": 8,
        "test_towns": 2,  # cross-area: never used in training
        "drives_per_town": 2,
        "test_drives_per_town": None,  # drives per cross-area town; None = drives_per_town
        "frames_per_drive": 150,
        "val_frames": 40,  # one validation drive per train town (covariance calibration)
        "same_area_frames": 50,  # one other-time drive per train town (same-area test)
        "offset_seed": 1234,  # frozen test offsets
        "only": None,  # render only these splits, e.g. [test2]: the same towns and drives as a full run
    },
    "town": {
        "size_m": 400.0,
        "mpp": 0.1,
        "roads": {"grid": 4, "margin_m": 45.0, "jitter": 0.09, "drop_prob": 0.2, "curve_prob": 0.35,
                  "main_prob": 0.3, "parking_prob": 0.35, "roundabout_prob": 0.25},
        "objects": {"building_tries": 700, "max_buildings": 90, "tree_row_prob": 0.6, "wall_prob": 0.4,
                    "park_trees": 60},
    },
    "satellite": {
        "zoom": 19,
        "seasons": ["summer", "spring"],
        "blur_sigma_px": 0.6,
        "jpeg_quality": 70,
        "misregistration_m": 0.3,  # sigma of a per-town constant shift
        "parking_occupancy": 0.6,
        "tile_size": 512,  # per-frame KITTI-style tile
    },
    "drive": {
        "seasons": ["summer", "autumn", "winter", "spring"],  # drive time differs from satellite time
        "rate_hz": 10.0,
        "speed_min": 5.0,
        "speed_max": 15.0,
        "a_lat_max": 2.5,
        "a_lon_max": 1.5,
        "lane_change_prob": 0.5,  # per main-road edge
        "moving_cars": 30,
        "pedestrians": 50,
        "parking_occupancy": 0.6,
    },
    "gps": {
        "rate_hz": 10.0,
        "white_sigma_m": 0.8,
        "bias_sigma_m": 2.0,  # Gauss-Markov, per axis
        "bias_tau_s": 60.0,
        "jump_rate_hz": 0.01,  # multipath events per second
        "jump_sigma_m": 6.0,
        "jump_duration_s": [2.0, 6.0],
        "alt_sigma_m": 1.5,
        "report_sigma_m": 2.5,  # sigma written into cov_ee / cov_nn
    },
    "odom": {
        "rate_hz": 50.0,
        "v_sigma": 0.05,  # m/s white
        "yaw_rate_sigma": 0.005,  # rad/s white
        "scale_sigma": 0.02,  # per-drive speed scale error
        "yaw_rate_bias_sigma": 0.002,  # rad/s per-drive constant bias
    },
    "render": {"max_range_m": 150.0, "chunk_rays": 65536},
    "write": {"kitti": True, "logs": True, "xyz_tiles": True,
              "masks": False},  # per-frame occluder masks (masks/...png: 0 ground, 1 sky, 2 static, 3 moving)
    # real-photo worlds (pureacl.sim.photo_world): empty places = procedural towns
    "photo": {
        "places": [],  # orthophoto folders, one town each, in town order: train places, then test places
        "test_places": [],  # the cross-area places (test2 only); must be the last splits.test_towns places
        "root": None,  # orthophoto folder; None = $PUREACL_ORTHOPHOTOS or ../shared/data/orthophotos
        "roads_dir": None,  # folder of <place>.geojson centre lines; None = the shipped pureacl/sim/roads_geojson
        "mpp": 0.125,  # ground raster resolution (m/px)
        "margin_m": 10.0,  # world beyond the image footprint (smoothly filled)
        "patch_half_m": 48.2,  # 256 px x 0.32 m / 2 + the largest initial offset (5 m, 5 m): 40.96 + 7.07
        "objects": {"parking_prob": 0.5, "tree_row_prob": 0.5, "wall_prob": 0.35, "facade_prob": 0.5},
        "appearance": {"sat_gain": 0.08, "sat_gamma": 0.12, "drive_gain": 0.08, "drive_gamma": 0.15},
        "camera": {"ev": 0.5, "wb": 0.08, "blur_px": [0.0, 0.9], "noise": [0.005, 0.03], "jpeg": [70, 95]},
    },
}

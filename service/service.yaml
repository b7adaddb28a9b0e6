# Default configuration of `pureacl serve` (every key: service/settings.py, protocol: docs/PROTOCOL.md).
zenoh:
  mode: peer                 # peer | client | router
  connect: []                # e.g. [tcp/zenoh-router:7447]
  listen: []                 # empty: the config file's, else loopback only (docs/SECURITY.md)
  config_file: null          # zenoh JSON5 file for TLS, authentication, access control; keys above win
                             # (but plain listen/connect endpoints never replace its tls/ ones: refused)
  multicast_scouting: null   # true/false override the config file; null keeps its value (zenoh default: on)
prefix: pureacl/v1
instance: svc-0
shard: ["*"]                 # vehicle key chunks served by this instance (e.g. ["fleet-a-$*"])
vehicles:
  car1:
    # cameras + ENU origin + tile folder of a drive (here: a cross-area test drive of `pureacl sim --out data/sim_front`)
    calibration: data/sim_front/logs/2030_01_09_drive_0000_sync/meta.json
    gps_white_sigma_m: null  # the receiver's white noise (m), e.g. 0.8: the provisional heading before start-up
                             # from its error model; null: each fix's reported sigma taken as independent
tiles:
  folder: null               # null: from each vehicle's calibration file
  zoom: null
localizer:
  kind: model                # model | oracle (ground truth + noise from the calibration drive: tests only)
  checkpoint: null           # null: the shipped weights (pureacl/weights)
  device: cpu
  threads: 1                 # torch threads: only cores nothing else needs (docs/BENCHMARKS.md "Service path")
  sat_size: null             # satellite patch side (px) cut around the predicted pose
  sat_mpp: null              # its resolution (m/px); null: the checkpoint's training patch
  sat_reuse_m: 0.0           # > 0 with prior-free-satellite weights (pureacl_front_satfree.pt): reuse a patch's features
  every_n: 1                 # localize every n-th camera set (others: odometry + GPS only)
  startup_prior: null        # e.g. {max_sigma_xy: 2.0, max_sigma_yaw: 0.1}: PureACL before start-up from GPS+odometry
  tracking_uncertainty: true # fusion's predicted covariance to PureACL (its tracking uncertainty model); false on
                             # imagery unlike the weights' calibration data (docs/RESULTS.md "Round 9")
  oracle: {sigma_xy: 0.3, sigma_yaw: 0.005, delay_s: 0.0}
fusion:                      # fusion.engine.default_conf keys; the service defaults to:
  mode: fixed_lag            # bounded memory for a long-running service
  lag_s: 10.0
  record: false              # the SQLite journal keeps the measurements
  store_graph: false
sync:
  camera_tolerance_s: 0.02   # images within this of each other form one camera set
  odom_wait_s: 0.25          # wait this long for odometry to reach a frame's stamp
  ring_size: 2               # newest frames kept per camera; older ones are dropped and counted
limits:
  max_payload_bytes: 8388608
  max_image_side: 4096
  max_future_s: 60.0         # reject stamps this far ahead of the vehicle's newest stamp
journal:
  path: service_journal.sqlite
status:
  latency_window: 1000
ros2:
  enabled: false
  domain: 0
  frame_id: map
  topics: {}
  odom_form: pose            # nav_msgs/Odometry: pose (motion between poses) | twist (speed + yaw rate)

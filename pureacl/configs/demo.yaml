# `pureacl demo` (= `make demo`): the whole system on one simulator town the shipped weights never saw.
# Every key: pureacl/app/demo.py DEFAULT_CONF. Overrides: `pureacl demo sim.duration_s=60 replay.rate=1`.
sim:
  seed: 42                  # town seed 42000; the demo refuses to run on a town of a training dataset
  origin: {lat: 48.95, lon: 8.50}   # ~7 km from the training towns (sim_default: 49.011..49.081, 8.416..8.431)
  duration_s: 90.0          # one drive of 1.5 minutes
  frames: null              # camera frames; null: duration_s x frame_rate_hz + 1
  frame_rate_hz: 5.0        # camera rate; odometry keeps the simulator's 50 Hz
  gps_rate_hz: null         # null: the camera rate (fusion attaches a GPS fix to a frame within 0.1 s)
  size: null                # camera WxH; null: the CPU default 320x96
  road_margin_m: 80.0       # roads this far inside the 400-m town: the 82-m satellite patch stays on the map
  overrides: {}             # further `pureacl sim` keys, e.g. {gps: {bias_sigma_m: 3.0}}
data:
  root: null                # cache of generated towns; null: $PUREACL_DATA/demo or ./data/demo
model:
  checkpoint: null          # null: pureacl/weights/pureacl_front.pt
service:
  threads: 2
  every_n: 1                # PureACL on every processed frame
  sat_size: 256             # satellite patch px at 0.32 m/px (82 m)
  odom_wait_s: 0.25
  startup_prior: [5.0, 0.26] # PureACL before start-up from the provisional pose when its stds are within the
                            # model's trained range (5 m, 15 deg); its agreeing fixes can start fusion up
  fusion:                   # overrides of the service's fusion section (fusion.engine.default_conf keys)
    mode: full              # a 90-s drive: the whole graph in iSAM2 (fixed_lag is for hours-long drives)
    map_offset:             # the town map's misregistration as a state, with the simulator's own error model:
      enabled: true         # a constant shift per town of sigma 0.3 m per axis (sim misregistration_m), as
      prior_sigma_m: 0.3    # GPS's cov describes its receiver (docs/RESULTS.md "Map misregistration as a state")
  sensor_spec: true         # and the drive's sensor error models (meta.json noise: GPS bias and multipath,
                            # odometry) where fusion does not set them, as `pureacl drift` (fusion.drift.sensor_spec),
                            # and the receiver's white noise for the provisional heading (gps_white_sigma_m)
replay:
  rate: 1.0                 # times real time (0: as fast as possible); the service drops frames it cannot keep up with
  encoding: png             # send the simulator's PNG files as they are
  drain_timeout_s: 60.0
  lockstep: false           # true: publish a frame only once the service handled the last (nothing dropped)
report:
  enabled: true
  zoom_half_m: 20.0         # half width of the zoomed map panel

# Default front-camera (KITTI layout) dataset: 8 train towns, 2 cross-area test towns.
# pureacl sim --config sim_default --out data/sim_front
seed: 0
rig: front
size: null            # 320x96 (KITTI 1242x375 at ~1/4); "full" for 1242x375
splits:
  train_towns: 8
  test_towns: 2
  drives_per_town: 2
  frames_per_drive: 150   # 8 towns x 2 drives x 150 = 2400 training frames
  val_frames: 40          # one validation drive per train town (covariance calibration)
  same_area_frames: 50    # test1: same towns, other season and traffic

# Default 4-camera surround (Ford layout) dataset; other towns than sim_default (seed 1).
# pureacl sim --config sim_surround --out data/sim_surround
seed: 1
rig: surround
size: null            # 192x128 per camera; "full" for 1440x960
splits:
  train_towns: 4
  test_towns: 2
  drives_per_town: 1
  frames_per_drive: 120
  val_frames: 30
  same_area_frames: 30

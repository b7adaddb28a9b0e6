# Stage 1 of the shipped front model: pre-training on extra simulator towns (seed 7, none of them
# in any split of data/sim_front) while the main dataset was still being generated:
#   pureacl sim --out data/pre_front --towns 4 --test-towns 0 --frames-per-drive 100 --rig front \
#       --seed 7 splits.val_frames=0 splits.same_area_frames=0
#   pureacl train --config train_cpu_pretrain
# Constant learning rate, so that stopping it after any number of steps is a clean hand-over to
# stage 2 (train_cpu with init_from=<this run's checkpoint>).
data:
  layout: kitti
  root: data/pre_front
  train_split: train
  val_split: train
  conf:
    image_size: null
    sat_size: 256
    sat_mpp: 0.32
    offset_ranges: {lateral: 5.0, longitudinal: 5.0, yaw_deg: 15.0}
model: {}
optim:
  lr: 1.0e-3
  grad_clip: 1.0
  schedule: constant
  warmup_steps: 50
train:
  batch_size: 4
  max_steps: 5000
  max_minutes: 0
  seed: 7
  log_every: 10
  checkpoint_every: 25
  keep_checkpoints: 3
  device: cpu
  threads: 2
output:
  dir: runs/front_pre

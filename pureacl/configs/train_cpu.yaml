# PureACL training on the CPU (the default of `pureacl train`): front camera, simulator data in
# the KITTI cross-view layout (`pureacl sim --rig front --out data/sim_front`), CPU model size.
data:
  layout: kitti
  root: data/sim_front
  extra_roots: []
  train_split: train
  val_split: val
  conf:
    image_size: null          # the simulator's CPU default, 320x96
    sat_size: 256             # 256 px at 0.32 m/px = 82 m around the initial pose
    sat_mpp: 0.32
    offset_ranges: {lateral: 5.0, longitudinal: 5.0, yaw_deg: 15.0}
model: {}                     # PureACL.default_conf (= configs/model_cpu.yaml)
optim:
  lr: 1.0e-3
  weight_decay: 0.0
  grad_clip: 1.0
  schedule: cosine
  warmup_steps: 50
  final_lr_factor: 0.05
train:
  batch_size: 4
  max_steps: 3000
  max_minutes: 0
  num_workers: 0
  seed: 0
  log_every: 10
  checkpoint_every: 50
  keep_checkpoints: 2
  device: cpu
  threads: 2
output:
  dir: runs/front_cpu

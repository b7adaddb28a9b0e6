# PureACL on the 4-camera surround rig (Ford-CVL layout, `pureacl sim --rig surround --out
# data/sim_surround`), CPU model size, fine-tuned from the front model (same weights, any N).
data:
  layout: ford
  root: data/sim_surround
  extra_roots: []
  train_split: train
  val_split: val
  conf:
    cameras: [FL, RR, SL, SR]
    image_size: null          # the simulator's CPU default, 192x128 per camera
    sat_size: 256
    sat_mpp: 0.32
    offset_ranges: {lateral: 5.0, longitudinal: 5.0, yaw_deg: 15.0}
model: {}
init_from: pureacl/weights/pureacl_front.pt
optim:
  lr: 5.0e-4
  grad_clip: 1.0
  schedule: cosine
  warmup_steps: 10
  final_lr_factor: 0.05
train:
  batch_size: 2
  max_steps: 400
  seed: 0
  log_every: 10
  checkpoint_every: 25
  keep_checkpoints: 2
  device: cpu
  threads: 2
output:
  dir: runs/surround_cpu

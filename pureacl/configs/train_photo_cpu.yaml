# Front camera on real aerial photos and procedural towns (the v2 front weights), on a CPU.
# Fine-tunes the previous front weights (init_from) with the selection and the features made to work:
#  - keypoints chosen, not laid on a grid: 4-px cells (~1200 below the horizon at 320x96), 256 kept;
#  - O supervised by the simulator's occluder masks (loss.ground_weight; data.conf.masks);
#  - a sharp cost landscape: PAB's ratio against random wrong poses (loss.contrast_weight).
# Data: the real-photo world (`pureacl sim --config sim_photo --out data/photo_front`, Gorinchem held
# out) plus the procedural towns (`pureacl sim --config sim_default --out data/sim_front write.masks=true`).
data:
  layout: kitti
  root: data/photo_front2
  extra_roots: [data/sim_front]
  train_split: train
  val_split: val
  conf:
    image_size: null
    sat_size: 256
    sat_mpp: 0.32
    masks: true
    offset_ranges: {lateral: 5.0, longitudinal: 5.0, yaw_deg: 15.0}
model:
  keypoints: {patch_size: 4, num_per_camera: 256}
  loss: {ground_weight: 1.0, contrast_weight: 1.0}
init_from: pureacl/weights/pureacl_front.pt
optim:
  lr: 3.0e-4
  weight_decay: 0.0
  grad_clip: 1.0
  schedule: cosine
  warmup_steps: 20
  final_lr_factor: 0.05
train:
  batch_size: 4
  max_steps: 2000
  max_minutes: 0
  num_workers: 0
  seed: 5
  log_every: 10
  checkpoint_every: 50
  keep_checkpoints: 2
  device: cpu
  threads: 2
output:
  dir: runs/photo_front

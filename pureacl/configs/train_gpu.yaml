# PureACL training on GPUs at the official model size (VGG16-like U-Net, strides 16/4/1,
# 128/128/32 channels) and a larger batch. Multi-GPU:
#   torchrun --nproc_per_node=K -m pureacl.cli train --config train_gpu
data:
  layout: kitti
  root: data/sim_front
  extra_roots: []
  train_split: train
  val_split: val
  conf:
    image_size: null
    sat_size: 256
    sat_mpp: 0.32
    offset_ranges: {lateral: 5.0, longitudinal: 5.0, yaw_deg: 15.0}
model:
  backbone:
    encoder_channels: [64, 128, 256, 512, 512]
    first_stride: 1
    output_strides: [16, 4, 1]
    feature_dims: [128, 128, 32]
  optimizer: {iterations: 20, train_iterations: 20}
optim:
  lr: 1.0e-4
  grad_clip: 1.0
  schedule: cosine
  warmup_steps: 500
  final_lr_factor: 0.05
train:
  batch_size: 8
  max_steps: 30000
  num_workers: 4
  checkpoint_every: 1000
  log_every: 50
  device: cuda
output:
  dir: runs/front_gpu

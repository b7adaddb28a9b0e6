# PureACL model, CPU default (same values as PureACL.default_conf; spelled out for reference).
# 0.26 M parameters (259,097); strides 8/4/2 at a 320x96 front image and a 256x256 satellite patch.
backbone:
  encoder_channels: [16, 32, 64, 64]   # stages at strides 2, 4, 8, 16
  first_stride: 2
  output_strides: [8, 4, 2]            # coarse -> fine
  feature_dims: [16, 16, 16]          # each LM iteration samples 3*D+1 channels: D drives the LM cost
  norm: group     # GroupNorm: no running statistics. BatchNorm's running stats would mix the
                  # satellite and ground passes of the shared network and break eval mode.
embedding: {enabled: true, max_distance: 200.0, sat_height: -1.0, no_ground_value: 0.0}
confidence: {mode: dual}
keypoints: {mode: vokd, num_per_camera: 256, patch_size: 8, max_distance: 100.0}
fusion: {mode: max}
optimizer:
  iterations: 20          # per level at inference (paper: 20)
  train_iterations: 5     # per level in training
  damping: 0.01
  learn_damping: true
  robust: cauchy
  robust_scale: 0.25
  grad_mode: central
  early_stop: true
  tol_translation: 1.0e-4
  tol_yaw: 1.0e-5
  min_points: 4
  detach_between_levels: true
loss: {pab_alpha: 10.0, pab_weight: 1.0, reproj_weight: 1.0}
cov_scale: 1.0

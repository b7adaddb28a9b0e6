# PureACL model at the official size for GPUs: a VGG16-like U-Net (5 stages, strides 1..16)
# with outputs at strides 16/4/1 and 128/128/32 channels, as in the official code.
# Use with full-size images (e.g. KITTI 1024x256 front, 512x512 satellite).
backbone:
  encoder_channels: [64, 128, 256, 512, 512]   # strides 1, 2, 4, 8, 16
  first_stride: 1
  output_strides: [16, 4, 1]
  feature_dims: [128, 128, 32]
  norm: group
keypoints: {num_per_camera: 256, patch_size: 8}
optimizer: {iterations: 20, train_iterations: 20}

# @package _global_
# GPU size: larger frames, every other frame, DeepLabV3 and many more epochs.
model:
  arch: deeplabv3_mobilenet_v3_large
data:
  image_width: 320
  image_height: 180
  frame_stride: 2
  eval_frame_stride: 5
train:
  epochs: 40
  batch_size: 32
  lr: 1.0e-3
  class_weights: log_inverse
  accelerator: auto
  precision: 16-mixed
  deterministic: warn
  num_workers: 4
eval:
  batch_size: 64

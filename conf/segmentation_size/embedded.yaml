# @package _global_
# Default size: 3 epochs over every 20th frame (0.5 frame/s) of the training routes, 160x90,
# about 10 minutes on a loaded 2-core CPU (the earlier 5 epochs over every 10th frame cost
# 20 minutes per epoch on a busy day). Split by the rule: train on routes 00-01 of each map,
# validate on 02, test on 03.
data:
  frame_stride: 20
  eval_frame_stride: 20
train:
  epochs: 3
  validate: false           # the per-epoch validation IoU is only logged; the test IoU is kept

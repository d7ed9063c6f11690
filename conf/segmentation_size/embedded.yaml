# @package _global_
# Default size: about 8 minutes of training on a 2-core CPU (160x90, 1 frame/s of the training
# routes). Split by the rule: train on routes 00-01 of each map, validate on 02, test on 03.
data:
  frame_stride: 10
  eval_frame_stride: 10
train:
  epochs: 5

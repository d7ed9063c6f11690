# @package _global_
# CI size: trains in well under a minute on 2 CPU cores. The tiny world has one route per map
# source, so the held-out route is named: train on the city, test on the countryside.
split:
  val_routes: []
  test_routes: [countryside_00]
data:
  frame_stride: 4
  eval_frame_stride: 4
train:
  epochs: 6

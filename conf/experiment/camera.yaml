# @package _global_
# Paper Table II, model 1: front camera only (per-frame encoder + LSTM; the cached perception
# by default, the paper's ResNet18 on the pixels with model/camera=resnet18_lstm).
# Run: python src/train.py +experiment=camera
defaults:
  - /model: imitation
  - /model/camera: cached_lstm
  - _self_

experiment:
  name: camera
  paper_model_id: "1"

# @package _global_
# Paper Table II, model 1: front camera only (ResNet18 + LSTM).
# Run: python src/train.py +experiment=camera
defaults:
  - /model: imitation
  - /model/camera: cached_lstm
  - _self_

experiment:
  name: camera
  paper_model_id: "1"

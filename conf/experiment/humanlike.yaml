# @package _global_
# Paper Table II, model 7: model 4 (camera + HERE render + semantic map) trained human-
# like, against a drivelet discriminator.
# Run: python src/train.py +experiment=humanlike
defaults:
  - /model: humanlike
  - /model/camera: cached_lstm
  - /model/map_encoder: alexnet
  - /model/semantic: fc
  - _self_

experiment:
  name: humanlike
  paper_model_id: "7"

model:
  net:
    render_key: here

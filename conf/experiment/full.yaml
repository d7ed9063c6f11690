# @package _global_
# Paper Table II, model 8: every submodule; model 6 (attention) trained human-like.
# Run: python src/train.py +experiment=full
defaults:
  - /model: humanlike
  - /model/camera: cached_lstm
  - /model/segmentation: cached
  - /model/attention: fc
  - /model/map_encoder: alexnet
  - /model/semantic: fc
  - _self_

experiment:
  name: full
  paper_model_id: "8"

model:
  net:
    render_key: here

# @package _global_
# Paper Table II, model 2: front camera + HERE-style route render.
# Run: python src/train.py +experiment=render
defaults:
  - /model: imitation
  - /model/camera: cached_lstm
  - /model/map_encoder: alexnet
  - _self_

experiment:
  name: render
  paper_model_id: "2"

model:
  net:
    render_key: here

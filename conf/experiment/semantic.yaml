# @package _global_
# Paper Table II, model 4: front camera + HERE-style render + semantic map (late fusion).
# Run: python src/train.py +experiment=semantic
defaults:
  - /model: imitation
  - /model/camera: cached_lstm
  - /model/map_encoder: alexnet
  - /model/semantic: fc
  - _self_

experiment:
  name: semantic
  paper_model_id: "4"

model:
  net:
    render_key: here

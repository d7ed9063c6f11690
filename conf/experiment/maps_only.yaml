# @package _global_
# Paper Table II, model 3: no camera; HERE-style render + semantic map.
# Run: python src/train.py +experiment=maps_only
defaults:
  - /model: imitation
  - /model/map_encoder: alexnet
  - /model/semantic: fc
  - _self_

experiment:
  name: maps_only
  paper_model_id: "3"

model:
  net:
    render_key: here

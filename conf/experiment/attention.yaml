# @package _global_
# Paper Table II, model 6: camera + HERE render + semantic map, segmentation confidence
# masks promoted by the semantic map attention.
# Run: python src/train.py +experiment=attention
defaults:
  - /model: imitation
  - /model/camera: cached_lstm
  - /model/segmentation: cached
  - /model/attention: fc
  - /model/map_encoder: alexnet
  - /model/semantic: fc
  - _self_

experiment:
  name: attention
  paper_model_id: "6"

model:
  net:
    render_key: here

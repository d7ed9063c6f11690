# @package _global_
# Paper Table II, model 5: model 4 with the 19 segmentation confidence masks appended to
# the camera frame (22 channels), not promoted.
# Run: python src/train.py +experiment=segmask
defaults:
  - /model: imitation
  - /model/camera: cached_lstm
  - /model/segmentation: cached
  - /model/map_encoder: alexnet
  - /model/semantic: fc
  - _self_

experiment:
  name: segmask
  paper_model_id: "5"

model:
  net:
    render_key: here

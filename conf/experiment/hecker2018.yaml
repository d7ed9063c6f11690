# @package _global_
# Baseline of Hecker et al. 2018: front camera + the TomTom-like route render (their
# surround cameras are not part of the embedded world).
# Run: python src/train.py +experiment=hecker2018
defaults:
  - /model: imitation
  - /model/camera: cached_lstm
  - /model/map_encoder: alexnet
  - _self_

experiment:
  name: hecker2018
  paper_model_id: "Hecker et al. 2018"

model:
  net:
    render_key: tomtom

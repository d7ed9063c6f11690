# @package _global_
# The attention model (conf/experiment/attention.yaml: the same parts) trained on the recorded
# routes only, without the recovery streams (world.recovery): what those streams add, in
# Table II and in closed loop. (Its own defaults list, not `- attention`: each fit's DVC deps
# name one experiment file.)
# Run: python src/train.py +experiment=attention_no_recovery
defaults:
  - /model: imitation
  - /model/camera: cached_lstm
  - /model/segmentation: cached
  - /model/attention: fc
  - /model/map_encoder: alexnet
  - /model/semantic: fc
  - _self_

experiment:
  name: attention_no_recovery
  paper_model_id: "6 (no recovery streams)"

model:
  net:
    render_key: here

data:
  recovery_routes: false

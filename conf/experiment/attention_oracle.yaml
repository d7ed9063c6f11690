# @package _global_
# The attention model (conf/experiment/attention.yaml: the same parts) reading the oracle's
# masks: each class's share of the world's ground-truth label pixels per mask cell instead of
# the segmentation network's confidences (the perception cache's label_masks), in training,
# evaluation and closed loop: the upper bound of what the masks can give. (Its own defaults
# list, not `- attention`: each fit's DVC deps name one experiment file.)
# Run: python src/train.py +experiment=attention_oracle
defaults:
  - /model: imitation
  - /model/camera: cached_lstm
  - /model/segmentation: cached
  - /model/attention: fc
  - /model/map_encoder: alexnet
  - /model/semantic: fc
  - _self_

experiment:
  name: attention_oracle
  paper_model_id: "6 (oracle masks)"

model:
  net:
    render_key: here

data:
  masks_from: labels

# @package _global_
# Not in Table II: the semantic map vector n_t alone (no camera, no render). The feature-group
# ablation (`semdrive ablation`) retrains it with each of Table I's six groups removed.
# Run: python src/train.py +experiment=semantic_only data.drop_feature_groups=[1]
defaults:
  - /model: imitation
  - /model/semantic: fc
  - _self_

experiment:
  name: semantic_only
  paper_model_id: "-"

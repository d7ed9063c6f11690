# `semdrive ablation [overrides]`: the feature-group ablation over Table I's six groups.
# Trains `experiment` once with all groups and once without each, scores every run on the
# test split (conf/evaluate.yaml), and ranks the groups by the MSE growth without them.
defaults:
  - world: embedded      # conf/world/: the world whose files this stage reads
  - paths: default
  - _self_

experiment: semantic_only    # the semantic map vector alone: no camera or render overlaps it
training_size: ${world.name}
out_dir: ${paths.data_dir}/ablation
runs_dir: ${paths.data_dir}/runs/ablation   # the runs' MLflow ids and times (not cached by DVC)
workers: 2                   # runs in parallel processes (as `semdrive fit`)
overrides: ${world.pipeline.ablation_overrides}   # training (and evaluation) of every run
evaluate_overrides: []       # evaluation only (conf/evaluate.yaml keys)

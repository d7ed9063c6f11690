# `semdrive ablation [overrides]`: the feature-group ablation over Table I's six groups.
# Trains `experiment` once with all groups and once without each, scores every run on the
# test split (conf/evaluate.yaml), and ranks the groups by the MSE growth without them.
data_dir: data/embedded
experiment: semantic_only    # the semantic map vector alone: no camera or render overlaps it
training_size: embedded
out_dir: ${data_dir}/ablation
overrides:                   # training (and evaluation) of every run; the small model
  - size.train_batches_per_epoch=300    # affords longer epochs (9,600 sequences)
evaluate_overrides: []       # evaluation only (conf/evaluate.yaml keys)

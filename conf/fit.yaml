# `semdrive fit experiment_name=<name> [world=...] [seeds=[0,1,2]]`: train and then evaluate every
# seed of one experiment (the `fit@<experiment>` stages of dvc.yaml), one process per core.
# The same as `python src/train.py +experiment=<name> seed=<k>` followed by
# `python src/evaluate.py +experiment=<name> seed=<k>` for each seed, started once.
defaults:
  - world: embedded         # conf/world/: the world the runs train on
  - _self_

experiment_name: ???        # a name of conf/experiment/ (`experiment` is that config group)
seeds: ${params:seeds}      # params.yaml's seeds (the pipeline's one list of seeds)
workers: 2                  # processes; 1 on a single GPU (runs then share nothing)
overrides: []               # more overrides of conf/train.yaml and conf/evaluate.yaml
evaluate_overrides: []      # more overrides of conf/evaluate.yaml only (evaluation.*)

# `semdrive baseline [overrides]`: Table II's non-neural reference row, gradient boosting
# (scikit-learn) on the K steps of the semantic map vector n_t; fitted on the training
# split, scored on the test split like the networks (semdrive.evaluation.baseline).
defaults:
  - world: embedded      # conf/world/: the world whose files this stage reads
  - paths: default
  - logger: mlflow       # conf/logger/: its MLflow store and experiment (the run is its own)
  - _self_

shards_dir: ${paths.data_dir}/shards
samples_dir: ${paths.data_dir}/samples   # the same samples as arrays, where they serve the frame step
name: gbm_semantic                 # the experiment name of its MLflow run and report row
can_speed: false                   # true (gbm_semantic_can): + the CAN speed at t, an upper
                                   # reference with an input no network has
last_step_only: false              # true (gbm_semantic_t): n_t at t only, as the networks'
                                   # semantic branch reads it (not its K steps)
training_size: ${world.name}      # the size tag the report selects runs by
# neighbouring frames are near-duplicates; the test as the evaluate stage: one per second
train_every_n_frames: ${world.pipeline.every_n_frames.train}
max_train_samples: null            # null = all of them
test_every_n_frames: ${world.pipeline.every_n_frames.test}
out_dir: ${paths.data_dir}/evaluation/${name}
run_file: ${paths.data_dir}/runs/${name}.json   # the MLflow run id and times (not cached by DVC)
gbm:                               # HistGradientBoostingRegressor, one per (horizon, signal)
  max_iter: 300
  learning_rate: 0.1
  max_leaf_nodes: 31
  l2_regularization: 0.0
  early_stopping: true             # on 10 % of the training samples, inside scikit-learn
  random_state: 0
evaluation:
  clusters: ${paths.data_dir}/evaluation/drivelet_clusters.json
  subsets: [S, A, B, C]
  tolerance_radius_m: 80
  tolerance_kmh: 3.6

# `python src/train.py +experiment=<name> [overrides]` trains one model of docs/DESIGN.md's
# experiments table. Without +experiment there is no model: the error lists the names.
defaults:
  - world: embedded           # conf/world/: whose data it reads; its `pipeline` sizes
  - size: ${world}            # conf/size/: the world's own training size (or size=paper)
  - override hydra/job_logging: stdout   # no train.log file in the working directory
  - _self_

data_dir: data/${world.name}
data:
  shards_dir: ${data_dir}/shards
  samples_dir: ${data_dir}/samples         # `semdrive samples`: the same samples as arrays (fast)
  perception_dir: ${data_dir}/perception   # the perception stage's cache (cached camera models)
  num_workers: 0              # samples load in the training process: the memory-mapped samples
                              # and the perception cache need no decoding, and loader workers
                              # (re-spawned every epoch, the dataset pickled to each) made an
                              # epoch of camera 15 s instead of 10 s alone and 71 s instead of
                              # 14 s beside a second training (`semdrive fit`); 2+ where JPEG
                              # frames are decoded (the pixel camera models, on a GPU machine)
  shuffle_buffer: 1000
  # Samples ending on every n-th frame (the perception cache holds every 2nd: conf/perception.yaml);
  # the validation reads one per second, all of the split's routes, each epoch.
  train_every_n_frames: ${world.pipeline.every_n_frames.train}
  val_every_n_frames: ${world.pipeline.every_n_frames.val}
  test_every_n_frames: ${world.pipeline.every_n_frames.test}   # the evaluation's
  drop_feature_groups: []     # feature-group ablation: groups 1-6 of Table I read as zeros
segmentation_checkpoint: ${data_dir}/segmentation/model.pt   # for segmask/attention/full

trainer:
  max_epochs: ${size.epochs}
  accelerator: auto
  devices: auto
  strategy: auto              # multi-GPU: trainer.strategy=ddp trainer.devices=4
  log_every_n_steps: 10
  deterministic: true
  enable_progress_bar: true
  num_sanity_val_steps: 0
  limit_val_batches: ${size.val_batches_per_epoch}   # the test split is the evaluation
  reload_dataloaders_every_n_epochs: 1   # the training stream is seeded per epoch

mlflow:
  tracking_uri: sqlite:///mlflow.db   # MLflow 3 needs a database backend; `mlflow ui --backend-store-uri sqlite:///mlflow.db`
  experiment_name: semdrive
  run_name: null              # default: the experiment's name
  tags: {}                    # extra run tags, e.g. the ablation's dropped group

# one folder per world, experiment and seed; a run at another size than the world's own
# (size=paper on the embedded world) goes to checkpoints/<world>-<size>/...
checkpoint_dir: checkpoints/${world.name}${size_tag:${size.name},${world.name}}/${experiment.name}/seed${seed}
# the run's MLflow id, dates and wall times: apart from the checkpoints (they differ on every
# run, so DVC does not cache them)
run_file: ${data_dir}/runs/${experiment.name}${size_tag:${size.name},${world.name}}/seed${seed}.json
ckpt_path: null               # last = resume from checkpoint_dir/last.ckpt (a killed run)
seed: 0
fast_dev_run: false

hydra:
  run:
    dir: .                    # no outputs/<date> folders: DVC tracks plain paths
  output_subdir: null
  job:
    chdir: false

# `python src/train.py +experiment=<name> [overrides]` trains one model of docs/DESIGN.md's
# experiments table. Without +experiment there is no model: the error lists the names.
defaults:
  - world: embedded           # conf/world/: whose data it reads; its `pipeline` sizes
  - paths: default           # conf/paths/: data_dir, checkpoints_dir
  - data: default            # conf/data/: the shards' DataModule
  - callbacks: default       # conf/callbacks/: best + last checkpoint, LR, loss history
  - logger: mlflow           # conf/logger/: the MLflow run
  - size: ${world}            # conf/size/: the world's own training size (or size=paper)
  - override hydra/job_logging: stdout   # no train.log file in the working directory
  - _self_

segmentation_checkpoint: ${paths.data_dir}/segmentation/model.pt   # for segmask/attention/full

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

# one folder per world, experiment and seed; a run at another size than the world's own
# (size=paper on the embedded world) goes to checkpoints/<world>-<size>/...
checkpoint_dir: ${paths.checkpoints_dir}/${world.name}${size_tag:${size.name},${world.name}}/${experiment.name}/seed${seed}
# the run's MLflow id, dates and wall times: apart from the checkpoints (they differ on every
# run, so DVC does not cache them)
run_file: ${paths.data_dir}/runs/${experiment.name}${size_tag:${size.name},${world.name}}/seed${seed}.json
ckpt_path: null               # last = resume from checkpoint_dir/last.ckpt (a killed run)
seed: 0
fast_dev_run: false

hydra:
  run:
    dir: .                    # no outputs/<date> folders: DVC tracks plain paths
  output_subdir: null
  job:
    chdir: false

# @package _global_
# A learning-rate sweep on the validation split (Hydra's basic sweeper):
#   python src/train.py -m +experiment=maps_only +hparams_search=lr
# Each rate trains into its own checkpoint folder and MLflow run (tags.sweep = lr); compare
# val/loss, val/mse_steering_deg2 and val/mse_speed_kmh2 in the MLflow UI and set the winner
# as model.lr of the experiment (the test split stays unseen by the choice).
hydra:
  sweeper:
    params:
      model.lr: 1e-4,3e-4,1e-3,3e-3
  sweep:
    dir: checkpoints/lr_sweep   # Hydra's multirun.yaml (no dated output folders)
    subdir: ${hydra.job.num}

checkpoint_dir: checkpoints/lr_sweep/${experiment.name}/lr${model.lr}
logger:
  run_name: ${experiment.name}-lr${model.lr}
  tags:
    sweep: lr

# Training callbacks, each built with hydra.utils.instantiate (a null entry is left out:
# `callbacks.learning_rate_monitor=null`; no callbacks at all: `callbacks=none`).
best_checkpoint:            # best.ckpt (lowest val/loss): the one evaluated, driven and
  _target_: lightning.pytorch.callbacks.ModelCheckpoint   # reported; last.ckpt to resume
  dirpath: ${checkpoint_dir}
  filename: best
  monitor: val/loss
  mode: min
  save_last: true
  save_top_k: 1
  auto_insert_metric_name: false
learning_rate_monitor:
  _target_: lightning.pytorch.callbacks.LearningRateMonitor
  logging_interval: step
epoch_history:              # the epoch losses (and a GAN's discriminator accuracy) for
  _target_: semdrive.training.run.EpochHistory   # training.json and the report's curves

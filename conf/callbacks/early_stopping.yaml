# The default callbacks and an early stop on val/loss (not the project's training rule,
# which gives every network the same epochs: conf/size/embedded.yaml).
defaults:
  - default
early_stopping:
  _target_: lightning.pytorch.callbacks.EarlyStopping
  monitor: val/loss
  mode: min
  patience: 2

# Real Drive360 frames: the paper-size profile (320x180). Real data has no label images:
# start from a Cityscapes checkpoint (model.init_weights) and set recordings=null.
defaults:
  - paper

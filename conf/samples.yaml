# `semdrive samples [overrides]`: the shards' samples (conf/shards.yaml: the same split,
# sample rules and training selection) as arrays, for the frames that training and
# evaluation read, with the renders of step t at the training size (semdrive.dataset.index).
# The DataModule reads it wherever it can serve the model (not for models on the pixels).
defaults:
  - shards
  - _self_

index:
  every_n_frames: ${world.pipeline.every_n_frames}   # data.<split>_every_n_frames: multiples
  render_size: ${world.pipeline.render_size}         # = size.map_size of the trained models

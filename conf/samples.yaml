# `semdrive samples [overrides]`: the shards' samples (conf/shards.yaml: the same split,
# sample rules and training selection) as arrays, for the frames that training and
# evaluation read, with the renders of step t at the training size (semdrive.dataset.index).
# The DataModule reads it wherever it can serve the model (not for models on the pixels).
defaults:
  - shards
  - _self_

index:
  every_n_frames:             # data.<split>_every_n_frames must be multiples of these
    train: ${world.pipeline.every_n_frames.train}
    val: ${world.pipeline.every_n_frames.val}
    test: ${world.pipeline.every_n_frames.test}
  render_size: ${world.pipeline.render_size}         # = size.map_size of the trained models

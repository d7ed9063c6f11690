# `semdrive shards [overrides]`: WebDataset shards of sequence samples, split by route.
defaults:
  - world: embedded           # conf/world/: its files and its `pipeline` sizes
  - paths: default          # conf/paths/: data_dir (its recordings, matched, annotated, shards)
  - subsets: paper
  - _self_

history: ${world.pipeline.history}   # K observations per sample
stride: 2                   # rows between them (10 Hz rows: 0.2 s)
renders: [here, tomtom]
splits:                       # routes or "route:chapter"; the rest trains
  val: ${world.pipeline.splits.val}
  test: ${world.pipeline.splits.test}
# Training-set selection by map annotation (paper, section V): share of samples kept per
# subset; "other" = samples in none of A, B, C (mostly plain straight driving).
training_selection: {A: 1.0, B: 1.0, C: 1.0, other: 0.5}
samples_per_shard: 1000
seed: 0

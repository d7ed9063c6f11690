# `semdrive shards [overrides]`: WebDataset shards of sequence samples, split by route.
defaults:
  - subsets: paper
  - _self_

data_dir: data/embedded     # reads recordings + annotated, writes <data_dir>/shards
history: 4                  # K observations per sample
stride: 2                   # rows between them (10 Hz rows: 0.2 s)
renders: [here, tomtom]
splits:                     # routes ("name") or chapters ("name:chapter"); the rest trains
  val: [helsinki_02, countryside_02]
  test: [helsinki_03, countryside_03]
# Training-set selection by map annotation (paper, section V): share of samples kept per
# subset; "other" = samples in none of A, B, C (mostly plain straight driving).
training_selection: {A: 1.0, B: 1.0, C: 1.0, other: 0.5}
samples_per_shard: 1000
seed: 0

# `semdrive clusters [overrides]`: k-means clusters of the human drivelets for H, fitted
# once on the evaluation split so that every model is scored against the same clusters.
defaults:
  - world: embedded      # conf/world/: the world whose files this stage reads
  - paths: default
  - _self_

shards_dir: ${paths.data_dir}/shards
samples_dir: ${paths.data_dir}/samples   # the same samples as arrays, where they serve the frame step
split: test
# windows start where the evaluation samples (the world's test frame step: 1 s embedded)
every_n_frames: ${world.pipeline.every_n_frames.test}
n_clusters: ${world.pipeline.n_clusters}
seed: 0
out_file: ${paths.data_dir}/evaluation/drivelet_clusters.json

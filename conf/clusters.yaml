# `semdrive clusters [overrides]`: k-means clusters of the human drivelets for H, fitted
# once on the evaluation split so that every model is scored against the same clusters.
defaults:
  - world: embedded      # conf/world/: the world whose files this stage reads
  - _self_

data_dir: data/${world.name}
shards_dir: ${data_dir}/shards
samples_dir: ${data_dir}/samples   # the same samples as arrays, where they serve the frame step
split: test
# windows start where the evaluation samples (the world's test frame step: 1 s embedded)
every_n_frames: ${world.pipeline.every_n_frames.test}
n_clusters: ${world.pipeline.n_clusters}
seed: 0
out_file: ${data_dir}/evaluation/drivelet_clusters.json

# `semdrive clusters [overrides]`: k-means clusters of the human drivelets for H, fitted
# once on the evaluation split so that every model is scored against the same clusters.
data_dir: data/embedded
shards_dir: ${data_dir}/shards
samples_dir: ${data_dir}/samples   # the same samples as arrays, where they serve the frame step
split: test
every_n_frames: 10          # windows start every second (as conf/evaluate.yaml samples)
n_clusters: 50
seed: 0
out_file: ${data_dir}/evaluation/drivelet_clusters.json

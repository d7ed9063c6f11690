# `python src/evaluate.py +experiment=<name> [overrides]` scores a trained experiment on the
# test split (paper section V): the training config plus the evaluation's own settings.
defaults:
  - train
  - _self_

evaluation:
  out_dir: ${paths.data_dir}/evaluation/${experiment.name}${size_tag:${size.name},${world.name}}/seed${seed}
  clusters: ${paths.data_dir}/evaluation/drivelet_clusters.json   # `semdrive clusters`
  subsets: [S, A, B, C]       # conf/subsets/paper.yaml, as the shards recorded them
  tolerance_radius_m: 80      # tolerance bands: within 80 m of a crosswalk / light / yield
  tolerance_kmh: 3.6          # 1 m/s

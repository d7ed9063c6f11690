# `semdrive report [overrides]`: the paper's Table II (Markdown + CSV) and figures (PNG),
# rebuilt from the evaluate, baseline, ablation and drive stages' files (not from MLflow).
defaults:
  - world: embedded      # conf/world/: the world whose files this stage reads
  - paths: default
  - _self_

training_size: ${world.name}      # the training size whose runs are reported
experiments: [xu2017, hecker2018, camera, render, maps_only, semantic, segmask, attention,
  humanlike, full, attention_no_recovery, attention_oracle, gbm_semantic, gbm_semantic_t,
  gbm_semantic_can]   # table rows, in order;
  # runs are left out (gbm_*: `semdrive baseline`, the non-neural rows)
evaluation_dir: ${paths.data_dir}/evaluation
clusters: ${evaluation_dir}/drivelet_clusters.json   # also gives the constant baseline's mean
ablation_file: ${paths.data_dir}/ablation/ablation.json
runs_dir: ${paths.data_dir}/runs   # the runs' wall times (the budget table), where recorded
out_dir: reports/${world.name}
chapter: longest             # "route:chapter" of the test split to plot, or "longest"
chapter_models: [camera, semantic, attention]   # the paper's models 1, 4, 6
attention_models: [attention, full, attention_oracle]   # the attention-weight probe
mask_models: [segmask, attention, full, attention_oracle]   # the counterfactual probe
  # (a class's mask zeroed)

# `semdrive features [overrides]`: semantic map features (here* columns) and map renders.
defaults:
  - world: embedded      # conf/world/: the world whose files this stage reads
  - paths: default          # conf/paths/: data_dir (its recordings, matched, annotated, shards)
  - _self_

render_size_px: 96            # the models' copy; the paper's renders are 575 px over 200 m

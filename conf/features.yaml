# `semdrive features [overrides]`: semantic map features (here* columns) and map renders.
defaults:
  - world: embedded      # conf/world/: the world whose files this stage reads
  - _self_

data_dir: data/${world.name}  # reads recordings + matched, writes <data_dir>/annotated
render_size_px: 96            # the models' copy; the paper's renders are 575 px over 200 m

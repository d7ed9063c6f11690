# `semdrive features [overrides]`: semantic map features (here* columns) and map renders.
data_dir: data/embedded       # reads recordings + matched, writes <data_dir>/annotated
render_size_px: 96            # the models' copy; the paper's renders are 575 px over 200 m

# `semdrive perception [overrides]`: the frozen perception over every recorded frame, once
# (semdrive.perception.cache): the segmentation network's pooled backbone features, its 19
# confidence masks and the optical flow from the previous frame, per route. The cached
# camera models (conf/model/camera/cached_lstm.yaml) read these instead of the JPEGs.
defaults:
  - world: embedded      # conf/world/: the world whose files this stage reads
  - paths: default
  - _self_

recordings: ${paths.data_dir}/recordings
segmentation_checkpoint: ${paths.data_dir}/segmentation/model.pt
out_dir: ${paths.data_dir}/perception
routes: null                # null = every route under recordings
# Cache only the frames the sample index's samples read (K per sample); null = every
# frame_step-th frame (what a model reading the shards at another frame step needs).
samples_dir: ${paths.data_dir}/samples
image_size: [160, 90]       # (width, height) the network reads: its training size
feature_grid: [4, 2]        # (width, height) cells the backbone's last stage is pooled to
mask_size: [32, 18]         # (width, height) of the cached masks and flow
# Frames cached: those whose number is a multiple of frame_step. 2 halves the stage's cost;
# with the shards' history stride 2 every sample ending on an even frame has all K frames,
# and the training and evaluation read only those (data.train_every_n_frames: 2).
frame_step: 2
batch_size: 32
num_threads: null           # torch threads; null = torch's default

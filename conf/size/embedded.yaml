# Embedded sizes: train on a 2-core CPU. The camera models read the perception cache
# (conf/perception.yaml), so a step costs small layers, not a ResNet18 per frame:
# bench/train_speed.py, 1 thread, batch 32 (sequences/s on this CPU, loaded): camera 435,
# maps_only 183 (64 px renders; 72 at 96 px), attention 86.
# The data side reads the image sizes, the history (must equal the shards' K) and the
# batches per epoch; the models read the widths.
name: embedded
image_height: 90       # front camera, pixels
image_width: 160
map_size: 64           # HERE / TomTom renders, downscaled to map_size x map_size pixels
history: 4             # K, frames of history per sample (10 Hz)
camera_latent: 256     # width of z_I (the cached encoder's output)
map_latent: 128        # width of z_M
map_pool: 2            # AlexNet feature cells kept per side
batch_size: 32
# An epoch is 100 batches (3,200 sequences), each followed by a validation pass over one
# sample per second of the validation routes; training stops when val/loss has not improved
# for `early_stopping_patience` epochs, or at the cap: `epochs`, or the experiment's entry
# in `epochs_by_experiment`. The caps give each model about 3-5 minutes on one core, so
# cheap models see more sequences than costly ones (camera 48k, maps 25.6k, masks 16k).
epochs: 5
train_batches_per_epoch: 100
val_batches_per_epoch: null  # all of data.val_every_n_frames' samples
early_stopping_patience: 3
epochs_by_experiment:
  camera: 15
  semantic: 15
  xu2017: 15
  maps_only: 8
  render: 6
  hecker2018: 6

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
# The one training rule of every network: `epochs` epochs of `train_batches_per_epoch` batches
# (3,200 sequences), each followed by a validation pass over one sample per second of the
# validation routes; the learning-rate schedule (warm-up + cosine) spans exactly these epochs,
# and the checkpoint evaluated, driven and reported is the epoch with the lowest val/loss
# (best.ckpt). No early stop: a run that stopped early would end before its schedule had
# annealed.
epochs: 5
train_batches_per_epoch: 100
val_batches_per_epoch: null  # all of data.val_every_n_frames' samples

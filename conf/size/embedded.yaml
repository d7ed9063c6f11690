# Embedded sizes: train on a 2-core CPU. bench/train_speed.py, 2 threads, batch 8: about
# 14 sequences/s for the camera models, 9 with masks, 7 with attention, 230 for maps_only.
# The data side reads the image sizes, the history (must equal the shards' K) and the
# batches per epoch; the models read the widths.
name: embedded
image_height: 90       # front camera, pixels
image_width: 160
map_size: 96           # HERE / TomTom renders, downscaled to map_size x map_size pixels
history: 4             # K, frames of history per sample (10 Hz)
camera_latent: 256     # width of z_I (ResNet18's 512 pooled features, projected)
map_latent: 128        # width of z_M
map_pool: 2            # AlexNet feature cells kept per side
batch_size: 8
epochs: 3
# 3 x 1200 sequences: ~5 min (camera) to ~10 min (attention) per model, so that `dvc repro`
# of all ten models fits in about two hours on 2 cores. Results at this budget are those of
# briefly trained models: see the README's results section.
train_batches_per_epoch: 150
val_batches_per_epoch: 25    # validation batches per epoch
# Training stops when val/loss has not improved for this many validations (epochs); null =
# never early. Cheap models may train longer: experiment name -> epochs (else `epochs`).
early_stopping_patience: 2
epochs_by_experiment: {}
